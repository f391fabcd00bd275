"""Every tensor on the policy's device: NEaR's training step, refinement and planning, near_graph's acting and
the baselines' steps run with their weights and inputs on a GPU that is not there, so that a tensor made on
the CPU (a ``torch.zeros(n)`` without ``device=``, a constant kept on the host, a dataset copy left behind)
fails here, in CI, instead of on the first GPU it meets.

The GPU is faked by ``FakeTensorMode``: a fake tensor has a shape, a dtype and a device but no data, and an op
whose tensors sit on two devices raises "Unhandled FakeTensor Device Propagation ... found two different
devices cuda:0, cpu", as it would on a GPU (a 0-dim CPU tensor may join a CUDA op, as it may there). The mode
makes every real tensor it meets a fake one on its own device (``allow_non_fake_inputs``): a normalizer's
statistics or a dataset copy still on the CPU is a fake CPU tensor then, and fails the same way. Nothing is
computed, so these tests check devices, shapes and dtypes; the other tests check the numbers.

Two limits of a GPU faked on a machine without one:

* PyTorch's autograd engine needs a real CUDA context for CUDA tensors (pytorch/pytorch#92627): on the fake
  CUDA device nothing runs ``backward`` or ``autograd.grad``, and NEaR takes grad_s E from its hand-written
  vjp (``energy_grad="analytic"``, no autograd at all). The autograd refinement and the backward pass run on a
  fake ``meta`` device instead, whose tensors fail on meeting a CPU tensor too.
* Fake tensors hold no values, so an op whose result depends on them (``.item()``, ``.tolist()``, ``nonzero``,
  a boolean-mask index) has none. Planning and acting have no such op: they run without a ``ShapeEnv``, so a
  new one fails here too (each is a host sync on a GPU). A training step reads its log scalars once: it runs
  with a ``ShapeEnv``, which makes them symbols. near_graph looks its nodes up on the host, by design: its one
  ``.numpy()`` copy (the grid cells of the state and the goal) reads given values (``host_values``).
"""

from __future__ import annotations

import dataclasses
from contextlib import contextmanager

import numpy as np
import pytest
import torch
from helpers import make_tiny_policy, tiny_config
from lerobot.utils.constants import OBS_STATE
from torch._subclasses.fake_tensor import FakeTensor, FakeTensorMode
from torch.fx.experimental.symbolic_shapes import ShapeEnv

import lerobot_near.policies  # noqa: F401  (registers the policies)
from lerobot_near.core.constants import OBS_GOAL
from lerobot_near.policies.gcbc.configuration_gcbc import GCBCConfig
from lerobot_near.policies.gciql.configuration_gciql import GCIQLConfig
from lerobot_near.policies.near.planning import plan
from lerobot_near.policies.near_graph.configuration_near_graph import NEaRGraphConfig
from lerobot_near.policies.near_graph.graph import GOAL

CUDA, META = torch.device("cuda", 0), torch.device("meta")
B = 4


@contextmanager
def on_fake(device: torch.device, scalars: bool = False):
    """A fake-tensor world whose ``to_device`` moves tensors and modules to ``device``; with ``scalars`` the
    values a step reads on the host (``.item()``, ``.tolist()``) are symbols, else reading one fails."""
    mode = FakeTensorMode(
        allow_non_fake_inputs=True, static_shapes=True, shape_env=ShapeEnv() if scalars else None
    )

    def to_device(x):
        if isinstance(x, torch.nn.Module):
            return x._apply(to_device)
        if isinstance(x, dict):
            return {k: to_device(v) if isinstance(v, torch.Tensor) else v for k, v in x.items()}
        return (x if isinstance(x, FakeTensor) else mode.from_tensor(x.detach())).to(device)

    with mode:
        yield to_device


def _assert_on(device: torch.device, *tensors: torch.Tensor) -> None:
    for t in tensors:
        assert t.device == device, (t.shape, t.device)


def _observation(device: torch.device) -> dict[str, torch.Tensor]:
    return {OBS_STATE: torch.randn(B, 28, device=device), OBS_GOAL: torch.randn(B, 28, device=device)}


def _batch(dataset, pre) -> dict[str, torch.Tensor]:
    return pre(next(iter(torch.utils.data.DataLoader(dataset, batch_size=B))))


