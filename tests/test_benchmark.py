"""The benchmark's bookkeeping: LeRobot log parsing and the report table (the runs themselves are long)."""

from __future__ import annotations

import argparse
import json
import re
import shutil
import time
from dataclasses import replace
from pathlib import Path

import pytest

from benchmarks import calibration, common, report, run_benchmark, stages, tables, training
from benchmarks.options import RunOptions
from lerobot_near import hardware

LINE = (
    "INFO 2026-12-13 10:32:19 ot_train.py:641 step:1K smpl:320 ep:2 epch:0.40 loss:1.182 grdn:2.667 "
    "lr:2.1e-04 updt_s:0.587 data_s:0.006 smp/s:54 near_loss:0.732 action_loss:0.450 energy_drop:170.670 "
    "energy:208.243"
)


def test_parse_lerobot_train_log(tmp_path):
    log = tmp_path / "train.log"
    log.write_text("noise\n" + LINE + "\nTraining: 10%\n")
    (point,) = common.parse_train_log(log)
    assert point["step"] == 1000 and point["loss"] == 1.182
    assert point["updt_s"] == 0.587 and point["data_s"] == 0.006
    assert point["near_loss"] == 0.732 and point["energy_drop"] == 170.67
    log.write_text(LINE + "\n" + LINE + "\n")
    assert [p["step"] for p in common.parse_train_log(log, log_freq=600)] == [600, 1200]  # "1K" is rounded


def _held_out(id_r2: float, plan_r2: float) -> dict:
    return {
        "inverse_dynamics_r2_mean": {"1": id_r2, "8": id_r2 - 0.2},
        "plan_next_token_r2": {
            "effector_xyz": plan_r2,
            "gripper": 0.5,
            "cube_xyz": 0.9,
            "all_varying_dims": 0.7,
        },
    }


NUMBER = re.compile(r"(?<![\w.])(\d+(?:\.\d+)?)([KMB]?)(?![\w.])")


def _numbers(cell: str) -> list[float]:
    """The numbers in a table cell, in order: "**56 ± 6**" -> [56, 6], "10 × 4" -> [10, 4], "1.2K" -> [1200];
    none in "avx2" or "–"."""
    return [float(n) * {"": 1, "K": 1e3, "M": 1e6, "B": 1e9}[s] for n, s in NUMBER.findall(cell)]


def _table(markdown: str, column: str) -> list[dict[str, str]]:
    """The rows, as {header: cell}, of the report's one Markdown table that has ``column``."""
    tables, rows, header = [], [], None
    for line in [*markdown.splitlines(), ""]:
        if not line.startswith("|"):
            if header:
                tables.append((header, rows))
            rows, header = [], None
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if header is None:
            header = cells
        elif not set(line) <= {"|", "-"}:
            assert len(cells) == len(header), line
            rows.append(dict(zip(header, cells, strict=True)))
    (found,) = [rows for header, rows in tables if column in header]
    return found


def _row(rows: list[dict[str, str]], *names: str, dataset: str | None = None) -> dict[str, str]:
    """The one row whose first cell holds every one of ``names`` (and whose dataset is ``dataset``)."""
    first = next(iter(rows[0]))
    (row,) = [r for r in rows if all(n in r[first] for n in names) and dataset in (None, r.get("dataset"))]
    return row


def _close(cell: str, *expected: float, abs: float = 0.5) -> None:
    """A cell's numbers are ``expected``, within what its rounding can hide."""
    assert _numbers(cell) == pytest.approx(list(expected), abs=abs), cell


def _fake_run(
    out: Path,
    method: str,
    dataset: str,
    seed: int,
    per_task: list[float],
    goal_dims=None,
    tag="",
    held_out=None,
    episodes_per_task=None,
    **extra,
):
    final = {
        "step": 10,
        "per_task": {str(i + 1): v for i, v in enumerate(per_task)},
        "overall": sum(per_task) / 5,
    }
    if episodes_per_task:
        final["episodes_per_task"] = episodes_per_task
    result = {
        "method": method,
        "dataset": dataset,
        "seed": seed,
        "goal_dims": goal_dims,
        "steps": 10,
        "batch_size": 4,
        "final": final,
        "curve": [final],
        "train_log": [],
        "speed": {"s_per_step": 0.5, "data_loading_share": 0.02},
        "diagnose": None,
    }
    if held_out:
        result["held_out"] = held_out
    result["tag"], result["revision"] = tag, "0123456789abcdef"
    result.update(extra)
    report.publish_result(result, out)


def test_report_aggregates_seeds_beside_the_references(tmp_path):
    _fake_run(tmp_path, "near", "play", 0, [100, 80, 60, 40, 20], held_out=_held_out(0.9, 0.8))
    _fake_run(tmp_path, "near", "play", 1, [100, 60, 60, 40, 0], held_out=_held_out(0.8, 0.6))
    _fake_run(tmp_path, "gcbc", "noisy", 0, [0, 0, 20, 0, 0])
    _fake_run(tmp_path, "near", "play", 0, [100, 100, 100, 100, 100], goal_dims=[19, 20, 21], tag="-cube")
    coarse = {**_held_out(0.9, 0.8), "plan_waypoint_r2": {"objects": 0.55}}
    _fake_run(tmp_path, "near", "play", 0, [0, 0, 0, 0, 0], tag="-coarse", held_out=coarse)
    report.write_report(tmp_path, "smoke", run_benchmark.BUDGETS["smoke"])
    md = (tmp_path / "results.md").read_text()
    main = _table(md, "overall")
    near = _row(main, "near (", dataset="play")
    _close(near["steps × batch"], 10, 4)  # steps × samples per step
    _close(near["samples"], 40)  # the samples seen
    _close(near["seeds"], 2)
    # mean and sample std over the seeds (ddof = 1: 80 and 60 are 70 ± 14, not ± 10)
    tasks = [(100, 0), (70, 14.14), (60, 0), (40, 0), (10, 14.14)]
    for t, (mean, std) in enumerate(tasks, 1):
        _close(near[f"task {t}"], mean, std)
    _close(near["overall"], 56, 5.66)
    _close(near["s/step"], 0.5, abs=0.005)
    _close(near["data share"], 2.0, abs=0.05)
    # below 1 the std keeps a decimal: two seeds 98.0 and 98.8 are 98 ± 0.6, not ± 0
    mean, std = _numbers(tables.mean_std([98.0, 98.8]))
    assert mean == pytest.approx(98.4, abs=0.5) and std == pytest.approx(0.57, abs=0.06)
    # a goal-dims variant gets its own row, not mixed into the seeds of the other
    cube = _row(main, "near-cube (", dataset="play")
    assert _numbers(cube["method"]) == [19, 20, 21]
    _close(cube["seeds"], 1)
    for t in range(1, 6):
        _close(cube[f"task {t}"], 100)
    _close(cube["overall"], 100)
    _row(main, "gcbc (", dataset="noisy")
    references = _table(md, "noisy")
    _close(_row(references, "NEaR (paper)")["play"], 93, 2)
    _close(_row(references, "NEaR (paper)")["noisy"], 98, 1)
    _close(_row(references, "GCIQL (OGBench)")["play"], 68, 6)
    _close(_row(references, "GCIQL (OGBench)")["noisy"], 99, 1)
    assert "1 episodes per task" in md and "OGBench: 50" in md  # the table says when the budget is smaller
    # the held-out table: inverse model at j = 1 and j = stride, planner per dim group, averaged over seeds
    held = _table(md, "plan: gripper")
    near_held = _row(held, "near (", dataset="play")
    inverse = [c for c in near_held if c.startswith("inverse model j")]
    assert [_numbers(c) for c in inverse] == [[1], [8]]
    plan = ("effector xyz", "gripper", "cube xyz", "objects", "all varying dims")
    columns = [*inverse, *(f"plan: {k}" for k in plan), "waypoint: objects"]
    expected = [[0.85], [0.65], [0.70], [0.50], [0.90], [], [0.70], []]  # "–": not measured
    for column, value in zip(columns, expected, strict=True):
        _close(near_held[column], *value, abs=0.005)
    # a coarse-to-fine run's waypoint, in the last column
    _close(_row(held, "near-coarse (")["waypoint: objects"], 0.55, abs=0.005)
    summary = json.loads((tmp_path / "results.json").read_text())["summary"]
    assert summary["near-cube/play"]["overall_mean"] == 100 and summary["near-cube/play"]["n_seeds"] == 1
    all_dims = summary["near/play"]
    assert all_dims["n_seeds"] == 2 and abs(all_dims["overall_mean"] - 56) < 1e-9
    # the methods' own configs in one figure, recipe variants (--tag) in their own
    assert {p.name for p in tmp_path.glob("learning_curve*.png")} == {
        "learning_curve.png",
        "learning_curve_variants.png",
    }


