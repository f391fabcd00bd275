"""The learned far-goal distance: d(s, g), the env steps from a full state s (arm included) to a goal g.

Learnt by regression on pairs of the data's own episodes, with no actions, rewards or bootstrapping (a TD
value over 1M frames learns slowly on one core: benchmarks/reports/cpu-1h/far_goal.md §9):

* a **state goal** g = s_j, a later frame of the same episode: the target is the gap j - i;
* an **object goal** g = the goal dims of s_j (what OGBench's goals and success tests fix; the goal's arm is
  random): the target is the first frame k >= i whose objects are within the success radius of s_j's (the
  objects often rest for hundreds of frames, and the gap would count that wait as distance);
* a **random** frame of another place in the data: the target is the cap ``max_steps`` ("far"), so pairs
  the episodes never join get no shortcut.

Every target is capped at ``max_steps`` and regressed in log1p units, where short distances keep their
resolution.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lerobot_near.core.state_memory import StateMemory
from lerobot_near.policies.baselines_common.networks import MLP


class TemporalDistance(nn.Module):
    """d(s, g) >= 0 in env steps. ``objects_only`` rows read only the goal's goal dims (the rest is zeroed,
    and a flag tells the network which kind of goal it sees)."""

    def __init__(self, state_dim: int, goal_dims: list[int], hidden_dims: tuple[int, ...], max_steps: float):
        super().__init__()
        mask = torch.zeros(state_dim)
        mask[list(goal_dims)] = 1.0
        self.register_buffer("goal_mask", mask, persistent=False)
        self.max_steps = float(max_steps)
        self.net = MLP(2 * state_dim + 1, (*hidden_dims, 1), layer_norm=True)

    def log_steps(self, state: Tensor, goal: Tensor, objects_only: Tensor) -> Tensor:
        """log1p of the distance, (B,): the regressed quantity."""
        flag = objects_only.to(state.dtype)[:, None]
        goal = torch.where(flag.bool(), goal * self.goal_mask, goal)
        return F.softplus(self.net(torch.cat([state, goal, flag], dim=-1))[:, 0])

    def forward(self, state: Tensor, goal: Tensor, objects_only: bool | Tensor = True) -> Tensor:
        if not torch.is_tensor(objects_only):
            objects_only = torch.full((len(state),), objects_only, dtype=torch.bool, device=state.device)
        return torch.expm1(self.log_steps(state, goal, objects_only)).clamp(max=self.max_steps)

    def pairwise(self, states: Tensor, goals: Tensor, objects_only: bool, chunk: int = 65536) -> Tensor:
        """d(states[i], goals[j]) for every pair, (N, M), in chunks of ``chunk`` pairs."""
        n, m = len(states), len(goals)
        out = torch.empty(n, m, dtype=states.dtype, device=states.device)
        rows = max(1, chunk // max(m, 1))
        for i in range(0, n, rows):
            s = states[i : i + rows]
            pairs_s = s[:, None].expand(-1, m, -1).reshape(-1, s.shape[-1])
            pairs_g = goals[None].expand(len(s), -1, -1).reshape(-1, goals.shape[-1])
            out[i : i + rows] = self(pairs_s, pairs_g, objects_only).reshape(len(s), m)
        return out


class DistancePairs:
    """Training pairs from the in-memory dataset (NEaR's normalized states): state, goal, kind, target."""

    def __init__(
        self,
        memory: StateMemory,
        goal_dims: list[int],
        tolerance: Tensor,
        max_steps: int,
        p_objects: float = 0.5,
        p_random: float = 0.2,
    ):
        self.memory, self.max_steps = memory, int(max_steps)
        self.goal_dims = torch.as_tensor(list(goal_dims), dtype=torch.long)
        self.tolerance = torch.as_tensor(tolerance, dtype=memory.states.dtype)  # per goal dim, normalized
        self.p_objects, self.p_random = p_objects, p_random

    def sample(
        self, n: int, generator: torch.Generator | None = None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        mem, cap = self.memory, self.max_steps
        start = torch.randint(len(mem), (n,), generator=generator)
        last = mem.episode_end[start] - 1
        gap = torch.randint(cap + 1, (n,), generator=generator)
        end = torch.minimum(start + gap, last)
        target = (end - start).float()
        objects_only = torch.rand(n, generator=generator) < self.p_objects
        if objects_only.any():
            rows = torch.nonzero(objects_only)[:, 0]
            target[rows] = self._first_arrival(start[rows], end[rows]).float()
        far = torch.rand(n, generator=generator) < self.p_random
        if far.any():
            end = torch.where(far, torch.randint(len(mem), (n,), generator=generator), end)
            target = torch.where(far, torch.full_like(target, cap), target)
        return mem.states[start], mem.states[end], objects_only, target

    def _first_arrival(self, start: Tensor, end: Tensor) -> Tensor:
        """Steps from ``start`` to the first frame (up to ``end``) whose goal dims are all within tolerance
        of ``end``'s."""
        span = int((end - start).max()) + 1
        frames = torch.minimum(start[:, None] + torch.arange(span), end[:, None])  # (B, span)
        objects = self.memory.states[:, self.goal_dims]
        off = (objects[frames] - objects[end][:, None]).abs() / self.tolerance  # (B, span, G)
        arrived = (off <= 1.0).all(-1)  # the last column (frame end) always arrives
        return frames.gather(1, arrived.float().argmax(1, keepdim=True))[:, 0] - start


def distance_loss(model: TemporalDistance, batch: tuple[Tensor, Tensor, Tensor, Tensor]) -> Tensor:
    """Mean squared error in log1p(steps) units, per sample (B,)."""
    state, goal, objects_only, target = batch
    return (model.log_steps(state, goal, objects_only) - torch.log1p(target.clamp(max=model.max_steps))).pow(
        2
    )
