"""GCBCPolicy: maximum likelihood of the dataset action under pi(a | s, g), g a relabelled future state.

See ``configuration_gcbc`` for the reference (OGBench ``impls/agents/gcbc.py``) and the differences.
"""

from __future__ import annotations

from typing import Any

from lerobot.policies import PreTrainedPolicy
from lerobot.utils.constants import OBS_STATE
from torch import Tensor

from lerobot_near.core.checkpoints import StrictWeightsLoading
from lerobot_near.core.host_logs import host_logs
from lerobot_near.core.rank_random import with_rank_draws
from lerobot_near.policies.baselines_common.networks import GaussianActor, gaussian_log_prob
from lerobot_near.policies.baselines_common.policy_common import GoalConditionedActorMixin
from lerobot_near.policies.gcbc.configuration_gcbc import GCBCConfig


class GCBCPolicy(StrictWeightsLoading, GoalConditionedActorMixin, PreTrainedPolicy):
    config_class = GCBCConfig
    name = "gcbc"

    def __init__(
        self, config: GCBCConfig, dataset_meta: Any = None, dataset_stats: dict | None = None, **kwargs
    ):
        super().__init__(config)
        config.validate_features()
        self.config = config
        sd = config.state_dim
        self.actor = GaussianActor(
            sd, sd, config.action_dim, config.actor_hidden_dims, const_std=config.const_std
        )
        self._init_training_goals(dataset_meta, dataset_stats)

    def get_optim_params(self):
        return self.parameters()

    @with_rank_draws  # each DDP rank draws its own memory frames and relabelled goals
    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict[str, float]]:
        self._check_reduction(reduction)
        goals = self._goals_on(batch[OBS_STATE].device)
        index, state, action = self._training_frames(batch, goals)
        goal = goals.goal_states(goals.relabeler.sample(index, self.config.actor_goal_mix))
        per_sample, logs = self._loss_terms(state, goal, action)
        loss = per_sample.mean() if reduction == "mean" else per_sample
        return loss, host_logs(logs)

    def _loss_terms(
        self, state: Tensor, actor_goal: Tensor, action: Tensor
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """OGBench's GCBC actor loss on an already relabelled batch, per sample: -log pi(a | s, g)."""
        mean, std = self.actor(state, actor_goal)
        log_prob = gaussian_log_prob(mean, std, action)
        return -log_prob, self._actor_logs(mean, std, action, log_prob)
