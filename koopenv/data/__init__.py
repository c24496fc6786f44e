"""koopenv.data."""
