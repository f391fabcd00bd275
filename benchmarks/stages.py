"""The benchmark's stages for one (method, dataset, seed): each writes one output file, and one rule caches
them all: a stage whose output file exists is done (``--rerun=<stage>`` deletes it first).

    data        <data_dir>/lerobot/<dataset>/meta/info.json   (shared by every run on that dataset)
    calibrate   <run>/calibration.json    step count that fills the budget's wall-clock (wall-clock budgets)
    train       <run>/train.json          lerobot-train: steps, wall-clock, peak memory, the parsed log
    evaluate    <run>/eval/step_<N>/eval_info.json per checkpoint (lerobot-eval on the five tasks)
    diagnose    <run>/diagnose/episodes.json  (NEaR: lerobot-near-diagnose rollouts for Figs. 3-5)
    held_out    <run>/held_out/held_out.json  (NEaR: planner / inverse-model R² on the val split)
    result      <run>/result.json         everything above in one record, the file the report is built from
"""

from __future__ import annotations

import json
import math
import resource
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.common import BIN, ROOT, checkpoints, evaluate, git_revision, parse_train_log, run
from benchmarks.datasets import config_name, env_id, split_dataset
from lerobot_near.core.atomic import write_text_atomic
from lerobot_near.hardware import machine_info

# The calibration's probes: a short one that fills torch.compile's cache, then a long one whose own log lines time
# each phase (T = 1 warm-up, T = 2) over at least PROBE_PHASE_STEPS steps; a phase timed over fewer than
# PROBE_MIN_WINDOW_S seconds (LeRobot's log stamps whole seconds) falls back to the probes' wall-clock difference.
PROBE_STEPS = (50, 450)
PROBE_PHASE_STEPS = 400
PROBE_LOG_FREQ = 25
PROBE_MIN_WINDOW_S = 20.0
# A wall-clock run whose measured rate projects a training time further than this from the budget is corrected
# (at its first check; at later checkpoints only beyond the second, wider margin).
STEP_RATE_TOLERANCE = 0.01
STEP_RATE_RECHECK_TOLERANCE = 0.02
STAGES = ("data", "calibrate", "train", "evaluate", "diagnose", "held_out", "result")
# The smoke budget's tiny NEaR model flags do not apply to the baselines.
BASELINE_SKIPS_EXTRA = {"gcbc", "gciql"}
# The policy-config fields that change what a run learns or how it plans (its size, its optimizer, NEaR's T in
# training and planning, its replanning interval), recorded with each result so that the report keeps runs of one
# name but different configs (say, before and after a config changed) in rows of their own. Scalars only.
RECIPE_FIELDS = ("n_layers", "dim_model", "n_heads", "dim_feedforward", "optimizer_lr", "num_train_refine_steps",
                 "num_inference_refine_steps", "n_action_steps", "alpha")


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
    convert = [str(BIN / "lerobot-near-convert"), f"--npz_path={npz}", f"--env={env_id(name)}",
               f"--repo_id={repo_id}", f"--root={root}", "--overwrite=true"]  # fmt: skip
    if tag == "official" or (npz.exists() and npz.with_name(npz.stem + "-val.npz").exists()):
        cmd = convert
    else:
        cmd = [
            str(BIN / "lerobot-near-collect"), f"--env={env_stem}", f"--dataset_type={dataset_type}",
            f"--num_episodes={budget.train_episodes}", f"--num_val_episodes={budget.val_episodes}",
            f"--episode_length={budget.episode_length}", f"--save_path={npz}", "--overwrite=true",
            "--convert=true", f"--repo_id={repo_id}", f"--root={root}",
        ]  # fmt: skip
    run(cmd, log, env)
    return repo_id, root


def steady_rate(points: list[dict]) -> float | None:
    """Seconds per step between the first and the last of some log lines (None: too few to tell)."""
    if len(points) < 2 or points[-1]["time"] <= points[0]["time"]:
        return None
    return (points[-1]["time"] - points[0]["time"]) / (points[-1]["step"] - points[0]["step"])


def start_up(first: dict, started: float, from_step: int, rate: float) -> float:
    """Seconds from a process's start to its first step: the first log line's time less its steps at ``rate``."""
    return max(first["time"] - started - (first["step"] - from_step) * rate, 0.0)