# --- NEaR ---------------------------------------------------------------------------------------------------
def _near(tiny_dataset, **overrides):
    ds, _ = tiny_dataset
    policy, pre, _ = make_tiny_policy(ds, n_layers=1, train_refine_warmup_steps=2, **overrides)
    # the counters, read once off their buffers as after every load (a host read, kept out of the steps)
    assert policy.counts == {"ema_updates": 0, "optimizer_updates": 0}
    return policy, _batch(ds, pre)


def test_near_training_step_keeps_to_the_device(tiny_dataset):
    """forward on the device's batch: the dataset copy (on the CPU until then) and the normalizer follow."""
    policy, batch = _near(tiny_dataset, energy_grad="analytic")
    assert policy.memory.states.device.type == "cpu"
    with on_fake(CUDA, scalars=True) as to_device:
        policy = to_device(policy).train()
        loss, logs = policy.forward(to_device(batch))
        _assert_on(CUDA, loss, policy.memory.states, policy.memory.episode_start, policy.memory.episode_end)
        assert set(logs) >= {"near_loss", "action_loss", "energy_drop"} and logs["refine_steps"] == 1
        policy.eval().forward(to_device(batch))  # held-out loss: T = num_train_refine_steps, no graph
        policy.update()  # the EMA step and the counters
        _assert_on(CUDA, policy.ema_updates, policy.optimizer_updates, *policy.ema.parameters())


def test_near_autograd_refinement_and_backward_keep_to_the_device(tiny_dataset):
    """The default energy_grad (autograd, double backward in training) and the backward, on fake meta."""
    policy, batch = _near(tiny_dataset)
    assert policy.config.energy_grad == "autograd"
    with on_fake(META, scalars=True) as to_device:
        policy = to_device(policy).train()
        loss, _ = policy.forward(to_device(batch))
        loss.backward()
        _assert_on(META, *(p.grad for p in policy.parameters() if p.requires_grad))
        prefix, goal = torch.randn(B, 1, 28, device=META), torch.randn(B, 28, device=META)
        plan_ = plan(policy.energy, prefix, goal, [3, 5], 6, policy.step_size.detach(), 2, 2)
        _assert_on(META, plan_.trajectory, plan_.energies, plan_.chosen_goal_index)


@pytest.mark.parametrize("warm_start", [False, True], ids=["cold", "warm-start"])
def test_near_plans_and_acts_on_the_device(tiny_dataset, warm_start):
    """select_action (plan, act between plans, replan) and predict_action_chunk, as lerobot-eval runs them."""
    policy, _ = _near(tiny_dataset, energy_grad="analytic", warm_start_alpha=0.5 if warm_start else None)
    policy.eval().update()  # an EMA to act with
    with on_fake(CUDA) as to_device, torch.inference_mode():
        policy = to_device(policy)
        policy.reset()
        obs = _observation(CUDA)
        actions = [policy.select_action(dict(obs)) for _ in range(policy.config.n_action_steps + 1)]
        _assert_on(
            CUDA, *actions, *(v for entry in policy.plan_log for v in entry.values() if torch.is_tensor(v))
        )
        assert len(policy.plan_log) == 2 and actions[0].shape == (B, 5)
        _assert_on(CUDA, policy.predict_action_chunk(dict(obs)))


# --- near_graph ---------------------------------------------------------------------------------------------
@pytest.fixture
def host_values(monkeypatch):
    """A list of what the next ``.numpy()`` copies of fake tensors read, in order (each taken off it)."""
    queue: list[np.ndarray] = []
    real = torch.Tensor.numpy

    def numpy(self, *args, **kwargs):
        if not isinstance(self, FakeTensor):
            return real(self, *args, **kwargs)
        value = queue.pop(0)
        assert value.shape == tuple(self.shape) and self.device.type == "cpu", (value.shape, self)
        return value

    monkeypatch.setattr(torch.Tensor, "numpy", numpy)
    return queue


