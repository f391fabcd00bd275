"""The networks of OGBench's ``impls/utils/networks.py`` in PyTorch: MLP, Gaussian goal-conditioned actor,
goal-conditioned value / critic (optionally an ensemble).

Initialisation follows the reference: every kernel uses ``variance_scaling(scale, 'fan_avg', 'uniform')``
(Xavier-uniform with gain sqrt(scale); scale 1 for hidden and value layers, 1e-2 for the actor's mean
head), biases start at zero. Activations are flax's default GELU (tanh approximation); LayerNorm (eps 1e-6,
flax's default) comes *after* the activation, as in the reference MLP.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


def _variance_scaling_(layer: nn.Linear, scale: float) -> nn.Linear:
    nn.init.xavier_uniform_(layer.weight, gain=math.sqrt(scale))
    nn.init.zeros_(layer.bias)
    return layer


class MLP(nn.Sequential):
    """Linear layers of sizes ``dims``; GELU (then LayerNorm if asked) after each but the last,
    and after the last too when ``activate_final``."""

    def __init__(
        self, in_dim: int, dims: Sequence[int], activate_final: bool = False, layer_norm: bool = False
    ):
        layers: list[nn.Module] = []
        for i, size in enumerate(dims):
            layers.append(_variance_scaling_(nn.Linear(in_dim, size), 1.0))
            if i + 1 < len(dims) or activate_final:
                layers.append(nn.GELU(approximate="tanh"))
                if layer_norm:
                    layers.append(nn.LayerNorm(size, eps=1e-6))
            in_dim = size
        super().__init__(*layers)


class GaussianActor(nn.Module):
    """pi(a | s, g) = N(mean(s, g), diag(std)^2) with a constant (1) or learned state-independent std."""

    def __init__(
        self,
        state_dim: int,
        goal_dim: int,
        action_dim: int,
        hidden_dims: Sequence[int],
        const_std: bool = True,
        log_std_min: float = -5.0,
        log_std_max: float = 2.0,
        final_init_scale: float = 1e-2,
    ):
        super().__init__()
        self.trunk = MLP(state_dim + goal_dim, hidden_dims, activate_final=True)
        self.mean_head = _variance_scaling_(nn.Linear(hidden_dims[-1], action_dim), final_init_scale)
        self.const_std = const_std
        self.log_std_min, self.log_std_max = log_std_min, log_std_max
        if not const_std:
            self.log_stds = nn.Parameter(torch.zeros(action_dim))

    def forward(self, state: torch.Tensor, goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, std), both (B, A)."""
        mean = self.mean_head(self.trunk(torch.cat([state, goal], dim=-1)))
        if self.const_std:
            log_std = torch.zeros_like(mean)
        else:
            log_std = self.log_stds.clamp(self.log_std_min, self.log_std_max).expand_as(mean)
        return mean, log_std.exp()


def gaussian_log_prob(mean: torch.Tensor, std: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Log-density of a diagonal Gaussian, summed over the last dim: (B,)."""
    z = (x - mean) / std
    return (-0.5 * z.pow(2) - std.log() - 0.5 * math.log(2 * math.pi)).sum(-1)


class GCValue(nn.Module):
    """V(s, g) or Q(s, g, a): an MLP with a scalar head; ``ensemble`` > 1 stacks independent copies."""

    def __init__(self, in_dim: int, hidden_dims: Sequence[int], layer_norm: bool = True, ensemble: int = 1):
        super().__init__()
        self.nets = nn.ModuleList(
            MLP(in_dim, (*hidden_dims, 1), layer_norm=layer_norm) for _ in range(ensemble)
        )

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        """(B,) for a single net, (ensemble, B) for an ensemble."""
        x = torch.cat(inputs, dim=-1)
        out = torch.stack([net(x).squeeze(-1) for net in self.nets])
        return out[0] if len(self.nets) == 1 else out
