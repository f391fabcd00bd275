"""How a wall-clock budget becomes a step count, and stays one: the calibration's probes before a run, and the
step-rate check at the run's own checkpoints (both read LeRobot's log lines, ``common.parse_train_log``).
"""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

from benchmarks.common import BIN, checkpoints, parse_train_log, run
from lerobot_near.core.atomic import write_text_atomic

# The calibration's probes: a short one that fills torch.compile's cache, then a long one whose own log lines
# time each phase (T = 1 warm-up, T = 2) over at least PROBE_PHASE_STEPS steps; a phase timed over fewer than
# PROBE_MIN_WINDOW_S seconds (LeRobot stamps whole seconds) falls back to the probes' wall-clock difference.
PROBE_STEPS = (50, 450)
PROBE_PHASE_STEPS = 400
PROBE_LOG_FREQ = 25
PROBE_MIN_WINDOW_S = 20.0
# A wall-clock run whose measured rate projects a training time further than this from the budget is corrected
# (at its first check; at later checkpoints only beyond the second, wider margin).
STEP_RATE_TOLERANCE = 0.01
STEP_RATE_RECHECK_TOLERANCE = 0.02


def steady_rate(points: list[dict]) -> float | None:
    """Seconds per step between the first and the last of some log lines (None: too few to tell)."""
    if len(points) < 2 or points[-1]["time"] <= points[0]["time"]:
        return None
    return (points[-1]["time"] - points[0]["time"]) / (points[-1]["step"] - points[0]["step"])


def start_up(first: dict, started: float, from_step: int, rate: float) -> float:
    """A process's seconds before its first step: its first log line's time less that line's steps at rate."""
    return max(first["time"] - started - (first["step"] - from_step) * rate, 0.0)


