"""The step-input inverse model (inverse_dynamics.py): it reads target - state, a target-input model converts
to it exactly, and lerobot-near-upgrade turns a checkpoint saved with the target-input model into one that
loads and acts as before."""

from __future__ import annotations

import pytest
import torch
from helpers import make_tiny_policy, train
from safetensors.torch import load_file, save_file
from test_policy import _rollout_actions

from lerobot_near.core.errors import CheckpointError
from lerobot_near.policies.near.inverse_dynamics import InverseDynamics, from_target_input_layer
from lerobot_near.policies.near.modeling_near import NEaRPolicy


def _target_input_forward(model: InverseDynamics, weight: torch.Tensor, state, target, gap):
    """What the model computed when its input layer (``weight``) read (s, t, j) rather than (s, t - s, j)."""
    x = torch.cat([state, target, gap[:, None]], dim=-1)
    h = torch.nn.functional.linear(x, weight, model.step_mlp[0].bias)
    for layer in model.step_mlp[1:]:
        h = layer(h)
    return h


def test_a_target_input_layer_converts_to_the_same_actions():
    torch.manual_seed(0)
    model = InverseDynamics(state_dim=5, action_dim=3, hidden_dims=(16, 16)).double()
    old_weight = torch.randn_like(model.step_mlp[0].weight)
    with torch.no_grad():
        model.step_mlp[0].weight.copy_(from_target_input_layer(old_weight, state_dim=5))
    state, target, gap = torch.randn(7, 5).double(), torch.randn(7, 5).double(), torch.rand(7).double()
    expected = _target_input_forward(model, old_weight, state, target, gap)
    # fails if the model fed the target itself (then the converted layer computes something else)
    assert torch.allclose(model(state, target, gap), expected, atol=1e-10)


def test_the_action_depends_on_the_step_not_only_on_the_target():
    """With the state's own input columns off, the model sees only the step: moving state and target together
    leaves the action, moving the state alone changes it (a model fed the target would do the opposite)."""
    torch.manual_seed(0)
    model = InverseDynamics(4, 2, (8,))
    s, t, gap = torch.randn(3, 4), torch.randn(3, 4), torch.full((3,), 0.5)
    with torch.no_grad():
        model.step_mlp[0].weight[:, :4] = 0  # the state's own columns off: only the step and gap are read
        assert torch.allclose(model(s, t, gap), model(s + 1.0, t + 1.0, gap), atol=1e-6)
        assert not torch.allclose(model(s, t, gap), model(s + 1.0, t, gap), atol=1e-3)


def _as_saved_before_the_change(weights: dict) -> dict:
    """The checkpoint an earlier version would have saved for the same function: keys ``...net.*``, the input
    layer's weight reading (s, t, j) (the inverse of ``from_target_input_layer``)."""
    old = {}
    for key, value in weights.items():
        if "inverse_dynamics.step_mlp." in key:
            if key.endswith("step_mlp.0.weight"):
                d = (value.shape[1] - 1) // 2
                w_state, w_step, w_gap = value.split([d, d, 1], dim=1)
                value = torch.cat([w_state - w_step, w_step, w_gap], dim=1)
            key = key.replace("inverse_dynamics.step_mlp.", "inverse_dynamics.net.")
        old[key] = value.contiguous()
    return old


@pytest.fixture(scope="module")
def trained_with_ema(tiny_dataset):
    ds, _ = tiny_dataset
    policy, pre, post = make_tiny_policy(ds, use_ema=True)
    train(policy, pre, ds, steps=20)
    return policy, pre, post


def test_upgrade_converts_a_target_input_checkpoint_to_the_same_actions(trained_with_ema, tmp_path):
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_near.tools.upgrade import upgrade_checkpoint

    policy, pre, post = trained_with_ema
    for part in (policy, pre, post):
        part.save_pretrained(tmp_path)
    weights_path = tmp_path / "model.safetensors"
    old = _as_saved_before_the_change(load_file(weights_path))
    assert any(k.startswith("ema.inverse_dynamics.net.") for k in old)  # the EMA copy is converted too
    save_file(old, weights_path, metadata={"format": "pt"})
    with pytest.raises(CheckpointError, match=f"lerobot-near-upgrade --policy_path={tmp_path}"):
        NEaRPolicy.from_pretrained(tmp_path)
    assert load_file(weights_path).keys() == old.keys()  # the failed load wrote nothing

    assert upgrade_checkpoint(tmp_path) == ["inverse_dynamics"]
    assert upgrade_checkpoint(tmp_path) == []  # idempotent
    loaded = NEaRPolicy.from_pretrained(tmp_path)
    loaded.config.pretrained_path = tmp_path
    pre2, post2 = make_pre_post_processors(loaded.config, pretrained_path=str(tmp_path))
    expected = _rollout_actions(policy, pre, post)
    assert torch.allclose(_rollout_actions(loaded, pre2, post2), expected, atol=1e-5)
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left
