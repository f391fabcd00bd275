"""Per-rank random draws in data-parallel training.

LeRobot seeds every rank alike (``set_seed(cfg.seed)``), so under DDP each rank would draw the same goal
indices, corruption levels and noise for its batch slots (NEaR), or the same memory frames and relabelled
goals (the baselines): N processes would add no diversity. Inside ``rank_draws`` a distributed rank draws
from a stream of its own, seeded by (a per-step seed that every rank draws alike from Python's ``random``,
the rank); torch's global stream is restored on leaving, so whatever runs outside (LeRobot's sampler, the
RNG state a resume restores) sees what it saw before. A single process is left exactly as it was.
"""

from __future__ import annotations

import functools
import random
from collections.abc import Iterator
from contextlib import contextmanager

import torch
import torch.distributed as dist
from lerobot.utils.constants import OBS_STATE


def distributed_rank() -> int | None:
    """This process's rank under torch.distributed, None when it is not distributed."""
    return dist.get_rank() if dist.is_available() and dist.is_initialized() else None


@contextmanager
def rank_draws(device: torch.device | str) -> Iterator[None]:
    rank = distributed_rank()
    if rank is None:
        yield
        return
    device = torch.device(device)
    step_seed = random.getrandbits(62)  # alike on every rank: Python's stream is seeded alike and used alike
    devices = [device.index or 0] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed(hash((step_seed, rank)) % 2**63)
        yield


def with_rank_draws(forward):
    """Decorates a policy's ``forward(batch, ...)``: its draws are the rank's own (``rank_draws`` on the
    batch's state device)."""

    @functools.wraps(forward)
    def wrapper(self, batch, *args, **kwargs):
        with rank_draws(batch[OBS_STATE].device):
            return forward(self, batch, *args, **kwargs)

    return wrapper
