"""The benchmark's report: one committed result file per run under benchmarks/reports/<budget>/runs/, and the
tables (results.md, results.json) and figures rebuilt from all of them, so runs from several sessions and
checkouts add up into one table."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from benchmarks.budgets import Budget
from benchmarks.datasets import SUITE, SUITE_REFERENCES, dataset_order
from lerobot_near.core.atomic import write_text_atomic

METHODS = ("near", "gcbc", "gciql")
# Published success (%) on cube-single, OGBench protocol (8 seeds): the NEaR paper's and OGBench's (arXiv:2410.20092).
REFERENCES = {
    "GCBC (OGBench)": {"play": "6 ± 2", "noisy": "8 ± 3"},
    "GCIVL (OGBench)": {"play": "53 ± 4", "noisy": "71 ± 9"},
    "GCIQL (OGBench)": {"play": "68 ± 6", "noisy": "99 ± 1"},
    "NEaR (paper)": {"play": "93 ± 2", "noisy": "98 ± 1"},
}


def run_name(method: str, dataset: str, seed: int, tag: str = "") -> str:
    return f"{method}{tag}_{dataset}_seed{seed}"


def _core_rate(runs: list[dict]) -> str:
    """The range of the runs' core matmul rates at calibration (GFLOP/s, the run's dtype; "–" where not measured):
    hosts of one CPU model name and flags can differ severalfold in it, so a row's steps are read beside it."""
    rates = [r["calibration"]["core_matmul_gflops"] for r in runs
             if (r.get("calibration") or {}).get("core_matmul_gflops")]  # fmt: skip
    if not rates:
        return "–"
    low, high = min(rates), max(rates)
    return f"{low:.0f}" if round(low) == round(high) else f"{low:.0f}-{high:.0f}"


def _mean_std(values: list[float]) -> str:
    if not values:
        return "–"
    if len(values) == 1:
        return f"{values[0]:.0f}"
    std = float(np.std(values, ddof=1))  # the sample std: two seeds 98.0 and 98.8 are 98 ± 0.6, not ± 0
    return f"{np.mean(values):.0f} ± {std:.1f}" if std < 1 else f"{np.mean(values):.0f} ± {std:.0f}"


def _big(n: float) -> str:
    """Samples as LeRobot prints them: 768K, 12.3M."""
    for scale, suffix in ((1e9, "B"), (1e6, "M"), (1e3, "K")):
        if n >= scale:
            return f"{n / scale:.3g}{suffix}"
    return f"{n:.0f}"


def _row_label(method: str, goal_dims: tuple[int, ...] | None, implementation: str | None = None) -> str:
    """NEaR rows name their goal dims, the variant that matters most on OGBench goals; rows run by another
    implementation (OGBench's JAX code, benchmarks/parity/ogbench_reference_run.py) name it."""
    if implementation:
        return f"{method} ({implementation})"
    if not method.startswith("near"):
        return f"{method} (this repo)"
    return f"{method} (this repo goal: all dims)" if goal_dims is None else f"{method} (this repo goal dims {list(goal_dims)})"


def publish_result(result: dict, report_dir: Path) -> Path:
    """A finished run's small result file, committed under benchmarks/reports/<budget>/runs/: the report is
    rebuilt from all of them, so runs made in different sessions (and checkouts) add up into one table."""
    path = report_dir / "runs" / f"{run_name(result['method'], result['dataset'], result['seed'], result.get('tag', ''))}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(result, indent=1))
    return path


def training_minutes(result: dict) -> float | None:
    """Training wall-clock from LeRobot's log timestamps, extrapolated over the steps before the first line
    (without a log, e.g. OGBench's own runs, or for a resumed run, the recorded training time)."""
    log = result.get("train_log") or []
    if result.get("resumed") or len(log) < 2 or log[-1]["step"] == log[0]["step"]:  # resumed: the attempts' sum
        return result["train_wall_s"] / 60 if result.get("train_wall_s") else None
    per_step = (log[-1]["time"] - log[0]["time"]) / (log[-1]["step"] - log[0]["step"])
    return per_step * result["steps"] / 60


def _mean_r2(values: list[float | None]) -> str:
    values = [v for v in values if v is not None]
    return f"{np.mean(values):.2f}" if values else "–"


# Flags that change how fast a step runs, not what it computes (energy_grad: the same gradient, tested against
# autograd to 1e-10 in float64), so runs that differ only in them are seeds of one recipe.
SPEED_ONLY_FLAGS = ("--policy.energy_grad=",)


