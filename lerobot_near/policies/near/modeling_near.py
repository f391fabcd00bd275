"""NEaRPolicy: the LeRobot glue around the energy model, the planner and the inverse-dynamics model.

Training (``forward``) gathers strided state windows from an in-memory copy of the dataset (see
state_memory.py), masks, corrupts and refines them (Eq. 1-6), and adds the inverse-dynamics loss
(Eq. 7-8). Inference (``select_action``) plans every K env steps (Eq. 9-12) and acts through inverse
dynamics on the current state at every step (Eq. 13), so control stays closed-loop between plans.
"""

from __future__ import annotations

import copy
import logging
import math
from collections import deque

import numpy as np
import torch
import torch.nn.functional as F
from lerobot.policies import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor, nn

from lerobot_near.core.checkpoints import StrictWeightsLoading
from lerobot_near.core.constants import OBS_GOAL
from lerobot_near.core.host_logs import host_logs
from lerobot_near.core.precision import bf16_if_autocast
from lerobot_near.core.processor import feature_normalizer
from lerobot_near.core.rank_random import with_rank_draws
from lerobot_near.core.state_memory import StateMemory
from lerobot_near.policies.near.configuration_near import NEaRConfig
from lerobot_near.policies.near.energy import TrajectoryEnergy, boundary_mask, refine
from lerobot_near.policies.near.inverse_dynamics import InverseDynamics
from lerobot_near.policies.near.planning import Plan, plan

logger = logging.getLogger(__name__)


