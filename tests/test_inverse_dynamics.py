"""The step-input inverse model (inverse_dynamics.py): it reads target - state."""

from __future__ import annotations

import torch

from lerobot_near.policies.near.inverse_dynamics import InverseDynamics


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
