"""Pre/post-processing for every goal-conditioned policy here: validate inputs, normalize state, goal and
action, un-normalize actions.

The goal (``observation.goal``, the env's goal state) lives in state space, so it is normalized with the
*state* statistics by its own registered step: LeRobot's fine-tuning path rewrites the standard
``normalizer_processor`` features and would silently drop an extra key put there. The NaN/shape checks run
here, once per batch, and nowhere else on the acting path.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from lerobot.configs import FeatureType, NormalizationMode, PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    NormalizerProcessorStep,
    ObservationProcessorStep,
    ProcessorStepRegistry,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)
from lerobot.utils.constants import OBS_STATE

from lerobot_near.core.constants import OBS_GOAL


def feature_normalizer(
    stats: dict[str, dict[str, Any]] | None, key: str, mode: NormalizationMode, floor: float
):
    """The normalization of feature ``key`` as a function of a tensor, identical to what the preprocessor
    applies (``floor`` is the normalizers' eps: (x - mean) / (std + floor)).

    The policies need it for what they gather from their in-memory copy of the dataset (state_memory).
    """
    if mode is NormalizationMode.IDENTITY:
        return lambda x: x
    if not stats or key not in stats:
        raise ValueError(
            f"Normalizing '{key}' ({mode.value}) like the preprocessor needs the dataset's '{key}' stats: "
            "train on a LeRobotDataset whose meta has stats (lerobot-near-collect/-convert write them), or "
            "pass dataset_stats."
        )
    s = {k: torch.as_tensor(np.asarray(v), dtype=torch.float32) for k, v in stats[key].items()}
    if mode is NormalizationMode.MEAN_STD:
        on = _on_device(s["mean"], s["std"] + floor)

        def mean_std(x):
            mean, denom = on(x.device)
            return (x - mean) / denom

        return mean_std
    if mode is NormalizationMode.MIN_MAX:
        span = s["max"] - s["min"]
        on = _on_device(s["min"], torch.where(span == 0, torch.full_like(span, floor), span))

        def min_max(x):
            lo, span = on(x.device)
            return 2 * (x - lo) / span - 1

        return min_max
    raise ValueError(f"{key} normalization must be MEAN_STD, MIN_MAX or IDENTITY, not {mode}.")


def _on_device(*tensors: torch.Tensor):
    """device -> ``tensors`` on that device, each device's copy made once: the baselines normalize what they
    gather from memory at every training step, and a blocking copy to a GPU is a host sync."""

    @functools.cache
    def on(device: torch.device) -> tuple[torch.Tensor, ...]:
        return tuple(t.to(device) for t in tensors)

    return on


# Envs that know their state widths register a function width -> [env names] here (lerobot_near.envs does),
# so a width mismatch can name the env the input came from without core knowing any env.
STATE_WIDTH_HINTS: list = []


def _envs_named(width: int) -> str:
    """' (OGBench's cube-double-v0)' for a width that a registered env family has, else ''."""
    envs = []
    for hint in STATE_WIDTH_HINTS:
        try:
            envs += hint(width)
        except Exception:  # the message must not fail: it only adds a hint
            continue
    return f" (OGBench's {' or '.join(envs)})" if envs else ""


@ProcessorStepRegistry.register(name="goal_conditioned_input_validator")
@dataclass
class GoalConditionedInputValidatorStep(ObservationProcessorStep):
    """Fail early, with the fix in the message, on inputs the checkpoint cannot handle."""

    state_dim: int = 0

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        for key in (OBS_STATE, OBS_GOAL):
            value = observation.get(key)
            if value is None:
                if key == OBS_STATE:
                    raise ValueError(
                        f"The policy needs '{OBS_STATE}' in its input; got keys {sorted(observation)}."
                    )
                continue
            value = torch.as_tensor(value)
            if self.state_dim and value.shape[-1] != self.state_dim:
                raise ValueError(
                    f"'{key}' has {value.shape[-1]} dims{_envs_named(value.shape[-1])} but this checkpoint "
                    f"was trained on {self.state_dim}-dim states{_envs_named(self.state_dim)}: use a "
                    "checkpoint trained on this env/dataset, or retrain."
                )
            message = f"'{key}' contains NaN or inf values; check the env/dataset that produced it."
            if value.device.type != "cpu":
                # Already on an accelerator (the pipelines validate before their to-device step, so only an
                # input that came there on its own): checked on the device, without waiting for the answer.
                torch._assert_async(torch.isfinite(value).all(), message)
            elif not torch.isfinite(value).all():
                raise ValueError(message)
        return observation

    def get_config(self) -> dict[str, Any]:
        return {"state_dim": self.state_dim}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


@ProcessorStepRegistry.register(name="goal_normalizer")
@dataclass
class GoalNormalizerProcessorStep(NormalizerProcessorStep):
    """Normalizes ``observation.goal`` with the state statistics (saved under the goal key)."""


def goal_stats(stats: dict[str, dict[str, Any]] | None) -> dict[str, dict[str, Any]] | None:
    return {OBS_GOAL: stats[OBS_STATE]} if stats and OBS_STATE in stats else None


def make_goal_conditioned_pre_post_processors(config, dataset_stats: dict[str, dict[str, Any]] | None = None):
    """LeRobot's default pipeline plus the input checks and the goal normalization. ``config`` is any policy
    config with ``input_features``, ``normalization_mapping`` and ``state_std_floor`` (NEaR, GCBC, GCIQL).

    The std floor is the normalizers' eps (their saved config), so it survives fine-tuning, which swaps in
    the new dataset's raw statistics.
    """
    steps = make_default_policy_processor_steps(config, dataset_stats)
    steps.normalize.eps = config.state_std_floor
    state_feature = config.input_features.get(OBS_STATE, PolicyFeature(FeatureType.STATE, (0,)))
    validator = GoalConditionedInputValidatorStep(state_dim=state_feature.shape[0])
    goal_normalizer = GoalNormalizerProcessorStep(
        features={OBS_GOAL: state_feature},
        norm_map=config.normalization_mapping,
        stats=goal_stats(dataset_stats),
        eps=config.state_std_floor,
    )
    pre = [
        steps.rename_observations,
        steps.add_batch_dim,
        validator,
        steps.to_device,
        steps.normalize,
        goal_normalizer,
    ]
    post = [steps.unnormalize, steps.to_cpu]
    return make_policy_processor_pipelines(pre, post)