class CalibratedRun:
    """The calibration stage and the step-rate watch of a ``stages.Run``, from the run's budget, options,
    run_dir, env and ``train_command``."""

    def calibrate(self) -> dict | None:
        """The step count that fills ``budget.train_seconds``, from short lerobot-train probes with the run's
        own settings (data, batch, dtype, threads, machine load, NEaR's mix of T = 1 and T = 2 steps).

        The long probe's own log lines give each phase's steady s/step (every per-step cost counted: update,
        loader, EMA, logging), the start-up before its first step (process, data, torch.compile) and the
        one-off compile at NEaR's switch to T = 2; the run's steps then fill what the budget leaves after
        those two. Wall-clock differences of two probes were the earlier rule: their start-ups differ by
        seconds (compile-cache reads, process exit), which is a large error against the half minute between a
        50- and a 450-step probe of a fast step; the step-rate check then corrected the run after its T = 1
        phase, so the run's mix of T = 1 steps was not the recipe's and its learning rate jumped to the new
        schedule (``benchmarks/reports/cpu-15m/``). The short probe runs first and fills torch.compile's
        on-disk cache, so the long one starts as the run will. A phase too fast to time from whole-second
        stamps falls back to the difference rule, with the short probe run again after the long one and the
        faster of its two counted.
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
        intervals = math.ceil(
            max(PROBE_STEPS[1], (PROBE_PHASE_STEPS + 2 * PROBE_LOG_FREQ) / share) / PROBE_LOG_FREQ
        )
        long = intervals * PROBE_LOG_FREQ
        walls = [self._probe(short, "calibration_short")[0]]
        wall, started = self._probe(long, "calibration_long", PROBE_LOG_FREQ)
        walls.append(wall)
        timed = self._phase_rates(self.run_dir / "calibration_long.log", started, long)
        calibration = {
            "probe_steps": [short, long],
            "probe_wall_s": walls,
            "train_seconds": self.budget.train_seconds,
            "core_matmul_gflops": core_gflops,
        }
        if timed is not None:
            mixed = fraction * timed["s_per_step_t1"] + (1.0 - fraction) * timed["s_per_step_t2"]
            left = self.budget.train_seconds - timed["startup_s"] - timed["switch_s"]
            steps = int(max(left, 0.0) / mixed)
            calibration.update(timed, s_per_step=mixed, method="phase rates from the long probe's log")
        else:
            walls.append(self._probe(short, "calibration_short_again")[0])
            mixed = (walls[1] - min(walls[0], walls[2])) / (long - short)
            if mixed <= 0:
                raise RuntimeError(
                    f"calibration of {self.run_dir.name}: the longer probe was not slower ({walls}); "
                    "the machine's load changed during it: rerun with --rerun=calibrate"
                )
            steps = int(self.budget.train_seconds / mixed)
            calibration.update(
                probe_steps=[short, long, short],
                s_per_step=mixed,
                method="wall-clock difference of the probes",
            )
        calibration["steps"] = int(min(max(steps, 1), self.budget.steps[self.method]))
        write_text_atomic(path, json.dumps(calibration))
        return calibration

    def _phase_rates(self, log: Path, started: float, steps: int) -> dict | None:
        """From a probe's log lines (every ``PROBE_LOG_FREQ`` steps, stamped to the second): the steady s/step
        of the T = 1 phase and of the T = 2 phase (each from its first line, which closes the interval that
        holds its compile), the start-up before the first step and the switch's one-off cost. None if a phase
        is timed over fewer than ``PROBE_MIN_WINDOW_S`` seconds, where whole-second stamps are too coarse."""
        switch = self.refine_warmup_steps(steps)
        points = parse_train_log(log, PROBE_LOG_FREQ)
        # a phase's first line closes the interval that holds its compile, so its steady rate starts there
        t1, t2 = [p for p in points if p["step"] <= switch], [p for p in points if p["step"] > switch]
        phases = [t1, t2] if switch else [t2]
        if (
            min((ph[-1]["time"] - ph[0]["time"]) if len(ph) >= 2 else 0.0 for ph in phases)
            < PROBE_MIN_WINDOW_S
        ):
            return None
        rate2 = steady_rate(t2)
        rate1 = steady_rate(t1) if switch else rate2
        startup = start_up(points[0], started, 0, rate1)
        switch_s = (
            max(t2[0]["time"] - t1[-1]["time"] - (t2[0]["step"] - t1[-1]["step"]) * rate2, 0.0)
            if switch
            else 0.0
        )
        return {"s_per_step_t1": rate1, "s_per_step_t2": rate2, "startup_s": startup, "switch_s": switch_s}

    def _core_matmul_gflops(self) -> float:
        """This core's 1024² matmul rate now, in the run's dtype and threads (``benchmarks/speed.py``), beside
        whatever the other cores run: hosts of one CPU model name and flags can differ severalfold in it
        (``benchmarks/reports/cpu-15m/``), so the report shows it with each row's step counts."""
        cmd = [
            str(BIN / "python"),
            "-m",
            "benchmarks.speed",
            "--matmul_peak_only",
            f"--device={self.options.device}",
            f"--threads={self.options.threads}",
        ] + (["--use_amp"] if self.options.use_amp else [])
        log = self.run_dir / "core_matmul.log"
        run(cmd, log, self.env)
        return json.loads(log.read_text().strip().splitlines()[-1])["matmul_peak_gflops"]

    def _probe(self, steps: int, name: str, log_freq: int | None = None) -> tuple[float, float]:
        """A calibration probe: a lerobot-train of `steps` steps, logged to ``<name>.log`` every ``log_freq``
        steps or only at the end, its output folder removed after. Its wall-clock seconds and start time."""
        probe_dir = self.run_dir / name
        if probe_dir.exists():
            shutil.rmtree(probe_dir)
        started, start = time.time(), time.perf_counter()
        run(
            self.train_command(steps, probe_dir, log_freq or steps, steps),
            self.run_dir / f"{name}.log",
            self.env,
        )
        wall = time.perf_counter() - start
        shutil.rmtree(probe_dir)
        return wall, started

    def _step_rate_check(self, attempts: list[dict], log_freq: int, clock=time.time):
        """The watch of a wall-clock budget's training attempt: at each of its checkpoints but the last, the
        steady s/step from LeRobot's own log lines (this attempt's, from its first line's timestamp on, so
        start-up and warm-up stay out) projects the run's total training time. Within tolerance of the budget
        (``STEP_RATE_TOLERANCE`` at the run's first check, ``STEP_RATE_RECHECK_TOLERANCE`` later, so noise
        does not restart it) it lets the run go on; so it does when the run is short of the budget by less
        than a restart's start-up would cost, since a resume would then end on time with fewer steps than the
        run has; when it is over the budget and a restart's start-up would use up what is left, it returns the
        checkpoint's own step and the run ends there (its learning rate short of the schedule's end: one more
        step would not anneal it, only overrun); otherwise it returns the step count that fills the budget at
        that rate, and the stage resumes from the checkpoint with it (LeRobot rebuilds the learning-rate
        schedule for the new ``--steps``, so it still ends at the last step). The calibration's probes ran
        beside whatever the other core was doing then, and a neighbour's load can change within the run: this
        measures the run itself. ``clock`` is the wall clock the budget is spent on (tests pass their own).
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
            # once it is over: the rate that projects the rest is measured from the last log line before the
            # switch on (the log interval the switch falls in counts as T = 2: at most one interval of T = 1).
            config = json.loads((last / "pretrained_model" / "config.json").read_text())
            switch = config.get("train_refine_warmup_steps") or 0
            if checkpoint <= switch:
                records.append({"at_step": checkpoint, "skipped": f"T = 1 warm-up until step {switch}"})
                return None
            points = [p for p in parse_train_log(log, log_freq, start_step) if p["step"] <= checkpoint]
            before = [p for p in points if p["step"] <= switch]
            rate = steady_rate(points[max(len(before) - 1, 0) :])
            if rate is None:
                records.append({"at_step": checkpoint, "skipped": "too few log lines before it"})
                return None
            start_rate = steady_rate(before) or rate
            startup = start_up(points[0], attempt["start"], start_step, start_rate)
            projected = (
                spent + points[-1]["time"] - attempt["start"] + (attempt["steps"] - points[-1]["step"]) * rate
            )
            record = {
                "at_step": checkpoint,
                "s_per_step": rate,
                "startup_s": startup,
                "projected_s": projected,
            }
            records.append(record)
            tolerance = STEP_RATE_TOLERANCE if first_check else STEP_RATE_RECHECK_TOLERANCE
            if abs(projected / budget - 1) <= tolerance:
                return None
            left = budget - spent - (clock() - attempt["start"]) - startup
            if projected > budget and left < rate:
                # over budget, and a restart's start-up would use up what is left: a resume could only overrun
                record["stopped_at"] = checkpoint
                return checkpoint
            corrected = checkpoint + max(int(left / rate), 1)
            if projected < budget and corrected <= attempt["steps"]:
                # short by less than a restart's start-up: a resume would end on time with fewer steps
                record["restart_steps"] = corrected
                return None
            record["corrected_steps"] = corrected
            return corrected

        return check