def test_runs_with_a_tag_get_their_own_row_and_name_their_revision(tmp_path):
    _fake_run(tmp_path, "near", "noisy", 0, [50] * 5, goal_dims=[19, 20, 21])
    _fake_run(tmp_path, "near", "noisy", 0, [90] * 5, goal_dims=[19, 20, 21], tag="-fp32")
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [
        "near-fp32_noisy_seed0.json",
        "near_noisy_seed0.json",
    ]
    report.write_report(tmp_path, "cpu-1h", run_benchmark.BUDGETS["cpu-1h"])
    rows = [
        r for r in _table((tmp_path / "results.md").read_text(), "overall") if r["method"].startswith("near")
    ]
    assert sorted(_numbers(r["overall"]) for r in rows) == [[50], [90]]
    assert [r["revision"] for r in rows] == ["01234567"] * 2
    # OGBench's own JAX run (benchmarks/parity/ogbench_reference_run.py): its row names the implementation and
    # takes the recorded training time, since there is no LeRobot log
    jax = {"tag": "-ogbench-jax", "implementation": "OGBench JAX", "train_wall_s": 3540.0}
    _fake_run(tmp_path, "gciql", "noisy", 0, [20] * 5, **jax)
    report.write_report(tmp_path, "cpu-1h", run_benchmark.BUDGETS["cpu-1h"])
    jax = _row(_table((tmp_path / "results.md").read_text(), "overall"), "gciql-ogbench-jax (OGBench JAX)")
    _close(jax["steps × batch"], 10, 4)
    _close(jax["samples"], 40)
    _close(jax["train min"], 59)
    _close(jax["seeds"], 1)
    _close(jax["overall"], 20)


def test_runs_of_one_name_with_different_configs_get_a_row_each_that_names_its_config(tmp_path):
    """A config changed under an untagged name (4 layers, then 2 at batch 32): its runs are not seeds of one
    recipe. Results from before the config was recorded keep a row of their own."""
    two_layers = {"n_layers": 2, "optimizer_lr": 0.001}
    _fake_run(tmp_path, "near", "play", 0, [0] * 5)  # recorded before policy_recipe existed
    _fake_run(tmp_path, "near", "play", 1, [80] * 5, policy_recipe=two_layers, loader_batch_size=32)
    _fake_run(tmp_path, "near", "play", 2, [100] * 5, policy_recipe=two_layers, loader_batch_size=32)
    four_layers = {**two_layers, "n_layers": 4}
    _fake_run(tmp_path, "near", "play", 3, [40] * 5, policy_recipe=four_layers, loader_batch_size=32)
    _fake_run(tmp_path, "near", "noisy", 0, [60] * 5, policy_recipe=two_layers, loader_batch_size=64)
    report.write_report(tmp_path, "cpu-15m", run_benchmark.BUDGETS["cpu-15m"])
    rows = _table((tmp_path / "results.md").read_text(), "overall")
    assert len(rows) == 4
    pooled = _row(rows, "near (", "n_layers=2", "optimizer_lr=0.001", "batch_size=32", dataset="play")
    _close(pooled["overall"], 90, 14.14)
    _close(pooled["seeds"], 2)
    _close(_row(rows, "near (", "config not recorded", dataset="play")["overall"], 0)
    _close(_row(rows, "near (", "n_layers=4", "batch_size=32", dataset="play")["overall"], 40)
    noisy = _row(rows, "near (", dataset="noisy")
    _close(noisy["overall"], 60)
    assert "[" not in noisy["method"]  # one config on a dataset: its row keeps the plain name


