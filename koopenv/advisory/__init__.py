"""koopenv.advisory."""
