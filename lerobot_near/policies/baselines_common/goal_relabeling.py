"""Goal relabelling for the goal-conditioned baselines: OGBench's ``GCDataset`` on a ``StateMemory``.

LeRobot hands the policy single frames (``observation.state``, ``action``, ``index``); the goals, the next
state and the rewards are drawn here from the in-memory copy of the dataset, the way OGBench's
``impls/utils/datasets.py`` draws them from its arrays:

* a goal is the **current** frame, a **future** frame of the same episode (geometric offsets with
  ``P(k) = (1 - discount) * discount^(k - 1)``, k >= 1, or uniform over ``[t + 1, final]``), or a **random**
  frame of the dataset, mixed with the probabilities of a :class:`GoalMix`;
* "final" is the last frame whose successor is still in the episode (OGBench's compact datasets mark each
  episode's last row invalid: it is only ever a next observation). ``drop_n_last_frames = 1`` in the configs
  keeps LeRobot from sampling those frames, and random goals are never drawn from them;
* success is **index equality** (goal frame == current frame), never a state distance: it gives the
  reward (``0`` on success else ``-1`` with ``gc_negative``) and the mask (``0`` on success).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import torch
from lerobot.configs import NormalizationMode
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_near.core.errors import ConfigError
from lerobot_near.core.processor import feature_normalizer
from lerobot_near.core.state_memory import StateMemory


@dataclass(frozen=True)
class GoalMix:
    """Probabilities of the current / future / random goal, and how future goals are drawn."""

    p_curgoal: float
    p_trajgoal: float
    p_randomgoal: float
    geom_sample: bool

    def __post_init__(self):
        probs = (self.p_curgoal, self.p_trajgoal, self.p_randomgoal)
        if min(probs) < 0 or not math.isclose(sum(probs), 1.0, abs_tol=1e-6):
            raise ConfigError(
                f"goal probabilities (current, future, random) = {probs} must be >= 0 and sum to 1."
            )


class GoalRelabeler:
    """Draws goal frame indices for a batch of frame indices, inside the memory's episodes."""

    def __init__(self, memory: StateMemory, discount: float):
        if not 0.0 <= discount < 1.0:
            raise ValueError(f"discount must be in [0, 1), got {discount}.")
        self.memory = memory
        self.discount = discount
        frames = torch.arange(len(memory), device=memory.states.device)
        # Frames with a successor in their episode (holes in `index` have episode_end == 0: excluded too).
        self.valid_index = frames[frames < memory.episode_end - 1]
        if len(self.valid_index) == 0:
            raise ValueError(
                "The dataset has no frame with a successor in its episode (all episodes length 1?)."
            )

    def to(self, device: torch.device | str) -> GoalRelabeler:
        if self.memory.states.device == torch.device(device):
            return self
        # moved, not recomputed: the boolean-mask index of __init__ would be a host sync on a GPU
        moved = copy.copy(self)
        moved.memory, moved.valid_index = self.memory.to(device), self.valid_index.to(device)
        return moved

    # --- index arithmetic -----------------------------------------------------------------------------
    def final_index(self, index: torch.Tensor) -> torch.Tensor:
        """Last frame of ``index``'s episode that has a successor (``index`` itself if none is later)."""
        index = index.long()
        return torch.maximum(index, self.memory.episode_end[index] - 2)

    def next_index(self, index: torch.Tensor) -> torch.Tensor:
        """The successor frame, clamped to the episode."""
        index = index.long()
        return torch.minimum(index + 1, self.memory.episode_end[index] - 1)

    def random_index(self, n: int) -> torch.Tensor:
        pick = torch.randint(len(self.valid_index), (n,), device=self.valid_index.device)
        return self.valid_index[pick]

    def future_index(self, index: torch.Tensor, geom_sample: bool) -> torch.Tensor:
        """A later frame of the same episode, up to ``final_index`` (the frame itself when it is final)."""
        index = index.long()
        final = self.final_index(index)
        u = torch.rand(index.shape, device=index.device)
        if geom_sample:
            # Inverse CDF of numpy's geometric(p = 1 - discount): support {1, 2, ...}; 1 - u is in (0, 1].
            if self.discount == 0.0:
                offsets = torch.ones_like(index)
            else:
                offsets = torch.floor(torch.log1p(-u) / math.log(self.discount)).long() + 1
            return torch.minimum(index + offsets, final)
        # OGBench: round(min(t + 1, final) * u + final * (1 - u)), written on offsets so float32 stays exact.
        lo = (torch.minimum(index + 1, final) - index).float()
        hi = (final - index).float()
        return index + torch.round(lo * u + hi * (1 - u)).long()

    def sample(self, index: torch.Tensor, mix: GoalMix) -> torch.Tensor:
        """Goal frame indices, one per ``index``, mixed as OGBench's ``GCDataset.sample_goals``."""
        index = index.long()
        if mix.p_curgoal == 1.0:
            return index.clone()
        n = index.numel()
        future = self.future_index(index, mix.geom_sample)
        random = self.random_index(n).reshape(index.shape)
        p_future_given_not_current = mix.p_trajgoal / (1.0 - mix.p_curgoal)
        goal = torch.where(
            torch.rand(index.shape, device=index.device) < p_future_given_not_current, future, random
        )
        return torch.where(torch.rand(index.shape, device=index.device) < mix.p_curgoal, index, goal)

    def states(self, index: torch.Tensor) -> torch.Tensor:
        return self.memory.states[index.long()]


