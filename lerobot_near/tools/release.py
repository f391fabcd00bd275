"""``lerobot-near-release``: turn a trained NEaR checkpoint (or a near_graph or near_landmarks one, NEaR with
its far-goal layer) into a small release folder, and upload one.

A release folder has exactly the files LeRobot's ``push_to_hub`` uploads (``config.json``,
``model.safetensors``, the processor files, ``train_config.json`` and a model card ``README.md``), so it
loads with ``--policy.path=<folder>`` or, once uploaded, ``--policy.path=<org>/<name>``. Only what inference
needs is kept: with EMA on, the averaged weights become the policy's weights (``use_ema`` off), which halves
the file. The card carries the measured success per task, the data, the budget, the revision and the command
that reproduces it, read from the benchmark's result file.

    lerobot-near-release --policy_path=<run>/checkpoints/last/pretrained_model \\
        --result_path=benchmarks/reports/cpu-1h/runs/near_play_seed0.json \\
        --output_dir=pretrained/near-cube-single-play
    lerobot-near-release --output_dir=pretrained/near-cube-single-play --push_to_hub=true \\
        --repo_id=<org>/near-cube-single-play
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import torch

from lerobot_near.core.atomic import atomic_outputs, check_free, write_text_atomic
from lerobot_near.core.checkpoints import TRAIN_CONFIG, load_policy, save_beside_processors
from lerobot_near.core.cli import run_cli
from lerobot_near.core.errors import CheckpointError, ConfigError

MODEL_CARD = "README.md"
RELEASED_TYPES = ("near", "near_graph", "near_landmarks")
LAYERS = RELEASED_TYPES[1:]


@dataclass
class ReleaseConfig:
    # The trained checkpoint (…/checkpoints/last/pretrained_model), or the near_graph folder that
    # lerobot-near-graph wrote over one, to turn into a release folder.
    policy_path: str | None = None
    # The benchmark's result file for that run (benchmarks/reports/<budget>/runs/<run>.json), for the card.
    result_path: str | None = None
    # Planning speed for the card: the JSON `python -m benchmarks.speed --planning_only --policy_path=<the
    # checkpoint>` printed (ms per replanning call and per env step, its CPU, threads and dtype).
    planning_path: str | None = None
    # Steps to success for the card: the episodes.json that `python -m benchmarks.profiled_eval`
    # (lerobot-eval, recording each episode's env steps) wrote evaluating the checkpoint.
    episodes_path: str | None = None
    # The candidate goal indices t_g the release plans with (Eq. 12), e.g. [3,5,7,9,11,13,15]: an inference
    # setting measured in benchmarks/reports/ (default: the checkpoint's own).
    candidate_goal_indices: list[int] | None = None
    # The release folder to write (or, with only --push_to_hub, to upload).
    output_dir: str = "pretrained/near-cube-single-play"
    # Replace an existing release folder (only one this tool wrote: it has a config.json and a model card).
    overwrite: bool = False
    # Also write the release's golden outputs here (the actions at fixed observations and seed), the fixture
    # of the test that keeps shipped checkpoints working: tests/golden/<release name>.json.
    golden_path: str | None = None
    # Upload output_dir to the hub as repo_id, in one commit.
    push_to_hub: bool = False
    repo_id: str | None = None
    private: bool = False

    def __post_init__(self):
        if self.policy_path is None and not self.push_to_hub:
            raise ConfigError(
                "nothing to do: give --policy_path to build a release, and/or --push_to_hub=true."
            )
        if self.push_to_hub and not self.repo_id:
            raise ConfigError("--push_to_hub=true needs --repo_id=<org>/<name>.")


def is_release_folder(path: Path) -> bool:
    return (path / "config.json").is_file() and (path / MODEL_CARD).is_file()


def load_released(path_or_repo_id: str):
    """The NEaR (or layer) policy saved at a folder or hub repo id (the class its config.json names)."""
    policy = load_policy(None, path_or_repo_id)
    if policy.name not in RELEASED_TYPES:
        raise CheckpointError(
            f"{path_or_repo_id} holds a {policy.name!r} policy; lerobot-near-release releases "
            f"{' and '.join(RELEASED_TYPES)} checkpoints."
        )
    return policy


def layer_result(result: dict, layer: str = "near_graph") -> dict:
    """A NEaR run's result as its far-goal layer's: the run, with the layer stage's final evaluation."""
    stage = result[layer]
    return {
        **result,
        "method": layer,
        "final": stage["final"],
        "use_amp": stage.get("use_amp", result.get("use_amp")),
    }