def test_suite_table_has_a_row_per_near_recipe_beside_gciql_and_the_references(tmp_path):
    amx = {
        "cpu_model": "Intel(R) Xeon(R) Processor",
        "cpu_flags": ["avx2", "avx512f", "avx512_bf16", "amx_bf16"],
    }
    avx2 = {"cpu_model": "AMD EPYC", "cpu_flags": ["avx2", "fma"]}
    hour, quarter = {"train_seconds": 3600.0}, {"train_seconds": 900.0}

    def cube_double(method: str, seed: int, per_task: list[float], **extra):
        extra = {"train_wall_s": 3600.0, "machine": avx2, "calibration": hour, **extra}
        _fake_run(tmp_path, method, "cube-double-play", seed, per_task, **extra)

    def layer(per_task: list[float]) -> dict:  # a near_graph stage's result
        final = {
            "per_task": dict(enumerate(per_task, 1)),
            "overall": sum(per_task) / 5,
            "episodes_per_task": 50,
        }
        return {"final": final, "graph": {"nodes": 9}, "settings": {"graph_reach_steps": 60}}

    cube_double(
        "near",
        0,
        [70, 0, 0, 0, 0],
        machine=amx,
        episodes_per_task=50,
        near_graph=layer([80] * 5),
        held_out=_held_out(0.9, 0.8),
    )
    # the same recipe on another machine, under its own tag, with a speed-only flag: the row's second seed
    speed_only = ["--policy.energy_grad=compiled"]
    cube_double(
        "near",
        1,
        [60, 0, 0, 0, 0],
        tag="-epyc",
        train_args=speed_only,
        episodes_per_task=10,
        near_graph=layer([100, 100, 90, 80, 80]),
    )
    wide = ["--policy.energy_grad=compiled", "--policy.future_offsets=[8,16]"]
    cube_double("near", 0, [90, 50, 40, 10, 10], tag="-wide", train_wall_s=3540.0, train_args=wide)
    cube_double("near", 1, [90, 30, 40, 10, 20], tag="-wide2", train_wall_s=3660.0, train_args=wide[1:])
    # the same flags for another wall-clock: a recipe of its own
    cube_double("near", 0, [0] * 5, tag="-wide-15m", train_wall_s=900.0, train_args=wide, calibration=quarter)
    # the dataset config of another revision (its model size, lr): not a seed of the same recipe
    small = {"n_layers": 2, "optimizer_lr": 0.001}
    cube_double("near", 0, [100, 90, 80, 70, 60], tag="-small", policy_recipe=small)
    cube_double("near", 1, [100, 70, 80, 70, 60], tag="-small2", policy_recipe=small)
    cube_double("gciql", 0, [50, 10, 0, 0, 0], tag="-epyc")
    jax = {"tag": "-ogbench-jax", "implementation": "OGBench JAX"}  # no machine, no calibration
    _fake_run(tmp_path, "gciql", "cube-double-play", 0, [0] * 5, **jax)
    report.write_report(tmp_path, "cpu-1h", run_benchmark.BUDGETS["cpu-1h"])
    rows = _table((tmp_path / "results.md").read_text(), "NEaR recipe")
    assert [r["dataset"] for r in rows] == ["cube-double-play"] * 4
    # the shipped config first (the recorded model size before the unrecorded), then the flags, the longer
    # wall-clock first
    small, shipped, wide, quarter = rows
    assert "2 layers, lr 0.001" in small["NEaR recipe"] and "-small2" in small["NEaR recipe"]
    assert "size and lr not recorded" in shipped["NEaR recipe"]
    _close(small["NEaR (this repo)"], 78, 2.83, 2, 80, 76, 60)
    assert small["NEaR + far-goal graph (near_graph)"] == "–"  # the near_graph stages are the other runs'
    # each recipe: its flags (not the speed-only one), its wall-clock where not the budget's, its tags
    assert "shipped config" in shipped["NEaR recipe"]
    assert all(t in shipped["NEaR recipe"] for t in ("none", "-epyc"))
    assert "future_offsets" in wide["NEaR recipe"] and "energy_grad" not in wide["NEaR recipe"]
    assert _numbers(wide["NEaR recipe"]) == [8, 16] and all(
        t in wide["NEaR recipe"] for t in ("-wide", "-wide2")
    )
    assert _numbers(quarter["NEaR recipe"]) == [8, 16, 15] and "-wide-15m" in quarter["NEaR recipe"]
    # mean ± std, the seeds, each seed's success (its machine beside it), the minutes, the episodes per task
    _close(shipped["NEaR (this repo)"], 13, 1.41, 2, 14, 12, 60, 10, 50)
    cell = shipped["NEaR (this repo)"]
    assert cell.index("Xeon AMX") < cell.index("EPYC avx2")  # seed 0's, then seed 1's
    _close(wide["NEaR (this repo)"], 39, 1.41, 2, 40, 38, 60)
    _close(quarter["NEaR (this repo)"], 0, 1, 0, 15)
    # the far-goal layer's stage on the same runs, beside NEaR alone; "–" for recipes without one
    _close(shipped["NEaR + far-goal graph (near_graph)"], 85, 7.07, 2, 80, 90, 60, 50)
    assert wide["NEaR + far-goal graph (near_graph)"] == quarter["NEaR + far-goal graph (near_graph)"] == "–"
    # and in the results table, a near_graph row of its own under each NEaR row that has the stage
    results = _table((tmp_path / "results.md").read_text(), "overall")
    methods = [r["method"].split(" ")[0] for r in results]
    assert methods == [
        *sorted(m for m in methods if m.startswith("near") and "graph" not in m),
        "near_graph",
        "near_graph-epyc",
        "gciql-epyc",
        "gciql-ogbench-jax",
    ]
    graph_row = _row(results, "near_graph (")
    _close(graph_row["overall"], 80)
    _close(graph_row["task 1"], 80)
    _close(_row(results, "near_graph-epyc")["overall"], 90)
    # NEaR's held-out errors stay in NEaR's row: the layer adds no model
    held = [r["method"] for r in _table((tmp_path / "results.md").read_text(), "inverse model j = 1")]
    assert len(held) == 1 and held[0].startswith("near (")
    for row in rows:  # GCIQL's shipped config (not OGBench's JAX run) and the published numbers beside each
        _close(row["GCIQL (this repo)"], 12, 1, 12, 60)
        assert "EPYC avx2" in row["GCIQL (this repo)"]
        _close(row["GCIQL (OGBench)"], 40, 5)
        _close(row["strongest known"], 60, 4)


# The three CPUs this project has run on, as /proc/cpuinfo lists them (flags abridged, order kept).
CPUINFO = {
    "AMD EPYC, avx512_bf16": (
        "AMD EPYC 9R14",
        "fpu sse2 avx fma avx2 avx512f avx512dq avx512_bf16 avx512_vnni",
        True,
    ),
    "AMD EPYC, AVX2 only": ("AMD EPYC 7R13 Processor", "fpu sse2 avx fma avx2 vaes", False),
    "Intel Xeon, AMX": (
        "Intel(R) Xeon(R) Processor",
        "fpu avx2 avx512f avx512_bf16 amx_bf16 avx512_fp16 amx_tile",
        True,
    ),
}


@pytest.mark.parametrize("cpu", sorted(CPUINFO))
def test_bf16_only_where_the_cpu_has_native_bf16(cpu, tmp_path):
    model, flags, bf16 = CPUINFO[cpu]
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text(
        "".join(f"processor\t: {i}\nmodel name\t: {model}\nflags\t\t: {flags}\n\n" for i in range(2))
    )
    info = hardware.machine_info(cpuinfo)
    assert info["cpu_model"] == model and hardware.native_bf16(info) is bf16
    # the flags that decide the dtype are reported, the others (sse2, vaes, ...) are not
    assert ("avx512_bf16" in info["cpu_flags"]) == ("avx512_bf16" in flags) and "sse2" not in info[
        "cpu_flags"
    ]
    assert ("amx_bf16" in info["cpu_flags"]) == ("amx_bf16" in flags) and "avx2" in info["cpu_flags"]


def _finished_run_dir(run_dir: Path, steps: int = 20) -> None:
    """What the stages leave behind, by hand: calibration, training record, checkpoints, evaluations."""
    run_dir.mkdir(parents=True)
    (run_dir / "calibration.json").write_text(
        json.dumps({"steps": steps, "s_per_step": 1.0, "probe_steps": 60, "train_seconds": 20})
    )
    (run_dir / "train.json").write_text(
        json.dumps({"steps": steps, "log_freq": 10, "wall_s": 21.0, "peak_rss_mb": 9.0, "log": []})
    )
    for step in (10, steps):
        (run_dir / "train" / "checkpoints" / f"{step:06d}" / "pretrained_model").mkdir(parents=True)
        info = {
            "per_task": [{"task_id": t, "metrics": {"successes": [t % 2 == 0]}} for t in range(1, 6)],
            "overall": {"pc_success": 40.0, "eval_s": 1.0},
        }
        (run_dir / "eval" / f"step_{step}").mkdir(parents=True)
        (run_dir / "eval" / f"step_{step}" / "eval_info.json").write_text(json.dumps(info))
    last = run_dir / "train" / "checkpoints" / "last" / "pretrained_model"
    last.mkdir(parents=True)
    (last / "config.json").write_text(json.dumps({"goal_dims": [19, 20, 21]}))
    (last / "train_config.json").write_text(json.dumps({"batch_size": 64}))