def save_frequency(steps: int, checkpoints: int) -> int:
    """LeRobot saves every ``save_freq`` steps and at the last one; rounding up makes the last periodic save the
    final step itself, so a run leaves ``checkpoints`` checkpoints, not an extra near-duplicate just before the end."""
    return max(-(-steps // checkpoints), 1)


@dataclass
class Run:
    """One (method, dataset, seed) of a budget, and where its stages write."""

    method: str
    dataset: str
    seed: int
    budget: object  # run_benchmark.Budget
    data: tuple[str, Path]
    run_dir: Path
    args: object  # the parsed command line
    env: dict

    @property
    def last_checkpoint(self) -> Path:
        return self.run_dir / "train" / "checkpoints" / "last" / "pretrained_model"

    def outputs(self, stage: str) -> list[Path]:
        """What ``--rerun=<stage>`` deletes (the result always goes with it: it is built from the others)."""
        d = self.run_dir
        paths = {"calibrate": [d / "calibration.json"], "train": [d / "train.json", d / "train"],
                 "evaluate": [d / "eval"], "diagnose": [d / "diagnose"], "held_out": [d / "held_out"],
                 "result": []}[stage]  # fmt: skip
        return [*paths, d / "result.json"]

    def train_command(self, steps: int, train_dir: Path, log_freq: int, save_freq: int) -> list[str]:
        repo_id, root = self.data
        cfg = ROOT / "configs" / f"{config_name(self.method, self.dataset)}.json"
        cmd = [
            str(BIN / "lerobot-train"), f"--config_path={cfg}", f"--dataset.repo_id={repo_id}",
            f"--dataset.root={root}", f"--policy.device={self.args.device}", f"--steps={steps}",
            f"--batch_size={self.budget.batch_size[self.method]}", f"--save_freq={save_freq}",
            f"--log_freq={log_freq}", f"--seed={1000 + self.seed}", f"--output_dir={train_dir}",
            f"--policy.use_amp={str(self.args.use_amp).lower()}",
        ]  # fmt: skip
        if self.method not in BASELINE_SKIPS_EXTRA:
            cmd += self.budget.extra_train_args
        if warmup := self.refine_warmup_steps(steps):
            cmd.append(f"--policy.train_refine_warmup_steps={warmup}")
        if self.method in self.budget.batch_multiplier:
            cmd.append(f"--policy.batch_multiplier={self.budget.batch_multiplier[self.method]}")
        return cmd + list(self.args.train_args)

    def refine_warmup_steps(self, steps: int) -> int:
        """NEaR's T = 1 steps for the budget's ``refine_warmup_fraction`` of a run of ``steps`` (0: none). A fraction, not a
        count, so the calibration's probes train the run's own mix of T = 1 and T = 2 steps and their rate is the
        run's; a resume keeps the count its first start saved in the policy config."""
        fraction = self.budget.refine_warmup_fraction
        return int(fraction * steps) if self.method == "near" and fraction else 0

    def _resume_command(self, train_config: Path, steps: int) -> list[str]:
        return [str(BIN / "lerobot-train"), f"--config_path={train_config}", "--resume=true", f"--steps={steps}"]

    def _step_rate_check(self, attempts: list[dict], log_freq: int):
        """The watch of a wall-clock budget's training attempt: at each of its checkpoints but the last, the steady
        s/step from LeRobot's own log lines (this attempt's, from its first line's timestamp on, so start-up and
        warm-up stay out) projects the run's total training time. Within tolerance of the budget
        (``STEP_RATE_TOLERANCE`` at the run's first check, ``STEP_RATE_RECHECK_TOLERANCE`` later, so noise does
        not restart it) it lets the run go on; so it does when the run is short of the budget by less than a
        restart's start-up would cost, since a resume would then end on time with fewer steps than the run has;
        when it is over the budget and a restart's start-up would use up what is left, it returns the checkpoint's
        own step and the run ends there (its learning rate short of the schedule's end: one more step would not
        anneal it, only overrun); otherwise it returns the step count that fills the budget at that rate, and the
        stage resumes from the checkpoint with it (LeRobot rebuilds the learning-rate schedule for the new
        ``--steps``, so it still ends at the last step). The calibration's probes ran beside whatever the other core
        was doing then, and a neighbour's load can change within the run: this measures the run itself.
        """
        attempt, budget = attempts[-1], self.budget.train_seconds
        spent = sum(a["end"] - a["start"] for a in attempts[:-1])
        train_dir, log, start_step = self.run_dir / "train", Path(attempt["log"]), attempt["resumed_from"]
        last_checked = start_step

        def check() -> int | None:
            nonlocal last_checked
            last = train_dir / "checkpoints" / "last"
            saved = [s for s in checkpoints(train_dir) if s > start_step]
            if not saved or not (last / "training_state").exists() or int(last.resolve().name) != max(saved):
                return None
            checkpoint = max(saved)
            if checkpoint <= last_checked or checkpoint >= attempt["steps"]:
                return None
            last_checked = checkpoint
            first_check = not any("s_per_step" in r for a in attempts for r in a.get("step_rate_checks", []))
            records = attempt.setdefault("step_rate_checks", [])
            # NEaR's T = 1 warm-up steps go faster than the T = 2 steps after them, which are all that is left
            # once it is over: the rate that projects the rest is the one measured from the last log line before
            # the switch on (the log interval it falls in counts as T = 2: at most one interval of T = 1 steps).
            config = json.loads((last / "pretrained_model" / "config.json").read_text())
            switch = config.get("train_refine_warmup_steps") or 0
            if checkpoint <= switch:
                records.append({"at_step": checkpoint, "skipped": f"T = 1 warm-up until step {switch}"})
                return None
            points = [p for p in parse_train_log(log, log_freq, start_step) if p["step"] <= checkpoint]
            before = [p for p in points if p["step"] <= switch]
            rate = steady_rate(points[max(len(before) - 1, 0):])
            if rate is None:
                records.append({"at_step": checkpoint, "skipped": "too few log lines before it"})
                return None
            start_rate = steady_rate(before) or rate
            startup = start_up(points[0], attempt["start"], start_step, start_rate)
            projected = spent + points[-1]["time"] - attempt["start"] + (attempt["steps"] - points[-1]["step"]) * rate
            record = {"at_step": checkpoint, "s_per_step": rate, "startup_s": startup, "projected_s": projected}
            records.append(record)
            tolerance = STEP_RATE_TOLERANCE if first_check else STEP_RATE_RECHECK_TOLERANCE
            if abs(projected / budget - 1) <= tolerance:
                return None
            left = budget - spent - (time.time() - attempt["start"]) - startup
            if projected > budget and left < rate:
                # over budget, and a restart's start-up would use up what is left: a resume could only overrun
                record["stopped_at"] = checkpoint
                return checkpoint
            corrected = checkpoint + max(int(left / rate), 1)
            if projected < budget and corrected <= attempt["steps"]:
                # short of the budget by less than a restart's start-up: resuming would end on time with fewer steps
                record["restart_steps"] = corrected
                return None
            record["corrected_steps"] = corrected
            return corrected

        return check

    # --- stages ---------------------------------------------------------------------------------------------
    def calibrate(self) -> dict | None:
        """The step count that fills ``budget.train_seconds``, from short lerobot-train probes with the run's own
        settings (data, batch, dtype, threads, machine load, NEaR's mix of T = 1 and T = 2 steps).

        The long probe's own log lines give each phase's steady s/step (every per-step cost counted: update,
        loader, EMA, logging), the start-up before its first step (process, data, torch.compile) and the one-off
        compile at NEaR's switch to T = 2; the run's steps then fill what the budget leaves after those two.
        Wall-clock differences of two probes were the earlier rule: their start-ups differ by seconds (compile-cache
        reads, process exit), which is a large error against the half minute between a 50- and a 450-step probe of a
        fast step; the step-rate check then corrected the run after its T = 1 phase, so the run's mix of T = 1 steps
        was not the recipe's and its learning rate jumped to the new schedule (``benchmarks/reports/cpu-15m/``).
        The short probe runs first and fills torch.compile's on-disk cache, so the long one starts as the run will.
        A phase too fast to time from whole-second stamps falls back to the difference rule, with the short probe
        run again after the long one and the faster of its two counted.
        """
        if not self.budget.train_seconds:
            return None
        path = self.run_dir / "calibration.json"
        if path.exists():
            return json.loads(path.read_text())
        core_gflops = self._core_matmul_gflops()
        fraction = self.budget.refine_warmup_fraction if self.refine_warmup_steps(PROBE_STEPS[1]) else 0.0
        short = PROBE_STEPS[0]
        # the shorter phase of the long probe gets PROBE_PHASE_STEPS timed steps, in whole log intervals
        share = min(fraction, 1.0 - fraction) if fraction else 1.0
        intervals = math.ceil(max(PROBE_STEPS[1], (PROBE_PHASE_STEPS + 2 * PROBE_LOG_FREQ) / share) / PROBE_LOG_FREQ)
        long = intervals * PROBE_LOG_FREQ
        walls = [self._probe(short, "calibration_short")[0]]
        wall, started = self._probe(long, "calibration_long", PROBE_LOG_FREQ)
        walls.append(wall)
        timed = self._phase_rates(self.run_dir / "calibration_long.log", started, long)
        calibration = {"probe_steps": [short, long], "probe_wall_s": walls, "train_seconds": self.budget.train_seconds,
                       "core_matmul_gflops": core_gflops}  # fmt: skip
        if timed is not None:
            mixed = fraction * timed["s_per_step_t1"] + (1.0 - fraction) * timed["s_per_step_t2"]
            left = self.budget.train_seconds - timed["startup_s"] - timed["switch_s"]
            steps = int(max(left, 0.0) / mixed)
            calibration.update(timed, s_per_step=mixed, method="phase rates from the long probe's log")
        else:
            walls.append(self._probe(short, "calibration_short_again")[0])
            mixed = (walls[1] - min(walls[0], walls[2])) / (long - short)
            if mixed <= 0:
                raise RuntimeError(f"calibration of {self.run_dir.name}: the longer probe was not slower ({walls}); "
                                   "the machine's load changed during it: rerun with --rerun=calibrate")  # fmt: skip
            steps = int(self.budget.train_seconds / mixed)
            calibration.update(probe_steps=[short, long, short], s_per_step=mixed,
                               method="wall-clock difference of the probes")  # fmt: skip
        calibration["steps"] = int(min(max(steps, 1), self.budget.steps[self.method]))
        write_text_atomic(path, json.dumps(calibration))
        return calibration

    def _phase_rates(self, log: Path, started: float, steps: int) -> dict | None:
        """From a probe's log lines (every ``PROBE_LOG_FREQ`` steps, stamped to the second): the steady s/step of
        the T = 1 phase and of the T = 2 phase (each from its first line, which closes the interval that holds its
        compile), the start-up before the first step and the switch's one-off cost. None if a phase is timed over
        fewer than ``PROBE_MIN_WINDOW_S`` seconds, where whole-second stamps are too coarse."""
        switch = self.refine_warmup_steps(steps)
        points = parse_train_log(log, PROBE_LOG_FREQ)
        # a phase's first line closes the interval that holds its compile, so its steady rate starts there
        t1, t2 = [p for p in points if p["step"] <= switch], [p for p in points if p["step"] > switch]
        phases = [t1, t2] if switch else [t2]
        if min((ph[-1]["time"] - ph[0]["time"]) if len(ph) >= 2 else 0.0 for ph in phases) < PROBE_MIN_WINDOW_S:
            return None
        rate2 = steady_rate(t2)
        rate1 = steady_rate(t1) if switch else rate2
        startup = start_up(points[0], started, 0, rate1)
        switch_s = max(t2[0]["time"] - t1[-1]["time"] - (t2[0]["step"] - t1[-1]["step"]) * rate2, 0.0) if switch else 0.0
        return {"s_per_step_t1": rate1, "s_per_step_t2": rate2, "startup_s": startup, "switch_s": switch_s}

    def _core_matmul_gflops(self) -> float:
        """This core's 1024² matmul rate now, in the run's dtype and threads (``benchmarks/speed.py``), beside
        whatever the other cores run: hosts of one CPU model name and flags can differ severalfold in it
        (``benchmarks/reports/cpu-15m/``), so the report shows it with each row's step counts."""
        cmd = [str(BIN / "python"), "-m", "benchmarks.speed", "--matmul_peak_only", f"--device={self.args.device}",
               f"--threads={self.args.threads}"] + (["--use_amp"] if self.args.use_amp else [])
        log = self.run_dir / "core_matmul.log"
        run(cmd, log, self.env)
        return json.loads(log.read_text().strip().splitlines()[-1])["matmul_peak_gflops"]

    def _probe(self, steps: int, name: str, log_freq: int | None = None) -> tuple[float, float]:
        """A calibration probe: a lerobot-train of `steps` steps (log ``<name>.log``, every ``log_freq`` steps or
        only at the end; its output folder removed after). Its wall-clock seconds, and the epoch time it began."""
        probe_dir = self.run_dir / name
        if probe_dir.exists():
            shutil.rmtree(probe_dir)
        started, start = time.time(), time.perf_counter()
        run(self.train_command(steps, probe_dir, log_freq or steps, steps), self.run_dir / f"{name}.log", self.env)
        wall = time.perf_counter() - start
        shutil.rmtree(probe_dir)
        return wall, started

    def train(self, steps: int) -> dict:
        path = self.run_dir / "train.json"
        if path.exists():
            return json.loads(path.read_text())
        train_dir, log = self.run_dir / "train", self.run_dir / "train.log"
        log_freq = max(min(steps // 20, 200), 1)
        legacy_wall = self.run_dir / "train_wall_s.txt"  # runs finished before the stages had files of their own
        if legacy_wall.exists() and steps in checkpoints(train_dir):
            rss = self.run_dir / "train_peak_rss_mb.txt"
            record = {"steps": steps, "log_freq": log_freq, "wall_s": float(legacy_wall.read_text()),
                      "peak_rss_mb": float(rss.read_text()) if rss.exists() else None, "log": parse_train_log(log, log_freq)}  # fmt: skip
            write_text_atomic(path, json.dumps(record))
            return record
        attempts_path = self.run_dir / "train_attempts.json"
        last_saved = train_dir / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
        if last_saved.exists():  # LeRobot's own resume: weights, optimizer, scheduler, EMA and step count
            attempts = json.loads(attempts_path.read_text()) if attempts_path.exists() else []
            interrupted = attempts[-1] if attempts and attempts[-1]["end"] is None else None
            if interrupted:  # it ended when its log was last written
                log_path = Path(interrupted["log"])
                interrupted["end"] = log_path.stat().st_mtime if log_path.exists() else interrupted["start"]
            steps = attempts[-1].get("steps", steps) if attempts else steps  # a corrected count stays corrected
            cmd = self._resume_command(last_saved, steps)
            log = self.run_dir / f"train.resume{len(attempts)}.log"
            resumed_from = max(checkpoints(train_dir))
        else:  # a first start, or interrupted before its first checkpoint: start over in a clean folder
            if train_dir.exists():
                shutil.rmtree(train_dir)
            attempts, resumed_from = [], 0
            cmd = self.train_command(steps, train_dir, log_freq, save_frequency(steps, self.budget.checkpoints))
        while True:
            attempts.append({"start": time.time(), "log": str(log), "resumed_from": resumed_from, "steps": steps, "end": None})
            write_text_atomic(attempts_path, json.dumps(attempts))
            watch = self._step_rate_check(attempts, log_freq) if self.budget.train_seconds else None
            corrected = run(cmd, log, self.env, watch)
            attempts[-1]["end"] = time.time()
            write_text_atomic(attempts_path, json.dumps(attempts))
            if corrected is None:
                break
            if corrected == max(checkpoints(train_dir)):  # the budget is spent at this checkpoint: the run ends here
                steps = corrected
                break
            # stopped just after a checkpoint, whose step count did not fit the budget: resume it with one that does
            steps, resumed_from = corrected, max(checkpoints(train_dir))
            cmd = self._resume_command(last_saved, steps)
            log = self.run_dir / f"train.resume{len(attempts)}.log"
        record = {
            "steps": steps, "log_freq": log_freq, "wall_s": sum(a["end"] - a["start"] for a in attempts),
            # the largest child so far: the training process, unless an earlier run of this invocation was larger
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024,
            # an attempt's log lines: every log_freq steps after the checkpoint it resumed from, up to the one the
            # next attempt resumed from (an attempt stopped for its step count, or killed, trained a little past it)
            "log": [p for a, until in zip(attempts, [b["resumed_from"] for b in attempts[1:]] + [steps], strict=True)
                    for p in parse_train_log(Path(a["log"]), log_freq, a["resumed_from"]) if p["step"] <= until],
            "resumed": len(attempts) - 1, "attempts": attempts,
        }  # fmt: skip
        write_text_atomic(path, json.dumps(record))
        return record

    def evaluate(self, steps: int) -> list[dict]:
        """Every saved checkpoint: the final one with the budget's episodes, the others for the curve."""
        curve = []
        for step, ckpt in checkpoints(self.run_dir / "train").items():
            episodes = self.budget.eval_episodes if step == steps else self.budget.curve_episodes
            if not episodes:  # a budget without a curve evaluates its final checkpoint only
                continue
            res = evaluate(ckpt, self.run_dir / "eval" / f"step_{step}", episodes, self.args.device, self.env,
                           task=env_id(self.dataset), batch_size=self.args.eval_batch_size)
            curve.append({"step": step, "episodes_per_task": episodes, **res})
        return curve

    def diagnose(self) -> str | None:
        if self.method != "near" or not self.budget.diagnose_episodes:
            return None
        out = self.run_dir / "diagnose"
        if not (out / "episodes.json").exists():
            cmd = [
                str(BIN / "lerobot-near-diagnose"), f"--policy_path={self.last_checkpoint}",
                f"--n_episodes={self.budget.diagnose_episodes}", f"--output_dir={out}", f"--label={self.dataset}",
                f"--task={env_id(self.dataset)}",
                f"--device={self.args.device}",
            ]  # fmt: skip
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
                str(BIN / "lerobot-near-diagnose"), f"--policy_path={self.last_checkpoint}", "--n_episodes=0",
                f"--val_dataset_root={val_root}", f"--output_dir={out}", f"--device={self.args.device}",
            ]  # fmt: skip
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
        # what the run trained with, as LeRobot saved it (a --train_args=--batch_size=N overrides the budget's)
        policy_cfg = json.loads((self.last_checkpoint / "config.json").read_text())
        loader_batch = json.loads((self.last_checkpoint / "train_config.json").read_text())["batch_size"]
        samples_per_step = loader_batch * policy_cfg.get("batch_multiplier", 1)
        speed = {}
        if log_points:
            step_s = np.array([p["updt_s"] + p["data_s"] for p in log_points[1:] or log_points])
            data_s = np.array([p["data_s"] for p in log_points[1:] or log_points])
            speed = {"s_per_step": float(np.median(step_s)),
                     "samples_per_s": samples_per_step / float(np.median(step_s)),
                     "data_loading_share": float(np.sum(data_s) / np.sum(step_s))}  # fmt: skip
        args = self.args
        result = {
            "method": self.method, "dataset": self.dataset, "seed": self.seed, "goal_dims": policy_cfg.get("goal_dims"),
            "steps": steps, "batch_size": samples_per_step,
            "loader_batch_size": loader_batch, "final": curve[-1] if curve else None,
            "curve": curve, "train_log": log_points, "speed": speed, "train_wall_s": train["wall_s"],
            "resumed": train.get("resumed", 0),
            "train_peak_rss_mb": train["peak_rss_mb"], "diagnose": self.diagnose(), "held_out": self.held_out(),
            "calibration": calibration, "use_amp": args.use_amp, "threads": args.threads or None,
            "machine": machine_info(), "revision": git_revision(), "budget": args.budget, "tag": args.tag,
            "train_args": list(args.train_args), "eval_batch_size": args.eval_batch_size,
            "refine_warmup_fraction": self.budget.refine_warmup_fraction or None,
            "policy_recipe": {k: policy_cfg[k] for k in RECIPE_FIELDS if k in policy_cfg},
        }  # fmt: skip
        write_text_atomic(path, json.dumps(result))
        return result
