"""Our GCBC and GCIQL compute what OGBench's JAX agents compute: the same loss terms and the same gradients on
the same batch with the same weights (fixture written by benchmarks/parity/make_fixture.py from OGBench's
own code; CI needs neither JAX nor OGBench)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_near.policies.gcbc.configuration_gcbc import GCBCConfig
from lerobot_near.policies.gcbc.modeling_gcbc import GCBCPolicy
from lerobot_near.policies.gciql.configuration_gciql import GCIQLConfig
from lerobot_near.policies.gciql.modeling_gciql import GCIQLPolicy

FIXTURE = Path(__file__).parent / "fixtures" / "ogbench_parity.npz"
HIDDEN = (32, 32)


@pytest.fixture(scope="module")
def fixture() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as f:
        return dict(f)


def _features(cfg):
    cfg.input_features = {OBS_STATE: PolicyFeature(FeatureType.STATE, (28,))}
    cfg.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (5,))}
    return cfg


def _mlp_linears(mlp) -> list[torch.nn.Linear]:
    return [m for m in mlp if isinstance(m, torch.nn.Linear)]


def _mlp_norms(mlp) -> list[torch.nn.LayerNorm]:
    return [m for m in mlp if isinstance(m, torch.nn.LayerNorm)]


def _pairs_mlp(mlp, prefix: str, ensemble_index: int | None = None):
    """(our tensor, fixture key, how to turn the fixture's array into ours) for every weight of an MLP."""
    pick = (lambda a: a) if ensemble_index is None else (lambda a, i=ensemble_index: a[i])
    for i, lin in enumerate(_mlp_linears(mlp)):
        yield lin.weight, f"{prefix}/Dense_{i}/kernel", lambda a, p=pick: p(a).T
        yield lin.bias, f"{prefix}/Dense_{i}/bias", pick
    for i, norm in enumerate(_mlp_norms(mlp)):
        yield norm.weight, f"{prefix}/LayerNorm_{i}/scale", pick
        yield norm.bias, f"{prefix}/LayerNorm_{i}/bias", pick


def _pairs_actor(actor, prefix: str):
    yield from _pairs_mlp(actor.trunk, f"{prefix}/actor_net")
    yield actor.mean_head.weight, f"{prefix}/mean_net/kernel", lambda a: a.T
    yield actor.mean_head.bias, f"{prefix}/mean_net/bias", lambda a: a


def _pairs_gciql(policy: GCIQLPolicy):
    yield from _pairs_mlp(policy.value.nets[0], "modules_value/value_net")
    for name, module in (("critic", policy.critic), ("target_critic", policy.target_critic)):
        for i, net in enumerate(module.nets):
            yield from _pairs_mlp(net, f"modules_{name}/value_net", ensemble_index=i)
    yield from _pairs_actor(policy.actor, "modules_actor")


def _load(pairs, fixture: dict, tag: str) -> list:
    pairs = list(pairs)
    with torch.no_grad():
        for tensor, key, convert in pairs:
            value = torch.as_tensor(convert(fixture[f"{tag}/params/{key}"]))
            assert value.shape == tensor.shape, key
            tensor.copy_(value)
    n_params = sum(1 for k in fixture if k.startswith(f"{tag}/params/"))
    # every reference weight has its counterpart, no other
    assert len({key for _, key, _ in pairs}) == n_params
    return pairs


def _batch(fixture: dict) -> dict[str, torch.Tensor]:
    return {
        k.removeprefix("batch/"): torch.as_tensor(v) for k, v in fixture.items() if k.startswith("batch/")
    }


def _assert_grads_match(pairs, fixture: dict, tag: str) -> None:
    for tensor, key, convert in pairs:
        if not tensor.requires_grad:
            continue  # target critics: no gradient in either
        expected = torch.as_tensor(convert(fixture[f"{tag}/grads/{key}"]))
        got = tensor.grad if tensor.grad is not None else torch.zeros_like(tensor)
        assert torch.allclose(got, expected, rtol=1e-4, atol=1e-6), (
            f"{key}: max diff {(got - expected).abs().max()}"
        )


def test_gcbc_loss_and_gradients_match_ogbench(fixture):
    policy = GCBCPolicy(_features(GCBCConfig(actor_hidden_dims=HIDDEN)))
    pairs = _load(_pairs_actor(policy.actor, "modules_actor"), fixture, "gcbc")
    b = _batch(fixture)
    per_sample, logs = policy.loss_terms(b["observations"], b["actor_goals"], b["actions"])
    loss = per_sample.mean()
    loss.backward()
    assert loss.item() == pytest.approx(float(fixture["gcbc/loss/total"]), rel=1e-5)
    assert logs["bc_log_prob"] == pytest.approx(float(fixture["gcbc/loss/bc_log_prob"]), rel=1e-5)
    _assert_grads_match(pairs, fixture, "gcbc")


def _gciql_terms(fixture: dict, alpha: float, **overrides):
    tag = f"gciql_alpha{alpha}"
    cfg = _features(GCIQLConfig(actor_hidden_dims=HIDDEN, value_hidden_dims=HIDDEN, alpha=alpha, **overrides))
    policy = GCIQLPolicy(cfg)
    pairs = _load(_pairs_gciql(policy), fixture, tag)
    b = _batch(fixture)
    per_sample, logs = policy.loss_terms(
        b["observations"],
        b["actions"],
        b["next_observations"],
        b["value_goals"],
        b["actor_goals"],
        b["rewards"],
        b["masks"],
    )
    return tag, policy, pairs, per_sample.mean(), logs


@pytest.mark.parametrize("alpha", [1.0, 0.03])
def test_gciql_losses_and_gradients_match_ogbench(fixture, alpha):
    tag, _, pairs, loss, logs = _gciql_terms(fixture, alpha)
    loss.backward()
    assert loss.item() == pytest.approx(float(fixture[f"{tag}/loss/total"]), rel=1e-5)
    for term in ("value_loss", "critic_loss", "actor_loss", "q_loss", "bc_loss"):
        assert logs[term] == pytest.approx(float(fixture[f"{tag}/loss/{term}"]), rel=1e-5, abs=1e-7), term
    _assert_grads_match(pairs, fixture, tag)


@pytest.mark.parametrize("perturbed", [dict(expectile=0.8), dict(discount=0.98)])
def test_a_perturbed_loss_term_is_caught(fixture, perturbed):
    tag, _, _, loss, logs = _gciql_terms(fixture, 1.0, **perturbed)
    terms = ("value_loss", "critic_loss")
    assert any(logs[t] != pytest.approx(float(fixture[f"{tag}/loss/{t}"]), rel=1e-5) for t in terms)


@pytest.mark.parametrize("mix", ["value", "actor"])
def test_relabelled_goals_are_distributed_as_ogbench_draws_them(fixture, mix):
    """The same episodes, every frame drawn as often as in the fixture: the share of current /
    later-in-episode / other goals and the later goals' offsets match OGBench's GCDataset.sample_goals within
    sampling noise."""
    from lerobot_near.core.state_memory import StateMemory
    from lerobot_near.policies.baselines_common.goal_relabeling import GoalRelabeler

    lengths, repeats = fixture["goals/episode_lengths"], int(fixture["goals/repeats"])
    # LeRobot's episodes keep the last state, which OGBench's non-compact datasets hold as next_observations
    memory = StateMemory.from_episodes([np.zeros((n + 1, 1), np.float32) for n in lengths])
    episode_of = torch.as_tensor(np.repeat(np.arange(len(lengths)), lengths + 1))
    relabeler = GoalRelabeler(memory, discount=0.99)
    cfg = GCIQLConfig()
    goal_mix = cfg.value_goal_mix if mix == "value" else cfg.actor_goal_mix
    torch.manual_seed(0)
    idxs = relabeler.valid_index.repeat(repeats)
    goals = relabeler.sample(idxs, goal_mix)
    current = goals == idxs
    later = (episode_of[goals] == episode_of[idxs]) & (goals > idxs)
    hist = np.histogram((goals - idxs)[later].numpy(), bins=fixture["goals/offset_edges"])[0]
    ours = np.array([current.sum(), later.sum(), (~current & ~later).sum(), *hist], dtype=np.float64)
    reference = fixture[f"goals/{mix}"].astype(np.float64)
    n = len(idxs)
    assert ours[:3].sum() == reference[:3].sum() == n
    p_ref = reference / n
    tolerance = 4 * np.sqrt(p_ref * (1 - p_ref) / n) + 2 / n  # 4 sigma of two independent draws, roughly
    assert np.all(np.abs(ours / n - p_ref) <= tolerance), (ours / n - p_ref) / tolerance