class NEaRPolicy(StrictWeightsLoading, PreTrainedPolicy):
    config_class = NEaRConfig
    name = "near"

    def __init__(self, config: NEaRConfig, dataset_meta=None, dataset_stats=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        d, a = config.state_dim, config.action_dim
        self.energy = TrajectoryEnergy(
            state_dim=d,
            horizon=config.horizon,
            dim=config.dim_model,
            n_layers=config.n_layers,
            n_heads=config.n_heads,
            dim_feedforward=config.dim_feedforward,
            dropout=config.dropout,
            head=config.energy_head,
        )
        self.inverse_dynamics = InverseDynamics(d, a, tuple(config.inverse_dynamics_hidden_dims))
        log_eta = torch.tensor(math.log(config.refine_step_size))
        if config.learnable_step_size:
            self.log_step_size = nn.Parameter(log_eta)
        else:
            self.register_buffer("log_step_size", log_eta)
        goal_dims = None
        if config.goal_dims is not None:
            goal_dims = torch.zeros(d, dtype=torch.bool)
            goal_dims[list(config.goal_dims)] = True
        self.register_buffer("goal_dim_mask", goal_dims, persistent=False)
        self.register_buffer("token_offsets", torch.tensor(config.token_offsets), persistent=False)
        # (token, distance) to head for at each step between two plans (Eq. 13), fixed by the config
        self._action_targets = [config.next_token(s) for s in range(config.n_action_steps)]
        if config.use_ema:
            self.ema = nn.ModuleDict(
                {
                    "energy": copy.deepcopy(self.energy),
                    "inverse_dynamics": copy.deepcopy(self.inverse_dynamics),
                }
            ).requires_grad_(False)
            self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))
        if config.train_refine_warmup_steps:
            # Optimizer steps taken so far, for the T schedule; a buffer so a checkpoint (and resume) carries
            # it.
            self.register_buffer("optimizer_updates", torch.zeros((), dtype=torch.long))
        # The counters as Python ints, read from their buffers once after a load, so that no step or plan
        # waits on the device to read them (a host sync each on a GPU).
        self._counts: dict[str, int] | None = None
        self.register_load_state_dict_post_hook(lambda module, _: setattr(module, "_counts", None))
        # Training data: a plain attribute, not a buffer, so checkpoints stay small and DDP never
        # broadcasts it. Only built when LeRobot hands over the dataset (lerobot-train).
        self.memory: StateMemory | None = None
        if dataset_meta is not None and dataset_stats is not None:
            self.memory = self._load_memory(dataset_meta, dataset_stats)
        self.reset()

    def _check_episode_lengths(self, dataset_meta) -> None:
        """Every training window spans ``drop_n_last_frames + 1`` frames of one episode: say which episodes
        cannot hold one (LeRobot's sampler skips them, or fails with a generic message if none is left)."""
        cfg, eps = self.config, dataset_meta.episodes
        lengths = np.asarray(eps["dataset_to_index"]) - np.asarray(eps["dataset_from_index"])
        need = cfg.drop_n_last_frames + 1
        short = [int(i) for i, n in zip(eps["episode_index"], lengths, strict=True) if n < need]
        if not short:
            return
        what = (
            f"NEaR's window spans {need} frames (its last token's offset {cfg.drop_n_last_frames} + 1), "
            f"but episode(s) {short[:10]}{' ...' if len(short) > 10 else ''} of {dataset_meta.repo_id} are "
            "shorter"
        )
        fix = (
            "lower --policy.horizon or --policy.state_stride, or collect longer episodes "
            "(lerobot-near-collect --episode_length)"
        )
        if len(short) == len(lengths):
            raise ValueError(f"{what} (all {len(lengths)}; the longest has {lengths.max()} frames): {fix}.")
        logger.warning(
            "%s: they are skipped in training (%d of %d); to use them, %s.",
            what,
            len(short),
            len(lengths),
            fix,
        )

    def _load_memory(self, dataset_meta, dataset_stats) -> StateMemory:
        self._check_episode_lengths(dataset_meta)
        memory = StateMemory.from_dataset_meta(dataset_meta)
        mode = self.config.normalization_mapping["STATE"]
        normalize = feature_normalizer(dataset_stats, OBS_STATE, mode, self.config.state_std_floor)
        if memory.states.shape[1] != self.config.state_dim:
            raise ValueError(
                f"The dataset's states have {memory.states.shape[1]} dims, the config expects "
                f"{self.config.state_dim}: train a fresh policy on this dataset instead of --policy.path."
            )
        return StateMemory(normalize(memory.states), memory.episode_start, memory.episode_end)

    @property
    def step_size(self) -> Tensor:
        return self.log_step_size.exp().clamp(min=self.config.min_refine_step_size)

    def get_optim_params(self) -> list[dict]:
        # eta is a scale, not a weight: no weight decay on it. The EMA copies are not optimised.
        others = [p for n, p in self.named_parameters() if n != "log_step_size" and p.requires_grad]
        groups = [{"params": others}]
        if self.config.learnable_step_size:
            groups.append({"params": [self.log_step_size], "weight_decay": 0.0})
        return groups

    @torch.no_grad()
    def update(self):
        """After every optimizer step (lerobot-train calls it): count the step for the T schedule, and move
        the EMA weights toward the live ones."""
        counts = self.counts
        if self.config.train_refine_warmup_steps:
            self.optimizer_updates += 1
            counts["optimizer_updates"] += 1
        if not self.config.use_ema:
            return
        n = counts["ema_updates"]
        decay = min(self.config.ema_decay, (1 + n) / (10 + n))
        for live, name in ((self.energy, "energy"), (self.inverse_dynamics, "inverse_dynamics")):
            torch._foreach_lerp_(list(self.ema[name].parameters()), list(live.parameters()), 1 - decay)
        self.ema_updates += 1
        counts["ema_updates"] += 1

    @property
    def counts(self) -> dict[str, int]:
        """``ema_updates`` and ``optimizer_updates`` (where the config has them) as Python ints."""
        if self._counts is None:
            names = [n for n in ("ema_updates", "optimizer_updates") if hasattr(self, n)]
            self._counts = {n: int(getattr(self, n)) for n in names}
        return self._counts

    @property
    def train_refine_steps(self) -> int:
        """T for the next training step: 1 during ``train_refine_warmup_steps``, then
        ``num_train_refine_steps``."""
        cfg = self.config
        if cfg.train_refine_warmup_steps and self.counts["optimizer_updates"] < cfg.train_refine_warmup_steps:
            return 1
        return cfg.num_train_refine_steps

    def _acting_modules(self) -> tuple[TrajectoryEnergy, InverseDynamics]:
        """The EMA weights when there are any (unless ``act_with_ema`` is off), else the live ones."""
        if self.config.use_ema and self.config.act_with_ema and self.counts["ema_updates"] > 0:
            return self.ema["energy"], self.ema["inverse_dynamics"]
        return self.energy, self.inverse_dynamics

    # ------------------------------------------------------------------------------------------------
    # Training (Eq. 1-8)
    # ------------------------------------------------------------------------------------------------
    @with_rank_draws  # each DDP rank draws its own goal indices, corruption and noise
    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        cfg = self.config
        if self.memory is None:
            raise RuntimeError(
                "NEaR trains on state windows gathered from the dataset, but this policy was built without "
                "one: create it with NEaRPolicy(config, dataset_meta=ds.meta, dataset_stats=ds.meta.stats) "
                "(lerobot-train and make_policy(cfg, ds_meta=...) do this)."
            )
        state, action = batch[OBS_STATE], batch[ACTION]
        if state.dim() != 2 or action.dim() != 2:
            raise ValueError(
                f"NEaR expects single frames ({OBS_STATE} (B, D), {ACTION} (B, A)), got {tuple(state.shape)} "
                f"and {tuple(action.shape)}: its observation/action delta indices must stay None."
            )
        memory = self.memory = self.memory.to(state.device)
        index = batch["index"].to(state.device)
        b, device = state.shape[0], state.device

        # Eq. 1: a strided sub-trajectory around the sampled frame; prefix and one future goal stay fixed.
        target = memory.gather(index, self.token_offsets)  # (B, L, D)
        lo, hi = cfg.goal_index_bounds
        goal_index = torch.randint(lo, hi + 1, (b,), device=device)
        free, token_types = boundary_mask(
            goal_index, cfg.horizon, cfg.state_dim, cfg.prefix_length, self.goal_dim_mask
        )

        # Eq. 3: corrupt the free states, alpha ~ logit-normal, with a share of pure noise (alpha = 0).
        alpha = torch.sigmoid(cfg.alpha_logit_mean + cfg.alpha_logit_std * torch.randn(b, device=device))
        alpha = torch.where(
            torch.rand(b, device=device) < cfg.pure_noise_prob, torch.zeros_like(alpha), alpha
        )
        alpha = alpha[:, None, None]
        noisy = alpha.sqrt() * target + (1 - alpha).sqrt() * torch.randn_like(target)
        start = torch.where(free, noisy, target)

        # Eq. 4-6: T refinement steps, Smooth L1 on the free elements after every step, summed over steps.
        n_refine = self.train_refine_steps if self.training else cfg.num_train_refine_steps
        steps = refine(
            self.energy,
            start,
            target,
            free,
            token_types,
            self.step_size,
            n_refine,
            create_graph=self.training,
            energy_grad=cfg.energy_grad,
        )
        weight = free.to(state.dtype)
        n_free = weight.sum(dim=(1, 2))
        beta = cfg.smooth_l1_beta
        near_loss = sum(
            (F.smooth_l1_loss(s.states, target, reduction="none", beta=beta) * weight).sum(dim=(1, 2))
            / n_free
            for s in steps
        )

        # Eq. 7: inverse dynamics toward the state j in 1..stride steps ahead.
        gap = torch.randint(1, cfg.state_stride + 1, (b,), device=device)
        reached = memory.gather(index, gap[:, None])[:, 0]
        predicted = self.inverse_dynamics(state, reached, gap / cfg.state_stride)
        action_loss = F.mse_loss(predicted, action, reduction="none").mean(dim=1)

        loss = near_loss + cfg.action_loss_weight * action_loss  # Eq. 8
        # energy_drop: E at the first step's input minus E at the last one's (> 0: refinement descends).
        logs = host_logs(
            {
                "near_loss": near_loss.mean(),
                "action_loss": action_loss.mean(),
                "energy_drop": (steps[0].energy - steps[-1].energy).mean(),
                "energy": steps[0].energy.mean(),
                "energy_grad_norm": steps[0].grad_norm.mean(),
                "step_size": self.step_size,
            }
        )
        logs["refine_steps"] = n_refine
        return (loss.mean() if reduction == "mean" else loss), logs

    # ------------------------------------------------------------------------------------------------
    # Inference (Eq. 9-13)
    # ------------------------------------------------------------------------------------------------
    def reset(self):
        """Forget the plan and the state history (LeRobot calls this at the start of every rollout)."""
        self._plan: Plan | None = None
        self._steps_since_plan = 0
        self._episode_step = 0
        self._history: deque[Tensor] = deque(
            maxlen=(self.config.prefix_length - 1) * self.config.state_stride + 1
        )
        # One entry per replanning call: what Fig. 4 (energy over t_g) and Fig. 5 (chosen t_g) plot.
        self.plan_log: list[dict] = []

    def _inputs(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Keys and shapes (free to check); NaN/inf are checked once, by the preprocessor's validator step,
        since every such check is a host sync on a GPU."""
        if OBS_GOAL not in batch:
            raise ValueError(
                f"NEaR plans toward a goal state but the batch has no '{OBS_GOAL}' (keys: {sorted(batch)}). "
                "Evaluate with an env that provides it (--env.type=ogbench) or pass the goal state yourself."
            )
        state, goal = batch[OBS_STATE], batch[OBS_GOAL]
        d = self.config.state_dim
        if state.shape[-1] != d or goal.shape[-1] != d or state.dim() != 2 or goal.shape != state.shape:
            raise ValueError(
                f"NEaR expects {OBS_STATE} and {OBS_GOAL} of shape (B, {d}) (the checkpoint's state size), "
                f"got {tuple(state.shape)} and {tuple(goal.shape)}."
            )
        return state, goal

    def planning_goal(self, state: Tensor, goal: Tensor) -> tuple[Tensor, dict]:
        """The goal a plan is made toward, from the current state and the episode's goal (both (B, D),
        normalized), and what to log about the choice in ``plan_log``. NEaR clamps the episode's goal (Eq. 9);
        a far-goal layer above NEaR overrides this one method to hand it a nearer one."""
        return goal, {}

    def _prefix(self) -> Tensor:
        """The P prefix tokens from the state history, the oldest repeated until it is long enough."""
        history = list(self._history)
        tokens = []
        for p in range(self.config.prefix_length):
            back = (self.config.prefix_length - 1 - p) * self.config.state_stride
            tokens.append(history[max(len(history) - 1 - back, 0)])
        return torch.stack(tokens, dim=1)

    def _make_plan(self, goal: Tensor, previous: Plan | None = None) -> Plan:
        """The plan from the current state history; ``previous`` (the last plan of this episode) warm-starts
        it when ``warm_start_alpha`` is set."""
        cfg = self.config
        # lerobot-eval runs select_action under inference_mode, which forbids the autograd that the
        # refinement needs: leave it and work on ordinary copies of the inputs.
        with torch.inference_mode(False):
            prefix, goal = self._prefix().clone(), goal.clone()
            goal_dims = None if self.goal_dim_mask is None else self.goal_dim_mask.clone()
            if cfg.warm_start_alpha is not None and previous is not None:
                init, goal_indices = self._warm_start(previous)
                return self._plan_toward(prefix, goal, goal_indices, goal_dims, init=init)
            return self._plan_toward(prefix, goal, cfg.planning_goal_indices, goal_dims)

    def _warm_start(self, previous: Plan) -> tuple[Tensor, Tensor]:
        """The previous plan moved on by the tokens elapsed since (its last token repeated at the end), and
        the goal indices around its own, moved on the same way and kept among the planning candidates."""
        cfg = self.config
        shift = cfg.n_action_steps // cfg.state_stride
        trajectory = previous.trajectory
        init = torch.cat([trajectory[:, shift:], trajectory[:, -1:].expand(-1, shift, -1)], dim=1)
        offsets = torch.as_tensor(cfg.warm_start_goal_offsets, device=trajectory.device)
        allowed = cfg.planning_goal_indices
        goal_indices = (previous.chosen_goal_index[:, None] - shift + offsets).clamp(
            min(allowed), max(allowed)
        )
        return init, goal_indices

    def _plan_toward(
        self, prefix: Tensor, goal: Tensor, goal_indices, goal_dims, init: Tensor | None = None
    ) -> Plan:
        cfg = self.config
        return plan(
            self._acting_modules()[0],
            prefix,
            goal,
            goal_indices,
            cfg.horizon,
            self.step_size.clone().detach(),
            cfg.num_inference_refine_steps,
            cfg.samples_per_candidate,
            goal_dims,
            cfg.energy_grad,
            init,
            cfg.warm_start_alpha or 0.0,
        )

    def _act(self, state: Tensor, plan_: Plan, steps_since_plan: int) -> Tensor:
        """Eq. 13 from any step after the plan: head for the next planned token, j steps away."""
        cfg = self.config
        token, gap = self._action_targets[steps_since_plan]
        fraction = torch.full((state.shape[0],), gap / cfg.state_stride, device=state.device)
        inverse_dynamics = self._acting_modules()[1]
        action = inverse_dynamics(state, plan_.trajectory[:, token].to(state.dtype), fraction)
        # under bf16 autocast (--policy.use_amp) the MLP returns bf16, which LeRobot's rollout cannot .numpy()
        return action.to(state.dtype)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        with bf16_if_autocast(self.log_step_size.device.type):
            return self._select_action(batch)

    def _select_action(self, batch: dict[str, Tensor]) -> Tensor:
        state, goal = self._inputs(batch)
        if self._history and self._history[-1].shape != state.shape:
            self.reset()  # a new batch size means new episodes
        self._history.append(state)
        if self._plan is None or self._steps_since_plan >= self.config.n_action_steps:
            target, info = self.planning_goal(state, goal)
            self._plan = self._make_plan(target, previous=self._plan)
            self._steps_since_plan = 0
            self.plan_log.append(
                {
                    "step": self._episode_step,
                    # on the policy's device: copying them to the host would wait for the plan on a GPU
                    "energies": self._plan.energies,
                    "goal_indices": self._plan.goal_indices,
                    "chosen_goal_index": self._plan.chosen_goal_index,
                    **info,
                }
            )
        action = self._act(state, self._plan, self._steps_since_plan)
        self._steps_since_plan += 1
        self._episode_step += 1
        return action

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """A fresh plan's next K actions as seen from the current state, (B, K, A); changes no state."""
        state, goal = self._inputs(batch)
        saved = self._history
        self._history = deque([state], maxlen=1)
        try:
            with bf16_if_autocast(state.device.type):
                plan_ = self._make_plan(self.planning_goal(state, goal)[0])
                actions = [self._act(state, plan_, i) for i in range(self.config.n_action_steps)]
        finally:
            self._history = saved
        return torch.stack(actions, dim=1)
