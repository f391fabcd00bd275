"""Write the numbers OGBench's own GCBC and GCIQL compute, for tests/test_parity.py to compare ours against.

Runs OGBench's JAX agents (``impls/agents/gcbc.py``, ``gciql.py``) once on a fixed batch with fixed weights
and saves a small fixture: the batch, every weight, each loss term and the gradients of each agent's total
loss. Needs a JAX environment and an OGBench checkout; CI needs neither (only the numbers come into the repo):

    python -m venv /tmp/jax && /tmp/jax/bin/pip install "jax[cpu]" flax optax distrax ml_collections
    /tmp/jax/bin/python benchmarks/parity/make_fixture.py --ogbench_path=<checkout> \\
        --out=tests/fixtures/ogbench_parity.npz

Small networks (2 x 32) keep the file small; the code path is the one OGBench trains with.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

STATE_DIM, ACTION_DIM, BATCH, HIDDEN = 28, 5, 16, (32, 32)
# Goal relabelling statistics: episodes of these lengths (transitions, as OGBench's non-compact datasets hold
# them), every frame drawn REPEATS times; offsets of same-episode future goals binned at these edges.
EPISODE_LENGTHS, REPEATS = (40, 60, 100), 250
OFFSET_EDGES = (1, 2, 3, 4, 6, 11, 21, 41, 81, 10**9)


def goal_summary(idxs: np.ndarray, goals: np.ndarray, episode_of: np.ndarray) -> np.ndarray:
    """[current, same-episode later, anything else] counts, then the later goals' offset histogram."""
    current = goals == idxs
    later = (episode_of[goals] == episode_of[idxs]) & (goals > idxs)
    counts = [current.sum(), later.sum(), (~current & ~later).sum()]
    hist, _ = np.histogram(goals[later] - idxs[later], bins=OFFSET_EDGES)
    return np.array(counts + list(hist), dtype=np.int64)


def goal_statistics(gc_dataset_cls, dataset_cls, config) -> dict[str, np.ndarray]:
    """OGBench's GCDataset.sample_goals for the value mix (GCIQL) and the actor mix (both baselines)."""
    size = sum(EPISODE_LENGTHS)
    terminals = np.zeros(size, dtype=np.float32)
    terminals[np.cumsum(EPISODE_LENGTHS) - 1] = 1
    episode_of = np.repeat(np.arange(len(EPISODE_LENGTHS)), EPISODE_LENGTHS)
    data = dataset_cls.create(
        observations=np.zeros((size, 1), np.float32),
        terminals=terminals,
        actions=np.zeros((size, 1), np.float32),
        next_observations=np.zeros((size, 1), np.float32),
    )
    gc = gc_dataset_cls(data, config)
    idxs = np.tile(np.arange(size), REPEATS)
    np.random.seed(0)
    out = {
        "goals/episode_lengths": np.array(EPISODE_LENGTHS),
        "goals/repeats": np.array(REPEATS),
        "goals/offset_edges": np.array(OFFSET_EDGES),
    }
    for mix in ("value", "actor"):
        goals = gc.sample_goals(
            idxs,
            config[f"{mix}_p_curgoal"],
            config[f"{mix}_p_trajgoal"],
            config[f"{mix}_p_randomgoal"],
            config[f"{mix}_geom_sample"],
        )
        out[f"goals/{mix}"] = goal_summary(idxs, goals, episode_of)
    return out


def flatten(tree, prefix: str = "") -> dict[str, np.ndarray]:
    """A flax param tree as {'a/b/kernel': array}."""
    out = {}
    for key, value in tree.items():
        name = f"{prefix}/{key}" if prefix else key
        if hasattr(value, "items"):
            out.update(flatten(value, name))
        else:
            out[name] = np.asarray(value, dtype=np.float32)
    return out


