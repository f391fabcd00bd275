"""The trajectory energy E_theta(s; M) and its gradient refinement (paper Eq. 2, 4-5 and 11).

Attention is written out (matmul + softmax) so that the second-order autograd the training step needs
(``create_graph=True`` inside each refinement step) works on every device: PyTorch's fused attention
kernels have no double backward on the CPU.

``TrajectoryEnergy.energy_and_grad`` writes grad_s E out by hand (the transformer's vector-Jacobian product
as ordinary ops). Training then needs only first-order autograd through those ops, which is what
``torch.compile`` (AOTAutograd) can fuse; autograd's double backward cannot be compiled. It is the same
gradient (checked against autograd in the tests), so the objective of Eq. 4-6 is unchanged.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# Token types: the fixed prefix (current state and history), the goal token, free (refined) tokens.
TOKEN_PREFIX, TOKEN_GOAL, TOKEN_FREE = 0, 1, 2
TOKEN_TYPES = 3


class SelfAttention(nn.Module):
    """Bidirectional (non-causal) multi-head attention, differentiable twice."""

    def __init__(self, dim: int, n_heads: int, dropout: float):
        super().__init__()
        self.n_heads = n_heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.dropout = dropout

    def forward(self, x: Tensor) -> Tensor:
        return self.forward_saving(x)[0]

    def forward_saving(self, x: Tensor) -> tuple[Tensor, tuple]:
        """forward(x), and what ``vjp`` needs (which assumes no dropout: see has_analytic_grad)."""
        b, n, d = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.n_heads, d // self.n_heads).permute(2, 0, 3, 1, 4)
        attn = torch.softmax(q @ k.transpose(-2, -1) / math.sqrt(q.shape[-1]), dim=-1)
        attn = F.dropout(attn, self.dropout, self.training)
        out = self.proj((attn @ v).transpose(1, 2).reshape(b, n, d))
        return out, (q, k, v, attn, 1.0 / math.sqrt(q.shape[-1]))

    def vjp(self, grad_out: Tensor, saved: tuple) -> Tensor:
        """d(out)/d(x)^T grad_out, as differentiable ops."""
        q, k, v, attn, scale = saved
        b, h, n, dh = q.shape
        grad_o = (grad_out @ self.proj.weight).view(b, n, h, dh).transpose(1, 2)
        grad_attn = grad_o @ v.transpose(-2, -1)
        grad_v = attn.transpose(-2, -1) @ grad_o
        grad_scores = attn * (grad_attn - (grad_attn * attn).sum(dim=-1, keepdim=True)) * scale
        grad_q = grad_scores @ k
        grad_k = grad_scores.transpose(-2, -1) @ q
        grad_qkv = torch.stack([grad_q, grad_k, grad_v]).permute(1, 3, 0, 2, 4).reshape(b, n, 3 * h * dh)
        return grad_qkv @ self.qkv.weight


def _layer_norm_saving(norm: nn.LayerNorm, x: Tensor) -> tuple[Tensor, tuple]:
    """norm(x), and the normalised input and 1/sigma that its vjp needs."""
    mean = x.mean(dim=-1, keepdim=True)
    centred = x - mean
    rstd = torch.rsqrt(centred.pow(2).mean(dim=-1, keepdim=True) + norm.eps)
    xhat = centred * rstd
    y = xhat * norm.weight
    return (y if norm.bias is None else y + norm.bias), (xhat, rstd)


def _layer_norm_vjp(norm: nn.LayerNorm, grad_out: Tensor, saved: tuple) -> Tensor:
    xhat, rstd = saved
    g = grad_out * norm.weight
    return rstd * (g - g.mean(dim=-1, keepdim=True) - xhat * (g * xhat).mean(dim=-1, keepdim=True))


def _gelu_and_slope(u: Tensor) -> tuple[Tensor, Tensor]:
    """Exact (erf) GELU, as nn.GELU(), and its derivative Phi(u) + u phi(u)."""
    cdf = 0.5 * (1.0 + torch.erf(u * (1.0 / math.sqrt(2.0))))
    pdf = torch.exp(-0.5 * u * u) * (1.0 / math.sqrt(2.0 * math.pi))
    return u * cdf, cdf + u * pdf


class Block(nn.Module):
    """Pre-LN transformer block with a GELU MLP (smooth, so the energy has useful second derivatives)."""

    def __init__(self, dim: int, n_heads: int, dim_feedforward: int, dropout: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = SelfAttention(dim, n_heads, dropout)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(
            nn.Linear(dim, dim_feedforward), nn.GELU(), nn.Dropout(dropout), nn.Linear(dim_feedforward, dim)
        )

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))

    def forward_saving(self, x: Tensor) -> tuple[Tensor, tuple]:
        a, norm1 = _layer_norm_saving(self.norm1, x)
        y, attn = self.attn.forward_saving(a)
        x = x + y
        c, norm2 = _layer_norm_saving(self.norm2, x)
        hidden, slope = _gelu_and_slope(self.mlp[0](c))
        return x + self.mlp[3](hidden), (norm1, attn, norm2, slope)

    def vjp(self, grad_out: Tensor, saved: tuple) -> Tensor:
        norm1, attn, norm2, slope = saved
        grad_c = ((grad_out @ self.mlp[3].weight) * slope) @ self.mlp[0].weight
        grad_x = grad_out + _layer_norm_vjp(self.norm2, grad_c, norm2)
        return grad_x + _layer_norm_vjp(self.norm1, self.attn.vjp(grad_x, attn), norm1)


class TrajectoryEnergy(nn.Module):
    """E_theta(s; M): one scalar per trajectory of L states (Eq. 2).

    Each token sees its state, which of its elements are fixed (the element mask M), its token type and
    its position. ``head="ae"`` gives E = 0.5 * ||s - f(s; M)||^2 summed over the trajectory (a denoising
    autoencoder energy); ``head="scalar"`` gives E = sum_k w . h_k with w zero-initialised (EBT style).
    """

    def __init__(
        self,
        state_dim: int,
        horizon: int,
        dim: int = 128,
        n_layers: int = 4,
        n_heads: int = 4,
        dim_feedforward: int = 512,
        dropout: float = 0.0,
        head: str = "ae",
    ):
        super().__init__()
        self.head_type = head
        self.input_proj = nn.Linear(2 * state_dim, dim)
        self.position = nn.Parameter(torch.randn(horizon, dim) * 0.02)
        self.token_type = nn.Embedding(TOKEN_TYPES, dim)
        self.blocks = nn.ModuleList(Block(dim, n_heads, dim_feedforward, dropout) for _ in range(n_layers))
        # A scalar head turns the final norm's bias into a constant energy offset, invisible to grad_s E.
        self.norm = nn.LayerNorm(dim, bias=head == "ae")
        if head == "ae":
            self.head = nn.Linear(dim, state_dim)
        else:
            self.head = nn.Linear(dim, 1, bias=False)
            nn.init.zeros_(self.head.weight)

    def forward(self, states: Tensor, free: Tensor, token_types: Tensor) -> Tensor:
        """states (B, L, D), free (B, L, D) bool, token_types (B, L) long -> energies (B,)."""
        h = self._embed(states, free, token_types)
        for block in self.blocks:
            h = block(h)
        out = self.head(self.norm(h))
        if self.head_type == "ae":
            return 0.5 * (states - out).pow(2).sum(dim=(1, 2))
        return out.sum(dim=(1, 2))

    def _embed(self, states: Tensor, free: Tensor, token_types: Tensor) -> Tensor:
        """Each token's input: its state and which of its elements are fixed, its type and its position."""
        h = self.input_proj(torch.cat([states, free.to(states.dtype)], dim=-1))
        return h + self.position + self.token_type(token_types)

    @property
    def has_analytic_grad(self) -> bool:
        """``energy_and_grad`` computes the gradient of the network as defined; dropout in training is the
        one thing it leaves out."""
        return not (self.training and any(b.attn.dropout > 0 for b in self.blocks))

    def energy_and_grad(self, states: Tensor, free: Tensor, token_types: Tensor) -> tuple[Tensor, Tensor]:
        """(E(s), grad_s E(s)) with the gradient written out as ops (the network's vjp), so a loss on the
        refined states trains theta with first-order autograd and the whole step can be compiled."""
        h = self._embed(states, free, token_types)
        saved = []
        for block in self.blocks:
            h, s = block.forward_saving(h)
            saved.append(s)
        hn, norm = _layer_norm_saving(self.norm, h)
        if self.head_type == "ae":
            residual = states - self.head(hn)
            energy = 0.5 * residual.pow(2).sum(dim=(1, 2))
            grad_hn = -residual @ self.head.weight
        else:
            energy = self.head(hn).sum(dim=(1, 2))
            grad_hn = self.head.weight.expand_as(hn)
        grad_h = _layer_norm_vjp(self.norm, grad_hn, norm)
        for block, s in zip(reversed(self.blocks), reversed(saved), strict=True):
            grad_h = block.vjp(grad_h, s)
        grad = grad_h @ self.input_proj.weight[:, : states.shape[-1]]
        return energy, (grad + residual if self.head_type == "ae" else grad)


