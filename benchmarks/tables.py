"""The report's tables as Markdown: the cells (success over seeds, samples, minutes, the core's rate), the
rows of the main and held-out tables, OGBench's suite table and the published references.
``benchmarks/report.py`` gathers the result files into the groups these render."""

from __future__ import annotations

import numpy as np

from benchmarks.datasets import SUITE, SUITE_REFERENCES

# Published success (%) on cube-single, OGBench protocol (8 seeds): the NEaR paper's and OGBench's
# (arXiv:2410.20092).
REFERENCES = {
    "GCBC (OGBench)": {"play": "6 ± 2", "noisy": "8 ± 3"},
    "GCIVL (OGBench)": {"play": "53 ± 4", "noisy": "71 ± 9"},
    "GCIQL (OGBench)": {"play": "68 ± 6", "noisy": "99 ± 1"},
    "NEaR (paper)": {"play": "93 ± 2", "noisy": "98 ± 1"},
}
# Flags that change how fast a step runs, not what it computes (energy_grad: the same gradient, tested against
# autograd to 1e-10 in float64), so runs that differ only in them are seeds of one recipe.
SPEED_ONLY_FLAGS = ("--policy.energy_grad=",)


def core_rate(runs: list[dict]) -> str:
    """The range of the runs' core matmul rates at calibration (GFLOP/s, the run's dtype; "–" where not
    measured): hosts of one CPU model name and flags can differ severalfold in it, so a row's steps are read
    beside it."""
    rates = [
        r["calibration"]["core_matmul_gflops"]
        for r in runs
        if (r.get("calibration") or {}).get("core_matmul_gflops")
    ]
    if not rates:
        return "–"
    low, high = min(rates), max(rates)
    return f"{low:.0f}" if round(low) == round(high) else f"{low:.0f}-{high:.0f}"


def mean_std(values: list[float]) -> str:
    if not values:
        return "–"
    if len(values) == 1:
        return f"{values[0]:.0f}"
    std = float(np.std(values, ddof=1))  # the sample std: two seeds 98.0 and 98.8 are 98 ± 0.6, not ± 0
    return f"{np.mean(values):.0f} ± {std:.1f}" if std < 1 else f"{np.mean(values):.0f} ± {std:.0f}"


def big_number(n: float) -> str:
    """Samples as LeRobot prints them: 768K, 12.3M."""
    for scale, suffix in ((1e9, "B"), (1e6, "M"), (1e3, "K")):
        if n >= scale:
            return f"{n / scale:.3g}{suffix}"
    return f"{n:.0f}"


def mean_r2(values: list[float | None]) -> str:
    values = [v for v in values if v is not None]
    return f"{np.mean(values):.2f}" if values else "–"


def row_label(method: str, goal_dims: tuple[int, ...] | None, implementation: str | None = None) -> str:
    """NEaR rows name their goal dims, the variant that matters most on OGBench goals; rows run by another
    implementation (OGBench's JAX code, benchmarks/parity/ogbench_reference_run.py) name it."""
    if implementation:
        return f"{method} ({implementation})"
    if not method.startswith("near"):
        return f"{method} (this repo)"
    if goal_dims is None:
        return f"{method} (this repo goal: all dims)"
    return f"{method} (this repo goal dims {list(goal_dims)})"


def training_minutes(result: dict) -> float | None:
    """Training wall-clock from LeRobot's log timestamps, extrapolated over the steps before the first line
    (without a log, e.g. OGBench's own runs, or for a resumed run, the recorded training time)."""
    log = result.get("train_log") or []
    if result.get("resumed") or len(log) < 2 or log[-1]["step"] == log[0]["step"]:
        # resumed: the attempts' sum
        return result["train_wall_s"] / 60 if result.get("train_wall_s") else None
    per_step = (log[-1]["time"] - log[0]["time"]) / (log[-1]["step"] - log[0]["step"])
    return per_step * result["steps"] / 60


