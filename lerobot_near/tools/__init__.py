"""Commands over checkpoints (diagnose, held-out errors, release, upgrade); policies never import them."""
