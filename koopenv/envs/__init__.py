"""koopenv.envs."""