def test_stages_are_done_when_their_output_exists_and_rerun_redoes_one(tmp_path, monkeypatch):
    commands = []
    for module in (stages, training, common):  # every command a stage would start
        monkeypatch.setattr(module, "run", lambda cmd, log, env=None: commands.append(cmd))
    args = RunOptions(budget_name="cpu-1h", threads=1)
    budget = run_benchmark.BUDGETS["cpu-1h"]
    run_dir = tmp_path / "runs" / "near_play_seed0"
    _finished_run_dir(run_dir)
    run = stages.Run("near", "play", 0, budget, ("local/x", tmp_path / "data" / "x"), run_dir, args, {})
    result = run.result()
    assert commands == []  # nothing ran: every stage found its output
    assert result["steps"] == 20 and result["final"]["overall"] == 40.0 and result["train_wall_s"] == 21.0
    assert [c["step"] for c in result["curve"]] == [10, 20] and (run_dir / "result.json").exists()
    # --rerun=evaluate: the evaluations (and the result built from them) go, and only lerobot-eval runs again
    assert run.outputs("evaluate") == [run_dir / "eval", run_dir / "result.json"]
    for path in run.outputs("evaluate"):
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink()
    run.options = replace(args, eval_batch_size=5)  # --eval_batch_size: lerobot-eval steps 5 envs together
    with pytest.raises(FileNotFoundError):  # the fake lerobot-eval wrote nothing
        run.result()
    assert (
        len(commands) == 1
        and commands[0][0].endswith("lerobot-eval")
        and "--eval.batch_size=5" in commands[0]
    )
    # one process: a subprocess per env costs ~0.8 GB each
    assert "--eval.use_async_envs=false" in commands[0]


@pytest.mark.parametrize("method, saved, expected", [("near", 32, (32, 32)), ("gciql", 256, (256, 1024))])
def test_the_result_records_the_batch_the_run_trained_with(tmp_path, monkeypatch, method, saved, expected):
    """A --train_args=--batch_size=N variant is recorded with N (from the checkpoint's train config), not with
    the budget's default, and a baseline's frames per step count its batch multiplier."""
    monkeypatch.setattr(stages, "run", lambda cmd, log, env=None: None)
    monkeypatch.setattr(common, "run", lambda cmd, log, env=None: None)
    args = RunOptions(budget_name="cpu-15m", threads=1, tag="-b32", train_args=(f"--batch_size={saved}",))
    run_dir = tmp_path / "runs" / f"{method}_play_seed0"
    _finished_run_dir(run_dir)
    last = run_dir / "train" / "checkpoints" / "last" / "pretrained_model"
    (last / "config.json").write_text(
        json.dumps(
            {
                "goal_dims": [19, 20, 21],
                "batch_multiplier": 4 if method == "gciql" else 1,
                "optimizer_lr": 0.001,
                "device": "cpu",
            }
        )
    )
    (last / "train_config.json").write_text(json.dumps({"batch_size": saved}))
    (run_dir / "train.json").write_text(
        json.dumps(
            {
                "steps": 20,
                "log_freq": 10,
                "wall_s": 21.0,
                "peak_rss_mb": 9.0,
                "log": [{"step": s, "updt_s": 0.5, "data_s": 0.0} for s in (10, 20)],
            }
        )
    )
    run = stages.Run(
        method, "play", 0, run_benchmark.BUDGETS["cpu-15m"], ("local/x", tmp_path / "x"), run_dir, args, {}
    )
    result = run.result()
    assert (result["loader_batch_size"], result["batch_size"]) == expected
    assert result["speed"]["samples_per_s"] == expected[1] / 0.5
    # and the policy fields that change what it learns (not the device): the report's rows keep configs apart
    assert result["policy_recipe"] == {"optimizer_lr": 0.001}


def test_cpu_1h_baselines_train_on_ogbench_batches_mostly_from_memory(tmp_path):
    """OGBench's 1024 frames a step: the loader's 256 plus 3 x 256 drawn from memory, as the result counts."""
    args = RunOptions(budget_name="cpu-1h", threads=1)
    budget = run_benchmark.BUDGETS["cpu-1h"]
    for method in ("gcbc", "gciql", "near"):
        run = stages.Run(method, "play", 0, budget, ("local/x", tmp_path / "x"), tmp_path / method, args, {})
        cmd = run.train_command(100, tmp_path / "train", 10, 50)
        multiplier = [c for c in cmd if c.startswith("--policy.batch_multiplier=")]
        if method == "near":
            assert multiplier == [] and budget.samples_per_step(method) == 64
        else:
            assert multiplier == ["--policy.batch_multiplier=4"] and "--batch_size=256" in cmd
            assert budget.samples_per_step(method) == 1024


def _calibration_run(tmp_path, monkeypatch, probe_log):
    """A cpu-15m NEaR run whose lerobot-train probes are faked: ``probe_log(steps, log_freq, started)``
    returns the probe's wall-clock and writes its log lines; the clock and the commands are recorded."""
    args = RunOptions(budget_name="cpu-15m", threads=1)
    budget = run_benchmark.BUDGETS["cpu-15m"]
    run = stages.Run("near", "noisy", 0, budget, ("local/x", tmp_path / "x"), tmp_path / "run", args, {})
    clock, commands = [1_800_000_000.0], []

    def fake_run(cmd, log, env):
        if "--matmul_peak_only" in cmd:  # the core's rate, measured first
            assert "--threads=1" in cmd
            log.write_text('{"matmul_peak_gflops": 35.5, "dtype": "torch.float32", "torch_threads": 1}\n')
            return
        flag = {c.split("=", 1)[0]: c.split("=", 1)[1] for c in cmd if c.startswith("--")}
        warmup = int(flag.get("--policy.train_refine_warmup_steps", 0))
        lines, wall = probe_log(
            int(flag["--steps"]), int(flag["--log_freq"]), warmup, clock[0], first=not commands
        )
        log.write_text("\n".join(lines) + "\n")
        clock[0] += wall
        commands.append(cmd)
        Path(flag["--output_dir"]).mkdir(parents=True)

    monkeypatch.setattr(calibration, "run", fake_run)  # the probes
    monkeypatch.setattr(calibration.time, "perf_counter", lambda: clock[0])
    monkeypatch.setattr(calibration.time, "time", lambda: clock[0])
    (tmp_path / "run").mkdir()
    return run, commands


def _stamp(t: float) -> str:
    from datetime import datetime

    return LINE.replace("2026-12-13 10:32:19", datetime.fromtimestamp(t).strftime("%Y-%m-%d %H:%M:%S"))


def test_the_calibration_times_each_phase_from_the_long_probes_own_log_lines(tmp_path, monkeypatch):
    """A start-up of 40 s (+30 s on the first probe: a cold compile cache), T = 1 steps at 0.06 s, a 10 s
    compile at the switch, T = 2 steps at 0.09 s, and a process exit that takes 2-8 s. The difference of the
    probes' wall-clocks would read the start-ups' noise as steps; the long probe's log lines give each rate,
    and the run's count fills what the budget leaves after the start-up and the switch: (900 - 40 - 10) /
    (0.06 / 2 + 0.09 / 2) steps."""

    def probe_log(steps, log_freq, warmup, started, first):
        startup, exit_s = 40.0 + (30.0 if first else 0.0), 2.0 if first else 8.0
        t, lines = started + startup, []
        for step in range(1, steps + 1):
            t += 0.06 if step <= warmup else 0.09
            t += 10.0 if step == warmup + 1 else 0.0
            if step % log_freq == 0:
                lines.append(_stamp(t))
        return lines, t - started + exit_s

    run, commands = _calibration_run(tmp_path, monkeypatch, probe_log)
    calibration = run.calibrate()
    # the long probe logs often and trains enough steps of each phase to time it
    long_cmd = commands[1]
    assert "--log_freq=25" in long_cmd and "--steps=900" in long_cmd
    assert "--policy.train_refine_warmup_steps=450" in long_cmd
    assert len(commands) == 2 and calibration["method"] == "phase rates from the long probe's log"
    assert calibration["s_per_step_t1"] == pytest.approx(0.06, rel=0.05)
    assert calibration["s_per_step_t2"] == pytest.approx(0.09, rel=0.05)
    assert calibration["startup_s"] == pytest.approx(40.0, abs=2.0)
    assert calibration["switch_s"] == pytest.approx(10.0, abs=2.0)
    assert calibration["steps"] == pytest.approx((900 - 40 - 10) / 0.075, rel=0.04)
    # what the wall-clock difference would have said here: far off
    difference = (calibration["probe_wall_s"][1] - calibration["probe_wall_s"][0]) / (900 - 50)
    assert abs(900 / difference / calibration["steps"] - 1) > 0.1
    assert calibration["core_matmul_gflops"] == 35.5
    # the probes' folders are gone, their logs kept
    assert not any(p.is_dir() for p in (tmp_path / "run").iterdir())