def boundary_mask(
    goal_index: Tensor,
    horizon: int,
    state_dim: int,
    prefix_length: int,
    goal_dims: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """The mask M of Eq. 5 per element (True = free) and the token types, for one goal index per row.

    The prefix tokens and the goal token (on ``goal_dims``: (D,) or one row per sample (B, D); all dims when
    None) are fixed; everything else, tokens after the goal included, is free.
    """
    b, device = goal_index.shape[0], goal_index.device
    positions = torch.arange(horizon, device=device)
    is_goal = positions[None, :] == goal_index[:, None]  # (B, L)
    token_types = torch.full((b, horizon), TOKEN_FREE, dtype=torch.long, device=device)
    token_types[is_goal] = TOKEN_GOAL
    token_types[:, :prefix_length] = TOKEN_PREFIX
    free = torch.ones(b, horizon, state_dim, dtype=torch.bool, device=device)
    free[:, :prefix_length] = False
    goal_fixed = torch.ones(state_dim, dtype=torch.bool, device=device) if goal_dims is None else goal_dims
    free &= ~(is_goal[:, :, None] & goal_fixed.reshape(-1, 1, state_dim))
    return free, token_types


ENERGY_GRADS = ("autograd", "analytic", "compiled")


@functools.cache
def _compiled_energy_and_grad():
    """One compiled ``energy_and_grad`` per process (inductor specialises it per module and shape)."""
    return torch.compile(TrajectoryEnergy.energy_and_grad, dynamic=False)


@dataclass
class RefinementStep:
    """One step of Eq. 4/11: the states after the step and the energy/gradient at its input."""

    states: Tensor
    energy: Tensor
    grad_norm: Tensor


def refine(
    energy: TrajectoryEnergy,
    states: Tensor,
    fixed_values: Tensor,
    free: Tensor,
    token_types: Tensor,
    step_size: Tensor,
    n_steps: int,
    create_graph: bool,
    energy_grad: str = "autograd",
) -> list[RefinementStep]:
    """Gradient descent on E under boundary constraints (Eq. 4-5 in training, Eq. 11 at inference).

    Each step starts from ``stopgrad(s^k)`` (Eq. 4), so no gradient flows through the chain; with
    ``create_graph`` the loss on ``s^{k+1}`` still trains theta and eta through grad_s E (second order).
    Fixed elements are re-imposed from ``fixed_values`` after every step (Eq. 5), bit-exactly.
    ``energy_grad`` (one of ENERGY_GRADS): "autograd" takes grad_s E from autograd (double backward when
    training); "analytic" from ``energy.energy_and_grad`` (first-order autograd only); "compiled" runs that
    through ``torch.compile``. With dropout on in training, autograd is used whatever the choice.
    """
    if energy_grad not in ENERGY_GRADS:
        raise ValueError(f"energy_grad must be one of {ENERGY_GRADS}, got {energy_grad!r}")
    steps = []
    analytic = energy_grad != "autograd" and energy.has_analytic_grad
    energy_and_grad = (
        _compiled_energy_and_grad() if energy_grad == "compiled" else TrajectoryEnergy.energy_and_grad
    )
    with torch.set_grad_enabled(create_graph) if analytic else torch.enable_grad():
        for _ in range(n_steps):
            x = states.detach()
            if analytic:
                e, grad = energy_and_grad(energy, x, free, token_types)
            else:
                x.requires_grad_(True)
                e = energy(x, free, token_types)
                (grad,) = torch.autograd.grad(e.sum(), x, create_graph=create_graph)
            states = torch.where(free, x - step_size * grad, fixed_values)
            steps.append(RefinementStep(states, e, grad.detach().flatten(1).norm(dim=1)))
    return steps
