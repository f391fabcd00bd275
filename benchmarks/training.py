"""The train stage of a run (``<run>/train.json``): its lerobot-train command, the first start, LeRobot's
resume after an interruption or a step-rate correction, and the training record of all its attempts."""

from __future__ import annotations

import json
import resource
import shutil
import time
from pathlib import Path

from benchmarks.calibration import CalibratedRun
from benchmarks.common import BIN, ROOT, checkpoints, parse_train_log, run
from benchmarks.datasets import config_name
from lerobot_near.core.atomic import write_text_atomic

# The smoke budget's tiny NEaR model flags do not apply to the baselines.
BASELINE_SKIPS_EXTRA = {"gcbc", "gciql"}


def save_frequency(steps: int, checkpoints: int) -> int:
    """LeRobot saves every ``save_freq`` steps and at the last one; rounding up makes the last periodic save
    the final step itself: a run leaves ``checkpoints`` checkpoints, no near-duplicate just before the end."""
    return max(-(-steps // checkpoints), 1)


class TrainedRun(CalibratedRun):
    """The train stage of a ``stages.Run`` (its method, dataset, seed, budget, data, run_dir, options, env),
    with the calibration and the step-rate watch it trains under."""

    # How often the step-rate watch looks at a running attempt (seconds; tests look more often).
    watch_poll_s = 2.0

    def train_command(self, steps: int, train_dir: Path, log_freq: int, save_freq: int) -> list[str]:
        repo_id, root = self.data
        cfg = ROOT / "configs" / f"{config_name(self.method, self.dataset)}.json"
        cmd = [
            str(BIN / "lerobot-train"),
            f"--config_path={cfg}",
            f"--dataset.repo_id={repo_id}",
            f"--dataset.root={root}",
            f"--policy.device={self.options.device}",
            f"--steps={steps}",
            f"--batch_size={self.budget.batch_size[self.method]}",
            f"--save_freq={save_freq}",
            f"--log_freq={log_freq}",
            f"--seed={1000 + self.seed}",
            f"--output_dir={train_dir}",
            f"--policy.use_amp={str(self.options.use_amp).lower()}",
        ]
        if self.method not in BASELINE_SKIPS_EXTRA:
            cmd += self.budget.extra_train_args
        if warmup := self.refine_warmup_steps(steps):
            cmd.append(f"--policy.train_refine_warmup_steps={warmup}")
        if self.method in self.budget.batch_multiplier:
            cmd.append(f"--policy.batch_multiplier={self.budget.batch_multiplier[self.method]}")
        return cmd + list(self.options.train_args)

    def refine_warmup_steps(self, steps: int) -> int:
        """NEaR's T = 1 steps for the budget's ``refine_warmup_fraction`` of a run of ``steps`` (0: none). A
        fraction, not a count, so the calibration's probes train the run's own mix of T = 1 and T = 2 steps
        and their rate is the run's; a resume keeps the count its first start saved in the policy config."""
        fraction = self.budget.refine_warmup_fraction
        return int(fraction * steps) if self.method == "near" and fraction else 0

    def _resume_command(self, train_config: Path, steps: int) -> list[str]:
        return [
            str(BIN / "lerobot-train"),
            f"--config_path={train_config}",
            "--resume=true",
            f"--steps={steps}",
        ]

    def train(self, steps: int) -> dict:
        path = self.run_dir / "train.json"
        if path.exists():
            return json.loads(path.read_text())
        train_dir, log = self.run_dir / "train", self.run_dir / "train.log"
        log_freq = max(min(steps // 20, 200), 1)
        attempts_path = self.run_dir / "train_attempts.json"
        last_saved = train_dir / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
        if last_saved.exists():  # LeRobot's own resume: weights, optimizer, scheduler, EMA and step count
            attempts = json.loads(attempts_path.read_text()) if attempts_path.exists() else []
            interrupted = attempts[-1] if attempts and attempts[-1]["end"] is None else None
            if interrupted:  # it ended when its log was last written
                log_path = Path(interrupted["log"])
                interrupted["end"] = log_path.stat().st_mtime if log_path.exists() else interrupted["start"]
            # a corrected count stays corrected
            steps = attempts[-1].get("steps", steps) if attempts else steps
            cmd = self._resume_command(last_saved, steps)
            log = self.run_dir / f"train.resume{len(attempts)}.log"
            resumed_from = max(checkpoints(train_dir))
        else:  # a first start, or interrupted before its first checkpoint: start over in a clean folder
            if train_dir.exists():
                shutil.rmtree(train_dir)
            attempts, resumed_from = [], 0
            cmd = self.train_command(
                steps, train_dir, log_freq, save_frequency(steps, self.budget.checkpoints)
            )
        while True:
            attempts.append(
                {
                    "start": time.time(),
                    "log": str(log),
                    "resumed_from": resumed_from,
                    "steps": steps,
                    "end": None,
                }
            )
            write_text_atomic(attempts_path, json.dumps(attempts))
            watch = self._step_rate_check(attempts, log_freq) if self.budget.train_seconds else None
            corrected = run(cmd, log, self.env, watch, self.watch_poll_s)
            attempts[-1]["end"] = time.time()
            write_text_atomic(attempts_path, json.dumps(attempts))
            if corrected is None:
                break
            if corrected == max(checkpoints(train_dir)):
                # the budget is spent at this checkpoint: the run ends here
                steps = corrected
                break
            # stopped after a checkpoint: its step count did not fit the budget, resume it with one that does
            steps, resumed_from = corrected, max(checkpoints(train_dir))
            cmd = self._resume_command(last_saved, steps)
            log = self.run_dir / f"train.resume{len(attempts)}.log"
        record = {
            "steps": steps,
            "log_freq": log_freq,
            "wall_s": sum(a["end"] - a["start"] for a in attempts),
            # the largest child yet: the training process, unless an earlier run of this invocation was larger
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024,
            # an attempt's log lines: every log_freq steps after the checkpoint it resumed from, up to the one
            # the next one resumed from (one stopped for its step count, or killed, trained a little past it)
            "log": [
                p
                for a, until in zip(
                    attempts, [b["resumed_from"] for b in attempts[1:]] + [steps], strict=True
                )
                for p in parse_train_log(Path(a["log"]), log_freq, a["resumed_from"])
                if p["step"] <= until
            ],
            "resumed": len(attempts) - 1,
            "attempts": attempts,
        }
        write_text_atomic(path, json.dumps(record))
        return record
