"""The benchmark's report: one committed result file per run under benchmarks/reports/<budget>/runs/, and the
tables (results.md, results.json) and figures rebuilt from all of them, so runs from several sessions and
checkouts add up into one table. This module gathers the results into rows; ``benchmarks/tables.py`` renders
them."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from benchmarks.budgets import Budget
from benchmarks.datasets import dataset_order
from benchmarks.tables import held_out_table, references_table, results_row, row_label, suite_table
from lerobot_near.core.atomic import write_text_atomic
from lerobot_near.tools.release import layer_result

METHODS = ("near", "gcbc", "gciql")
ROW_ORDER = (METHODS[0], "near_graph", *METHODS[1:])  # near_graph: a NEaR run's far-goal stage, its own row


def run_name(method: str, dataset: str, seed: int, tag: str = "") -> str:
    return f"{method}{tag}_{dataset}_seed{seed}"


def publish_result(result: dict, report_dir: Path) -> Path:
    """A finished run's small result file, committed under benchmarks/reports/<budget>/runs/: the report is
    rebuilt from all of them, so runs made in different sessions (and checkouts) add up into one table."""
    name = run_name(result["method"], result["dataset"], result["seed"], result.get("tag", ""))
    path = report_dir / "runs" / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(result, indent=1))
    return path


def trained_config(result: dict) -> tuple | None:
    """The policy fields and the loader batch a run trained with (None for results from before they were
    recorded): runs of one name whose configs differ are not seeds of one recipe."""
    if "policy_recipe" not in result:
        return None
    return (*sorted(result["policy_recipe"].items()), ("batch_size", result.get("loader_batch_size")))


def _config_label(config: tuple | None) -> str:
    return "config not recorded" if config is None else ", ".join(f"{k}={v}" for k, v in config)


def graph_result(result: dict) -> dict:
    """A NEaR run's near_graph stage as a result of its own: the run, with the layer's final evaluation."""
    # its held-out errors are NEaR's own (the layer adds no model): they stay in NEaR's row only
    return {**layer_result(result), "curve": [], "held_out": None}


def group_results(results: list[dict]) -> dict[tuple, list[dict]]:
    """The finished runs by row: (method and tag, dataset, goal dims, trained config) -> the row's seeds. A
    NEaR run with a near_graph stage gives a near_graph row too."""
    by = {}
    for r in results + [graph_result(r) for r in results if r.get("near_graph")]:
        if r["final"]:
            dims = tuple(r["goal_dims"]) if r.get("goal_dims") else None
            by.setdefault((r["method"] + r.get("tag", ""), r["dataset"], dims, trained_config(r)), []).append(
                r
            )
    return by


def write_report(report_dir: Path, budget_name: str, budget: Budget) -> None:
    results = [json.loads(p.read_text()) for p in sorted(report_dir.glob("runs/*.json"))]
    by = group_results(results)
    # a name trained with several configs on one dataset gets a row per config, labelled with it
    configs_of = {}
    for method, dataset, dims, config in by:
        configs_of.setdefault((method, dataset, dims), set()).add(config)

    def label(method: str, dataset: str, dims, config, implementation=None) -> str:
        text = row_label(method, dims, implementation)
        return text + f" [{_config_label(config)}]" if len(configs_of[(method, dataset, dims)]) > 1 else text

    def order(item):
        (method, dataset, dims, config), runs = item
        return (
            dataset_order(dataset),
            dataset,
            ROW_ORDER.index(runs[0]["method"]),
            method,
            str(dims),
            str(config),
        )

    lines = [
        f"# OGBench benchmark (cube-single and the suite), budget `{budget_name}`",
        "",
        f"Data: {budget.train_episodes} train episodes per dataset collected with OGBench's oracles "
        f"(official: 1000). Evaluation: {budget.eval_episodes} episodes per task × 5 tasks (OGBench: 50), "
        f"seeds: the `seeds` column (budget default {len(budget.seeds)}; OGBench: 8). Success in %, mean ± "
        "std over seeds. Core GFLOP/s: a 1024² matmul on the run's threads and dtype just before its "
        "calibration, whatever ran beside it (– where not measured): hosts of one CPU name and flags can "
        "differ severalfold in it.",
        "",
        "| method | dataset | steps × batch | samples | train min | seeds | task 1 | task 2 | task 3 "
        "| task 4 | task 5 | overall | s/step | data share | core GFLOP/s | revision |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    summary = {}
    for (method, dataset, dims, config), runs in sorted(by.items(), key=order):
        lines.append(
            results_row(label(method, dataset, dims, config, runs[0].get("implementation")), dataset, runs)
        )
        overall = [r["final"]["overall"] for r in runs]
        key = f"{method}/{dataset}"
        key = key if key not in summary else f"{key}/goal_dims={list(dims) if dims else 'all'}"
        key = key if key not in summary else f"{key}/{_config_label(config)}"
        std = float(np.std(overall, ddof=1)) if len(overall) > 1 else 0.0
        summary[key] = {"overall_mean": float(np.mean(overall)), "overall_std": std, "n_seeds": len(runs)}
    held = sorted(by.items(), key=lambda kv: (dataset_order(kv[0][1]), str(kv[0][2])))
    lines += held_out_table(
        [(label(*key), key[1], runs) for key, runs in held if all(r.get("held_out") for r in runs)]
    )
    lines += suite_table(by, budget.train_seconds)
    lines += references_table()
    figures = make_figures(report_dir, results)
    if figures:
        lines += ["", "Figures: " + ", ".join(f"`{f.relative_to(report_dir)}`" for f in figures)]
    write_text_atomic(report_dir / "results.md", "\n".join(lines) + "\n")
    config = {"budget": budget_name, "config": asdict(budget), "summary": summary}
    write_text_atomic(report_dir / "results.json", json.dumps(config, indent=1))
    print("\n".join(lines))


def make_figures(out: Path, results: list[dict]) -> list[Path]:
    import matplotlib

    from lerobot_near.tools.diagnostics import plot_success_length_cdf

    matplotlib.use("Agg")
    figures = []
    diag = [
        json.loads(Path(r["diagnose"]).read_text())
        for r in results
        if r.get("diagnose") and Path(r["diagnose"]).exists()
    ]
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
        axes[0].plot(
            [s * r["batch_size"] for s in steps], [c["overall"] for c in r["curve"]], style, label=label
        )
        if r["train_log"]:
            log_steps, log_times = zip(*[(p["step"], p["time"]) for p in r["train_log"]], strict=True)
            wall = (np.interp(steps, log_steps, log_times) - log_times[0]) / 60
            axes[1].plot(wall, [c["overall"] for c in r["curve"]], style, label=label)
            key = "near_loss" if r["method"] == "near" else "loss"
            axes[2].plot(
                [p["step"] for p in r["train_log"]],
                [p.get(key, p["loss"]) for p in r["train_log"]],
                label=f"{label} ({key})",
            )
    axes[0].set(
        xlabel="frames seen (steps × frames per step)",
        ylabel="success (%)",
        title="success vs samples",
        xscale="log",
    )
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
