"""``lerobot-near-graph``: put the far-goal graph above a trained NEaR checkpoint, as a ``near_graph`` one.

The graph is read off the dataset the checkpoint was trained on, in the normalized units of the checkpoint's
own preprocessor; NEaR's weights are copied unchanged. The output folder loads with
``lerobot-eval --policy.path=<output_dir>`` (or a hub id once uploaded), with no dataset at hand.

    lerobot-near-graph --policy_path=<run>/checkpoints/last/pretrained_model \\
        --dataset_root=<data>/lerobot/puzzle-3x3-play-1000ep --output_dir=outputs/near_graph/puzzle-3x3-play
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, fields
from pathlib import Path

from lerobot_near.core.atomic import atomic_outputs
from lerobot_near.core.checkpoints import check_same_data, checkpoint_state_stats, save_beside_processors
from lerobot_near.core.cli import run_cli
from lerobot_near.core.errors import CheckpointError, ConfigError
from lerobot_near.policies.near_graph.configuration_near_graph import NEaRGraphConfig


@dataclass
class BuildGraphConfig:
    # The trained NEaR checkpoint folder (…/checkpoints/last/pretrained_model).
    policy_path: str | None = None
    # The LeRobotDataset it was trained on (a folder); its repo id (default: the folder's name, local/<name>).
    dataset_root: str | None = None
    dataset_repo_id: str | None = None
    # The near_graph checkpoint folder to write.
    output_dir: str | None = None
    # The layer's settings, NEaRGraphConfig's defaults unless given. The grid, fixed in the graph: the cell in
    # success radii, or each goal dim's cell in observation units (graph_cell_sizes). The reach and dwell that
    # choose a subgoal, which lerobot-eval --policy.<name> may change later.
    graph_cell_radii: float = NEaRGraphConfig.graph_cell_radii
    graph_cell_sizes: list[float] | None = None
    graph_reach_steps: float = NEaRGraphConfig.graph_reach_steps
    graph_min_dwell: float = NEaRGraphConfig.graph_min_dwell
    # Replace an existing output folder (only a near_graph checkpoint this tool wrote).
    overwrite: bool = False

    def __post_init__(self):
        missing = [
            f"--{k}" for k in ("policy_path", "dataset_root", "output_dir") if getattr(self, k) is None
        ]
        if missing:
            raise ConfigError(f"lerobot-near-graph needs {', '.join(missing)}.")


def is_graph_checkpoint(path: Path) -> bool:
    config = path / "config.json"
    return config.is_file() and json.loads(config.read_text()).get("type") == "near_graph"


def build_graph_checkpoint(cfg: BuildGraphConfig) -> dict:
    from lerobot.configs import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from safetensors.torch import load_model

    from lerobot_near.policies.near.configuration_near import NEaRConfig
    from lerobot_near.policies.near_graph.modeling_near_graph import NEaRGraphPolicy

    src, dest = Path(cfg.policy_path), Path(cfg.output_dir)
    if not (src / "config.json").is_file() or not (src / "model.safetensors").is_file():
        raise CheckpointError(
            f"{src} is no checkpoint folder (config.json and model.safetensors): pass the trained NEaR run's "
            "…/checkpoints/last/pretrained_model folder (download a hub checkpoint first)."
        )
    near_cfg = PreTrainedConfig.from_pretrained(cfg.policy_path)
    if type(near_cfg) is not NEaRConfig:
        raise CheckpointError(
            f"{cfg.policy_path} is a {near_cfg.type!r} checkpoint; lerobot-near-graph takes a 'near' one."
        )
    if near_cfg.goal_dims is None:
        raise CheckpointError(
            f"{cfg.policy_path} clamps every state dim at the goal, and near_graph's graph lies over the "
            "goal's object dims: train NEaR with --policy.goal_groups='[objects]' (every shipped config "
            "does), then build the graph on that checkpoint."
        )
    root = Path(cfg.dataset_root)
    if not (root / "meta" / "info.json").is_file():
        raise FileNotFoundError(
            f"{root} is not a LeRobotDataset folder (no meta/info.json): give --dataset_root."
        )
    meta = LeRobotDatasetMetadata(repo_id=cfg.dataset_repo_id or f"local/{root.name}", root=root)
    stats = checkpoint_state_stats(cfg.policy_path, near_cfg)
    check_same_data(stats, meta.stats, cfg.dataset_root, cfg.policy_path)
    values = {f.name: getattr(near_cfg, f.name) for f in fields(NEaRConfig) if f.init}
    graph_cfg = NEaRGraphConfig(
        **values,
        graph_cell_radii=cfg.graph_cell_radii,
        graph_cell_sizes=cfg.graph_cell_sizes,
        graph_reach_steps=cfg.graph_reach_steps,
        graph_min_dwell=cfg.graph_min_dwell,
    )
    graph_cfg.set_dataset_feature_metadata(meta.features)
    started = time.perf_counter()
    policy = NEaRGraphPolicy(graph_cfg, dataset_meta=meta, dataset_stats=stats)
    build_s = time.perf_counter() - started
    weights = src / "model.safetensors"
    missing, unexpected = load_model(policy, str(weights), strict=False)
    if unexpected or any(not k.startswith("graph_") for k in missing):
        raise CheckpointError(
            f"{weights} does not fit NEaR's config.json (missing {missing}, unexpected {unexpected})."
        )
    policy.memory = None
    with atomic_outputs([dest], cfg.overwrite, is_graph_checkpoint, "a near_graph checkpoint") as (tmp,):
        tmp.mkdir()
        save_beside_processors(policy, src, tmp)
    summary = {
        "output_dir": str(dest),
        "nodes": graph_cfg.graph_built.num_nodes,
        "edges": graph_cfg.graph_built.num_edges,
        "frames": int(meta.total_frames),
        "build_s": round(build_s, 2),
        "model_bytes": (dest / "model.safetensors").stat().st_size,
    }
    logging.info("near_graph checkpoint: %s", summary)
    return summary


def _build_cli(cfg: BuildGraphConfig) -> None:
    print(json.dumps(build_graph_checkpoint(cfg)))


def main() -> None:
    run_cli(BuildGraphConfig, _build_cli)


if __name__ == "__main__":
    main()