def test_a_step_too_fast_for_whole_second_stamps_falls_back_to_the_probes_wall_clocks(tmp_path, monkeypatch):
    """0.01 s steps: a phase lasts a few seconds, too short to time from LeRobot's stamps. The short probe
    runs again after the long one, and the first start's cold compile cache (30 s) does not enter the rate."""

    def probe_log(steps, log_freq, warmup, started, first):
        wall = 20.0 + 0.01 * steps + (30.0 if first else 0.0)
        return [_stamp(started + 20.0 + 0.01 * s) for s in range(log_freq, steps + 1, log_freq)], wall

    run, commands = _calibration_run(tmp_path, monkeypatch, probe_log)
    calibration = run.calibrate()
    assert len(commands) == 3 and calibration["method"] == "wall-clock difference of the probes"
    assert calibration["probe_wall_s"] == pytest.approx([50.5, 29.0, 20.5])
    assert calibration["s_per_step"] == pytest.approx(0.01)
    assert calibration["steps"] == min(int(900 / 0.01), run_benchmark.BUDGETS["cpu-15m"].steps["near"])


def test_a_row_shows_the_core_rate_its_runs_were_calibrated_at(tmp_path):
    """Two hosts of one CPU name and flags, 2.5x apart: the row of their seeds says so; runs without the
    measurement show a dash."""
    for seed, rate in ((0, 35.2), (1, 88.4)):
        _fake_run(
            tmp_path, "near", "noisy", seed, [80] * 5, calibration={"steps": 10, "core_matmul_gflops": rate}
        )
    _fake_run(tmp_path, "near", "play", 0, [80] * 5, calibration={"steps": 10})
    report.write_report(tmp_path, "cpu-15m", run_benchmark.BUDGETS["cpu-15m"])
    rows = _table((tmp_path / "results.md").read_text(), "overall")
    noisy, play = _row(rows, "near (", dataset="noisy"), _row(rows, "near (", dataset="play")
    _close(noisy["core GFLOP/s"], 35.2, 88.4)  # the range of the seeds' rates
    assert _numbers(play["core GFLOP/s"]) == []  # not measured
    for row in (noisy, play):
        _close(row["s/step"], 0.5, abs=0.005)
        assert row["revision"] == "01234567"


def test_a_refine_warmup_fraction_gives_near_and_its_calibration_probes_the_same_mix_of_t1_steps(
    tmp_path, capsys
):
    args = RunOptions(budget_name="cpu-15m", threads=1, tag="-warmup")
    budget = replace(run_benchmark.BUDGETS["cpu-15m"], refine_warmup_fraction=0.6)
    for method, steps, expected in (
        ("near", 50, ["--policy.train_refine_warmup_steps=30"]),
        ("near", 2500, ["--policy.train_refine_warmup_steps=1500"]),
        ("gciql", 2500, []),
    ):
        run = stages.Run(method, "play", 0, budget, ("local/x", tmp_path / "x"), tmp_path / method, args, {})
        cmd = run.train_command(steps, tmp_path / "train", 10, 50)
        assert [c for c in cmd if c.startswith("--policy.train_refine_warmup_steps=")] == expected
    plain = stages.Run(
        "near",
        "play",
        0,
        replace(budget, refine_warmup_fraction=0.0),
        ("local/x", tmp_path / "x"),
        tmp_path / "p",
        args,
        {},
    )
    assert not any("train_refine_warmup" in c for c in plain.train_command(2500, tmp_path / "train", 10, 50))
    # a recipe of its own in the report, and a fraction that is not one is refused before any work
    assert tables.recipe({"method": "near", "refine_warmup_fraction": 0.6}) != tables.recipe(
        {"method": "near"}
    )
    with pytest.raises(SystemExit):
        run_benchmark.main(
            ["--stages=report", "--tag=-w", "--refine_warmup_fraction=1.0", f"--report_dir={tmp_path}"]
        )
    assert "--refine_warmup_fraction must be in [0, 1)" in capsys.readouterr().err


def test_the_step_rate_check_projects_a_t1_warmup_run_from_the_rate_after_its_switch(tmp_path):
    """T = 1 steps at 0.2 s, then T = 2 steps at 0.5 s from step 600 on: no check while T = 1 lasts (its rate
    would project too short a run), and after the switch the T = 2 rate alone projects the steps left."""
    from datetime import datetime

    train_dir = tmp_path / "run" / "train"
    # the last log line (step 800) is 230 s after the start, which was 240 s ago
    start, log_freq, steps = float(int(time.time())) - 240, 100, 1000

    def save(step: int):
        ckpt = train_dir / "checkpoints" / f"{step:06d}"
        (ckpt / "training_state").mkdir(parents=True)
        (ckpt / "pretrained_model").mkdir()
        (ckpt / "pretrained_model" / "config.json").write_text(json.dumps({"train_refine_warmup_steps": 600}))
        last = train_dir / "checkpoints" / "last"
        last.unlink(missing_ok=True)
        last.symlink_to(ckpt.name)

    def log_until(step: int):
        times = {
            s: start + 10 + 0.2 * min(s, 600) + 0.5 * max(s - 600, 0) for s in range(100, step + 1, log_freq)
        }
        lines = [
            LINE.replace("2026-12-13 10:32:19", datetime.fromtimestamp(t).strftime("%Y-%m-%d %H:%M:%S"))
            for t in times.values()
        ]
        (tmp_path / "train.log").write_text("\n".join(lines) + "\n")

    def watch(train_seconds: float) -> tuple[list[dict], object]:
        """A fresh attempt of a run of this budget, and the step-rate check that watches it."""
        budget = replace(run_benchmark.BUDGETS["smoke"], train_seconds=train_seconds)
        run = stages.Run("near", "play", 0, budget, ("x", tmp_path), tmp_path / "run", RunOptions(), {})
        attempt = {"start": start, "log": str(tmp_path / "train.log"), "resumed_from": 0, "steps": steps}
        attempts = [{**attempt, "end": None}]
        return attempts, run._step_rate_check(attempts, log_freq)

    attempts, check = watch(450.0)
    save(500), log_until(500)
    assert check() is None and attempts[0]["step_rate_checks"] == [
        {"at_step": 500, "skipped": "T = 1 warm-up until step 600"}
    ]
    save(800), log_until(800)
    corrected = check()
    record = attempts[0]["step_rate_checks"][-1]
    assert record["s_per_step"] == pytest.approx(0.5, abs=0.02)
    assert record["startup_s"] == pytest.approx(10, abs=2)
    # 10 + 120 + 100 s so far, 200 steps left at 0.5 s: 330 s, under the 450 s budget: the run gets more steps
    assert record["projected_s"] == pytest.approx(330, abs=10)
    left = 450 - 240 - 10  # 200 s left
    assert corrected == record["corrected_steps"] == pytest.approx(800 + left / 0.5, abs=10)
    # a run 3 % short of a 340 s budget: a restart would cost its 10 s start-up again and leave fewer steps
    # (980) than it has (1000), so it goes on and ends early instead
    attempts, check = watch(340.0)
    assert check() is None
    (record,) = attempts[0]["step_rate_checks"]
    assert record["projected_s"] == pytest.approx(330, abs=10) and "corrected_steps" not in record
    assert record["restart_steps"] == pytest.approx(800 + (340 - 240 - 10) / 0.5, abs=10)
    # a run over a 250 s budget at step 800 with its 10 s start-up the only time left: it ends at that
    # checkpoint, where a resume would only pay the start-up again for at most a step
    attempts, check = watch(250.0)
    assert check() == 800
    (record,) = attempts[0]["step_rate_checks"]
    assert record["stopped_at"] == 800 and record["projected_s"] > 250 and "corrected_steps" not in record


