"""An in-memory copy of a LeRobotDataset's states, indexed by LeRobot's absolute frame ``index``.

Why: NEaR trains on strided windows of 16 states (120 env steps) and goal-conditioned baselines relabel
goals from anywhere later in the episode. Asking LeRobot for such windows through ``delta_timestamps``
costs milliseconds per item and makes training data-bound. Instead the dataloader hands over single
frames and the policy gathers windows here (a few microseconds per batch), always inside the frame's own
episode. 1M frames x 28 float32 is 112 MB.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch
from lerobot.utils.constants import OBS_STATE


class StateMemory:
    """States of every frame plus the [start, end) frame range of its episode."""

    def __init__(self, states: torch.Tensor, episode_start: torch.Tensor, episode_end: torch.Tensor):
        if not (len(states) == len(episode_start) == len(episode_end)):
            raise ValueError("states, episode_start and episode_end must have one row per frame.")
        self.states = states
        self.episode_start = episode_start
        self.episode_end = episode_end

    @classmethod
    def from_episodes(cls, episodes: list[np.ndarray]) -> StateMemory:
        """Memory over consecutive episodes (arrays of shape (T_i, D)), indices 0..sum(T_i)-1."""
        lengths = np.array([len(e) for e in episodes])
        ends = np.cumsum(lengths)
        starts = ends - lengths
        states = torch.as_tensor(np.concatenate(episodes), dtype=torch.float32)
        start = torch.as_tensor(np.repeat(starts, lengths), dtype=torch.long)
        end = torch.as_tensor(np.repeat(ends, lengths), dtype=torch.long)
        return cls(states, start, end)

    @classmethod
    def from_dataset_meta(cls, meta, key: str = OBS_STATE) -> StateMemory:
        """Read ``key`` of every frame from the dataset's parquet files (LeRobotDataset v3.0 layout)."""
        root = Path(meta.root)
        files = sorted((root / "data").glob("**/*.parquet"))
        if not files:
            raise FileNotFoundError(
                f"No parquet data files under {root / 'data'}; is {root} a LeRobotDataset?"
            )
        index_parts, state_parts = [], []
        for f in files:
            table = pq.read_table(f, columns=["index", key])
            index_parts.append(table.column("index").to_numpy())
            flat = pc.list_flatten(table.column(key)).to_numpy(zero_copy_only=False)
            state_parts.append(flat.reshape(len(table), -1))
        index = np.concatenate(index_parts)
        states = np.zeros((int(index.max()) + 1, state_parts[0].shape[1]), dtype=np.float32)
        states[index] = np.concatenate(state_parts)
        start = np.zeros(len(states), dtype=np.int64)
        end = np.zeros(len(states), dtype=np.int64)
        eps = meta.episodes
        for s, e in zip(eps["dataset_from_index"], eps["dataset_to_index"], strict=True):
            start[s:e], end[s:e] = s, e
        return cls(torch.from_numpy(states), torch.from_numpy(start), torch.from_numpy(end))

    def __len__(self) -> int:
        return len(self.states)

    def to(self, device: torch.device | str) -> StateMemory:
        if self.states.device == torch.device(device):
            return self
        return StateMemory(self.states.to(device), self.episode_start.to(device), self.episode_end.to(device))

    def clamp_in_episode(self, index: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
        """Absolute indices ``index[:, None] + offsets``, clamped to the episode of each ``index``."""
        index = index.long().reshape(-1, 1)
        target = index + offsets.long()
        lo = self.episode_start[index]
        hi = self.episode_end[index] - 1
        return torch.maximum(torch.minimum(target, hi), lo)

    def gather(self, index: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
        """States at ``index + offsets`` (offsets (B, K) or (K,)), clamped to the episode: (B, K, D)."""
        if offsets.dim() == 1:
            offsets = offsets.expand(index.numel(), -1)
        return self.states[self.clamp_in_episode(index, offsets)]

    def respread(self, index: torch.Tensor, span_from: int, span_to: int) -> torch.Tensor:
        """Map frames drawn uniformly among those with ``span_from`` frames after them in their episode to
        frames spread evenly over those with ``span_to`` after them (the episode's first frame if none
        has)."""
        index = index.long()
        start, end = self.episode_start[index], self.episode_end[index]
        n_from = (end - start - span_from).clamp(min=1)
        n_to = (end - start - span_to).clamp(min=1)
        return start + torch.minimum((index - start) * n_to // n_from, n_to - 1)

    def steps_to_episode_end(self, index: torch.Tensor) -> torch.Tensor:
        """Number of frames after each ``index`` in its episode."""
        return self.episode_end[index.long()] - 1 - index.long()
