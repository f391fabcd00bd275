"""``lerobot-near-upgrade``: make a NEaR checkpoint saved by an earlier version load in this one, in place,
each file replaced in one rename, and rerunnable (a step already done is skipped).

- Checkpoints saved while NEaR still had its measured-worse variants list their fields (off) in
  ``config.json`` and in ``train_config.json``'s policy; LeRobot refuses fields a config does not have ("The
  fields ... are not valid for NEaRConfig"). This drops them; a checkpoint trained with one of those variants
  on is left as it is, and the error names the revision that runs it.
- Checkpoints saved while the inverse model read its target (``inverse_dynamics.net.*``) get the exactly
  equivalent weights of the model that reads the step to it (``inverse_dynamics.step_mlp.*``): the same
  actions, up to float rounding.
- near_graph checkpoints saved while the graph kept each node's grid cell (``graph_cells``) lose it: it is the
  cell of the node's own frame, which the loader derives (``GoalGraph.from_tensors``).

    lerobot-near-upgrade --policy_path=<run>/checkpoints/last/pretrained_model
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors.torch import load_file, save

from lerobot_near.core.atomic import write_bytes_atomic, write_text_atomic
from lerobot_near.core.cli import run_cli
from lerobot_near.core.errors import CheckpointError, ConfigError
from lerobot_near.policies.near.configuration_near import drop_retired_fields
from lerobot_near.policies.near.inverse_dynamics import from_target_input_layer
from lerobot_near.policies.near_graph.modeling_near_graph import NEaRGraphPolicy

# what the loaders refuse is what this converts
TARGET_INPUT_KEY, GRAPH_CELLS_KEY = NEaRGraphPolicy.upgradable_keys
STEP_INPUT_KEY = "inverse_dynamics.step_mlp."


@dataclass
class UpgradeConfig:
    # The checkpoint folder (config.json, model.safetensors, ...) to upgrade in place.
    policy_path: str | None = None

    def __post_init__(self):
        if self.policy_path is None:
            raise ConfigError("lerobot-near-upgrade needs --policy_path=<checkpoint folder>.")


def upgrade_checkpoint(folder: str | Path) -> list[str]:
    """Drop the retired fields from ``folder``'s config.json and train_config.json, convert a target-input
    inverse model and drop a graph's stored cells; what was changed (the fields dropped, then
    ``"inverse_dynamics"`` and ``"graph_cells"``)."""
    folder = Path(folder)
    config_path, train_path = folder / "config.json", folder / "train_config.json"
    if not config_path.is_file():
        raise CheckpointError(f"{folder} has no config.json: pass a checkpoint folder (…/pretrained_model).")
    config = json.loads(config_path.read_text())
    if config.get("type") not in ("near", "near_graph"):
        raise CheckpointError(
            f"{folder} is a {config.get('type')!r} checkpoint; lerobot-near-upgrade upgrades NEaR's."
        )
    new_config, dropped = drop_retired_fields(config)  # raises before anything is written
    train = json.loads(train_path.read_text()) if train_path.is_file() else None
    if train is not None and isinstance(train.get("policy"), dict):
        train["policy"], _ = drop_retired_fields(train["policy"])
    if dropped:
        write_text_atomic(config_path, json.dumps(new_config, indent=4))
        if train is not None:
            write_text_atomic(train_path, json.dumps(train, indent=4))
    return dropped + _upgrade_weights(folder / "model.safetensors")


def _upgrade_weights(weights_path: Path) -> list[str]:
    """Rewrite the live and EMA target-input inverse models as step-input ones and drop a graph's stored
    cells, in one replacement of the file; what was changed."""
    if not weights_path.is_file():
        raise CheckpointError(
            f"{weights_path.parent} has no model.safetensors: pass a whole checkpoint folder."
        )
    weights = load_file(weights_path)
    changed = [
        name
        for name, key in (("inverse_dynamics", TARGET_INPUT_KEY), ("graph_cells", GRAPH_CELLS_KEY))
        if any(key in k for k in weights)
    ]
    if not changed:
        return []
    converted = {}
    for key, value in weights.items():
        if GRAPH_CELLS_KEY in key:
            continue
        if TARGET_INPUT_KEY in key:
            key = key.replace(TARGET_INPUT_KEY, STEP_INPUT_KEY)
            if key.endswith(f"{STEP_INPUT_KEY}0.weight"):  # the input layer
                state_dim = (value.shape[1] - 1) // 2  # its input is (s, t, j / stride)
                value = from_target_input_layer(value.to(torch.float64), state_dim).to(value.dtype)
        converted[key] = value
    write_bytes_atomic(weights_path, save(converted, metadata={"format": "pt"}))
    return changed


def _upgrade_cli(cfg: UpgradeConfig) -> None:
    dropped = upgrade_checkpoint(cfg.policy_path)
    print(
        f"{cfg.policy_path}: upgraded {', '.join(dropped)}"
        if dropped
        else f"{cfg.policy_path}: nothing to upgrade"
    )


def main() -> None:
    run_cli(UpgradeConfig, _upgrade_cli)


if __name__ == "__main__":
    main()
