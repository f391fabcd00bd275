"""The trajectory energy E_theta(s; M) and its gradient refinement (paper Eq. 2, 4-5 and 11).

Attention is written out (matmul + softmax) so that the second-order autograd the training step needs
(``create_graph=True`` inside each refinement step) works on every device: PyTorch's fused attention
kernels have no double backward on the CPU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# Token types: the fixed prefix (current state and history), the goal token, free (refined) tokens.
TOKEN_PREFIX, TOKEN_GOAL, TOKEN_FREE = 0, 1, 2


class SelfAttention(nn.Module):
    """Bidirectional (non-causal) multi-head attention, differentiable twice."""

    def __init__(self, dim: int, n_heads: int, dropout: float):
        super().__init__()
        self.n_heads = n_heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.dropout = dropout

    def forward(self, x: Tensor) -> Tensor:
        b, n, d = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.n_heads, d // self.n_heads).permute(2, 0, 3, 1, 4)
        attn = torch.softmax(q @ k.transpose(-2, -1) / math.sqrt(q.shape[-1]), dim=-1)
        attn = F.dropout(attn, self.dropout, self.training)
        return self.proj((attn @ v).transpose(1, 2).reshape(b, n, d))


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
        self.token_type = nn.Embedding(3, dim)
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
        h = self.input_proj(torch.cat([states, free.to(states.dtype)], dim=-1))
        h = h + self.position + self.token_type(token_types)
        for block in self.blocks:
            h = block(h)
        out = self.head(self.norm(h))
        if self.head_type == "ae":
            return 0.5 * (states - out).pow(2).sum(dim=(1, 2))
        return out.sum(dim=(1, 2))


def boundary_mask(
    goal_index: Tensor, horizon: int, state_dim: int, prefix_length: int, goal_dims: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """The mask M of Eq. 5 per element (True = free) and the token types, for one goal index per row.

    The prefix tokens and the goal token (on ``goal_dims``, all dims when None) are fixed; everything
    else, tokens after the goal included, is free.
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
    free &= ~(is_goal[:, :, None] & goal_fixed[None, None, :])
    return free, token_types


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
) -> list[RefinementStep]:
    """Gradient descent on E under boundary constraints (Eq. 4-5 in training, Eq. 11 at inference).

    Each step starts from ``stopgrad(s^k)`` (Eq. 4), so no gradient flows through the chain; with
    ``create_graph`` the loss on ``s^{k+1}`` still trains theta and eta through grad_s E (second order).
    Fixed elements are re-imposed from ``fixed_values`` after every step (Eq. 5), bit-exactly.
    """
    steps = []
    with torch.enable_grad():
        for _ in range(n_steps):
            x = states.detach().requires_grad_(True)
            e = energy(x, free, token_types)
            (grad,) = torch.autograd.grad(e.sum(), x, create_graph=create_graph)
            states = torch.where(free, x - step_size * grad, fixed_values)
            steps.append(RefinementStep(states, e, grad.detach().flatten(1).norm(dim=1)))
    return steps
