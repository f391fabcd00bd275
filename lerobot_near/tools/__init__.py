"""Commands over checkpoints (diagnose, held-out errors, release, the far-goal graph's build); policies
never import them."""
