"""NEaRLandmarksPolicy: NEaR planning toward the landmark frame the learned distance puts nearest the goal.

At each of NEaR's replanning calls (``planning_goal``) the learned distance d(s, g) (temporal_distance.py)
scores the landmarks from the state and to the goal (landmarks.py); while the goal is beyond
``landmark_reach_steps``, NEaR is handed the goal with its goal dims set to the chosen landmark's. NEaR then
plans as ever (Eq. 9-12) and acts through inverse dynamics (Eq. 13).

The distance's weights and the landmark frames are in the checkpoint (``model.safetensors``), so it plans
with no dataset at hand. The landmarks' distances to a goal are computed once per goal and kept until the
next load or training step.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import torch
from lerobot.utils.constants import OBS_STATE
from safetensors.torch import load_file
from torch import Tensor

from lerobot_near.core.errors import CheckpointError, ConfigError
from lerobot_near.core.host_logs import host_logs
from lerobot_near.core.processor import feature_normalizer
from lerobot_near.core.rank_random import with_rank_draws
from lerobot_near.policies.near.modeling_near import NEaRPolicy
from lerobot_near.policies.near_landmarks.configuration_near_landmarks import (
    LandmarksBuild,
    NEaRLandmarksConfig,
)
from lerobot_near.policies.near_landmarks.landmarks import (
    THE_GOAL,
    choose_subgoal,
    pick_landmarks,
    resting_frames,
)
from lerobot_near.policies.near_landmarks.temporal_distance import (
    DistancePairs,
    TemporalDistance,
    distance_loss,
)

logger = logging.getLogger(__name__)
# NEaR settings that shape its weights or its plans: a near_weights_path checkpoint must agree on them
NEAR_SETTINGS = (
    "horizon",
    "state_stride",
    "prefix_length",
    "energy_head",
    "dim_model",
    "n_layers",
    "n_heads",
    "dim_feedforward",
    "inverse_dynamics_hidden_dims",
    "learnable_step_size",
    "use_ema",
    "train_refine_warmup_steps",
    "goal_dims",
    "candidate_goal_indices",
    "num_inference_refine_steps",
    "samples_per_candidate",
    "n_action_steps",
)
# near_weights_path's dataset may be a collection of the same data on another host: its statistics within this
# fraction of the checkpoint's std (cube-double-play collected on two EPYC hosts: 0.017 on the mean).
SAME_DATA_WITHIN_STD = 0.05
REST_STILL = 0.05  # a landmark's objects at rest: within this fraction of their arrival radius (landmarks.py)
GOALS_KEPT = 256  # the landmarks' distances to this many goals are kept (one lerobot-eval batch has 10)
NEAR_PARTS = ("energy.", "inverse_dynamics.", "ema.", "log_step_size", "ema_updates", "optimizer_updates")


class NEaRLandmarksPolicy(NEaRPolicy):
    config_class = NEaRLandmarksConfig
    name = "near_landmarks"

    def __init__(self, config: NEaRLandmarksConfig, dataset_meta=None, dataset_stats=None, **kwargs):
        super().__init__(config, dataset_meta=dataset_meta, dataset_stats=dataset_stats, **kwargs)
        d = config.state_dim
        self.distance = TemporalDistance(
            d, config.goal_dims or [], tuple(config.distance_hidden_dims), config.distance_max_steps
        )
        self._pairs: DistancePairs | None = None
        landmarks = None
        if self.memory is not None:
            self._pairs = self._distance_pairs(dataset_stats)
            if config.landmarks_built is None:
                landmarks = self._pick_landmarks()
        if landmarks is None:
            n = config.landmarks_built.num_landmarks if config.landmarks_built else 0
            landmarks = torch.zeros(n, d)
        self.register_buffer("landmark_states", landmarks)
        self.register_buffer(
            "goal_dim_index", torch.tensor(config.goal_dims or [], dtype=torch.long), persistent=False
        )
        self._forget_goals()
        self.register_load_state_dict_post_hook(lambda module, _: module._forget_goals())
        if config.near_weights_path and self.memory is not None:
            self._load_near_weights(config.near_weights_path, dataset_stats)

    # ------------------------------------------------------------------------------------------------
    # Training
    # ------------------------------------------------------------------------------------------------
    def _distance_pairs(self, dataset_stats) -> DistancePairs:
        cfg = self.config
        normalize = feature_normalizer(
            dataset_stats, OBS_STATE, cfg.normalization_mapping["STATE"], cfg.state_std_floor
        )
        scale = normalize(torch.ones(cfg.state_dim)) - normalize(torch.zeros(cfg.state_dim))
        tolerance = torch.tensor(cfg.distance_goal_tolerance) * scale[list(cfg.goal_dims)]
        return DistancePairs(
            self.memory,
            cfg.goal_dims,
            tolerance,
            cfg.distance_max_steps,
            cfg.distance_p_objects,
            cfg.distance_p_random,
        )

    def _pick_landmarks(self) -> Tensor:
        """The landmark frames, drawn among the frames at rest (landmarks.py), recorded in landmarks_built."""
        cfg, frames = self.config, self.config.landmark_rest_frames
        among = None
        if frames:
            among = resting_frames(self.memory, cfg.goal_dims, REST_STILL * self._pairs.tolerance, frames)
            if (resting := int(among.sum())) < cfg.landmark_count:
                logger.warning(
                    "near_landmarks: %d frames rest %d frames, fewer than landmark_count=%d: landmarks are "
                    "drawn among all frames",
                    resting,
                    frames,
                    cfg.landmark_count,
                )
                among, frames = None, 0
        index = pick_landmarks(self.memory.states, cfg.landmark_count, cfg.landmark_seed, among)
        cfg.landmarks_built = LandmarksBuild(len(index), cfg.landmark_seed, rest_frames=frames)
        return self.memory.states[index]

    @property
    def near_frozen(self) -> bool:
        return self.config.near_weights_path is not None

    def _load_near_weights(self, path: str, dataset_stats) -> None:
        """NEaR's weights from a trained checkpoint, held fixed; its state normalizer must be this
        dataset's."""
        from lerobot_near.core.checkpoints import check_same_data, checkpoint_state_stats

        folder = Path(path)
        weights = folder / "model.safetensors"
        if not weights.is_file():
            raise CheckpointError(
                f"near_weights_path={path} holds no model.safetensors: give a NEaR or near_graph checkpoint "
                "folder (…/checkpoints/last/pretrained_model, or pretrained/near-graph-<dataset>)."
            )
        from lerobot.configs import PreTrainedConfig

        source_cfg = PreTrainedConfig.from_pretrained(path)  # the config alone: its weights are read below
        differ = [
            f"--policy.{k}={json.dumps(getattr(source_cfg, k))}"
            for k in NEAR_SETTINGS
            if getattr(source_cfg, k) != getattr(self.config, k)
        ]
        if differ:
            raise ConfigError(
                f"near_weights_path={path} was trained with other NEaR settings than this config's: give "
                f"{' '.join(differ)} (its config.json's)."
            )
        check_same_data(
            checkpoint_state_stats(path, source_cfg),
            dataset_stats,
            "this training dataset",
            path,
            flag="--dataset.root (or near_weights_path the checkpoint of this dataset)",
            within_std=SAME_DATA_WITHIN_STD,
        )
        tensors = {k: v for k, v in load_file(weights).items() if k.startswith(NEAR_PARTS)}
        own = {k: v for k, v in self.state_dict().items() if k.startswith(NEAR_PARTS)}
        wrong = sorted(k for k in own if k not in tensors or tuple(tensors[k].shape) != tuple(own[k].shape))
        if wrong:
            raise CheckpointError(
                f"near_weights_path={path}: its NEaR does not fit this config ({', '.join(wrong[:4])} "
                "missing or of another shape): give the same --policy.dim_model, n_layers, n_heads, "
                "dim_feedforward, horizon and inverse_dynamics_hidden_dims as its config.json."
            )
        self.load_state_dict(tensors, strict=False)
        for module in (self.energy, self.inverse_dynamics):
            module.requires_grad_(False)
        self.log_step_size.requires_grad_(False)
        logger.info("near_landmarks: NEaR's weights from %s, held fixed; the distance trains", path)

    def get_optim_params(self):
        if self.near_frozen:
            return [{"params": list(self.distance.parameters())}]
        return super().get_optim_params()

    @torch.no_grad()
    def update(self):
        """NEaR's EMA and step count (unless NEaR is held fixed); the cached distances follow the new
        weights."""
        if not self.near_frozen:
            super().update()
        self._forget_goals()

    @with_rank_draws
    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        if self._pairs is None:
            raise RuntimeError(
                "near_landmarks trains its distance on pairs of the dataset's frames, but this policy was "
                "built without one: create it with make_policy(cfg, ds_meta=...) (lerobot-train does)."
            )
        state = batch[OBS_STATE]
        self.memory = self._pairs.memory = self._pairs.memory.to(state.device)
        pairs = self._pairs.sample(self.config.distance_batch_size)
        d_loss = distance_loss(self.distance, tuple(t.to(state.device) for t in pairs)).mean()
        weighted = self.config.distance_loss_weight * d_loss
        if self.near_frozen:
            loss = weighted if reduction == "mean" else weighted.expand(state.shape[0])
            return loss, host_logs({"distance_loss": d_loss})
        loss, logs = super().forward(batch, reduction)
        logs.update(host_logs({"distance_loss": d_loss}))
        return loss + weighted, logs

    # ------------------------------------------------------------------------------------------------
    # Planning
    # ------------------------------------------------------------------------------------------------
    def _forget_goals(self) -> None:
        self._to_goal: dict[bytes, np.ndarray] = {}

    def _landmarks_to_goal(self, goal: Tensor) -> np.ndarray:
        """(N,) every landmark's object-goal distance to ``goal`` (one row), cached per goal."""
        key = goal[self.goal_dim_index].float().cpu().numpy().tobytes()
        if key not in self._to_goal:
            if len(self._to_goal) >= GOALS_KEPT:
                self._to_goal.clear()
            marks = self.landmark_states
            steps = self.distance(marks, goal[None].expand(len(marks), -1), objects_only=True)
            self._to_goal[key] = steps.float().cpu().numpy()
        return self._to_goal[key]

    def _subgoals(self, state: Tensor, goal: Tensor, direct: np.ndarray) -> np.ndarray:
        """HIQL's choice (landmarks.py) per row: a landmark index, or THE_GOAL."""
        cfg = self.config
        from_state = self.distance.pairwise(state, self.landmark_states, objects_only=False).cpu().numpy()
        picks = [
            choose_subgoal(
                from_state[b],
                self._landmarks_to_goal(goal[b]),
                float(direct[b]),
                cfg.landmark_reach_steps,
                cfg.landmark_neighbors,
                cfg.landmark_min_gain,
            )
            for b in range(len(state))
        ]
        return np.array(picks, dtype=np.int64)

    def planning_goal(self, state: Tensor, goal: Tensor) -> tuple[Tensor, dict]:
        """(B, D) normalized state and goal -> the goal NEaR plans toward per row (the episode's goal when it
        is within reach or no landmark is nearer it, else the goal with its goal dims set to the landmark's),
        and the choice: where the state's objects are, the landmark and the cost-to-go d(s, g)."""
        cfg = self.config
        if cfg.landmarks_built is None or cfg.landmarks_built.num_landmarks == 0 or cfg.goal_dims is None:
            raise ConfigError(
                "this near_landmarks policy holds no landmarks: they are drawn from a training dataset "
                "(lerobot-train --policy.type=near_landmarks --dataset.root=<dataset>)."
            )
        with torch.inference_mode(False), torch.no_grad():
            state, goal = state.float().clone(), goal.float().clone()
            direct = self.distance(state, goal, objects_only=True).cpu().numpy()
            sub = self._subgoals(state, goal, direct)
        marks = self.landmark_states
        target = goal  # a copy already (above)
        far = np.flatnonzero(sub != THE_GOAL)
        if len(far):
            rows = torch.as_tensor(far, device=goal.device)
            dims = self.goal_dim_index
            chosen = marks[torch.as_tensor(sub[far], device=goal.device)][:, dims]
            target[rows[:, None], dims[None, :]] = chosen.to(target.dtype)
        info = {
            "objects": state[:, self.goal_dim_index].cpu(),
            "subgoal_landmark": torch.as_tensor(sub),
            "cost_to_go": torch.as_tensor(direct),
        }
        return target, info