def test_a_run_the_step_rate_check_ends_at_a_checkpoint_is_not_resumed(tmp_path, monkeypatch):
    """The watch's verdict "this checkpoint": the stage records that step as the run's, with one attempt."""
    budget = replace(run_benchmark.BUDGETS["smoke"], train_seconds=60.0)
    args = RunOptions()
    run = stages.Run("near", "play", 0, budget, ("x", tmp_path), tmp_path / "run", args, {})
    commands = []

    def fake_run(cmd, log, env=None, watch=None, poll_s=2.0):
        commands.append(cmd)
        log.write_text(LINE + "\n")
        ckpt = run.run_dir / "train" / "checkpoints" / "000040"
        (ckpt / "pretrained_model").mkdir(parents=True)
        (ckpt / "pretrained_model" / "train_config.json").write_text("{}")
        (ckpt.parent / "last").symlink_to(ckpt.name)
        return 40  # what the watch returns when the budget is spent at step 40

    monkeypatch.setattr(training, "run", fake_run)
    record = run.train(100)
    assert len(commands) == 1 and record["steps"] == 40 and record["resumed"] == 0
    assert json.loads((run.run_dir / "train.json").read_text())["steps"] == 40


@pytest.mark.parametrize(
    "flag",
    ["--eval_episodes=10", "--curve_episodes=0", "--train_seconds=900", "--refine_warmup_fraction=0.5"],
)
def test_a_budget_override_needs_a_tag(tmp_path, capsys, flag):
    with pytest.raises(SystemExit):
        run_benchmark.main(["--stages=report", flag, f"--report_dir={tmp_path}"])
    assert "needs a --tag" in capsys.readouterr().err


def test_the_quarter_hour_budget_trains_near_at_batch_32_with_t1_for_the_first_half(tmp_path, capsys):
    """cpu-15m's own recipe needs no flags and no tag; another warm-up fraction on it is a variant (a tag)."""
    budget = run_benchmark.BUDGETS["cpu-15m"]
    args = RunOptions(budget_name="cpu-15m", threads=1)
    cmd = stages.Run(
        "near", "play", 0, budget, ("local/x", tmp_path / "x"), tmp_path / "near", args, {}
    ).train_command(4000, tmp_path / "train", 10, 50)
    assert "--batch_size=32" in cmd and "--policy.train_refine_warmup_steps=2000" in cmd
    assert run_benchmark.BUDGETS["cpu-1h"].refine_warmup_fraction == 0.0  # the hour keeps T = 2 throughout
    run_benchmark.main(
        ["--budget=cpu-15m", "--stages=report", "--refine_warmup_fraction=0.5", f"--report_dir={tmp_path}"]
    )
    with pytest.raises(SystemExit):
        run_benchmark.main(
            ["--budget=cpu-15m", "--stages=report", "--refine_warmup_fraction=0", f"--report_dir={tmp_path}"]
        )
    assert "needs a --tag" in capsys.readouterr().err


def test_a_budget_without_a_curve_evaluates_only_its_final_checkpoint(tmp_path, monkeypatch):
    for step in (5, 10):
        (tmp_path / "run" / "train" / "checkpoints" / f"{step:06d}" / "pretrained_model").mkdir(parents=True)
    evaluated = []
    monkeypatch.setattr(
        stages,
        "evaluate",
        lambda ckpt, out, episodes, *a, **k: evaluated.append((ckpt.parent.name, episodes)) or {},
    )
    budget = replace(run_benchmark.BUDGETS["smoke"], eval_episodes=3, curve_episodes=0)
    args = RunOptions()
    stages.Run("near", "play", 0, budget, ("x", tmp_path), tmp_path / "run", args, {}).evaluate(10)
    assert evaluated == [("000010", 3)]


def test_the_options_take_the_budgets_threads_and_bf16_where_the_device_has_it(monkeypatch):
    """--threads=0 and --use_amp=auto are resolved once, when the options are built."""
    from benchmarks import options

    budget = run_benchmark.BUDGETS["cpu-1h"]
    flags = {
        "budget": "cpu-1h",
        "device": "cpu",
        "threads": 0,
        "use_amp": "auto",
        "tag": "",
        "train_args": None,
        "eval_batch_size": 1,
    }
    monkeypatch.setattr(options, "native_bf16", lambda: False)
    opts = RunOptions.from_args(argparse.Namespace(**flags), budget)
    assert opts == RunOptions(budget_name="cpu-1h", threads=budget.threads, use_amp=False)
    monkeypatch.setattr(options, "native_bf16", lambda: True)
    assert RunOptions.from_args(argparse.Namespace(**flags), budget).use_amp is True
    cuda = {**flags, "device": "cuda", "threads": 2, "train_args": ["--steps=5"]}
    opts = RunOptions.from_args(argparse.Namespace(**cuda), budget)
    assert opts.use_amp is True and opts.threads == 2 and opts.train_args == ("--steps=5",)
    assert RunOptions.from_args(argparse.Namespace(**{**cuda, "use_amp": "false"}), budget).use_amp is False


def test_unknown_stage_to_rerun_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        run_benchmark.main(["--stages=report", "--rerun=evalute", f"--report_dir={tmp_path}"])
    assert "unknown stage(s) ['evalute']" in capsys.readouterr().err


@pytest.mark.parametrize("steps", [7, 16513, 16516, 64285])
def test_a_run_saves_exactly_the_budgets_checkpoints_the_last_at_the_final_step(steps):
    """LeRobot saves at every multiple of save_freq and at the last step: with 4 checkpoints and 16513 steps a
    floor would save 16512 and 16513, evaluating a near-duplicate."""
    freq = training.save_frequency(steps, 4)
    saved = {s for s in range(1, steps + 1) if s % freq == 0 or s == steps}
    assert len(saved) == 4 and max(saved) == steps


# the stage of _tiny_run in a process of its own, with one torch thread as the stage's own runs get (an empty
# env let torch take every core: 30x slower beside a busy one)
_TRAIN_IN_A_CHILD = """
import json, sys
from pathlib import Path
sys.path.insert(0, "tests")
from benchmarks import common
from test_benchmark import _tiny_run
root, run_dir, steps = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3])
print(json.dumps(_tiny_run(root, run_dir, common.subprocess_env(1)).train(steps)))
"""


