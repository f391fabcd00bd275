"""GCIQLPolicy: IQL value / critic learning on relabelled goals, and a DDPG+BC (or AWR) actor.

See ``configuration_gciql`` for the reference (OGBench ``impls/agents/gciql.py``) and the differences.
"""

from __future__ import annotations

import copy
from typing import Any

import torch
from lerobot.policies import PreTrainedPolicy
from lerobot.utils.constants import OBS_STATE
from torch import Tensor
from torch.func import functional_call

from lerobot_near.core.checkpoints import StrictWeightsLoading
from lerobot_near.core.host_logs import host_logs
from lerobot_near.core.rank_random import with_rank_draws
from lerobot_near.policies.baselines_common.goal_relabeling import goal_reward_and_mask
from lerobot_near.policies.baselines_common.networks import GaussianActor, GCValue, gaussian_log_prob
from lerobot_near.policies.baselines_common.policy_common import GoalConditionedActorMixin
from lerobot_near.policies.gciql.configuration_gciql import GCIQLConfig

NUM_CRITICS = 2  # OGBench's ensemble size: the min of two critics curbs over-estimation
AWR_MAX_WEIGHT = 100.0  # OGBench clips exp(alpha * advantage) here


class GCIQLPolicy(StrictWeightsLoading, GoalConditionedActorMixin, PreTrainedPolicy):
    config_class = GCIQLConfig
    name = "gciql"

    def __init__(
        self, config: GCIQLConfig, dataset_meta: Any = None, dataset_stats: dict | None = None, **kwargs
    ):
        super().__init__(config)
        config.validate_features()
        self.config = config
        sd, ad = config.state_dim, config.action_dim
        self.value = GCValue(2 * sd, config.value_hidden_dims, config.layer_norm)
        self.critic = GCValue(2 * sd + ad, config.value_hidden_dims, config.layer_norm, ensemble=NUM_CRITICS)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor = GaussianActor(sd, sd, ad, config.actor_hidden_dims, const_std=config.const_std)
        self._init_training_goals(dataset_meta, dataset_stats)

    def get_optim_params(self):
        # The target critics follow by Polyak averaging (update()), never by gradient.
        return [p for p in self.parameters() if p.requires_grad]

    @torch.no_grad()
    def update(self) -> None:
        """Polyak step of the target critics; lerobot-train calls it after every optimizer step."""
        target = list(self.target_critic.parameters())
        torch._foreach_lerp_(target, list(self.critic.parameters()), self.config.tau)

    def _critic_without_grad_to_params(self, *inputs: Tensor) -> Tensor:
        """Q_1,2 with the critic's parameters held fixed; gradients still flow to the inputs (the actions)."""
        params = {name: p.detach() for name, p in self.critic.named_parameters()}
        return functional_call(self.critic, params, inputs)

    @with_rank_draws  # each DDP rank draws its own memory frames and relabelled goals
    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict[str, float]]:
        cfg = self.config
        self._check_reduction(reduction)
        goals = self._goals_on(batch[OBS_STATE].device)
        index, state, action = self._training_frames(batch, goals)
        value_goal_index = goals.relabeler.sample(index, cfg.value_goal_mix)
        value_goal = goals.goal_states(value_goal_index)
        actor_goal = goals.goal_states(goals.relabeler.sample(index, cfg.actor_goal_mix))
        next_state = goals.goal_states(goals.relabeler.next_index(index))
        reward, mask, success = goal_reward_and_mask(index, value_goal_index, cfg.gc_negative)
        per_sample, logs = self._loss_terms(state, action, next_state, value_goal, actor_goal, reward, mask)
        logs["goal_success"] = success.mean()
        loss = per_sample.mean() if reduction == "mean" else per_sample
        return loss, host_logs(logs)

    def _loss_terms(
        self,
        state: Tensor,
        action: Tensor,
        next_state: Tensor,
        value_goal: Tensor,
        actor_goal: Tensor,
        reward: Tensor,
        mask: Tensor,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """OGBench's GCIQL losses (value + critic + actor) on an already relabelled batch, per sample."""
        cfg = self.config
        # Value: expectile regression of V(s, g) on the target critics' min.
        with torch.no_grad():
            q_target = self.target_critic(state, value_goal, action).min(0).values
        v = self.value(state, value_goal)
        diff = q_target - v
        value_loss = torch.where(diff >= 0, cfg.expectile, 1.0 - cfg.expectile) * diff.pow(2)

        # Critics: one-step TD on the sparse goal reward, bootstrapped from V(s', g).
        with torch.no_grad():
            td_target = reward + cfg.discount * mask * self.value(next_state, value_goal)
        q = self.critic(state, value_goal, action)
        critic_loss = (q - td_target).pow(2).sum(0)

        actor_loss, actor_logs = self._actor_loss(state, actor_goal, action)
        logs = {
            "value_loss": value_loss.mean(),
            "critic_loss": critic_loss.mean(),
            "actor_loss": actor_loss.mean(),
            "v_mean": v.mean(),
            "q_mean": td_target.mean(),
            **actor_logs,
        }
        return value_loss + critic_loss + actor_loss, logs

    def _actor_loss(self, state: Tensor, goal: Tensor, action: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        cfg = self.config
        mean, std = self.actor(state, goal)
        log_prob = gaussian_log_prob(mean, std, action)
        logs = self._actor_logs(mean, std, action, log_prob)
        if cfg.actor_loss == "ddpgbc":
            pi_action = mean if cfg.const_std else mean + std * torch.randn_like(mean)
            q_pi = self._critic_without_grad_to_params(state, goal, pi_action.clamp(-1.0, 1.0)).min(0).values
            # Q normalised by its batch |mean| (held fixed) so alpha's meaning does not depend on the Q scale.
            q_loss = -q_pi / (q_pi.abs().mean().detach() + 1e-6)
            bc_loss = -cfg.alpha * log_prob
            logs.update(q_loss=q_loss.mean(), bc_loss=bc_loss.mean())
            return q_loss + bc_loss, logs
        with torch.no_grad():
            advantage = self.critic(state, goal, action).min(0).values - self.value(state, goal)
            weight = torch.exp(advantage * cfg.alpha).clamp(max=AWR_MAX_WEIGHT)
        logs.update(adv=advantage.mean())
        return -weight * log_prob, logs