def recipe(result: dict) -> tuple:
    """What a run trained: its method, the flags that change the training (not the speed-only ones) and its
    wall-clock; the ``--tag`` is only a name, and one recipe run on several machines is one row of seeds."""
    flags = sorted(a for a in result.get("train_args") or [] if not a.startswith(SPEED_ONLY_FLAGS))
    if fraction := result.get("refine_warmup_fraction"):
        flags = sorted([*flags, f"--refine_warmup_fraction={fraction}"])
    seconds = (result.get("calibration") or {}).get("train_seconds")
    return result["method"], tuple(flags), seconds


def machine_label(result: dict) -> str:
    """'Xeon AMX', 'EPYC avx512_bf16', 'EPYC avx2': the CPU family and the best matmul path its flags allow."""
    machine = result.get("machine") or {}
    model, flags = machine.get("cpu_model", ""), set(machine.get("cpu_flags", []))
    family = next((f for f in ("Xeon", "EPYC") if f in model), model.split(" ")[0] or "unknown CPU")
    best = next((name for flag, name in (("amx_bf16", "AMX"), ("avx512_bf16", "avx512_bf16"), ("avx512f", "avx512"),
                                         ("avx2", "avx2")) if flag in flags), "")  # fmt: skip
    return f"{family} {best}".strip()


def suite_table(by: dict, train_seconds: float | None = None) -> list[str]:
    """NEaR (one row per recipe: the shipped config and each variant, its seeds pooled across tags and machines)
    and GCIQL (the shipped config) on the suite datasets, beside OGBench's GCIQL and the strongest published
    number. Each cell names its seeds' machines and how many episodes per task each was evaluated on."""

    def cell(runs: list[dict]) -> str:
        if not runs:
            return "–"
        runs = sorted(runs, key=lambda r: r["seed"])
        minutes = [m for m in map(training_minutes, runs) if m]
        seeds = ", ".join(f"{r['final']['overall']:.0f} {machine_label(r)}" for r in runs)
        episodes = sorted({r["final"].get("episodes_per_task") for r in runs} - {None})
        about = [f"{len(runs)} seed{'s' if len(runs) > 1 else ''}: {seeds}"]
        about += [f"{np.mean(minutes):.0f} min"] if minutes else []
        about += [f"{'/'.join(map(str, episodes))} episodes per task"] if episodes else []
        return f"**{_mean_std([r['final']['overall'] for r in runs])}** ({'; '.join(about)})"

    def label(key: tuple, tags: set[str]) -> str:
        _, flags, seconds = key
        text = ", ".join(f"`{f}`" for f in flags) if flags else "shipped config"
        if seconds and seconds != train_seconds:
            text += f", {seconds / 60:.0f} min"
        return text + f" (tags: {', '.join(repr(t) if t else 'none' for t in sorted(tags))})"

    rows = []
    for name in SUITE:
        found = [r for key, rs in by.items() if key[1] == name for r in rs if not r.get("implementation")]
        if not found:
            continue
        gciql = cell([r for r in found if recipe(r) in {("gciql", (), None), ("gciql", (), train_seconds)}])
        recipes: dict[tuple, list[dict]] = {}
        for r in found:
            if r["method"] == "near":
                recipes.setdefault(recipe(r), []).append(r)
        ref = SUITE_REFERENCES[name]
        for key, runs in sorted(recipes.items(), key=lambda kv: (kv[0][1] != (), kv[0][1], -(kv[0][2] or 0))):
            tags = {r.get("tag", "") for r in runs}
            rows.append(f"| {name} | {label(key, tags)} | {cell(runs)} | {gciql} | {ref['gciql_ogbench']} | "
                        f"{ref['best']} ({ref['best_method']}) |")  # fmt: skip
    if not rows:
        return []
    return [
        "", "OGBench's suite (5 tasks × the final checkpoint's episodes; OGBench's rows: 1M steps × 1024 on a GPU, "
        "8 seeds; OGBench's paper, arXiv:2410.20092, Table 2). A recipe's seeds are pooled across machines (each "
        "seed's success and CPU in brackets: one hour holds as many steps as the machine fits, so read them beside "
        "the runs' step counts):", "",
        "| dataset | NEaR recipe | NEaR (this repo) | GCIQL (this repo) | GCIQL (OGBench) | strongest known |",
        "|---|---|---|---|---|---|",
        *rows,
    ]  # fmt: skip