def goal_reward_and_mask(index: torch.Tensor, goal_index: torch.Tensor, gc_negative: bool):
    """OGBench's sparse goal reward from index equality: (reward, mask, success), all float (B,)."""
    success = (index.long() == goal_index.long()).float()
    reward = success - (1.0 if gc_negative else 0.0)
    return reward, 1.0 - success, success


class TrainingGoals:
    """What a baseline needs in training only: the relabeler, the state normalization of the batch and,
    for memory-fed batches (``batch_multiplier > 1``), every frame's action and its normalization.

    Built from ``dataset_meta`` (LeRobot passes it to the policy in training, never at eval) and kept as a
    plain attribute of the policy, so neither the states nor the stats end up in the checkpoint.
    """

    def __init__(
        self, relabeler: GoalRelabeler, normalize, actions: torch.Tensor | None = None, normalize_action=None
    ):
        if (actions is None) != (normalize_action is None):
            raise ValueError("actions and normalize_action go together.")
        if actions is not None and len(actions) != len(relabeler.memory):
            raise ValueError(f"{len(actions)} actions for {len(relabeler.memory)} frames.")
        self.relabeler = relabeler
        self.normalize = normalize
        self.actions = actions
        self.normalize_action = normalize_action

    @classmethod
    def from_dataset(
        cls,
        dataset_meta: Any,
        dataset_stats: dict[str, dict[str, Any]] | None,
        norm_map: dict[str, NormalizationMode],
        state_std_floor: float,
        discount: float,
        with_actions: bool = False,
    ) -> TrainingGoals:
        stats = dataset_stats if dataset_stats is not None else getattr(dataset_meta, "stats", None)
        normalize = feature_normalizer(stats, OBS_STATE, norm_map["STATE"], state_std_floor)
        memory = StateMemory.from_dataset_meta(dataset_meta)
        if not with_actions:
            return cls(GoalRelabeler(memory, discount), normalize)
        normalize_action = feature_normalizer(stats, ACTION, norm_map["ACTION"], state_std_floor)
        actions = StateMemory.from_dataset_meta(dataset_meta, key=ACTION).states
        return cls(GoalRelabeler(memory, discount), normalize, actions, normalize_action)

    def to(self, device: torch.device | str) -> TrainingGoals:
        relabeler = self.relabeler.to(device)
        if relabeler is self.relabeler:
            return self
        actions = None if self.actions is None else self.actions.to(device)
        return TrainingGoals(relabeler, self.normalize, actions, self.normalize_action)

    def goal_states(self, goal_index: torch.Tensor) -> torch.Tensor:
        """Normalized states of the given frames, exactly as the preprocessor normalizes the batch."""
        return self.normalize(self.relabeler.states(goal_index))

    def draw_frames(self, n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``n`` training frames drawn uniformly with replacement over the frames that have a successor
        (OGBench's ``Dataset.sample``, and the frames LeRobot's sampler yields with ``drop_n_last_frames=1``):
        their index, normalized state and normalized action, as the preprocessor would have made them."""
        if self.actions is None:
            raise RuntimeError("draw_frames needs the actions: build TrainingGoals with with_actions=True.")
        index = self.relabeler.random_index(n)
        return index, self.goal_states(index), self.normalize_action(self.actions[index])