def fixed_batch(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Observations near the scale of cube-single's, goals, rewards and masks as GCDataset makes them."""
    success = rng.random(BATCH) < 0.25
    return {
        "observations": rng.normal(size=(BATCH, STATE_DIM)).astype(np.float32),
        "next_observations": rng.normal(size=(BATCH, STATE_DIM)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(BATCH, ACTION_DIM)).astype(np.float32),
        "value_goals": rng.normal(size=(BATCH, STATE_DIM)).astype(np.float32),
        "actor_goals": rng.normal(size=(BATCH, STATE_DIM)).astype(np.float32),
        # gc_negative: reward 0 on success else -1; mask 0 on success (impls/utils/datasets.py)
        "rewards": (success.astype(np.float32) - 1.0),
        "masks": (1.0 - success.astype(np.float32)),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ogbench_path", required=True, help="a checkout of github.com/seohongpark/ogbench")
    p.add_argument("--out", default="tests/fixtures/ogbench_parity.npz")
    p.add_argument("--revision", default=None, help="the checkout's commit, when it is not a git work tree")
    args = p.parse_args()
    impls = Path(args.ogbench_path).expanduser().resolve() / "impls"
    if not (impls / "agents" / "gciql.py").is_file():
        sys.exit(f"error: {impls}/agents/gciql.py not found: --ogbench_path must be an OGBench checkout.")
    sys.path.insert(0, str(impls))
    import jax
    from agents.gcbc import GCBCAgent
    from agents.gcbc import get_config as gcbc_config
    from agents.gciql import GCIQLAgent
    from agents.gciql import get_config as gciql_config
    from utils.datasets import Dataset, GCDataset

    jax.config.update("jax_default_matmul_precision", "highest")
    batch = fixed_batch(np.random.default_rng(0))
    ex_obs, ex_act = batch["observations"][:1], batch["actions"][:1]
    fixture: dict[str, np.ndarray] = {f"batch/{k}": v for k, v in batch.items()}
    revision = (
        args.revision
        or subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=impls.parent
        ).stdout.strip()
    )
    fixture["meta/ogbench_revision"] = np.array(revision or "unknown")

    cfg = gcbc_config()
    cfg.actor_hidden_dims = HIDDEN
    agent = GCBCAgent.create(0, ex_obs, ex_act, cfg)
    params = agent.network.params
    (loss, info), grads = jax.value_and_grad(agent.total_loss, argnums=1, has_aux=True)(batch, params)
    fixture.update({f"gcbc/params/{k}": v for k, v in flatten(params).items()})
    fixture.update({f"gcbc/grads/{k}": v for k, v in flatten(grads).items()})
    fixture["gcbc/loss/total"] = np.float32(loss)
    fixture["gcbc/loss/bc_log_prob"] = np.float32(info["actor/bc_log_prob"])

    for alpha in (1.0, 0.03):  # OGBench's cube-single play / noisy values
        cfg = gciql_config()
        cfg.actor_hidden_dims = cfg.value_hidden_dims = HIDDEN
        cfg.alpha = alpha
        agent = GCIQLAgent.create(1, ex_obs, ex_act, cfg)
        params = dict(agent.network.params)
        # a target critic that differs from the online one, as after training has started
        params["modules_target_critic"] = jax.tree_util.tree_map(lambda x: x * 0.9, params["modules_critic"])
        agent = agent.replace(network=agent.network.replace(params=params))
        (loss, info), grads = jax.value_and_grad(agent.total_loss, argnums=1, has_aux=True)(batch, params)
        tag = f"gciql_alpha{alpha}"
        fixture.update({f"{tag}/params/{k}": v for k, v in flatten(params).items()})
        fixture.update({f"{tag}/grads/{k}": v for k, v in flatten(grads).items()})
        fixture[f"{tag}/loss/total"] = np.float32(loss)
        for term in (
            "value/value_loss",
            "critic/critic_loss",
            "actor/actor_loss",
            "actor/q_loss",
            "actor/bc_loss",
        ):
            fixture[f"{tag}/loss/{term.split('/')[1]}"] = np.float32(info[term])

    fixture.update(goal_statistics(GCDataset, Dataset, gciql_config()))

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **fixture)
    print(f"wrote {out} ({out.stat().st_size / 1024:.0f} KB, OGBench {revision[:8]})")


if __name__ == "__main__":
    main()
