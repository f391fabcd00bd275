"""Loading a checkpoint's weights strictly: a folder whose model.safetensors does not match its config.json
fails with the file and the keys named, instead of LeRobot's default (warnings, then a policy that acts on
its random initialisation and still exits 0)."""

from __future__ import annotations

import shutil
from pathlib import Path

from safetensors import SafetensorError
from safetensors.torch import load_model

from lerobot_near.core.errors import CheckpointError


class StrictWeightsLoading:
    """Mixin for a ``PreTrainedPolicy``: overrides the hook ``from_pretrained`` loads weights through."""

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        from lerobot.utils.device_utils import resolve_safetensors_device

        try:
            missing, unexpected = load_model(
                model, model_file, strict=False, device=resolve_safetensors_device(map_location)
            )
        except SafetensorError as e:
            raise CheckpointError(
                f"{model_file} cannot be read ({e}): the file is damaged or incomplete; save or download the "
                "checkpoint again."
            ) from e
        except RuntimeError as e:  # load_state_dict: a tensor of another shape
            raise CheckpointError(
                f"{model_file} does not fit the {cls.name} policy its config.json describes: {e}"
            ) from e
        if missing or unexpected:
            raise CheckpointError(
                f"{model_file} does not hold the weights of the {cls.name} policy its config.json describes "
                f"(missing keys: {_some(missing)}; unexpected keys: {_some(unexpected)}): the folder mixes "
                "files of different checkpoints; use a folder saved by save_pretrained or lerobot-train as a "
                "whole."
            )
        return model


def _some(keys, n: int = 6) -> str:
    keys = sorted(keys)
    return (
        "none" if not keys else ", ".join(keys[:n]) + (f" and {len(keys) - n} more" if len(keys) > n else "")
    )


def load_policy(policy_cls, path_or_repo_id: str, **kwargs):
    """``policy_cls.from_pretrained`` for the plugin's own commands (``None``: the class the checkpoint's
    config.json names): a folder or hub repo id that cannot be found is one CheckpointError that says which
    and what to pass (not huggingface_hub's traceback)."""
    from huggingface_hub.errors import HFValidationError, LocalEntryNotFoundError, OfflineModeIsEnabled
    from huggingface_hub.utils import HfHubHTTPError

    try:
        if policy_cls is None:
            from lerobot.configs.policies import PreTrainedConfig
            from lerobot.policies.factory import get_policy_class

            policy_cls = get_policy_class(PreTrainedConfig.from_pretrained(path_or_repo_id).type)
        return policy_cls.from_pretrained(path_or_repo_id, **kwargs)
    except (
        HFValidationError,
        LocalEntryNotFoundError,
        OfflineModeIsEnabled,
        HfHubHTTPError,
        FileNotFoundError,
    ) as e:
        if Path(path_or_repo_id).is_dir():
            hint = f"the folder has no readable config.json / model.safetensors ({type(e).__name__}: {e})"
        else:
            hint = (
                "it is no local folder, and no hub repo id that can be resolved "
                f"({type(e).__name__}; offline, a repo id loads only from the local hub cache)"
            )
        name = getattr(policy_cls, "name", "policy")
        raise CheckpointError(
            f"cannot load a {name} checkpoint from {path_or_repo_id!r}: {hint}. Pass the checkpoint's "
            "pretrained_model folder (…/checkpoints/last/pretrained_model) or a hub repo id."
        ) from e


TRAIN_CONFIG = "train_config.json"


def save_beside_processors(policy, src: Path, dest: Path) -> None:
    """``policy.save_pretrained(dest)`` plus what ``src`` (the checkpoint it came from) holds beside the
    weights: the processors (pipeline json and normalizer stats) and the train config, so ``dest`` loads as a
    whole."""
    policy.save_pretrained(dest)
    for f in Path(src).iterdir():
        if f.name.startswith("policy_") or f.name == TRAIN_CONFIG:
            shutil.copy(f, dest / f.name)
