"""What GCBCPolicy and GCIQLPolicy share: the training-goal plumbing and acting with the Gaussian actor.

A mixin rather than a base policy: LeRobot requires every ``PreTrainedPolicy`` subclass to name its own
``config_class`` and ``name``.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor

from lerobot_near.core.constants import OBS_GOAL
from lerobot_near.core.host_logs import host_logs
from lerobot_near.core.precision import bf16_if_autocast
from lerobot_near.policies.baselines_common.goal_relabeling import TrainingGoals


class GoalConditionedActorMixin:
    """Needs ``self.config`` (a GoalConditionedBaselineConfig), ``self.actor`` (a GaussianActor) and
    ``self._loss_terms`` (the losses per sample and their log as 0-dim tensors)."""

    def _init_training_goals(self, dataset_meta: Any, dataset_stats: dict | None) -> None:
        # Training only (LeRobot passes dataset_meta to make_policy in lerobot-train, not in lerobot-eval).
        # A plain attribute, not a buffer: the states stay out of the checkpoint and out of DDP broadcasts.
        self._training_goals: TrainingGoals | None = None
        if dataset_meta is not None:
            self._training_goals = TrainingGoals.from_dataset(
                dataset_meta,
                dataset_stats,
                self.config.normalization_mapping,
                self.config.state_std_floor,
                self.config.discount,
                with_actions=self.config.batch_multiplier > 1,
            )

    def _goals_on(self, device: torch.device) -> TrainingGoals:
        if self._training_goals is None:
            raise RuntimeError(
                f"{self.name}.forward relabels goals from the training dataset, but this policy was built "
                "without one: create it with lerobot.policies.factory.make_policy(cfg, ds_meta=dataset.meta)."
            )
        self._training_goals = self._training_goals.to(device)
        return self._training_goals

    @staticmethod
    def _batch_index(batch: dict[str, Tensor]) -> Tensor:
        if "index" not in batch:
            raise ValueError("Training batches need LeRobot's absolute frame 'index' to relabel goals.")
        return batch["index"].reshape(-1).long()

    def _check_reduction(self, reduction: str) -> None:
        if reduction != "mean" and self.config.batch_multiplier > 1:
            raise ValueError(
                f"{self.name}: per-sample losses (reduction='{reduction}', e.g. for lerobot-train's "
                f"--sample_weighting) line up with the loader's batch only with --policy.batch_multiplier=1 "
                f"(it is {self.config.batch_multiplier})."
            )

    def _training_frames(
        self, batch: dict[str, Tensor], goals: TrainingGoals
    ) -> tuple[Tensor, Tensor, Tensor]:
        """(index, state, action) of this step's training frames: the loader's batch, followed by
        ``(batch_multiplier - 1) x`` as many frames drawn from memory (see ``batch_multiplier``)."""
        index, state, action = self._batch_index(batch), batch[OBS_STATE], batch[ACTION]
        extra = (self.config.batch_multiplier - 1) * len(index)
        if extra == 0:
            return index, state, action
        more_index, more_state, more_action = goals.draw_frames(extra)
        return (
            torch.cat([index, more_index]),
            torch.cat([state, more_state.to(state.dtype)]),
            torch.cat([action, more_action.to(action.dtype)]),
        )

    def reset(self) -> None:
        """Nothing to reset: the actor is Markovian and acts at every step."""

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        return self.select_action(batch)[:, None]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """Mean action of pi(. | s, g) (OGBench's eval temperature 0), clipped to [-1, 1]: (B, A)."""
        if OBS_GOAL not in batch:
            raise ValueError(
                f"{self.name} is goal-conditioned and needs '{OBS_GOAL}' next to '{OBS_STATE}' in its input "
                f"(got {sorted(batch)}); evaluate it on a goal-conditioned env such as --env.type=ogbench."
            )
        with bf16_if_autocast(batch[OBS_STATE].device.type):
            mean, _ = self.actor(batch[OBS_STATE], batch[OBS_GOAL])
        # under bf16 autocast (--policy.use_amp) the actor returns bf16, which LeRobot's rollout cannot
        # .numpy()
        return mean.clamp(-1.0, 1.0).to(batch[OBS_STATE].dtype)

    def loss_terms(self, *terms: Tensor) -> tuple[Tensor, dict[str, float]]:
        """The policy's losses per sample on an already relabelled batch (its ``_loss_terms``), with their log
        as floats."""
        per_sample, logs = self._loss_terms(*terms)
        return per_sample, host_logs(logs)

    @staticmethod
    def _actor_logs(mean: Tensor, std: Tensor, action: Tensor, log_prob: Tensor) -> dict[str, Tensor]:
        return {"bc_log_prob": log_prob.mean(), "mse": (mean - action).pow(2).mean(), "std": std.mean()}