def results_row(label: str, dataset: str, runs: list[dict]) -> str:
    """A row of the main table: one recipe's seeds on one dataset."""
    tasks = [mean_std([r["final"]["per_task"][str(t)] for r in runs]) for t in range(1, 6)]
    overall = mean_std([r["final"]["overall"] for r in runs])
    sps = [r["speed"].get("s_per_step") for r in runs if r["speed"]]
    share = [
        r["speed"]["data_loading_share"] for r in runs if r["speed"].get("data_loading_share") is not None
    ]
    share_text = f"{100 * np.mean(share):.1f} %" if share else "–"
    speed = f"{np.mean(sps):.2f} | {share_text}" if sps else "– | –"
    steps = sorted({r["steps"] for r in runs})
    steps_text = str(steps[0]) if len(steps) == 1 else f"{steps[0]}-{steps[-1]}"
    minutes = [m for m in map(training_minutes, runs) if m]
    minutes_text = f"{np.mean(minutes):.0f}" if minutes else "–"
    revisions = ", ".join(sorted({r.get("revision", "?")[:8] for r in runs}))
    samples = big_number(float(np.mean([r["steps"] * r["batch_size"] for r in runs])))
    cells = [label, dataset, f"{steps_text} × {runs[0]['batch_size']}", samples, minutes_text, str(len(runs))]
    cells += [*tasks, f"**{overall}**", speed, core_rate(runs), revisions]
    return "| " + " | ".join(cells) + " |"


