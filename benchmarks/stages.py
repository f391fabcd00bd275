"""The benchmark's stages for one (method, dataset, seed): each writes one output file, and one rule caches
them all: a stage whose output file exists is done (``--rerun=<stage>`` deletes it first).

    data        <data_dir>/lerobot/<dataset>/meta/info.json   (shared by every run on that dataset)
    calibrate   <run>/calibration.json    step count that fills the budget's wall-clock (wall-clock budgets)
    train       <run>/train.json          lerobot-train: steps, wall-clock, peak memory, the parsed log
    evaluate    <run>/eval/step_<N>/eval_info.json per checkpoint (lerobot-eval on the five tasks)
    diagnose    <run>/diagnose/episodes.json  (NEaR: lerobot-near-diagnose rollouts for Figs. 3-5)
    held_out    <run>/held_out/held_out.json  (NEaR: planner / inverse-model R² on the val split)
    near_graph  <run>/graph_eval/eval_info.json  (NEaR on suite datasets: the far-goal layer, graph_stage.py)
    result      <run>/result.json         everything above in one record, the file the report is built from

The calibration and the step-rate watch are in ``benchmarks/calibration.py``, the train stage in
``benchmarks/training.py``; ``Run`` puts them together with the other stages.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.budgets import Budget
from benchmarks.common import BIN, checkpoints, evaluate, git_revision, run
from benchmarks.datasets import env_id, split_dataset
from benchmarks.graph_stage import GraphRun
from benchmarks.options import RunOptions
from benchmarks.training import TrainedRun
from lerobot_near.core.atomic import write_text_atomic
from lerobot_near.hardware import machine_info

STAGES = ("data", "calibrate", "train", "evaluate", "diagnose", "held_out", "near_graph", "result")
# The policy-config fields that change what a run learns or how it plans (its size, its optimizer, NEaR's T in
# training and planning, its replanning interval), recorded with each result so that the report keeps runs of
# one name but different configs (say, before and after a config changed) in rows of their own. Scalars only.
RECIPE_FIELDS = (
    "n_layers",
    "dim_model",
    "n_heads",
    "dim_feedforward",
    "optimizer_lr",
    "num_train_refine_steps",
    "num_inference_refine_steps",
    "n_action_steps",
    "alpha",
)


def prepare_dataset(name: str, budget, data_dir: Path, env: dict) -> tuple[str, Path]:
    """Stage ``data``: a LeRobotDataset for `name`, the official files if OGBench's cache has them (at 1000
    episodes), else collected with OGBench's oracles at the budget's size (npz files already collected under
    ``<data_dir>/npz`` are converted, not collected again)."""
    env_stem, dataset_type = split_dataset(name)
    official = Path("~/.ogbench/data").expanduser() / f"{env_stem}-{dataset_type}-v0.npz"
    tag = "official" if official.exists() and budget.train_episodes >= 1000 else f"{budget.train_episodes}ep"
    repo_id = f"local/{env_stem}-{dataset_type}-{tag}"
    root = data_dir / "lerobot" / f"{env_stem}-{dataset_type}-{tag}"
    if (root / "meta" / "info.json").exists():
        return repo_id, root
    log = data_dir / "logs" / f"{env_stem}-{dataset_type}-{tag}.log"
    npz = official if tag == "official" else data_dir / "npz" / f"{env_stem}-{dataset_type}-{tag}.npz"
    convert = [
        str(BIN / "lerobot-near-convert"),
        f"--npz_path={npz}",
        f"--env={env_id(name)}",
        f"--repo_id={repo_id}",
        f"--root={root}",
        "--overwrite=true",
    ]
    if tag == "official" or (npz.exists() and npz.with_name(npz.stem + "-val.npz").exists()):
        cmd = convert
    else:
        cmd = [
            str(BIN / "lerobot-near-collect"),
            f"--env={env_stem}",
            f"--dataset_type={dataset_type}",
            f"--num_episodes={budget.train_episodes}",
            f"--num_val_episodes={budget.val_episodes}",
            f"--episode_length={budget.episode_length}",
            f"--save_path={npz}",
            "--overwrite=true",
            "--convert=true",
            f"--repo_id={repo_id}",
            f"--root={root}",
        ]
    run(cmd, log, env)
    return repo_id, root


@dataclass
class Run(GraphRun, TrainedRun):
    """One (method, dataset, seed) of a budget, and where its stages write."""

    method: str
    dataset: str
    seed: int
    budget: Budget
    data: tuple[str, Path]
    run_dir: Path
    options: RunOptions
    env: dict

    @property
    def last_checkpoint(self) -> Path:
        return self.run_dir / "train" / "checkpoints" / "last" / "pretrained_model"

    def outputs(self, stage: str) -> list[Path]:
        """What ``--rerun=<stage>`` deletes (the result always goes with it: it is built from the others)."""
        d = self.run_dir
        paths = {
            "calibrate": [d / "calibration.json"],
            "train": [d / "train.json", d / "train"],
            "evaluate": [d / "eval"],
            "diagnose": [d / "diagnose"],
            "held_out": [d / "held_out"],
            "near_graph": self.graph_outputs(),
            "result": [],
        }[stage]
        return [*paths, d / "result.json"]

    def evaluate(self, steps: int) -> list[dict]:
        """Every saved checkpoint: the final one with the budget's episodes, the others for the curve."""
        curve = []
        for step, ckpt in checkpoints(self.run_dir / "train").items():
            episodes = self.budget.eval_episodes if step == steps else self.budget.curve_episodes
            if not episodes:  # a budget without a curve evaluates its final checkpoint only
                continue
            res = self.evaluate_checkpoint(ckpt, self.run_dir / "eval" / f"step_{step}", episodes)
            curve.append({"step": step, "episodes_per_task": episodes, **res})
        return curve

    def evaluate_checkpoint(self, ckpt: Path, out: Path, episodes: int) -> dict:
        """lerobot-eval on the dataset's env with the run's device, threads and env batch (cached in out)."""
        return evaluate(
            ckpt,
            out,
            episodes,
            self.options.device,
            self.env,
            task=env_id(self.dataset),
            batch_size=self.options.eval_batch_size,
        )

    def diagnose(self) -> str | None:
        if self.method != "near" or not self.budget.diagnose_episodes:
            return None
        out = self.run_dir / "diagnose"
        if not (out / "episodes.json").exists():
            cmd = [
                str(BIN / "lerobot-near-diagnose"),
                f"--policy_path={self.last_checkpoint}",
                f"--n_episodes={self.budget.diagnose_episodes}",
                f"--output_dir={out}",
                f"--label={self.dataset}",
                f"--task={env_id(self.dataset)}",
                f"--device={self.options.device}",
            ]
            run(cmd, self.run_dir / "diagnose.log", self.env)
        return str(out / "episodes.json")

    def held_out(self) -> dict | None:
        """NEaR only: the planner's and the inverse model's errors on the val split."""
        root = self.data[1]
        val_root = root.parent / f"{root.name}-val"
        if self.method != "near" or not (val_root / "meta" / "info.json").exists():
            return None
        out = self.run_dir / "held_out"
        if not (out / "held_out.json").exists():
            cmd = [
                str(BIN / "lerobot-near-diagnose"),
                f"--policy_path={self.last_checkpoint}",
                "--n_episodes=0",
                f"--val_dataset_root={val_root}",
                f"--output_dir={out}",
                f"--device={self.options.device}",
            ]
            run(cmd, self.run_dir / "held_out.log", self.env)
        return json.loads((out / "held_out.json").read_text())

    def result(self) -> dict:
        """All stages, then their outputs in one record (``result.json``)."""
        path = self.run_dir / "result.json"
        if path.exists():
            return json.loads(path.read_text())
        calibration = self.calibrate()
        train = self.train(calibration["steps"] if calibration else self.budget.steps[self.method])
        steps, log_points = train["steps"], train["log"]
        curve = self.evaluate(steps)
        # what the run trained with, as LeRobot saved it (--train_args=--batch_size=N overrides the budget's)
        policy_cfg = json.loads((self.last_checkpoint / "config.json").read_text())
        loader_batch = json.loads((self.last_checkpoint / "train_config.json").read_text())["batch_size"]
        samples_per_step = loader_batch * policy_cfg.get("batch_multiplier", 1)
        speed = {}
        if log_points:
            step_s = np.array([p["updt_s"] + p["data_s"] for p in log_points[1:] or log_points])
            data_s = np.array([p["data_s"] for p in log_points[1:] or log_points])
            speed = {
                "s_per_step": float(np.median(step_s)),
                "samples_per_s": samples_per_step / float(np.median(step_s)),
                "data_loading_share": float(np.sum(data_s) / np.sum(step_s)),
            }
        opts = self.options
        result = {
            "method": self.method,
            "dataset": self.dataset,
            "seed": self.seed,
            "goal_dims": policy_cfg.get("goal_dims"),
            "steps": steps,
            "batch_size": samples_per_step,
            "loader_batch_size": loader_batch,
            "final": curve[-1] if curve else None,
            "curve": curve,
            "train_log": log_points,
            "speed": speed,
            "train_wall_s": train["wall_s"],
            "resumed": train.get("resumed", 0),
            "train_peak_rss_mb": train["peak_rss_mb"],
            "diagnose": self.diagnose(),
            "held_out": self.held_out(),
            "near_graph": self.near_graph(),
            "calibration": calibration,
            "use_amp": opts.use_amp,
            "threads": opts.threads or None,
            "machine": machine_info(),
            "revision": git_revision(),
            "budget": opts.budget_name,
            "tag": opts.tag,
            "train_args": list(opts.train_args),
            "eval_batch_size": opts.eval_batch_size,
            "refine_warmup_fraction": self.budget.refine_warmup_fraction or None,
            "policy_recipe": {k: policy_cfg[k] for k in RECIPE_FIELDS if k in policy_cfg},
        }
        write_text_atomic(path, json.dumps(result))
        return result
