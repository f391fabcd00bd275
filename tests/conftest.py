"""Shared fixtures: a tiny structured LeRobotDataset made by the tests (helpers.py builds it)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from helpers import synthetic_episode, write_dataset  # noqa: E402


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """Eight 120-frame episodes for training."""
    return write_dataset(tmp_path_factory.mktemp("data") / "tiny", n_episodes=8, length=120, seed=0)


@pytest.fixture(scope="session")
def held_out_episodes():
    """Episodes of the same family the model never saw."""
    rng = np.random.default_rng(123)
    return [synthetic_episode(rng, 120)[0] for _ in range(4)]
