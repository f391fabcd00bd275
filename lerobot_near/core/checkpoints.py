"""Loading a checkpoint's weights strictly: a folder whose model.safetensors does not match its config.json
fails with the file and the keys named, instead of LeRobot's default (warnings, then a policy that acts on
its random initialisation and still exits 0)."""

from __future__ import annotations

import shutil
from pathlib import Path

import torch
from lerobot.utils.constants import OBS_STATE
from safetensors import SafetensorError
from safetensors.torch import load_model

from lerobot_near.core.errors import CheckpointError, ConfigError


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


def checkpoint_state_stats(policy_path: str, config) -> dict:
    """The checkpoint's own normalizer stats for the state (what planning normalizes with)."""
    from lerobot.policies.factory import make_pre_post_processors

    pre, _ = make_pre_post_processors(config, pretrained_path=policy_path)
    for step in pre.steps:
        stats = getattr(step, "stats", None) or {}
        if OBS_STATE in stats:
            return {
                OBS_STATE: {k: torch.as_tensor(v, dtype=torch.float32) for k, v in stats[OBS_STATE].items()}
            }
    raise CheckpointError(
        f"{policy_path} has no state normalizer stats in its preprocessor: is it a NEaR checkpoint?"
    )


def check_same_data(
    checkpoint_stats: dict,
    dataset_stats: dict,
    dataset_root: str,
    policy_path: str,
    flag: str = "--dataset_root",
    within_std: float | None = None,
) -> None:
    """The dataset must be the checkpoint's own: its state statistics match the checkpoint's normalizer (at
    least one of them must be there on both sides to tell). ``flag`` is the option that names the dataset.
    ``within_std``: a collection of the same data on another host (MuJoCo's floating point differs between
    CPUs, so the episodes do) also passes: its mean and std within that fraction of the checkpoint's std."""
    ours, theirs = checkpoint_stats[OBS_STATE], dataset_stats.get(OBS_STATE, {})
    keys = ("mean", "std") if within_std is not None else ("mean", "std", "min", "max")  # extremes vary more
    compared = [key for key in keys if key in ours and key in theirs]
    if not compared:
        raise ConfigError(
            f"cannot tell whether {dataset_root} is the dataset {policy_path} was trained on: its "
            f"meta/stats.json has no state statistics the checkpoint's normalizer has ({sorted(ours)}). Give "
            f"the training dataset's folder as {flag}, with the stats LeRobot wrote for it."
        )
    for key in compared:
        a, b = ours[key], torch.as_tensor(theirs[key], dtype=torch.float32)
        if a.shape == b.shape and within_std is not None and "std" in ours:
            same = bool(((a - b).abs() <= within_std * ours["std"] + 1e-4).all())
        else:
            same = a.shape == b.shape and torch.allclose(a, b, rtol=1e-3, atol=1e-4)
        if not same:
            raise ConfigError(
                f"{dataset_root} is not the dataset {policy_path} was trained on (its state {key} differs "
                f"from the checkpoint's normalizer): give the training dataset's folder as {flag}."
            )