def inference_only(policy):
    """The same policy acting with the same weights (the EMA ones when EMA is on), without the EMA copy."""
    if not policy.config.use_ema:
        return policy
    energy, inverse_dynamics = policy._acting_modules()
    policy.energy.load_state_dict(energy.state_dict())
    policy.inverse_dynamics.load_state_dict(inverse_dynamics.state_dict())
    policy.config.use_ema = False
    slim = type(policy)(policy.config)
    state = {k: v for k, v in policy.state_dict().items() if not k.startswith("ema")}
    slim.load_state_dict(state, strict=True)
    return slim.eval()


def build_release(cfg: ReleaseConfig) -> Path:
    src, dest = Path(cfg.policy_path), Path(cfg.output_dir)
    check_free(dest, cfg.overwrite, is_release_folder, "a release folder (config.json and README.md)")
    result = json.loads(Path(cfg.result_path).read_text()) if cfg.result_path else None
    planning = json.loads(Path(cfg.planning_path).read_text()) if cfg.planning_path else None
    if planning is not None and "plan_ms_per_call" not in planning:
        raise ConfigError(
            f"{cfg.planning_path} is no planning timing (no plan_ms_per_call): give the JSON that "
            "python -m benchmarks.speed --planning_only --policy_path=<checkpoint> prints."
        )
    episodes = json.loads(Path(cfg.episodes_path).read_text()) if cfg.episodes_path else None
    if episodes is not None and "median_steps_to_success" not in episodes:
        raise ConfigError(
            f"{cfg.episodes_path} holds no steps to success (no median_steps_to_success): give the "
            "episodes.json that python -m benchmarks.profiled_eval wrote beside its eval_info.json."
        )
    policy = load_released(str(src))
    if cfg.candidate_goal_indices is not None:
        # the config's own check (the indices must lie after the prefix, inside the horizon), before any write
        replace(policy.config, candidate_goal_indices=list(cfg.candidate_goal_indices))
        policy.config.candidate_goal_indices = list(cfg.candidate_goal_indices)
    if result and policy.name in LAYERS:
        if not result.get(policy.name):
            raise ConfigError(
                f"{cfg.result_path} holds no {policy.name} evaluation, and the card of a {policy.name} "
                "release states the layer's success: give the result file of the NEaR run whose "
                f"{policy.name} stage built this folder (benchmarks/reports/<budget>/runs/<run>.json)."
            )
        result = layer_result(result, policy.name)
    policy = inference_only(policy)  # the same config object, the candidates above included
    # no fixed device: LeRobot picks the best one where it is loaded (CUDA if any)
    policy.config.device = None
    policy.config.use_amp = False  # bf16 autocast pays off only on CPUs with native bf16: opt in at eval time
    if hasattr(policy.config, "near_weights_path"):  # where training read a fixed NEaR: not shipped
        policy.config.near_weights_path = None
    with atomic_outputs([dest], cfg.overwrite, is_release_folder, "a release folder") as (tmp,):
        tmp.mkdir()
        save_beside_processors(policy, src, tmp)
        (tmp / MODEL_CARD).write_text(
            model_card(
                policy.config, result, dest.name, training_facts(src), env_task_of(src), planning, episodes
            )
        )
    if cfg.golden_path:
        write_text_atomic(cfg.golden_path, json.dumps(golden_actions(dest), indent=1))
    return dest


def env_task_of(folder: Path) -> str:
    """The OGBench env a checkpoint was trained for: its train_config.json's ``env.task`` (the configs set
    it), cube-single-v0 for runs that named none."""
    path = folder / TRAIN_CONFIG
    env = (json.loads(path.read_text()).get("env") or {}) if path.exists() else {}
    return env.get("task") or "cube-single-v0"


def golden_observations(env_task: str = "cube-single-v0") -> list[dict]:
    """The reset state and goal of each of the env's five OGBench tasks (seed 0)."""
    from lerobot_near.envs.names import resolve_task
    from lerobot_near.envs.ogbench import make_ogbench

    env = make_ogbench(resolve_task(env_task))
    obs = []
    for task_id in range(1, 6):
        ob, info = env.reset(seed=0, options=dict(task_id=task_id))
        obs.append(
            {
                "task_id": task_id,
                "state": ob.astype("float32").tolist(),
                "goal": info["goal"].astype("float32").tolist(),
            }
        )
    env.close()
    return obs


