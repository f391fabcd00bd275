"""Goal-directed planning as constrained energy minimisation (paper Eq. 9-12).

Candidates differ in the token t_g that holds the goal; every candidate (and every noise draw of it)
is refined in one batched pass, and the lowest-energy trajectory wins.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from lerobot_near.policies.near.energy import TrajectoryEnergy, boundary_mask, refine


@dataclass
class Plan:
    """The chosen trajectory per batch row, and what the choice was made from (Fig. 4 and 5)."""

    trajectory: Tensor  # (B, L, D) normalized states, tau* of Eq. 12
    energies: Tensor  # (B, C, N) final energy of every candidate t_g and noise draw
    goal_indices: Tensor  # (C,) candidate t_g, or (B, C): each row's own
    chosen_goal_index: Tensor  # (B,) t_g of tau*


def plan(
    energy: TrajectoryEnergy,
    prefix: Tensor,
    goal: Tensor,
    goal_indices: list[int] | Tensor,
    horizon: int,
    step_size: Tensor,
    n_steps: int,
    samples_per_candidate: int = 1,
    goal_dims: Tensor | None = None,
    energy_grad: str = "autograd",
    init: Tensor | None = None,
    init_alpha: float = 0.0,
) -> Plan:
    """prefix (B, P, D) and goal (B, D), normalized -> the minimum-energy plan per row.

    ``goal_indices``: the candidate t_g, shared (C,) or per row (B, C). ``goal_dims`` (D,): the goal's fixed
    dims (None: all). ``init`` (B, L, D): free states start at
    sqrt(init_alpha) init + sqrt(1 - init_alpha) eps (a warm start) instead of noise."""
    b, p, d = prefix.shape
    candidates = torch.as_tensor(goal_indices, device=prefix.device)
    per_row = candidates.expand(b, -1) if candidates.dim() == 1 else candidates
    c, n = per_row.shape[1], samples_per_candidate
    rows = b * c * n
    goal_index = per_row[:, :, None].expand(b, c, n).reshape(rows)
    fixed = prefix.new_zeros(rows, horizon, d)
    fixed[:, :p] = prefix.repeat_interleave(c * n, dim=0)
    fixed[torch.arange(rows, device=prefix.device), goal_index] = goal.repeat_interleave(c * n, dim=0)
    free, token_types = boundary_mask(goal_index, horizon, d, p, goal_dims)
    noise = torch.randn_like(fixed)  # Eq. 9: masked states are pure noise
    if init is not None:
        noise = init_alpha**0.5 * init.repeat_interleave(c * n, dim=0) + (1 - init_alpha) ** 0.5 * noise
    start = torch.where(free, noise, fixed)
    final = refine(
        energy,
        start,
        fixed,
        free,
        token_types,
        step_size,
        n_steps,
        create_graph=False,
        energy_grad=energy_grad,
    )[-1].states
    with torch.no_grad():
        final_energy = energy(final, free, token_types).view(b, c * n)
    best = final_energy.argmin(dim=1)  # Eq. 12
    trajectory = final.view(b, c * n, horizon, d)[torch.arange(b, device=prefix.device), best]
    return Plan(
        trajectory=trajectory.detach(),
        energies=final_energy.view(b, c, n),
        goal_indices=candidates,
        chosen_goal_index=per_row[torch.arange(b, device=prefix.device), best // n],
    )