def _train_in_a_child(root, run_dir, steps, env):
    import subprocess
    import sys

    return subprocess.Popen(
        [sys.executable, "-c", _TRAIN_IN_A_CHILD, str(root), str(run_dir), str(steps)],
        cwd=common.ROOT,
        env=env,
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _kill_when(proc, ready, timeout=600):
    import os
    import signal
    import time

    # the deadline only catches a run that never gets there: generous, since the child shares the cores with
    # whatever else the machine runs (240 s was too short beside two benchmark runs)
    deadline = time.time() + timeout
    while not ready():
        assert proc.poll() is None, (
            f"the run ended before it could be interrupted:\n{proc.stdout.read()[-2000:]}"
        )
        assert time.time() < deadline, "the run never reached the point to interrupt it at"
        time.sleep(0.05)
    # the benchmark and its lerobot-train child, as a killed session would
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


TINY_RUN_FLAGS = ("--policy.horizon=4", "--policy.state_stride=2", "--policy.n_action_steps=2")


def _tiny_run(root, run_dir: Path, env: dict, checkpoints: int = 2, train_seconds: float = 0.0) -> stages.Run:
    args = RunOptions(budget_name="smoke", threads=1, train_args=TINY_RUN_FLAGS)
    budget = replace(run_benchmark.BUDGETS["smoke"], checkpoints=checkpoints, train_seconds=train_seconds)
    return stages.Run("near", "play", 0, budget, ("local/near_tiny", Path(root)), run_dir, args, env)


@pytest.mark.slow
def test_an_interrupted_training_stage_resumes_from_its_last_checkpoint(tmp_path, tiny_dataset):
    """Killed after its first checkpoint, the stage resumes with LeRobot's --resume=true and ends at the
    planned step count with a checkpoint that loads (killed before any: the next test's second run)."""
    from lerobot_near.policies.near.modeling_near import NEaRPolicy

    ds, _ = tiny_dataset
    env = common.subprocess_env(1)
    steps = 200
    run_dir = tmp_path / "run"
    last = run_dir / "train" / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    proc = _train_in_a_child(ds.root, run_dir, steps, env)
    _kill_when(proc, last.exists)  # 100 steps before the run's end: far more than the 50 ms poll
    first_saved = max(common.checkpoints(run_dir / "train"))
    assert first_saved < steps and not (run_dir / "train.json").exists()

    record = _tiny_run(ds.root, run_dir, env).train(steps)
    assert record["resumed"] == 1 and record["attempts"][1]["resumed_from"] == first_saved
    assert sorted(common.checkpoints(run_dir / "train")) == [first_saved, steps]
    assert record["log"][-1]["step"] == steps and record["wall_s"] > 0
    policy = NEaRPolicy.from_pretrained(run_dir / "train" / "checkpoints" / "last" / "pretrained_model")
    # the resumed run carried on the first one's EMA, to the last step
    assert int(policy.ema_updates) == steps


def _lerobot_line(t0: float, at: float, step: int) -> str:
    stamp = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t0 + at))
    rest = "smpl:1 ep:1 epch:0.1 loss:1.0 grdn:1.0 lr:1e-3 updt_s:0.1 data_s:0.0"
    return f"INFO {stamp} ot_train.py:641 step:{step} {rest}"


def _checkpointed(train_dir: Path, step: int, warmup: int = 0) -> None:
    """A checkpoint folder as lerobot-train leaves one, ``last`` pointing at it."""
    folder = train_dir / "checkpoints" / f"{step:06d}"
    (folder / "training_state").mkdir(parents=True, exist_ok=True)
    (folder / "pretrained_model").mkdir(exist_ok=True)
    (folder / "pretrained_model" / "config.json").write_text(
        json.dumps({"train_refine_warmup_steps": warmup})
    )
    last = train_dir / "checkpoints" / "last"
    if last.is_symlink():
        last.unlink()
    last.symlink_to(folder.name)


def _step_rate_watch(tmp_path, steps: int, budget_s: float, startup_s: float, now: float, spent: float = 0.0):
    """The step-rate check of an attempt of ``steps`` steps under a ``budget_s`` budget, on a log whose lines
    come every 10 steps at 1 s/step after ``startup_s`` seconds, with a checkpoint at step 30 and the clock at
    ``now`` seconds after the attempt's start."""
    t0 = time.time() // 10 * 10
    run_dir = tmp_path / f"run_{steps}_{budget_s}_{startup_s}_{now}_{spent}"
    log = run_dir / "train.log"
    run_dir.mkdir()
    log.write_text("\n".join(_lerobot_line(t0, startup_s + s, s) for s in (10, 20, 30)) + "\n")
    _checkpointed(run_dir / "train", 30)
    run = _tiny_run("unused", run_dir, {}, train_seconds=budget_s)
    earlier = (
        [{"start": t0 - 1000, "end": t0 - 1000 + spent, "resumed_from": 0, "steps": steps}] if spent else []
    )
    attempts = [*earlier, {"start": t0, "log": str(log), "resumed_from": 0, "steps": steps, "end": None}]
    return run._step_rate_check(attempts, log_freq=10, clock=lambda: t0 + now), attempts


def test_the_step_rate_check_corrects_a_run_that_would_overrun_its_budget(tmp_path):
    """1 s/step from the log, 200 steps planned against a 60 s budget: at the checkpoint (step 30, 31 s in)
    it asks for the steps the 29 s left hold, and the stage resumes from there with them."""
    check, attempts = _step_rate_watch(tmp_path, steps=200, budget_s=60.0, startup_s=0.0, now=31.0)
    assert check() == 30 + 29
    record = attempts[-1]["step_rate_checks"][-1]
    assert record["s_per_step"] == pytest.approx(1.0) and record["projected_s"] == pytest.approx(200.0)
    assert record["corrected_steps"] == 59 and record["startup_s"] == pytest.approx(0.0)
    assert check() is None  # that checkpoint is done: the next check waits for a new one


def test_the_step_rate_check_leaves_a_run_within_tolerance_and_ends_one_with_no_time_left(tmp_path):
    check, attempts = _step_rate_watch(tmp_path, steps=60, budget_s=60.0, startup_s=0.0, now=31.0)
    assert check() is None and "corrected_steps" not in attempts[-1]["step_rate_checks"][-1]  # 60 s: on time
    # over budget, and 0.5 s left when a step takes 1 s: the run ends at this checkpoint, unannealed
    check, attempts = _step_rate_watch(tmp_path, steps=200, budget_s=60.0, startup_s=0.0, now=59.5)
    assert check() == 30 and attempts[-1]["step_rate_checks"][-1]["stopped_at"] == 30
    # an earlier attempt spent 20 of the 60 s: at 31 s into this one only 9 s are left
    check, _ = _step_rate_watch(tmp_path, steps=200, budget_s=60.0, startup_s=0.0, now=31.0, spent=20.0)
    assert check() == 30 + 9


def test_the_step_rate_check_lets_a_run_short_by_less_than_a_restart_go_on(tmp_path):
    """A 10 s start-up, 48 steps planned: 58 s projected against 60 (3 % short). A resume would pay the
    start-up again and end on time with fewer steps (39) than the run already has: it goes on."""
    check, attempts = _step_rate_watch(tmp_path, steps=48, budget_s=60.0, startup_s=10.0, now=41.0)
    assert check() is None
    record = attempts[-1]["step_rate_checks"][-1]
    assert record["startup_s"] == pytest.approx(10.0) and record["restart_steps"] == 39
    # the same run planned for 40 steps is 15 % short: it resumes with the steps its time holds
    check, _ = _step_rate_watch(tmp_path, steps=40, budget_s=60.0, startup_s=10.0, now=31.0)
    assert check() == 30 + 19


def test_the_step_rate_check_waits_out_the_refinement_warm_up(tmp_path):
    check, attempts = _step_rate_watch(tmp_path, steps=200, budget_s=60.0, startup_s=0.0, now=31.0)
    _checkpointed(Path(attempts[-1]["log"]).parent / "train", 30, warmup=50)
    assert check() is None
    assert attempts[-1]["step_rate_checks"][-1] == {"at_step": 30, "skipped": "T = 1 warm-up until step 50"}