def actions_at(
    folder: Path, observations: list[dict], steps: int = 3, seed: int = 0
) -> list[list[list[float]]]:
    """The first ``steps`` actions from each observation (held fixed), planning with a seeded RNG."""
    from lerobot.policies.factory import make_pre_post_processors

    policy = load_released(str(folder))
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(folder))
    out = []
    for ob in observations:
        batch = {
            "observation.state": torch.tensor([ob["state"]]),
            "observation.goal": torch.tensor([ob["goal"]]),
        }
        policy.reset()
        torch.manual_seed(seed)
        with torch.inference_mode():
            out.append([post(policy.select_action(pre(dict(batch))))[0].tolist() for _ in range(steps)])
    return out


def golden_actions(folder: Path) -> dict:
    env_task = env_task_of(folder)
    observations = golden_observations(env_task)
    return {
        "seed": 0,
        "env": env_task,
        "observations": observations,
        "actions": actions_at(folder, observations),
    }


def training_facts(src: Path) -> dict:
    """What the card says about the run, read from the run's own files: the weights it acted with
    (config.json of the training checkpoint) and its data (train_config.json's dataset, and that dataset's
    info.json if present)."""
    facts = {}
    config = json.loads((src / "config.json").read_text()) if (src / "config.json").exists() else {}
    if config.get("use_ema"):
        facts["weights"] = (
            f"the training run's exponential moving average of the weights (decay {config.get('ema_decay')})"
        )
    elif config:
        facts["weights"] = "the training run's final weights"
    train = json.loads((src / TRAIN_CONFIG).read_text()) if (src / TRAIN_CONFIG).exists() else {}
    dataset = train.get("dataset") or {}
    if dataset.get("repo_id"):
        facts["data"] = f"`{dataset['repo_id']}`"
        info = Path(dataset.get("root") or "") / "meta" / "info.json"
        if dataset.get("root") and info.is_file():
            meta = json.loads(info.read_text())
            episodes, frames = meta.get("total_episodes"), meta.get("total_frames")
            facts["data"] += (
                f", {episodes} train episodes, {frames} frames ({frames / max(episodes, 1):.0f} per episode)"
            )
    return facts


def front_matter(name: str, result: dict | None, dataset_name: str, env_id: str, suite: str) -> str:
    """The card's YAML metadata, with the measured success as a ``model-index`` block (the hub's convention:
    the model page shows it): the overall rate, then each task's."""
    from huggingface_hub import EvalResult, ModelCardData

    results = []
    if result:
        final = result["final"]
        n = final.get("episodes_per_task")
        rates = [("overall", final["overall"])] + [
            (f"task {t}", v) for t, v in sorted(final["per_task"].items())
        ]
        results = [
            EvalResult(
                task_type="robotics",
                task_name="Goal-conditioned manipulation",
                dataset_type="ogbench",
                dataset_name=f"OGBench {dataset_name}",
                dataset_config=env_id if which == "overall" else f"{env_id}, {which}",
                metric_type="success_rate",
                metric_name=f"Success rate (%), {which}" + (f", {n} episodes per task" if n else ""),
                metric_value=round(float(value), 1),
            )
            for which, value in rates
        ]
    data = ModelCardData(
        library_name="lerobot",
        pipeline_tag="robotics",
        license="apache-2.0",
        tags=["lerobot", "robotics", "near", "energy-based-model", "ogbench", suite],
        model_name=name,
        eval_results=results or None,
    )
    return data.to_yaml()


def _recipe(recipe: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in recipe.items())


def planning_line(planning: dict) -> str:
    """The card's planning speed, from benchmarks.speed's JSON: per call, per env step, and what it ran on."""
    machine = planning.get("machine") or {}
    settings = ", ".join(f"{k} {v}" for k, v in (planning.get("overrides") or {}).items())
    candidates = (
        f"{planning.get('candidates', '?')} candidates x {planning.get('inference_refine_steps', '?')}"
    )
    dtype = "bf16 autocast" if planning.get("use_amp") else "fp32"
    return (
        f"Planning: **{planning['plan_ms_per_call']:.1f} ms per replanning call** ({candidates} refinement "
        f"steps{'; ' + settings if settings else ''}), {planning['ms_per_env_step']:.1f} ms per env step, on "
        f"{machine.get('cpu_model', '?')} ({', '.join(machine.get('cpu_flags', []))}), "
        f"{planning.get('torch_threads', '?')} torch thread(s), {dtype} "
        "(`python -m benchmarks.speed --planning_only --policy_path=<this folder>`)."
    )


