"""Benchmarks of lerobot-near: python -m benchmarks.<script> from the repository root."""
