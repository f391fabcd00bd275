"""The paper's diagnostics (Figs. 3-5) from rollouts of any NEaR checkpoint: ``lerobot-near-diagnose``.

    lerobot-near-diagnose --policy_path=outputs/train/.../pretrained_model --task=cube-single-v0 \\
        --n_episodes=10 --samples_per_candidate=12 --output_dir=outputs/diagnose/play

Episodes run through LeRobot's own ``rollout`` (the loop lerobot-eval uses) on the ``ogbench`` env; for each
episode it keeps the success, the length and the policy's plan log (energy of every candidate t_g and noise
draw, and the chosen t_g, at every replanning call) and, per object group of the goal (each cube, button, the
drawer, the window), the first step it was within OGBench's success radius of the goal and whether it still
was at the end, so a failed multi-object episode shows which part of the task was done. It writes
``episodes.json`` and:
- ``fig3_success_length_cdf.png``: empirical CDF of successful episode lengths (several runs overlaid by
  ``plot_success_length_cdf``, e.g. play- vs noisy-trained);
- ``fig4_energy_over_goal_index.png``: energy over candidate t_g at a few replanning calls, mean and std over
  the noise draws per t_g, min-shifted, the chosen candidate marked;
- ``fig5_chosen_goal_index.png``: the chosen t_g over the steps of a few episodes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from lerobot.utils.constants import OBS_STATE

from lerobot_near.core.atomic import write_text_atomic
from lerobot_near.core.checkpoints import load_policy
from lerobot_near.core.cli import run_cli
from lerobot_near.core.constants import OBS_GOAL
from lerobot_near.core.errors import ConfigError
from lerobot_near.envs.layout import distances_in_radii, goal_object_groups
from lerobot_near.envs.ogbench import describe

EPISODES_FILE = "episodes.json"
HELD_OUT_FILE = "held_out.json"


@dataclass
class DiagnoseConfig:
    # A NEaR checkpoint folder (.../pretrained_model) or hub repo id.
    policy_path: str = ""
    # OGBench env or dataset name.
    task: str = "cube-single-v0"
    # OGBench task ids; None = all five.
    task_ids: list[int] | None = None
    # Episodes per task.
    n_episodes: int = 10
    # Noise draws per candidate t_g (the paper's Fig. 4 uses 12); None keeps the checkpoint's setting.
    samples_per_candidate: int | None = 12
    output_dir: str = "outputs/diagnose"
    # Name of this run in the figures (e.g. "play").
    label: str | None = None
    device: str = "cpu"
    # First episode seed (lerobot-eval's convention: 1000, 1001, ...).
    seed: int = 1000
    # Episodes drawn in Figs. 4 and 5.
    n_plotted: int = 3
    # A held-out LeRobotDataset (the -val split of the training data): also report the planner's and the
    # inverse model's held-out errors (held_out.py) in held_out.json. With n_episodes=0, only that.
    val_dataset_root: str | None = None


def run_diagnostics(cfg: DiagnoseConfig) -> dict:
    """Roll the checkpoint out on every task and return (and save) what the figures need."""
    from lerobot.envs import make_env_pre_post_processors
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.scripts.lerobot_eval import rollout
    from lerobot.utils.random_utils import set_seed

    from lerobot_near.envs import OGBenchEnvConfig
    from lerobot_near.policies.near.modeling_near import NEaRPolicy

    if not cfg.policy_path:
        raise ConfigError(
            "--policy_path is required: a NEaR checkpoint folder (…/pretrained_model) or a hub repo id."
        )
    policy = load_policy(NEaRPolicy, cfg.policy_path)
    policy.config.device = cfg.device
    policy.to(cfg.device).eval()
    if cfg.samples_per_candidate is not None:
        policy.config.samples_per_candidate = cfg.samples_per_candidate
    policy.config.pretrained_path = cfg.policy_path
    pre, post = make_pre_post_processors(
        policy.config,
        pretrained_path=cfg.policy_path,
        preprocessor_overrides={"device_processor": {"device": cfg.device}},
    )
    out_dir = Path(cfg.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    held_out = None
    if cfg.val_dataset_root:
        from lerobot_near.tools.held_out import held_out_errors

        held_out = held_out_errors(policy, pre, cfg.val_dataset_root)
        write_text_atomic(out_dir / HELD_OUT_FILE, json.dumps(held_out))
    if cfg.n_episodes == 0:
        return {"policy_path": str(cfg.policy_path), "held_out": held_out, "episodes": []}
    env_cfg = OGBenchEnvConfig(task=cfg.task, task_ids=cfg.task_ids, render_goal=False, video=False)
    env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=policy.config)
    groups = goal_object_groups(describe(cfg.task).state_names, ["objects"])
    episodes = []
    for suite, tasks in env_cfg.create_envs(n_envs=1, use_async_envs=False).items():
        for task_id, env in tasks.items():
            for i in range(cfg.n_episodes):
                seed = cfg.seed + i
                set_seed(seed)
                with torch.no_grad():
                    out = rollout(
                        env, policy, env_pre, env_post, pre, post, seeds=[seed], return_observations=True
                    )
                done = out["done"][0]
                episodes.append(
                    {
                        "suite": suite,
                        "task_id": int(task_id),
                        "seed": seed,
                        "success": bool(out["success"][0].any()),
                        "length": int(done.float().argmax()) + 1 if done.any() else int(done.numel()),
                        "plans": [
                            {
                                "step": e["step"],
                                "goal_indices": e["goal_indices"].tolist(),
                                "energies": e["energies"][0].tolist(),  # (C, N)
                                "chosen_goal_index": int(e["chosen_goal_index"][0]),
                                # object subgoals: the group the plan clamped (-1: every goal dim)
                                **({"subgoal": int(e["subgoal"][0])} if "subgoal" in e else {}),
                            }
                            for e in policy.plan_log
                        ],
                        "objects": object_progress(out["observation"], groups),
                    }
                )
            env.close()
    result = {
        "policy_path": str(cfg.policy_path),
        "task": cfg.task,
        "label": cfg.label or Path(str(cfg.policy_path)).parent.parent.parent.name,
        "samples_per_candidate": policy.config.samples_per_candidate,
        "success_rate": float(np.mean([e["success"] for e in episodes])),
        "episodes": episodes,
        "held_out": held_out,
    }
    write_text_atomic(out_dir / EPISODES_FILE, json.dumps(result))
    plot_success_length_cdf([result], out_dir / "fig3_success_length_cdf.png")
    plot_energy_over_goal_index(result, out_dir / "fig4_energy_over_goal_index.png", cfg.n_plotted)
    plot_chosen_goal_index(result, out_dir / "fig5_chosen_goal_index.png", cfg.n_plotted)
    return result


def object_progress(observations: dict, groups: list[tuple[str, list[int]]]) -> list[dict]:
    """Per object group of one rollout (``rollout(..., return_observations=True)``'s raw states and goals,
    batch of one): the first step it was within its success radius of the goal (None: never), whether it was
    at the end, and its distance from the goal at the start and at its closest, in radii."""
    state, goal = observations[OBS_STATE][0], observations[OBS_GOAL][0]
    progress = []
    for (name, _), distance in zip(groups, distances_in_radii(state, goal, groups).T, strict=True):
        within = distance <= 1
        progress.append(
            {
                "group": name,
                "first_at_goal": int(within.float().argmax()) if within.any() else None,
                "at_goal_at_end": bool(within[-1]),
                "start_radii": round(float(distance[0]), 2),
                "closest_radii": round(float(distance.min()), 2),
            }
        )
    return progress


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_success_length_cdf(results: list[dict], path: Path, max_steps: int = 200) -> None:
    """Fig. 3: fraction of *all* episodes solved within n steps, one curve per run."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for r in results:
        lengths = np.sort([e["length"] for e in r["episodes"] if e["success"]])
        total = len(r["episodes"])
        steps = np.concatenate([[0], lengths, [max_steps]])
        frac = np.concatenate([[0], np.arange(1, len(lengths) + 1) / total, [len(lengths) / total]])
        ax.step(
            steps,
            100 * frac,
            where="post",
            label=f"{r['label']} ({100 * len(lengths) / total:.0f}% of {total})",
        )
    ax.set_xlabel("episode length of a success (env steps)")
    ax.set_ylabel("episodes solved within n steps (%)")
    ax.set_xlim(0, max_steps)
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("Fig. 3: empirical CDF of successful episode lengths", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _pick_episodes(result: dict, n: int) -> list[dict]:
    """Successful episodes first (what the paper shows), then the others."""
    eps = sorted(result["episodes"], key=lambda e: (not e["success"], e["task_id"], e["seed"]))
    return [e for e in eps if e["plans"]][:n]


def plot_energy_over_goal_index(result: dict, path: Path, n_episodes: int = 3, n_calls: int = 4) -> None:
    """Fig. 4: energy vs t_g per replanning call (mean ± std over noise draws, min-shifted), chosen marked."""
    plt = _pyplot()
    episodes = _pick_episodes(result, n_episodes)
    fig, axes = plt.subplots(
        1, max(len(episodes), 1), figsize=(4.2 * max(len(episodes), 1), 3.6), squeeze=False
    )
    for ax, ep in zip(axes[0], episodes, strict=False):
        plans = ep["plans"]
        picks = np.unique(np.linspace(0, len(plans) - 1, min(n_calls, len(plans))).round().astype(int))
        for k, idx in enumerate(picks):
            p = plans[idx]
            e = np.asarray(p["energies"])  # (C, N)
            mean, std = e.mean(1), e.std(1)
            shift = mean.min()
            tg = np.asarray(p["goal_indices"])
            color = plt.cm.viridis(k / max(len(picks) - 1, 1))
            ax.plot(tg, mean - shift, "-o", ms=3, color=color, label=f"step {p['step']}")
            ax.fill_between(tg, mean - shift - std, mean - shift + std, color=color, alpha=0.15)
            chosen = p["chosen_goal_index"]
            ax.plot([chosen], [mean[list(tg).index(chosen)] - shift], "*", ms=13, color="tab:orange", mec="k")
        ax.xaxis.set_major_locator(plt.MaxNLocator(integer=True))
        ax.set_xlabel("candidate goal index $t_g$")
        ax.set_ylabel("energy − min (mean ± std)")
        ax.set_title(
            f"task {ep['task_id']}, {'success' if ep['success'] else 'failure'} in {ep['length']} steps",
            fontsize=9,
        )
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    n = result.get("samples_per_candidate", 1)
    fig.suptitle(
        f"Fig. 4: energy over candidate goal indices ({result['label']}, N={n} draws per $t_g$; "
        "★ = $t_g$ of the lowest-energy draw)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_chosen_goal_index(result: dict, path: Path, n_episodes: int = 3) -> None:
    """Fig. 5: the chosen t_g at each replanning call over an episode."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for ep in _pick_episodes(result, n_episodes):
        steps = [p["step"] for p in ep["plans"]]
        chosen = [p["chosen_goal_index"] for p in ep["plans"]]
        outcome = "success" if ep["success"] else "failure"
        ax.step(
            steps,
            chosen,
            where="post",
            label=f"task {ep['task_id']} seed {ep['seed']} ({outcome}, {ep['length']} steps)",
        )
    ax.set_xlabel("env step")
    ax.set_ylabel("chosen goal index $t_g$ of τ*")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"Fig. 5: chosen goal index over an episode ({result['label']})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main():
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    run_cli(DiagnoseConfig, _diagnose_cli)


def _diagnose_cli(cfg: DiagnoseConfig) -> None:
    result = run_diagnostics(cfg)
    if result.get("held_out"):
        print(f"held-out errors: {json.dumps(result['held_out'])}")
    if result["episodes"]:
        print(
            f"success {100 * result['success_rate']:.1f}% over {len(result['episodes'])} episodes; "
            f"figures in {cfg.output_dir}"
        )


if __name__ == "__main__":
    main()