def steps_line(episodes: dict) -> str:
    """The card's steps to success, from benchmarks.profiled_eval's episodes.json: the median over the
    evaluation's successful episodes, overall and per task."""
    per_task = episodes.get("median_steps_to_success_per_task") or {}
    tasks = " / ".join("–" if v is None else f"{v:g}" for _, v in sorted(per_task.items()))
    overall = episodes.get("success")
    median = episodes["median_steps_to_success"]
    return (
        f"Steps to success: a median of **{'–' if median is None else f'{median:g}'} env steps** over the "
        f"successful episodes (tasks 1-5: {tasks}), {episodes.get('n_episodes_per_task', '?')} episodes per "
        "task"
        + (f" at {overall:.1f} % success" if overall is not None else "")
        + " (`python -m benchmarks.profiled_eval`, lerobot-eval recording each episode's steps)."
    )


def model_card(
    config,
    result: dict | None,
    name: str,
    facts: dict | None = None,
    env_task: str = "cube-single-v0",
    planning: dict | None = None,
    episodes: dict | None = None,
) -> str:
    from lerobot_near.envs.names import resolve_task

    facts = facts or {}
    task = resolve_task(env_task)
    dataset = (result or {}).get("dataset", "play" if "play" in name else "noisy")
    # cube-single's benchmark datasets are named by type alone (play, noisy); the suite's by OGBench's name
    dataset_name = dataset if dataset.startswith(task.suite) else f"{task.suite}-{dataset}"
    graph = config.type == "near_graph"
    landmarks = config.type == "near_landmarks"
    title = {"near_graph": " with its far-goal graph", "near_landmarks": " with a learned far-goal distance"}
    lines = [
        "---",
        front_matter(name, result, dataset_name, task.env_id, task.suite).strip(),
        "---",
        "",
        f"# {name}: NEaR{title.get(config.type, '')} on OGBench {dataset_name}",
        "",
        "NEaR (Negative Energy as Reward) for LeRobot, from the `lerobot_policy_near` plugin: a non-causal "
        "transformer energy over strided state windows, planning by gradient refinement from noise toward "
        "the goal with the lowest-energy goal index winning, and an inverse-dynamics model that acts.",
        "",
        "```bash",
        "pip install lerobot_policy_near   # or: pip install -e . in a clone",
        f"lerobot-eval --policy.path=<this repo id or folder> --env.type=ogbench --env.task={task.env_id} "
        "--eval.n_episodes=50 --eval.batch_size=1 --output_dir=outputs/eval",
        "```",
        "",
        f"Policy: {config.n_layers} layers x {config.dim_model} wide energy transformer, "
        f"horizon {config.horizon}, tokens at env-step offsets {config.token_offsets}, "
        f"goal clamped on dims {config.goal_dims or 'all'}, replanning every {config.n_action_steps} steps "
        f"from {len(config.planning_goal_indices)} candidate goal indices {config.planning_goal_indices} x "
        f"{config.num_inference_refine_steps} refinement steps; "
        f"weights: {facts.get('weights', 'as saved by the training run')}. It plans in fp32 by default; on a "
        "CPU with native bf16 (`python -m lerobot_near.hardware`) add `--policy.use_amp=true`.",
    ]
    if planning:
        lines += ["", planning_line(planning)]
    if episodes:
        lines += ["", steps_line(episodes)]
    if graph:
        lines += [
            "",
            f"Far-goal layer (`near_graph`): a graph over the training data's goal-space configurations "
            f"({config.graph_built.num_nodes} nodes, {config.graph_built.num_edges} edges, cells of "
            f"{config.graph_built.cell_radii:g} success radii), kept in model.safetensors, so no dataset is "
            "needed. Before each replanning call NEaR is handed the last configuration on the data's"
            f" shortest path to the goal within {config.graph_reach_steps:g} env steps that the data"
            f" rests in ({config.graph_min_dwell:g}+ frames a visit); NEaR itself plans unchanged.",
        ]
    if landmarks:
        built = config.landmarks_built
        lines += [
            "",
            "Far-goal layer (`near_landmarks`): a distance d(s, g) in env steps over the full state (an "
            f"MLP {list(config.distance_hidden_dims)}, capped at {config.distance_max_steps}), regressed on "
            f"pairs of the training data's own episodes, and {built.num_landmarks} landmark frames of that "
            f"data (objects at rest {built.rest_frames}+ frames), both kept in model.safetensors, so no "
            "dataset is needed. Before each replanning call NEaR is handed the objects of the landmark "
            "within "
            f"{config.landmark_reach_steps:g} steps of the state (or among its {config.landmark_neighbors} "
            f"nearest) that lies nearest the goal, if {config.landmark_min_gain:g}+ steps nearer than the "
            "state; NEaR itself plans unchanged.",
        ]
    if result:
        final = result["final"]
        tasks = " | ".join(f"{final['per_task'][str(t)]:.0f}" for t in range(1, 6))
        lines += [
            "",
            f"## Success (OGBench protocol, {final.get('episodes_per_task', '?')} episodes per task, "
            f"evaluated {'with bf16 autocast' if result.get('use_amp') else 'in fp32'})",
            "",
            "| task 1 | task 2 | task 3 | task 4 | task 5 | overall |",
            "|---|---|---|---|---|---|",
            f"| {tasks} | **{final['overall']:.1f}** |",
            "",
            "## Training",
            "",
            f"- Data: {facts.get('data', dataset_name)}, collected offline with OGBench's scripted oracles "
            "and protocol (`lerobot-near-collect`).",
        ]
        lines += _distance_training(result, config) if landmarks else _near_training(result, dataset, graph)
    return "\n".join(lines) + "\n"


