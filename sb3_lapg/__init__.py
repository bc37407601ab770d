"""sb3-lapg: Lazily Aggregated Policy Gradient for Stable-Baselines3."""
