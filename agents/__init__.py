"""Advisory policies: baselines, SB3 training and evaluation rollouts."""