def trained_config(result: dict) -> tuple | None:
    """The policy fields and the loader batch a run trained with (None for results from before they were
    recorded): runs of one name whose configs differ are not seeds of one recipe."""
    if "policy_recipe" not in result:
        return None
    return (*sorted(result["policy_recipe"].items()), ("batch_size", result.get("loader_batch_size")))


def _config_label(config: tuple | None) -> str:
    return "config not recorded" if config is None else ", ".join(f"{k}={v}" for k, v in config)


def write_report(report_dir: Path, budget_name: str, budget: Budget) -> None:
    results = [json.loads(p.read_text()) for p in sorted(report_dir.glob("runs/*.json"))]
    by = {}
    for r in results:
        if r["final"]:
            dims = tuple(r["goal_dims"]) if r.get("goal_dims") else None
            by.setdefault((r["method"] + r.get("tag", ""), r["dataset"], dims, trained_config(r)), []).append(r)
    # a name trained with several configs on one dataset gets one row per config, each labelled with its config
    configs_of = {}
    for method, dataset, dims, config in by:
        configs_of.setdefault((method, dataset, dims), set()).add(config)

    def label(method: str, dataset: str, dims, config, implementation=None) -> str:
        text = _row_label(method, dims, implementation)
        return text + f" [{_config_label(config)}]" if len(configs_of[(method, dataset, dims)]) > 1 else text
    lines = [
        f"# OGBench benchmark (cube-single and the suite), budget `{budget_name}`",
        "",
        f"Data: {budget.train_episodes} train episodes per dataset collected with OGBench's oracles (official: 1000). "
        f"Evaluation: {budget.eval_episodes} episodes per task × 5 tasks (OGBench: 50), "
        f"seeds: the `seeds` column (budget default {len(budget.seeds)}; OGBench: 8). Success in %, mean ± std over seeds. "
        "Core GFLOP/s: a 1024² matmul on the run's threads and dtype just before its calibration, whatever ran beside "
        "it (– where not measured): hosts of one CPU name and flags can differ severalfold in it.",
        "",
        "| method | dataset | steps × batch | samples | train min | seeds | task 1 | task 2 | task 3 | task 4 | task 5 | overall | s/step | data share | core GFLOP/s | revision |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    summary = {}
    def order(item):
        (method, dataset, dims, config), runs = item
        return dataset_order(dataset), dataset, METHODS.index(runs[0]["method"]), method, str(dims), str(config)

    for (method, dataset, dims, config), runs in sorted(by.items(), key=order):
        tasks = [_mean_std([r["final"]["per_task"][str(t)] for r in runs]) for t in range(1, 6)]
        overall = [r["final"]["overall"] for r in runs]
        sps = [r["speed"].get("s_per_step") for r in runs if r["speed"]]
        share = [r["speed"]["data_loading_share"] for r in runs if r["speed"].get("data_loading_share") is not None]
        speed = f"{np.mean(sps):.2f} | " + (f"{100 * np.mean(share):.1f} %" if share else "–") if sps else "– | –"
        steps = sorted({r["steps"] for r in runs})
        steps_text = str(steps[0]) if len(steps) == 1 else f"{steps[0]}-{steps[-1]}"
        minutes = [m for m in map(training_minutes, runs) if m]
        revisions = ", ".join(sorted({r.get("revision", "?")[:8] for r in runs}))
        samples = _big(float(np.mean([r["steps"] * r["batch_size"] for r in runs])))
        head = (f"| {label(method, dataset, dims, config, runs[0].get('implementation'))} | {dataset} | {steps_text} × {runs[0]['batch_size']} | {samples} | "
                f"{f'{np.mean(minutes):.0f}' if minutes else '–'} | {len(runs)} | ")  # fmt: skip
        lines.append(head + " | ".join(tasks) + f" | **{_mean_std(overall)}** | {speed} | {_core_rate(runs)} | {revisions} |")
        key = f"{method}/{dataset}"
        key = key if key not in summary else f"{key}/goal_dims={list(dims) if dims else 'all'}"
        key = key if key not in summary else f"{key}/{_config_label(config)}"
        summary[key] = {"overall_mean": float(np.mean(overall)), "overall_std": float(np.std(overall, ddof=1)) if len(overall) > 1 else 0.0, "n_seeds": len(runs)}
    held = [(key, runs) for key, runs in sorted(by.items(), key=lambda kv: (dataset_order(kv[0][1]), str(kv[0][2])))
            if all(r.get("held_out") for r in runs)]  # fmt: skip
    if held:
        j_max = max(int(j) for j in held[0][1][0]["held_out"]["inverse_dynamics_r2_mean"])
        lines += [
            "", "Held-out errors on the val split, R² (1 = perfect), mean over seeds: the inverse model's action for a "
            "target j env steps ahead, the planner's first free token (one stride ahead, planned from noise) and, with "
            "coarse-to-fine planning, the coarse plan's waypoint on the objects.", "",
            f"| method | dataset | inverse model j = 1 | inverse model j = {j_max} | plan: effector xyz | plan: gripper | plan: cube xyz | plan: objects | plan: all varying dims | waypoint: objects |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]  # fmt: skip
        for (method, dataset, dims, config), runs in held:
            h = [r["held_out"] for r in runs]
            idm = [f"{np.mean([x['inverse_dynamics_r2_mean'][str(j)] for x in h]):.2f}" for j in (1, j_max)]
            plan = [_mean_r2([x["plan_next_token_r2"].get(k) for x in h]) for k in ("effector_xyz", "gripper", "cube_xyz", "objects", "all_varying_dims")]
            plan.append(_mean_r2([x.get("plan_waypoint_r2", {}).get("objects") for x in h]))
            lines.append(f"| {label(method, dataset, dims, config)} | {dataset} | " + " | ".join(idm + plan) + " |")
    lines += suite_table(by, budget.train_seconds)
    lines += ["", "Published references on cube-single (OGBench protocol: 1M steps × batch 1024 for the baselines, 50 episodes × 5 tasks, 8 seeds):", "",
              "| method | play | noisy |", "|---|---|---|"]  # fmt: skip
    lines += [f"| {name} | {v['play']} | {v['noisy']} |" for name, v in REFERENCES.items()]
    figures = make_figures(report_dir, results)
    if figures:
        lines += ["", "Figures: " + ", ".join(f"`{f.relative_to(report_dir)}`" for f in figures)]
    write_text_atomic(report_dir / "results.md", "\n".join(lines) + "\n")
    write_text_atomic(report_dir / "results.json", json.dumps({"budget": budget_name, "config": asdict(budget), "summary": summary}, indent=1))
    print("\n".join(lines))


def make_figures(out: Path, results: list[dict]) -> list[Path]:
    import matplotlib

    from lerobot_near.tools.diagnostics import plot_success_length_cdf

    matplotlib.use("Agg")
    figures = []
    diag = [json.loads(Path(r["diagnose"]).read_text()) for r in results if r.get("diagnose") and Path(r["diagnose"]).exists()]
    if diag:
        for d in diag:
            d["label"] = f"NEaR trained on {d['label']}"
        path = out / "fig3_success_length_cdf.png"
        plot_success_length_cdf(diag, path)
        figures.append(path)
    shipped = [r for r in results if r["curve"] and not r.get("tag")]
    variants = [r for r in results if r["curve"] and r.get("tag")]
    for name, runs in (("learning_curve.png", shipped), ("learning_curve_variants.png", variants)):
        if runs:
            figures.append(plot_learning_curves(runs, out / name))
    return figures


def plot_learning_curves(runs: list[dict], path: Path) -> Path:
    """Success against frames seen and against training wall-clock, and the training loss: the methods' own
    configs in one figure (the comparison), recipe variants (``--tag``) in another."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    for r in runs:
        label = f"{r['method']}{r.get('tag', '')} {r['dataset']} s{r['seed']}"
        style = "-o" if r["dataset"] == "play" else "--s"
        steps = [c["step"] for c in r["curve"]]
        axes[0].plot([s * r["batch_size"] for s in steps], [c["overall"] for c in r["curve"]], style, label=label)
        if r["train_log"]:
            log_steps, log_times = zip(*[(p["step"], p["time"]) for p in r["train_log"]], strict=True)
            wall = (np.interp(steps, log_steps, log_times) - log_times[0]) / 60
            axes[1].plot(wall, [c["overall"] for c in r["curve"]], style, label=label)
            key = "near_loss" if r["method"] == "near" else "loss"
            axes[2].plot([p["step"] for p in r["train_log"]], [p.get(key, p["loss"]) for p in r["train_log"]], label=f"{label} ({key})")
    axes[0].set(xlabel="frames seen (steps × frames per step)", ylabel="success (%)", title="success vs samples", xscale="log")
    axes[1].set(xlabel="training wall-clock (min)", ylabel="success (%)", title="success vs time")
    axes[2].set(xlabel="training step", ylabel="training loss", title="loss (NEaR: L_NEaR)", yscale="log")
    for ax in axes:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
