"""No host syncs where a GPU would wait for them: a NEaR training step reads its counters from Python and copies
its log scalars to the host once; a planning call copies nothing (only the action it returns leaves the policy).

Counted on the CPU, where every sync is visible as what causes it on a GPU: ``aten._local_scalar_dense`` (``.item()``,
``int(t)``, ``bool(t)``) through a dispatch mode, and ``.tolist()`` / ``.cpu()`` / ``.numpy()`` through the tensor
methods themselves."""

from __future__ import annotations

import pytest
import torch
from helpers import make_tiny_policy
from torch.utils._python_dispatch import TorchDispatchMode


class SyncCounter(TorchDispatchMode):
    def __init__(self, monkeypatch):
        super().__init__()
        self.counts = {"_local_scalar_dense": 0, "tolist": 0, "cpu": 0, "numpy": 0}
        for name in ("tolist", "cpu", "numpy"):
            original = getattr(torch.Tensor, name)

            def counted(self_, *a, _name=name, _original=original, **k):
                self.counts[_name] += 1
                return _original(self_, *a, **k)

            monkeypatch.setattr(torch.Tensor, name, counted)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func is torch.ops.aten._local_scalar_dense.default:
            self.counts["_local_scalar_dense"] += 1
        return func(*args, **(kwargs or {}))


@pytest.fixture
def near(tiny_dataset):
    ds, _ = tiny_dataset
    policy, pre, _ = make_tiny_policy(ds, train_refine_warmup_steps=2)
    return policy, pre, ds


def _step(policy, batch, opt, counter=None):
    """forward, backward, (the optimizer, not counted: torch's CPU Adam reads its step counts, kept on the host),
    update: what lerobot-train's step runs of the policy's own code."""
    with counter or torch.enable_grad():
        loss, logs = policy.train().forward(dict(batch))
        loss.backward()
    opt.step()
    opt.zero_grad()
    with counter or torch.no_grad():
        policy.update()
    return logs


def test_a_training_step_syncs_once_for_its_log_line(near, monkeypatch):
    policy, pre, ds = near
    batch = pre(next(iter(torch.utils.data.DataLoader(ds, batch_size=8))))
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-3)
    _step(policy, batch, opt)  # the first step reads the counters from their buffers once
    counter = SyncCounter(monkeypatch)
    logs = _step(policy, batch, opt, counter)
    assert counter.counts == {"_local_scalar_dense": 0, "tolist": 1, "cpu": 0, "numpy": 0}, counter.counts
    assert isinstance(logs["near_loss"], float) and logs["refine_steps"] == 1  # step 2 of a 2-step T = 1 warm-up
    assert policy.counts == {"ema_updates": 2, "optimizer_updates": 2} and int(policy.ema_updates) == 2
    assert _step(policy, batch, opt)["refine_steps"] == 2  # the schedule advanced on the host counts


def test_a_planning_call_copies_nothing_to_the_host(near, monkeypatch):
    policy, pre, ds = near
    policy.eval().update()  # an EMA to act with
    obs = pre({"observation.state": torch.randn(2, 28), "observation.goal": torch.randn(2, 28)})
    policy.reset()
    policy.select_action(dict(obs))  # the first call reads the counters once
    policy.reset()
    with SyncCounter(monkeypatch) as counter, torch.inference_mode():
        action = policy.select_action(dict(obs))
    assert counter.counts == {"_local_scalar_dense": 0, "tolist": 0, "cpu": 0, "numpy": 0}, counter.counts
    assert action.shape == (2, 5) and len(policy.plan_log) == 1


def test_a_loaded_checkpoint_reads_its_counters_from_the_file(near, tmp_path):
    policy, _, _ = near
    for _ in range(3):
        policy.update()
    policy.save_pretrained(tmp_path)
    loaded = type(policy).from_pretrained(tmp_path)
    assert loaded.counts == {"ema_updates": 3, "optimizer_updates": 3}
