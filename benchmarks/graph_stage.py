"""The ``near_graph`` stage of a NEaR run on a suite dataset: the far-goal layer (lerobot_near/policies/
near_graph) built on the run's last checkpoint with ``configs/near_graph_<env>_<type>.json`` (the layer's
settings measured for that dataset, benchmarks/reports/cpu-1h/far_goal.md) and evaluated like the run itself,
so its row lands in the report from the same result file. A dataset without such a config has no stage.

    <run>/graph/           the near_graph checkpoint (lerobot-near-graph)
    <run>/graph.json       its build summary: nodes, edges, build seconds
    <run>/graph_eval/      lerobot-eval on it, the budget's episodes per task
"""

from __future__ import annotations

import json
from pathlib import Path

from benchmarks.common import BIN, ROOT, run
from benchmarks.datasets import config_name

CONFIGS = ROOT / "configs"  # near_graph_<env>_<type>.json: lerobot-near-graph's settings for a dataset


class GraphRun:
    """Mixin for ``stages.Run`` (its method, dataset, budget, data, run_dir, env, last_checkpoint and
    evaluate_checkpoint)."""

    @property
    def graph_config(self) -> Path | None:
        path = CONFIGS / f"{config_name('near_graph', self.dataset)}.json"
        return path if self.method == "near" and path.is_file() else None

    def graph_outputs(self) -> list[Path]:
        d = self.run_dir
        return [d / "graph.json", d / "graph", d / "graph_eval"]

    def near_graph(self) -> dict | None:
        """Build (cached in graph.json) and evaluate the layer; None where the dataset has no graph config."""
        if self.graph_config is None:
            return None
        summary_path, folder = self.run_dir / "graph.json", self.run_dir / "graph"
        if not summary_path.exists():
            repo_id, root = self.data
            log = self.run_dir / "graph.log"
            cmd = [
                str(BIN / "lerobot-near-graph"),
                f"--config_path={self.graph_config}",
                f"--policy_path={self.last_checkpoint}",
                f"--dataset_root={root}",
                f"--dataset_repo_id={repo_id}",
                f"--output_dir={folder}",
                "--overwrite=true",
            ]
            run(cmd, log, self.env)
            # the command's last line of output is its summary (JSON)
            summary = json.loads([line for line in log.read_text().splitlines() if line.startswith("{")][-1])
            summary_path.write_text(json.dumps(summary))
        final = self.evaluate_checkpoint(folder, self.run_dir / "graph_eval", self.budget.eval_episodes)
        return {
            "final": {"episodes_per_task": self.budget.eval_episodes, **final},
            "graph": json.loads(summary_path.read_text()),
            "settings": json.loads(self.graph_config.read_text()),
        }
