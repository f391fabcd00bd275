"""Per-rank draws (core/rank_random.py): a distributed rank draws from a stream of its own, the global
stream is left as it was, and a single process is unchanged."""

from __future__ import annotations

import random

import torch
from helpers import make_tiny_policy

from lerobot_near.core import rank_random


def _seeded():
    random.seed(7)
    torch.manual_seed(7)


def _draws(rank, monkeypatch, n=6):
    monkeypatch.setattr(rank_random, "distributed_rank", lambda: rank)
    _seeded()
    with rank_random.rank_draws("cpu"):
        inside = torch.rand(n)
    return inside, torch.rand(n)  # the global stream after the context


def test_ranks_draw_their_own_numbers_and_leave_the_global_stream_alone(monkeypatch):
    single, single_after = _draws(None, monkeypatch)
    _seeded()
    plain = torch.rand(12)
    assert torch.equal(torch.cat([single, single_after]), plain)  # one process: exactly the global stream
    r0, r0_after = _draws(0, monkeypatch)
    r1, r1_after = _draws(1, monkeypatch)
    again, _ = _draws(1, monkeypatch)
    assert not torch.equal(r0, r1) and torch.equal(r1, again)  # per rank, and reproducible
    # the global stream is untouched
    assert torch.equal(r0_after, r1_after) and torch.equal(r0_after, plain[:6])


def test_a_near_training_step_draws_per_rank(tiny_dataset, monkeypatch):
    ds, _ = tiny_dataset
    policy, pre, _ = make_tiny_policy(ds)
    batch = pre(next(iter(torch.utils.data.DataLoader(ds, batch_size=8, shuffle=False))))
    losses = {}
    for rank in (0, 1, 1):
        monkeypatch.setattr(rank_random, "distributed_rank", lambda rank=rank: rank)
        _seeded()
        losses.setdefault(rank, []).append(policy.train().forward(dict(batch))[0].item())
    assert losses[0][0] != losses[1][0] and losses[1][0] == losses[1][1]