@pytest.mark.slow
def test_a_corrected_step_count_resumes_the_run_and_its_schedule_still_ends_at_the_last_step(
    tmp_path, tiny_dataset, monkeypatch
):
    """When the step-rate watch (tested above on its own) asks for another step count at a checkpoint, the
    stage stops lerobot-train, resumes it from that checkpoint with the new count, and the learning rate
    still anneals to its end at the last step; when it answers with the checkpoint itself, the run ends
    there. The watch is scripted here, so nothing hangs on this machine's speed. The second run starts where
    a run killed before its first checkpoint left its folder: it starts over in a clean one."""
    from lerobot_near.policies.near.modeling_near import NEaRPolicy

    ds, _ = tiny_dataset
    env = common.subprocess_env(1)
    stale = tmp_path / "stopped"
    (stale / "train" / "checkpoints").mkdir(parents=True)
    (stale / "train" / "stray.txt").write_text("half a run")
    attempt = {"start": time.time(), "log": str(stale / "train.log"), "resumed_from": 0, "steps": 400}
    (stale / "train_attempts.json").write_text(json.dumps([{**attempt, "end": None}]))
    # checkpoints every 100 steps of 400; the watch looks every 50 ms: it stops the run long before the next
    for name, answer in (("corrected", 110), ("stopped", 100)):
        run = _tiny_run(ds.root, tmp_path / name, env, checkpoints=4, train_seconds=3600.0)
        run.watch_poll_s = 0.05

        def scripted(attempts, log_freq, run=run, answer=answer):
            def check():  # once LeRobot has saved checkpoint 100 whole (its `last` link is set after)
                last = run.run_dir / "train" / "checkpoints" / "last"
                return answer if len(attempts) == 1 and last.resolve().name == "000100" else None

            return check

        monkeypatch.setattr(run, "_step_rate_check", scripted)
        record = run.train(400)
        state = json.loads(
            (run.last_checkpoint.parent / "training_state" / "scheduler_state.json").read_text()
        )
        policy = NEaRPolicy.from_pretrained(run.last_checkpoint)
        assert record["steps"] == state["last_epoch"] == int(policy.ema_updates) == answer
        assert max(common.checkpoints(run.run_dir / "train")) == answer
        if name == "corrected":
            assert record["resumed"] == 1 and record["attempts"][1]["resumed_from"] == 100
            assert record["attempts"][1]["steps"] == 110
            assert state["_last_lr"][0] == pytest.approx(policy.config.scheduler_decay_lr, rel=1e-3)
        else:  # the stale attempt and the stray file are gone: one attempt, from scratch
            assert record["resumed"] == 0 and len(record["attempts"]) == 1
            assert not (stale / "train" / "stray.txt").exists()


def test_the_inference_sweep_evaluates_on_the_env_a_checkpoint_was_trained_for(tmp_path):
    from benchmarks.sweep_inference import trained_env_task

    (tmp_path / "train_config.json").write_text(
        json.dumps({"env": {"type": "ogbench", "task": "scene-play-v0"}})
    )
    assert trained_env_task(tmp_path) == "scene-play-v0"
    (
        tmp_path / "train_config.json"
    ).unlink()  # a checkpoint saved outside lerobot-train: cube-single, as before
    assert trained_env_task(tmp_path) == "cube-single-v0"


def test_the_benchmarks_commands_keep_torch_and_its_compiler_to_the_budgets_threads(monkeypatch):
    """One core per run: torch's threads and inductor's compile workers; malloc's settings stay the user's."""
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "1")
    env = common.subprocess_env(1)
    assert env["OMP_NUM_THREADS"] == env["TORCHINDUCTOR_COMPILE_THREADS"] == "1"
    assert env["MALLOC_TRIM_THRESHOLD_"] == "1" and env["MALLOC_MMAP_THRESHOLD_"] == str(64 * 2**20)


@pytest.mark.slow
def test_counting_a_steps_flops_leaves_its_compiled_gradient_compiled():
    """The FLOP count runs the step eager under its dispatch mode; the steps after it still run the compiled
    graphs (they ran ~350 eager ops instead once the gradient had been compiled inside the mode)."""
    import torch
    from torch.profiler import ProfilerActivity, profile

    from benchmarks import speed

    policy = speed.build_policy(
        {"energy_grad": "compiled", "dim_model": 16, "n_layers": 1, "n_heads": 2}, "cpu"
    )
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-3)

    def compiled_graph_calls() -> int:
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            speed.training_step(policy, opt, 4, "cpu", False)
        return sum(e.count for e in prof.key_averages() if "CompiledFxGraph" in e.key)

    speed.training_step(policy, opt, 4, "cpu", False)
    before = compiled_graph_calls()
    assert before > 0 and speed.count_training_flops(policy, 4, "cpu", False) > 0
    assert compiled_graph_calls() == before


def test_the_flop_count_matches_a_hand_count_first_and_second_order():
    """The fraction-of-peak figures rest on this count. An MLP x (B, I) -> W1 (I, H) -> relu -> W2 (H, O):
    forward 2BIH + 2BHO, backward twice that (weights' and inputs' gradients; x needs none, so 2BIH less).
    Then NEaR's shape of step, a gradient of an energy E = |x W|^2 / 2 taken with create_graph and trained
    through: the inner grad x W W^T is 2 matmuls (forward, inner backward), and the outer backward 4 more: to
    W along both of its uses (W^T itself; x W through G W, then x^T), and to x, a leaf that asks for its
    gradient as NEaR's refined states do: 6 x 2BIO."""
    import torch

    from benchmarks import flops

    b, i, h, o = 8, 16, 32, 4
    w1, w2 = torch.randn(i, h, requires_grad=True), torch.randn(h, o, requires_grad=True)
    x = torch.randn(b, i)

    def mlp():
        (torch.relu(x @ w1) @ w2).sum().backward()

    assert flops.count_flops(mlp) == 2 * b * i * h + 2 * b * h * o + (2 * b * h * o) * 2 + 2 * b * i * h

    w = torch.randn(i, o, requires_grad=True)

    def second_order():
        xs = x.clone().requires_grad_(True)
        energy = ((xs @ w) ** 2).sum() / 2
        (grad,) = torch.autograd.grad(energy, xs, create_graph=True)
        grad.sum().backward()

    assert flops.count_flops(second_order) == 6 * 2 * b * i * o


def test_a_learned_value_reads_as_the_steps_to_go_it_implies_and_is_scored_by_rank():
    import numpy as np

    from benchmarks.far_goal import distance_quality
    from benchmarks.learned_distance import value_steps

    gamma, d = 0.99, np.array([0.0, 1.0, 10.0, 100.0, 300.0])
    v = -(1 - gamma**d) / (1 - gamma)  # V after d steps of -1 reward, discounted
    assert np.allclose(value_steps(v, gamma), d, atol=1e-6)
    assert value_steps(np.array([-1 / (1 - gamma) - 1e-3]), gamma)[0] == np.inf  # below the floor
    steps = np.arange(1, 51)
    assert distance_quality(steps**2.0, steps, 50)["spearman"] == pytest.approx(1.0)  # any monotone cost
    shuffled = distance_quality(np.where(steps % 5 == 0, np.inf, -steps), steps, 50)
    assert shuffled["spearman"] == pytest.approx(-1.0) and shuffled["no_path"] == pytest.approx(0.2)
