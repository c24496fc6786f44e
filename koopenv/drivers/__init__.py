"""koopenv.drivers."""
