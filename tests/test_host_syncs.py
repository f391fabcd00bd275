"""No host syncs where a GPU would wait for them: a training step (NEaR reads its counters from Python) copies
its log scalars to the host once; a planning or acting call copies nothing (only the action it returns leaves
the policy). NEaR, GCBC and GCIQL alike.

Counted on the CPU, where every sync is visible as what causes it on a GPU: ``aten._local_scalar_dense``
(``.item()``, ``int(t)``, ``bool(t)``) through a dispatch mode, and ``.tolist()`` / ``.cpu()`` / ``.numpy()``
through the tensor methods themselves."""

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
    """forward, backward, (the optimizer, not counted: torch's CPU Adam reads its step counts, kept on the
    host), update: what lerobot-train's step runs of the policy's own code."""
    with counter or torch.enable_grad():
        loss, logs = policy.train().forward(dict(batch))
        loss.backward()
    opt.step()
    opt.zero_grad()
    with counter or torch.no_grad():
        if hasattr(policy, "update"):  # NEaR's EMA, GCIQL's target critics; GCBC has none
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
    # step 2 of a 2-step T = 1 warm-up
    assert isinstance(logs["near_loss"], float) and logs["refine_steps"] == 1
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


BASELINES = {
    "gcbc": dict(batch_multiplier=2),
    "gciql": dict(value_hidden_dims=(32, 32)),
    "gciql_awr": dict(value_hidden_dims=(32, 32), actor_loss="awr"),
}


def _baseline(name, dataset):
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_near.policies.gcbc.configuration_gcbc import GCBCConfig
    from lerobot_near.policies.gciql.configuration_gciql import GCIQLConfig

    config_class = GCBCConfig if name == "gcbc" else GCIQLConfig
    cfg = config_class(actor_hidden_dims=(32, 32), device="cpu", **BASELINES[name])
    policy = make_policy(cfg, ds_meta=dataset.meta)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=dataset.meta.stats)
    return policy, pre


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_a_baseline_training_step_syncs_once_and_acting_copies_nothing(name, tiny_dataset, monkeypatch):
    """GCBC and GCIQL as NEaR: the step's log scalars reach the host in one copy, acting in none."""
    ds, _ = tiny_dataset
    policy, pre = _baseline(name, ds)
    batch = pre(next(iter(torch.utils.data.DataLoader(ds, batch_size=8))))
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-3)
    _step(policy, batch, opt)
    counter = SyncCounter(monkeypatch)
    logs = _step(policy, batch, opt, counter)
    assert counter.counts == {"_local_scalar_dense": 0, "tolist": 1, "cpu": 0, "numpy": 0}, counter.counts
    assert logs and all(type(v) is float for v in logs.values()), logs
    obs = pre({"observation.state": torch.randn(2, 28), "observation.goal": torch.randn(2, 28)})
    with SyncCounter(monkeypatch) as counter, torch.inference_mode():
        action = policy.eval().select_action(dict(obs))
    assert counter.counts == {"_local_scalar_dense": 0, "tolist": 0, "cpu": 0, "numpy": 0}, counter.counts
    assert action.shape == (2, 5)


@pytest.mark.parametrize("mode", ["MEAN_STD", "MIN_MAX"])
def test_the_memory_normalizer_copies_its_stats_to_a_device_once(mode, tiny_dataset):
    """The baselines normalize the states they gather from memory at every step: the stats go to the device
    once, not at every call (a blocking copy to a GPU waits for it). The meta device stands in for a GPU."""
    from lerobot.configs import NormalizationMode
    from lerobot.utils.constants import OBS_STATE

    from lerobot_near.core.processor import feature_normalizer

    ds, _ = tiny_dataset
    normalize = feature_normalizer(ds.meta.stats, OBS_STATE, NormalizationMode[mode], 1e-8)
    x = torch.randn(4, 28)
    on_device = x.to("meta")

    class Copies(TorchDispatchMode):
        n = 0

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            self.n += func is torch.ops.aten._to_copy.default
            return func(*args, **(kwargs or {}))

    with Copies() as copies:
        normalize(x)  # on the stats' own device: nothing to copy
        assert copies.n == 0
        assert normalize(on_device).device.type == "meta" and copies.n == 2  # the stats (two tensors) go over
        normalize(on_device)
    assert copies.n == 2  # and stay there


def test_the_input_check_waits_on_no_accelerator(monkeypatch):
    """The preprocessor checks its inputs for NaN/inf before moving them to the device, on the host, with the
    fix in the message; an input already on an accelerator is checked there without waiting for the answer
    (``torch._assert_async``). The meta device stands in for a GPU: reading a value back from it fails."""
    from lerobot.utils.constants import OBS_STATE

    from lerobot_near.core.constants import OBS_GOAL
    from lerobot_near.core.processor import GoalConditionedInputValidatorStep

    check = GoalConditionedInputValidatorStep(state_dim=28).observation
    with SyncCounter(monkeypatch) as counter:
        check({OBS_STATE: torch.zeros(2, 28, device="meta"), OBS_GOAL: torch.zeros(2, 28, device="meta")})
    assert counter.counts == {"_local_scalar_dense": 0, "tolist": 0, "cpu": 0, "numpy": 0}, counter.counts
    with pytest.raises(ValueError, match="'observation.goal' contains NaN or inf"):
        check({OBS_STATE: torch.zeros(2, 28), OBS_GOAL: torch.full((2, 28), float("nan"))})
