"""koopenv.vehicle."""