def _near_training(result: dict, dataset: str, graph: bool) -> list[str]:
    """The card's lines on a NEaR run (the one benchmarks.run_benchmark made, and its graph stage)."""
    machine = result.get("machine", {})
    wall = result.get("train_wall_s")
    return [
        f"- Budget `{result.get('budget', '?')}`: {result['steps']} steps x batch {result['batch_size']}"
        + (f", {wall / 60:.0f} min of training" if wall else "")
        + f" on {machine.get('cpu_model', '?')} ({', '.join(machine.get('cpu_flags', []))}), "
        f"{result.get('threads') or 'default'} torch thread(s), "
        f"bf16 autocast {'on' if result.get('use_amp') else 'off'}.",
        f"- Revision: `{result.get('revision', '?')}`, seed {result['seed']}"
        + (f"; recipe: {_recipe(result['policy_recipe'])}." if result.get("policy_recipe") else "."),
        f"- Reproduce: `python -m benchmarks.run_benchmark --budget={result.get('budget', 'cpu-1h')} "
        f"--datasets={dataset} --methods=near --seeds={result['seed']}`"
        + (" (its near_graph stage builds the layer over the run's last checkpoint)." if graph else ""),
    ]


def _distance_training(result: dict, config) -> list[str]:
    """The card's lines on a near_landmarks release: the fixed NEaR's run, then the distance's training."""
    stage = result["near_landmarks"]
    return [
        f"- NEaR: seed {result['seed']}, {result['steps']} steps x batch {result['batch_size']} "
        f"(budget `{result.get('budget', '?')}`, revision `{result.get('revision', '?')}`), held fixed.",
        f"- The distance: {stage['steps']} steps x {config.distance_batch_size} pairs, "
        f"{stage['train_wall_s'] / 60:.0f} min of one core on {stage['machine']}, revision "
        f"`{stage['revision']}`, seed {stage['seed']}: `{stage['command']}`.",
    ]


def push_release(folder: Path, repo_id: str, private: bool = False) -> str:
    """Upload a release folder as it is, in one commit, through the hub calls LeRobot's push_to_hub makes
    (create_repo, then upload_folder); the folder is loaded strictly first, so a broken one never goes up."""
    from huggingface_hub import HfApi

    if not is_release_folder(folder):
        raise FileNotFoundError(
            f"{folder} is not a release folder (config.json and README.md): build it first."
        )
    load_released(str(folder))
    api = HfApi()
    repo_id = api.create_repo(repo_id=repo_id, private=private, exist_ok=True).repo_id
    api.upload_folder(
        repo_id=repo_id, folder_path=folder, repo_type="model", commit_message="Upload NEaR release"
    )
    return repo_id


def _release_cli(cfg: ReleaseConfig) -> None:
    if cfg.policy_path is not None:
        dest = build_release(cfg)
        size = sum(f.stat().st_size for f in dest.iterdir()) / 2**20
        print(f"release written: {dest} ({size:.1f} MB)")
    if cfg.push_to_hub:
        print(f"uploaded: {push_release(Path(cfg.output_dir), cfg.repo_id, cfg.private)}")


def main() -> None:
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    run_cli(ReleaseConfig, _release_cli)


if __name__ == "__main__":
    main()