def held_out_table(rows: list[tuple[str, str, list[dict]]]) -> list[str]:
    """The held-out table, one row per (label, dataset, runs) whose runs all measured it: the inverse model at
    j = 1 and j = its stride, the planner's first free token per dim group, the coarse plan's waypoint."""
    if not rows:
        return []
    j_max = max(int(j) for j in rows[0][2][0]["held_out"]["inverse_dynamics_r2_mean"])
    groups = ("effector_xyz", "gripper", "cube_xyz", "objects", "all_varying_dims")
    lines = [
        "",
        "Held-out errors on the val split, R² (1 = perfect), mean over seeds: the inverse model's action for "
        "a target j env steps ahead, the planner's first free token (one stride ahead, planned from noise) "
        "and, with coarse-to-fine planning, the coarse plan's waypoint on the objects.",
        "",
        f"| method | dataset | inverse model j = 1 | inverse model j = {j_max} | plan: effector xyz "
        "| plan: gripper | plan: cube xyz | plan: objects | plan: all varying dims | waypoint: objects |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, dataset, runs in rows:
        h = [r["held_out"] for r in runs]
        idm = [f"{np.mean([x['inverse_dynamics_r2_mean'][str(j)] for x in h]):.2f}" for j in (1, j_max)]
        plan = [mean_r2([x["plan_next_token_r2"].get(k) for x in h]) for k in groups]
        plan.append(mean_r2([x.get("plan_waypoint_r2", {}).get("objects") for x in h]))
        lines.append(f"| {label} | {dataset} | " + " | ".join(idm + plan) + " |")
    return lines


def references_table() -> list[str]:
    return [
        "",
        "Published references on cube-single (OGBench protocol: 1M steps × batch 1024 for the baselines, "
        "50 episodes × 5 tasks, 8 seeds):",
        "",
        "| method | play | noisy |",
        "|---|---|---|",
        *(f"| {name} | {v['play']} | {v['noisy']} |" for name, v in REFERENCES.items()),
    ]


def recipe(result: dict) -> tuple:
    """What a run trained: its method, the flags that change the training (not the speed-only ones) and its
    wall-clock; the ``--tag`` is only a name, and one recipe run on several machines is one row of seeds."""
    flags = sorted(a for a in result.get("train_args") or [] if not a.startswith(SPEED_ONLY_FLAGS))
    if fraction := result.get("refine_warmup_fraction"):
        flags = sorted([*flags, f"--refine_warmup_fraction={fraction}"])
    seconds = (result.get("calibration") or {}).get("train_seconds")
    return result["method"], tuple(flags), seconds


def machine_label(result: dict) -> str:
    """'Xeon AMX', 'EPYC avx512_bf16', 'EPYC avx2': the CPU family and the best matmul path its flags give."""
    machine = result.get("machine") or {}
    model, flags = machine.get("cpu_model", ""), set(machine.get("cpu_flags", []))
    family = next((f for f in ("Xeon", "EPYC") if f in model), model.split(" ")[0] or "unknown CPU")
    paths = (("amx_bf16", "AMX"), ("avx512_bf16", "avx512_bf16"), ("avx512f", "avx512"), ("avx2", "avx2"))
    best = next((name for flag, name in paths if flag in flags), "")
    return f"{family} {best}".strip()


def architecture(result: dict) -> tuple | None:
    """The model size and learning rate a run's config gave (None where the run did not record them): the
    dataset configs changed them over time, so runs of the same flags are seeds of one recipe only if these
    agree."""
    recorded = result.get("policy_recipe")
    return None if recorded is None else (recorded.get("n_layers"), recorded.get("optimizer_lr"))


def suite_recipe(result: dict) -> tuple:
    """A NEaR row of the suite table: the run's recipe at its recorded model size and lr."""
    return (*recipe(result), architecture(result))


def suite_table(by: dict, train_seconds: float | None = None) -> list[str]:
    """NEaR (one row per recipe: the shipped config and each variant, at each model size and learning rate
    its runs recorded, its seeds pooled across tags and machines) and GCIQL (the shipped config) on the suite
    datasets, beside OGBench's GCIQL and the strongest published number. Each cell names its seeds' machines
    and the episodes per task each was evaluated on."""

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
        return f"**{mean_std([r['final']['overall'] for r in runs])}** ({'; '.join(about)})"

    def label(key: tuple, tags: set[str]) -> str:
        _, flags, seconds, arch = key
        text = ", ".join(f"`{f}`" for f in flags) if flags else "shipped config"
        if seconds and seconds != train_seconds:
            text += f", {seconds / 60:.0f} min"
        text += ", size and lr not recorded" if arch is None else f", {arch[0]} layers, lr {arch[1]:g}"
        return text + f" (tags: {', '.join(repr(t) if t else 'none' for t in sorted(tags))})"

    def order(key: tuple) -> tuple:  # the shipped config first, the longer wall-clock, then the smaller model
        _, flags, seconds, arch = key
        return flags != (), flags, -(seconds or 0), arch is None, arch or ()

    rows = []
    for name in SUITE:
        found = [r for key, rs in by.items() if key[1] == name for r in rs if not r.get("implementation")]
        if not found:
            continue
        gciql = cell([r for r in found if recipe(r) in {("gciql", (), None), ("gciql", (), train_seconds)}])
        recipes: dict[tuple, list[dict]] = {}
        for r in found:
            if r["method"] == "near":
                recipes.setdefault(suite_recipe(r), []).append(r)
        layers = [r for r in found if r["method"] == "near_graph"]  # the near_graph rows of the same runs
        ref = SUITE_REFERENCES[name]
        for key, runs in sorted(recipes.items(), key=lambda kv: order(kv[0])):
            tags = {r.get("tag", "") for r in runs}
            best = f"{ref['best']} ({ref['best_method']})"
            layer = cell([r for r in layers if suite_recipe(r)[1:] == key[1:]])
            rows.append(
                f"| {name} | {label(key, tags)} | {cell(runs)} | {layer} | {gciql} | {ref['gciql_ogbench']} "
                f"| {best} |"
            )
    if not rows:
        return []
    return [
        "",
        "OGBench's suite (5 tasks × the final checkpoint's episodes; OGBench's rows: 1M steps × 1024 on a "
        "GPU, 8 seeds; OGBench's paper, arXiv:2410.20092, Table 2). A recipe's seeds are pooled across "
        "machines (each seed's success and CPU in brackets: one hour holds as many steps as the machine "
        "fits, so read them beside the runs' step counts):",
        "",
        "| dataset | NEaR recipe | NEaR (this repo) | NEaR + far-goal graph (near_graph) | GCIQL (this repo) "
        "| GCIQL (OGBench) | strongest known |",
        "|---|---|---|---|---|---|---|",
        *rows,
    ]
