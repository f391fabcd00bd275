"""What the tests share: a tiny structured dataset, a small NEaR config and policy, a plain training loop."""

from __future__ import annotations

import numpy as np
import torch

STATE_DIM, ACTION_DIM = 28, 5
# A tiny NEaR as lerobot-train flags, shared by the tests that start LeRobot's commands.
TINY_TRAIN_FLAGS = [
    "--policy.horizon=6",
    "--policy.state_stride=2",
    "--policy.dim_model=32",
    "--policy.n_layers=1",
    "--policy.n_heads=2",
    "--policy.dim_feedforward=64",
]


def synthetic_episode(rng: np.random.Generator, length: int) -> tuple[np.ndarray, np.ndarray]:
    """A smooth trajectory whose action is a function of the next state change, so both the energy and
    the inverse dynamics have something to learn."""
    t = np.arange(length, dtype=np.float32)[:, None]
    freq = rng.uniform(0.02, 0.08, size=(1, STATE_DIM)).astype(np.float32)
    phase = rng.uniform(0, 2 * np.pi, size=(1, STATE_DIM)).astype(np.float32)
    states = np.sin(freq * t + phase).astype(np.float32)
    delta = np.diff(states, axis=0, append=states[-1:])
    actions = np.tanh(20 * delta[:, :ACTION_DIM]).astype(np.float32)
    return states, actions


def ramp_episode(rng: np.random.Generator, length: int) -> tuple[np.ndarray, np.ndarray]:
    """An arm carrying the cube on a straight line in the plane at one speed (the effector's and the cube's
    x, y move together; every other dim is 0): the steps between two states of any such episode are their
    distance over ``RAMP_SPEED``, and episodes from random starts in random directions cover the plane."""
    angle = rng.uniform(0, 2 * np.pi)
    direction = np.array([np.cos(angle), np.sin(angle)], dtype=np.float32)
    path = rng.uniform(-1, 1, size=2).astype(np.float32) + RAMP_SPEED * np.arange(length)[:, None] * direction
    states = np.zeros((length, STATE_DIM), dtype=np.float32)
    states[:, RAMP_DIMS[:2]] = path
    states[:, RAMP_DIMS[2:]] = path
    actions = np.zeros((length, ACTION_DIM), dtype=np.float32)
    actions[:, :2] = direction
    return states, actions


RAMP_SPEED = 0.005  # state units per step of ramp_episode
RAMP_DIMS = [12, 13, 19, 20]  # cube-single's effector x, y and cube x, y


def write_dataset(
    root,
    n_episodes: int,
    length: int,
    seed: int,
    repo_id: str = "local/near_tiny",
    episode=synthetic_episode,
):
    from lerobot.datasets import LeRobotDataset

    from lerobot_near.envs.layout import ACTION_NAMES
    from lerobot_near.envs.ogbench import describe

    # cube-single's dim names, as lerobot-near-convert writes them (goal_groups and held-out groups read them)
    features = {
        "observation.state": {
            "dtype": "float32",
            "shape": (STATE_DIM,),
            "names": list(describe("cube-single-v0").state_names),
        },
        "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": list(ACTION_NAMES)},
    }
    ds = LeRobotDataset.create(repo_id=repo_id, fps=20, root=root, features=features, use_videos=False)
    rng = np.random.default_rng(seed)
    episodes = []
    for _ in range(n_episodes):
        states, actions = episode(rng, length)
        episodes.append(states)
        for s, a in zip(states, actions, strict=True):
            ds.add_frame({"observation.state": s, "action": a, "task": "tiny"})
        ds.save_episode()
    ds.finalize()
    return LeRobotDataset(repo_id, root=root), episodes


def tiny_config(**overrides):
    from lerobot_near.policies.near.configuration_near import NEaRConfig

    kwargs = dict(
        device="cpu",
        horizon=6,
        state_stride=2,
        dim_model=32,
        n_layers=2,
        n_heads=2,
        dim_feedforward=64,
        inverse_dynamics_hidden_dims=(64, 64),
        n_action_steps=2,
    )
    kwargs.update(overrides)
    return NEaRConfig(**kwargs)


def tiny_near_settings() -> dict:
    """The tiny NEaR's own settings, for the configs of the layers above it (near_graph, near_landmarks)."""
    base = tiny_config().__dict__
    keys = (
        "device",
        "horizon",
        "state_stride",
        "dim_model",
        "n_layers",
        "n_heads",
        "dim_feedforward",
        "inverse_dynamics_hidden_dims",
        "n_action_steps",
    )
    return {k: base[k] for k in keys}


def make_tiny_policy(dataset, **overrides):
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    cfg = tiny_config(**overrides)
    policy = make_policy(cfg, ds_meta=dataset.meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=dataset.meta.stats)
    return policy, pre, post


def train(
    policy, pre, dataset, steps: int, batch_size: int = 64, lr: float = 1e-3, seed: int = 0
) -> list[float]:
    """A plain optimisation loop for unit tests (the real path is lerobot-train, tested end to end)."""
    torch.manual_seed(seed)
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=True, drop_last=True)
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=lr)
    losses, it = [], iter(loader)
    policy.train()
    for _ in range(steps):
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            batch = next(it)
        loss, _ = policy.forward(pre(batch))
        opt.zero_grad()
        loss.backward()
        opt.step()
        policy.update()  # as lerobot-train does after every optimizer step (EMA)
        losses.append(loss.item())
    policy.eval()
    return losses
