"""``lerobot-near-upgrade``: make a NEaR checkpoint saved by an earlier version load in this one.

Checkpoints saved while NEaR still had its measured-worse variants list their fields (off) in ``config.json``
and in ``train_config.json``'s policy; LeRobot refuses fields a config does not have ("The fields ... are not
valid for NEaRConfig"). This drops them, in place, each file replaced in one rename; a checkpoint trained with
one of those variants on is left as it is, and the error names the revision that runs it.

    lerobot-near-upgrade --policy_path=<run>/checkpoints/last/pretrained_model
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from lerobot_near.core.atomic import write_text_atomic
from lerobot_near.core.cli import run_cli
from lerobot_near.core.errors import CheckpointError, ConfigError
from lerobot_near.policies.near.configuration_near import drop_retired_fields


@dataclass
class UpgradeConfig:
    # The checkpoint folder (config.json, model.safetensors, ...) to upgrade in place.
    policy_path: str | None = None

    def __post_init__(self):
        if self.policy_path is None:
            raise ConfigError("lerobot-near-upgrade needs --policy_path=<checkpoint folder>.")


def upgrade_checkpoint(folder: str | Path) -> list[str]:
    """Drop the retired fields from ``folder``'s config.json and train_config.json; the fields dropped."""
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
    return dropped


def _upgrade_cli(cfg: UpgradeConfig) -> None:
    dropped = upgrade_checkpoint(cfg.policy_path)
    print(
        f"{cfg.policy_path}: dropped {', '.join(dropped)}"
        if dropped
        else f"{cfg.policy_path}: nothing to upgrade"
    )


def main() -> None:
    run_cli(UpgradeConfig, _upgrade_cli)


if __name__ == "__main__":
    main()