def test_near_graph_plans_toward_its_subgoal_on_the_device(tiny_dataset, host_values):
    from lerobot.policies.factory import make_policy

    ds, _ = tiny_dataset
    base = tiny_config(n_layers=1, energy_grad="analytic")
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(base) if f.init}
    cfg = NEaRGraphConfig(
        **{**fields, "goal_groups": ["objects"], "graph_reach_steps": 6.0, "graph_min_dwell": 0.0}
    )
    policy = make_policy(cfg, ds_meta=ds.meta).eval()
    assert policy.counts["ema_updates"] == 0  # read off the buffers once, as after every load
    graph, dims = policy.graph, cfg.goal_dims  # read off the buffers once per rollout, on the host
    # the first frame, and a goal the data reaches from it only far beyond the reach: the subgoal is a node
    start = policy.memory.states[:1, dims].numpy()
    start_node = int(graph.node_of(start)[0])
    costs = np.array([graph.to_goal(n)[0][start_node] for n in range(graph.num_nodes)])
    goal_node = int(np.where(np.isfinite(costs), costs, -1).argmax())
    assert graph.subgoal(start_node, goal_node, cfg.graph_reach_steps, cfg.graph_min_dwell)[0] != GOAL
    # the one host copy: the grid cells of the state's and the goal's goal dims
    host_values.append(
        graph.cells_of(np.concatenate([start.repeat(B, 0), graph.node_goals[[goal_node] * B]]))
    )
    with on_fake(CUDA) as to_device, torch.inference_mode():
        policy = to_device(policy)
        action = policy.select_action(_observation(CUDA))
        _assert_on(CUDA, action, policy.plan_log[0]["chosen_goal_index"])
        # the host copy was read, and the far subgoal's values were gathered on the device
        assert not host_values and "subgoal_node" in policy.plan_log[0]


# --- GCBC / GCIQL -------------------------------------------------------------------------------------------
GCIQL_SMALL = {"value_hidden_dims": (32, 32)}
BASELINES = [
    pytest.param(GCBCConfig, {}, id="gcbc"),
    pytest.param(GCIQLConfig, GCIQL_SMALL, id="gciql-ddpgbc"),
    pytest.param(GCIQLConfig, {**GCIQL_SMALL, "actor_loss": "awr"}, id="gciql-awr"),
    pytest.param(GCBCConfig, {"batch_multiplier": 2}, id="gcbc-memory-fed"),
]


def _baseline(cfg_cls, overrides, tiny_dataset):
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    ds, _ = tiny_dataset
    cfg = cfg_cls(actor_hidden_dims=(32, 32), device="cpu", **overrides)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    return make_policy(cfg, ds_meta=ds.meta), _batch(ds, pre)


@pytest.mark.parametrize(
    ("cfg_cls", "overrides", "device"),
    [pytest.param(*p.values, CUDA, id=f"{p.id}-cuda") for p in BASELINES]
    + [pytest.param(*p.values, META, id=f"{p.id}-meta-backward") for p in BASELINES[:2]],
)
def test_baseline_training_step_keeps_to_the_device(cfg_cls, overrides, tiny_dataset, device):
    policy, batch = _baseline(cfg_cls, overrides, tiny_dataset)
    with on_fake(device, scalars=True) as to_device:
        policy = to_device(policy).train()
        loss, _ = policy.forward(to_device(batch))
        _assert_on(device, loss)
        if device == META:  # the autograd engine runs on no fake CUDA device (module docstring)
            loss.backward()
            _assert_on(device, *(p.grad for p in policy.get_optim_params()))
        if cfg_cls is GCIQLConfig:
            policy.update()  # the target critics' Polyak step


@pytest.mark.parametrize(("cfg_cls", "overrides"), BASELINES[:2])
def test_baseline_acts_on_the_device(cfg_cls, overrides, tiny_dataset):
    policy, _ = _baseline(cfg_cls, overrides, tiny_dataset)
    with on_fake(CUDA) as to_device, torch.inference_mode():
        policy = to_device(policy).eval()
        action = policy.select_action(_observation(CUDA))
        _assert_on(CUDA, action, policy.predict_action_chunk(_observation(CUDA)))
        assert action.shape == (B, 5) and action.dtype == torch.float32


def test_the_baselines_move_their_training_goals_without_a_host_sync(tiny_dataset):
    policy, batch = _baseline(GCBCConfig, {}, tiny_dataset)
    with on_fake(CUDA, scalars=True) as to_device:
        policy = to_device(policy).train()
        _assert_on(CUDA, policy.forward(to_device(batch))[0], policy._training_goals.relabeler.valid_index)
