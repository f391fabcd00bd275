"""Inverse dynamics a_t = f_phi(s_t, s_{t+j} - s_t, j / stride) (paper Eq. 7 and 13, one measured departure).

The paper writes f(s_t, s_{t+1}); with strided tokens the plan's next token lies ``stride`` env steps
ahead, and between two replanning calls the agent is 1..stride steps short of it. Conditioning on the
remaining gap j lets one model act from every step on the *current* state, so control stays closed-loop.

The model reads the step to its target, ``target - state``, where Eq. 7 reads the target itself: the same
information (an input layer fed (s, t) is exactly one fed (s, t - s), since W_s s + W_t t =
(W_s + W_t) s + W_t (t - s)), but the step is what the action follows. Where the state lies far outside
the data (puzzle's wrist above 2 rad), a model fed the target answered with the wrong-sign action; fed the
step, it did not (benchmarks/reports/cpu-1h/far_goal.md, section 5).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


class InverseDynamics(nn.Module):
    def __init__(self, state_dim: int, action_dim: int, hidden_dims: tuple[int, ...] = (256, 256, 256)):
        super().__init__()
        layers, width = [], 2 * state_dim + 1
        for h in hidden_dims:
            layers += [nn.Linear(width, h), nn.LayerNorm(h), nn.GELU()]
            width = h
        layers.append(nn.Linear(width, action_dim))
        self.step_mlp = nn.Sequential(*layers)

    def forward(self, state: Tensor, target: Tensor, gap_fraction: Tensor) -> Tensor:
        """state, target (B, D); gap_fraction (B,) = j / stride in (0, 1] -> action (B, A)."""
        gap = gap_fraction.reshape(-1, 1).to(state.dtype)
        return self.step_mlp(torch.cat([state, target - state, gap], dim=-1))
