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
from lerobot_near.core.processor import feature_normalizer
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
            n_levels=2 if config.coarse_stride else 1,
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
        if config.object_subgoals:
            masks = torch.zeros(len(config.subgoal_dims), d, dtype=torch.bool)
            for g, dims in enumerate(config.subgoal_dims):
                masks[g, list(dims)] = True
            self.register_buffer("subgoal_masks", masks, persistent=False)
            self.register_buffer("subgoal_radii", torch.tensor(config.subgoal_radii), persistent=False)
            # Raw state units per normalized unit, to test a group against its success radius: kept in the config
            # (inference has no dataset stats), filled from the training dataset's stats; NaN until then.
            if config.subgoal_state_scale is None and dataset_stats is not None:
                config.subgoal_state_scale = self._state_scale(dataset_stats).tolist()
            scale = config.subgoal_state_scale
            scale = torch.full((d,), float("nan")) if scale is None else torch.tensor(scale, dtype=torch.float32)
            self.register_buffer("state_scale", scale, persistent=False)
        if config.coarse_stride:
            self.register_buffer("coarse_offsets", torch.tensor(config.coarse_token_offsets), persistent=False)
        # (token, distance) to head for at each step between two plans (Eq. 13), fixed by the config
        self._action_targets = [config.next_token(s) for s in range(config.n_action_steps)]
        if config.use_ema:
            self.ema = nn.ModuleDict(
                {"energy": copy.deepcopy(self.energy), "inverse_dynamics": copy.deepcopy(self.inverse_dynamics)}
            ).requires_grad_(False)
            self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))
        if config.train_refine_warmup_steps:
            # Optimizer steps taken so far, for the T schedule; a buffer so a checkpoint (and resume) carries it.
            self.register_buffer("optimizer_updates", torch.zeros((), dtype=torch.long))
        # Training data: a plain attribute, not a buffer, so checkpoints stay small and DDP never
        # broadcasts it. Only built when LeRobot hands over the dataset (lerobot-train).
        self.memory: StateMemory | None = None
        if dataset_meta is not None and dataset_stats is not None:
            self.memory = self._load_memory(dataset_meta, dataset_stats)
        self.reset()

    def _state_scale(self, dataset_stats) -> Tensor:
        d = self.config.state_dim
        mode = self.config.normalization_mapping["STATE"]
        normalize = feature_normalizer(dataset_stats, OBS_STATE, mode, self.config.state_std_floor)
        return 1.0 / (normalize(torch.ones(d)) - normalize(torch.zeros(d)))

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
            f"NEaR's window spans {need} frames (its last token's offset {cfg.drop_n_last_frames} + 1), but episode(s) "
            f"{short[:10]}{' ...' if len(short) > 10 else ''} of {dataset_meta.repo_id} are shorter"
        )
        fix = (
            "lower --policy.horizon, --policy.state_stride or --policy.future_offsets, or collect longer episodes "
            "(lerobot-near-collect --episode_length)"
        )
        if len(short) == len(lengths):
            raise ValueError(f"{what} (all {len(lengths)}; the longest has {lengths.max()} frames): {fix}.")
        logger.warning("%s: they are skipped in training (%d of %d); to use them, %s.", what, len(short), len(lengths), fix)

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
        """After every optimizer step (lerobot-train calls it): count the step for the T schedule, and move the
        EMA weights toward the live ones."""
        if self.config.train_refine_warmup_steps:
            self.optimizer_updates += 1
        if not self.config.use_ema:
            return
        n = self.ema_updates.item()
        decay = min(self.config.ema_decay, (1 + n) / (10 + n))
        for live, name in ((self.energy, "energy"), (self.inverse_dynamics, "inverse_dynamics")):
            torch._foreach_lerp_(list(self.ema[name].parameters()), list(live.parameters()), 1 - decay)
        self.ema_updates += 1

    @property
    def train_refine_steps(self) -> int:
        """T for the next training step: 1 during ``train_refine_warmup_steps``, then ``num_train_refine_steps``."""
        cfg = self.config
        if cfg.train_refine_warmup_steps and self.optimizer_updates.item() < cfg.train_refine_warmup_steps:
            return 1
        return cfg.num_train_refine_steps

    def _acting_modules(self) -> tuple[TrajectoryEnergy, InverseDynamics]:
        """The EMA weights when there are any (unless ``act_with_ema`` is off), else the live ones."""
        if self.config.use_ema and self.config.act_with_ema and self.ema_updates.item() > 0:
            return self.ema["energy"], self.ema["inverse_dynamics"]
        return self.energy, self.inverse_dynamics

    # ------------------------------------------------------------------------------------------------
    # Training (Eq. 1-8)
    # ------------------------------------------------------------------------------------------------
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
        level, window_index, offsets, goal_dims = self._training_windows(memory, index)
        target = memory.gather(window_index, offsets)  # (B, L, D)
        lo, hi = cfg.goal_index_bounds
        goal_index = torch.randint(lo, hi + 1, (b,), device=device)
        free, token_types = boundary_mask(goal_index, cfg.horizon, cfg.state_dim, cfg.prefix_length, goal_dims, level)
        if cfg.far_goal_prob:
            target = self._with_far_goals(memory, index, target, goal_index, free)

        # Eq. 3: corrupt the free states, alpha ~ logit-normal, with a share of pure noise (alpha = 0).
        alpha = torch.sigmoid(cfg.alpha_logit_mean + cfg.alpha_logit_std * torch.randn(b, device=device))
        alpha = torch.where(torch.rand(b, device=device) < cfg.pure_noise_prob, torch.zeros_like(alpha), alpha)
        alpha = alpha[:, None, None]
        noisy = alpha.sqrt() * target + (1 - alpha).sqrt() * torch.randn_like(target)
        start = torch.where(free, noisy, target)

        # Eq. 4-6: T refinement steps, Smooth L1 on the free elements after every step, summed over steps.
        n_refine = self.train_refine_steps if self.training else cfg.num_train_refine_steps
        steps = refine(
            self.energy, start, target, free, token_types, self.step_size,
            n_refine, create_graph=self.training, energy_grad=cfg.energy_grad,
        )  # fmt: skip
        weight = free.to(state.dtype)
        n_free = weight.sum(dim=(1, 2))
        near_loss = sum(
            (F.smooth_l1_loss(s.states, target, reduction="none", beta=cfg.smooth_l1_beta) * weight).sum(dim=(1, 2))
            / n_free
            for s in steps
        )

        # Eq. 7: inverse dynamics toward the state j in 1..stride steps ahead.
        gap = torch.randint(1, cfg.state_stride + 1, (b,), device=device)
        reached = memory.gather(index, gap[:, None])[:, 0]
        predicted = self.inverse_dynamics(state, reached, gap / cfg.state_stride)
        action_loss = F.mse_loss(predicted, action, reduction="none").mean(dim=1)

        loss = near_loss + cfg.action_loss_weight * action_loss  # Eq. 8
        logs = {
            "near_loss": near_loss.mean().item(),
            "action_loss": action_loss.mean().item(),
            # E at the first step's input minus E at the last step's input (> 0: refinement descends).
            "energy_drop": (steps[0].energy - steps[-1].energy).mean().item(),
            "energy": steps[0].energy.mean().item(),
            "energy_grad_norm": steps[0].grad_norm.mean().item(),
            "step_size": self.step_size.item(),
            "refine_steps": n_refine,
        }
        return (loss.mean() if reduction == "mean" else loss), logs

    def _with_far_goals(self, memory: StateMemory, index: Tensor, target: Tensor, goal_index: Tensor, free: Tensor):
        """``far_goal_prob`` of the rows get, on the goal token's fixed dims, the state of a frame drawn uniformly
        between the token's own offset (exclusive) and ``far_goal_max_offset`` ahead (clamped to the episode)."""
        cfg, b = self.config, index.shape[0]
        rows = torch.arange(b, device=index.device)
        near = self.token_offsets[goal_index]
        ahead = near + 1 + (torch.rand(b, device=index.device) * (cfg.far_goal_max_offset - near)).long()
        far_state = memory.gather(index, ahead[:, None])[:, 0]
        far = (torch.rand(b, device=index.device) < cfg.far_goal_prob)[:, None] & ~free[rows, goal_index]
        target[rows, goal_index] = torch.where(far, far_state, target[rows, goal_index])
        return target

    def _training_windows(self, memory: StateMemory, index: Tensor):
        """Per sample: its planning level, the frame its window starts at, the window's token offsets and the
        goal's fixed dims ((D,) shared, (B, D) per sample or None for all). One level: the fine windows as
        sampled. With ``coarse_stride``: a share of coarse windows, moved to frames with room for their span, and
        a share of fine windows whose goal fixes every dim, as the waypoints of coarse-to-fine planning do."""
        cfg, b, device = self.config, index.shape[0], index.device
        if cfg.object_subgoals:
            one = torch.rand(b, device=device) < cfg.subgoal_prob
            group = self.subgoal_masks[torch.randint(len(self.subgoal_masks), (b,), device=device)]
            everything = self.goal_dim_mask if self.goal_dim_mask is not None else torch.ones_like(group[0])
            return 0, index, self.token_offsets, torch.where(one[:, None], group, everything[None, :])
        if not cfg.coarse_stride:
            return 0, index, self.token_offsets, self.goal_dim_mask
        coarse = torch.rand(b, device=device) < cfg.coarse_batch_fraction
        window_index = torch.where(
            coarse, memory.respread(index, cfg.drop_n_last_frames, cfg.coarse_token_offsets[-1]), index
        )
        offsets = torch.where(coarse[:, None], self.coarse_offsets, self.token_offsets)
        goal_dims = self.goal_dim_mask
        if goal_dims is not None:
            whole = ~coarse & (torch.rand(b, device=device) < cfg.waypoint_goal_prob)
            goal_dims = goal_dims[None, :] | whole[:, None]
        return coarse.long(), window_index, offsets, goal_dims

    # ------------------------------------------------------------------------------------------------
    # Inference (Eq. 9-13)
    # ------------------------------------------------------------------------------------------------
    def reset(self):
        """Forget the plan and the state history (LeRobot calls this at the start of every rollout)."""
        self._plan: Plan | None = None
        self._steps_since_plan = 0
        self._episode_step = 0
        self._history: deque[Tensor] = deque(maxlen=(self.config.prefix_length - 1) * self.config.state_stride + 1)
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
                f"NEaR expects {OBS_STATE} and {OBS_GOAL} of shape (B, {d}) (the checkpoint's state size), got "
                f"{tuple(state.shape)} and {tuple(goal.shape)}."
            )
        return state, goal

    def _prefix(self) -> Tensor:
        """The P prefix tokens from the state history, the oldest repeated until it is long enough."""
        history = list(self._history)
        tokens = []
        for p in range(self.config.prefix_length):
            back = (self.config.prefix_length - 1 - p) * self.config.state_stride
            tokens.append(history[max(len(history) - 1 - back, 0)])
        return torch.stack(tokens, dim=1)

    def _make_plan(self, goal: Tensor, previous: Plan | None = None) -> Plan:
        """The plan from the current state history; ``previous`` (the last plan of this episode) warm-starts it
        when ``warm_start_alpha`` is set."""
        cfg = self.config
        # lerobot-eval runs select_action under inference_mode, which forbids the autograd that the
        # refinement needs: leave it and work on ordinary copies of the inputs.
        with torch.inference_mode(False):
            prefix, goal = self._prefix().clone(), goal.clone()
            goal_dims = None if self.goal_dim_mask is None else self.goal_dim_mask.clone()
            if cfg.coarse_stride:
                return self._coarse_to_fine_plan(prefix, goal, goal_dims)
            if cfg.object_subgoals:
                return self._subgoal_plan(prefix, goal, goal_dims, previous)
            if cfg.warm_start_alpha is not None and previous is not None:
                init, goal_indices = self._warm_start(previous)
                return self._plan_level(prefix, goal, goal_indices, goal_dims, level=0, init=init)
            return self._plan_level(prefix, goal, cfg.planning_goal_indices, goal_dims, level=0)

    def _warm_start(self, previous: Plan) -> tuple[Tensor, Tensor]:
        """The previous plan moved on by the tokens elapsed since (its last token repeated at the end), and the
        goal indices around its own, moved on the same way and kept among the planning candidates."""
        cfg = self.config
        shift = cfg.n_action_steps // cfg.state_stride
        trajectory = previous.trajectory
        init = torch.cat([trajectory[:, shift:], trajectory[:, -1:].expand(-1, shift, -1)], dim=1)
        offsets = torch.as_tensor(cfg.warm_start_goal_offsets, device=trajectory.device)
        allowed = cfg.planning_goal_indices
        goal_indices = (previous.chosen_goal_index[:, None] - shift + offsets).clamp(min(allowed), max(allowed))
        return init, goal_indices

    def _plan_level(
        self, prefix: Tensor, goal: Tensor, goal_indices, goal_dims, level: int, init: Tensor | None = None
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
            level,
            init,
            cfg.warm_start_alpha or 0.0,
        )

    def _coarse_to_fine_plan(self, prefix: Tensor, goal: Tensor, goal_dims: Tensor | None) -> Plan:
        """The coarse plan picks when the goal is reached (Eq. 12 over coarse goal indices). Rows whose goal
        falls inside the fine window plan toward it as with one level; the others toward the coarse plan's
        waypoint, a whole state held at the fine token of the same env time."""
        cfg = self.config
        coarse = self._plan_level(prefix, goal, cfg.planning_goal_indices, goal_dims, level=1)
        far = self.coarse_offsets[coarse.chosen_goal_index] > self.token_offsets[-1]
        n_far = int(far.sum())
        direct = via = None
        if n_far < len(far):
            direct = self._plan_level(prefix, goal, cfg.planning_goal_indices, goal_dims, level=0)
        if n_far:
            waypoint = coarse.trajectory[:, cfg.waypoint_index].to(goal.dtype)
            via = self._plan_level(prefix, waypoint, [cfg.waypoint_fine_index], None, level=0)
        if direct is None or via is None:
            chosen = via if direct is None else direct
        else:
            chosen = Plan(
                trajectory=torch.where(far[:, None, None], via.trajectory, direct.trajectory),
                energies=direct.energies,
                goal_indices=direct.goal_indices,
                chosen_goal_index=torch.where(far, via.chosen_goal_index, direct.chosen_goal_index),
            )
        chosen.coarse, chosen.via_waypoint = coarse, far
        return chosen

    def unfinished_groups(self, state: Tensor, goal: Tensor) -> Tensor:
        """(B, G) bool: the object groups of normalized ``state`` not yet within their success radius of ``goal``."""
        if torch.isnan(self.state_scale).any():
            raise RuntimeError(
                "object_subgoals tests each object against its success radius in the dataset's units, but this "
                "policy's config has no subgoal_state_scale (it was built without the dataset's stats, or trained "
                "without object_subgoals): train with --policy.object_subgoals=true, or evaluate without it."
            )
        gap = ((state - goal) * self.state_scale).square()
        distance = (gap[:, None, :] * self.subgoal_masks).sum(dim=-1).sqrt()
        return distance > self.subgoal_radii

    def _subgoal_plan(self, prefix: Tensor, goal: Tensor, goal_dims: Tensor | None, previous: Plan | None) -> Plan:
        """Eq. 12 over goal indices x the object groups not yet at their goal: one plan per group clamps only
        that group's goal; each row takes its lowest-energy plan among its unfinished groups (all goal dims
        when none is left). With ``subgoal_commit`` a row whose previous object is unfinished plans for it alone."""
        cfg = self.config
        unfinished = self.unfinished_groups(prefix[:, -1], goal)
        if cfg.subgoal_commit and previous is not None and previous.subgoal is not None:
            last = previous.subgoal.clamp(min=0)[:, None]
            keep = (previous.subgoal >= 0) & unfinished.gather(1, last)[:, 0]
            only = torch.zeros_like(unfinished).scatter_(1, last, True)
            unfinished = torch.where(keep[:, None], only, unfinished)
        # one option per object some row still has to move, and the whole goal for the rows that are done
        done = ~unfinished.any(dim=1)
        options = [(g, self.subgoal_masks[g], unfinished[:, g]) for g in unfinished.any(dim=0).nonzero()[:, 0].tolist()]
        if done.any():
            options.append((-1, goal_dims, done))
        plans = [self._plan_level(prefix, goal, cfg.planning_goal_indices, dims, level=0) for _, dims, _ in options]
        best = torch.stack([p.energies.flatten(1).amin(dim=1) for p in plans], dim=1)  # (B, options)
        best = best.masked_fill(~torch.stack([allowed for _, _, allowed in options], dim=1), float("inf"))
        pick = best.argmin(dim=1)
        rows = torch.arange(len(pick), device=pick.device)
        groups = torch.as_tensor([g for g, _, _ in options], device=pick.device)
        return Plan(
            trajectory=torch.stack([p.trajectory for p in plans], dim=1)[rows, pick],
            energies=torch.stack([p.energies for p in plans], dim=1)[rows, pick],
            goal_indices=plans[0].goal_indices,
            chosen_goal_index=torch.stack([p.chosen_goal_index for p in plans], dim=1)[rows, pick],
            subgoal=groups[pick],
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
        state, goal = self._inputs(batch)
        if self._history and self._history[-1].shape != state.shape:
            self.reset()  # a new batch size means new episodes
        self._history.append(state)
        if self._plan is None or self._steps_since_plan >= self.config.n_action_steps:
            self._plan = self._make_plan(goal, previous=self._plan)
            self._steps_since_plan = 0
            self.plan_log.append(
                {
                    "step": self._episode_step,
                    "energies": self._plan.energies.cpu(),
                    "goal_indices": self._plan.goal_indices.cpu(),
                    "chosen_goal_index": self._plan.chosen_goal_index.cpu(),
                    **self._coarse_log(self._plan),
                    **({} if self._plan.subgoal is None else {"subgoal": self._plan.subgoal.cpu()}),
                }
            )
        action = self._act(state, self._plan, self._steps_since_plan)
        self._steps_since_plan += 1
        self._episode_step += 1
        return action

    @staticmethod
    def _coarse_log(plan_: Plan) -> dict:
        if plan_.coarse is None:
            return {}
        return {
            "coarse_energies": plan_.coarse.energies.cpu(),
            "coarse_chosen_goal_index": plan_.coarse.chosen_goal_index.cpu(),
            "via_waypoint": plan_.via_waypoint.cpu(),
        }

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """A fresh plan's next K actions as seen from the current state, (B, K, A); changes no state."""
        state, goal = self._inputs(batch)
        saved = self._history
        self._history = deque([state], maxlen=1)
        try:
            plan_ = self._make_plan(goal)
        finally:
            self._history = saved
        return torch.stack([self._act(state, plan_, i) for i in range(self.config.n_action_steps)], dim=1)
