"""koopenv.route."""
