"""The energy model, the mask and the refinement: second order on CPU, bit-exact constraints, descent."""

from __future__ import annotations

import pytest
import torch

from lerobot_near.policies.near.energy import (
    TOKEN_FREE,
    TOKEN_GOAL,
    TOKEN_PREFIX,
    TrajectoryEnergy,
    boundary_mask,
    refine,
)
from lerobot_near.policies.near.planning import plan


def test_boundary_mask_fixes_prefix_and_goal_dims_only():
    goal_index = torch.tensor([3, 5])
    goal_dims = torch.zeros(4, dtype=torch.bool)
    goal_dims[[1, 2]] = True
    free, types = boundary_mask(goal_index, horizon=6, state_dim=4, prefix_length=2, goal_dims=goal_dims)
    assert not free[:, :2].any()
    assert types[:, :2].eq(TOKEN_PREFIX).all()
    assert types[0, 3] == TOKEN_GOAL and types[1, 5] == TOKEN_GOAL
    assert free[0, 3].tolist() == [True, False, False, True]
    assert types[0, 5] == TOKEN_FREE and free[0, 5].all()  # tokens after the goal stay free
    all_fixed, _ = boundary_mask(goal_index, horizon=6, state_dim=4, prefix_length=1)
    assert not all_fixed[0, 3].any() and all_fixed[0, 2].all()


def test_second_order_gradient_runs_on_cpu_and_reaches_every_parameter():
    torch.manual_seed(0)
    for head in ("ae", "scalar"):
        energy = TrajectoryEnergy(
            state_dim=5, horizon=6, dim=16, n_layers=1, n_heads=2, dim_feedforward=32, head=head
        )
        if head == "scalar":
            torch.nn.init.normal_(energy.head.weight)  # zero-init head would give a zero gradient
        target = torch.randn(3, 6, 5)
        free, types = boundary_mask(torch.tensor([3, 4, 5]), 6, 5, 1)
        eta = torch.tensor(0.5, requires_grad=True)
        steps = refine(energy, torch.randn(3, 6, 5), target, free, types, eta, n_steps=2, create_graph=True)
        loss = sum((s.states - target).abs()[free].mean() for s in steps)
        loss.backward()
        assert eta.grad is not None and eta.grad.abs() > 0
        missing = [n for n, p in energy.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
        assert not missing, f"{head}: no gradient for {missing}"


def test_analytic_energy_gradient_equals_autograd_to_first_and_second_order():
    """energy_and_grad's hand-written vjp: the same E and grad_s E as autograd, and the same parameter
    gradients of a loss on the refined states (what training backpropagates), in float64."""
    torch.manual_seed(2)
    for head in ("ae", "scalar"):
        energy = TrajectoryEnergy(
            state_dim=5, horizon=6, dim=16, n_layers=2, n_heads=2, dim_feedforward=32, head=head
        )
        energy = energy.double()
        with torch.no_grad():
            for p in energy.parameters():  # off the initialisation: non-trivial norms, a live scalar head
                p.add_(0.3 * torch.randn_like(p))
        target = torch.randn(3, 6, 5, dtype=torch.float64)
        free, types = boundary_mask(torch.tensor([2, 4, 5]), 6, 5, 1)
        start = torch.where(free, torch.randn_like(target), target)
        eta = torch.tensor(0.3, dtype=torch.float64)
        results = []
        for grad_mode in ("autograd", "analytic"):
            steps = refine(
                energy, start, target, free, types, eta, n_steps=2, create_graph=True, energy_grad=grad_mode
            )
            loss = sum((s.states - target).pow(2)[free].sum() for s in steps)
            grads = torch.autograd.grad(loss, list(energy.parameters()))
            results.append((torch.stack([s.energy for s in steps]), steps[-1].states, grads))
        (e0, s0, g0), (e1, s1, g1) = results
        torch.testing.assert_close(e1, e0, rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(s1, s0, rtol=1e-10, atol=1e-10)
        assert not torch.equal(s0, start)
        for (name, _), a, b in zip(energy.named_parameters(), g0, g1, strict=True):
            assert a.abs().sum() > 0, name
            torch.testing.assert_close(b, a, rtol=1e-8, atol=1e-10, msg=f"{head}: {name}")
        # planning (no graph kept) picks the same plan either way
        plans = []
        for grad_mode in ("autograd", "analytic"):
            torch.manual_seed(3)
            plans.append(
                plan(
                    energy,
                    target[:, :1],
                    target[:, -1],
                    [3, 5],
                    horizon=6,
                    step_size=eta,
                    n_steps=2,
                    samples_per_candidate=2,
                    energy_grad=grad_mode,
                )
            )
        torch.testing.assert_close(plans[1].trajectory, plans[0].trajectory, rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(plans[1].energies, plans[0].energies, rtol=1e-10, atol=1e-10)


@pytest.mark.slow
def test_compiled_energy_gradient_trains_like_autograd():
    """energy_grad="compiled" (inductor, float32): the refined states and every parameter's gradient as
    autograd's double backward gives them in training (compiling costs about a minute; planning runs the same
    function)."""
    torch.manual_seed(4)
    energy = TrajectoryEnergy(state_dim=5, horizon=6, dim=16, n_layers=1, n_heads=2, dim_feedforward=32)
    target = torch.randn(3, 6, 5)
    free, types = boundary_mask(torch.tensor([2, 4, 5]), 6, 5, 1)
    start = torch.where(free, torch.randn_like(target), target)
    results = []
    for grad_mode in ("autograd", "compiled"):
        steps = refine(
            energy, start, target, free, types, torch.tensor(0.5), 2, create_graph=True, energy_grad=grad_mode
        )
        loss = sum((s.states - target).pow(2)[free].sum() for s in steps)
        results.append((steps[-1].states, torch.autograd.grad(loss, list(energy.parameters()))))
    (s0, g0), (s1, g1) = results
    torch.testing.assert_close(s1, s0, rtol=1e-4, atol=1e-5)
    for (name, _), a, b in zip(energy.named_parameters(), g0, g1, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-3, atol=1e-5, msg=name)


def test_fixed_states_stay_bit_exact_through_refinement_and_planning():
    torch.manual_seed(1)
    energy = TrajectoryEnergy(state_dim=7, horizon=8, dim=16, n_layers=1, n_heads=2, dim_feedforward=32)
    target = torch.randn(4, 8, 7)
    free, types = boundary_mask(torch.tensor([2, 4, 6, 7]), 8, 7, 2)
    start = torch.where(free, torch.randn_like(target), target)
    for step in refine(energy, start, target, free, types, torch.tensor(3.0), n_steps=4, create_graph=False):
        assert torch.equal(step.states[~free], target[~free])
        assert not torch.equal(step.states[free], start[free])  # and the free ones did move
    prefix, goal = torch.randn(2, 2, 7), torch.randn(2, 7)
    result = plan(
        energy,
        prefix,
        goal,
        [3, 5, 7],
        horizon=8,
        step_size=torch.tensor(2.0),
        n_steps=3,
        samples_per_candidate=2,
    )
    assert torch.equal(result.trajectory[:, :2], prefix)
    rows = torch.arange(2)
    assert torch.equal(result.trajectory[rows, result.chosen_goal_index], goal)
    assert result.energies.shape == (2, 3, 2)
    # Eq. 12: the chosen candidate is the one with the lowest final energy.
    best = result.energies.flatten(1).argmin(1) // 2
    assert torch.equal(result.chosen_goal_index, result.goal_indices[best])


def test_plan_returns_the_minimum_energy_trajectory_recomputed_independently():
    """Eq. 12, checked from outside plan(): the returned trajectory's own energy (recomputed with the mask of
    the chosen t_g) is the minimum over every candidate and noise draw, and the chosen t_g is that draw's
    candidate, also when the winner is a later draw of a later candidate (the ``best // n`` indexing)."""
    energy = TrajectoryEnergy(
        state_dim=5, horizon=6, dim=16, n_layers=1, n_heads=2, dim_feedforward=32
    ).eval()
    candidates, n = [2, 3, 4, 5], 3
    checked_late_draw = False
    for seed in range(40):
        torch.manual_seed(seed)
        prefix, goal = torch.randn(3, 1, 5), torch.randn(3, 5)
        result = plan(
            energy,
            prefix,
            goal,
            candidates,
            horizon=6,
            step_size=torch.tensor(0.5),
            n_steps=2,
            samples_per_candidate=n,
        )
        flat = result.energies.flatten(1)
        for row in range(3):
            winner = int(flat[row].argmin())
            assert int(result.chosen_goal_index[row]) == candidates[winner // n]
            free, types = boundary_mask(result.chosen_goal_index[row : row + 1], 6, 5, 1)
            with torch.no_grad():
                own = energy(result.trajectory[row : row + 1], free, types)
            torch.testing.assert_close(own[0], flat[row].min(), rtol=1e-5, atol=1e-6)
            checked_late_draw |= winner % n > 0 and winner // n > 0
        if checked_late_draw:
            break
    assert checked_late_draw, "no seed put the minimum on a later draw of a later candidate"


def test_plan_with_per_row_candidates_and_a_warm_start():
    """Warm-started replanning (NEaRConfig.warm_start_alpha): each row refines its own goal indices, and the
    free states start at sqrt(a) init + sqrt(1 - a) eps (Eq. 3's training corruption), not pure noise."""
    import lerobot_near.policies.near.planning as planning

    torch.manual_seed(2)
    energy = TrajectoryEnergy(
        state_dim=5, horizon=6, dim=16, n_layers=1, n_heads=2, dim_feedforward=32
    ).eval()
    prefix, goal, init = torch.randn(2, 1, 5), torch.randn(2, 5), torch.randn(2, 6, 5)
    candidates = torch.tensor([[2, 3], [4, 5]])
    starts = []
    original = planning.refine

    def recording(energy, states, *args, **kwargs):
        starts.append(states)
        return original(energy, states, *args, **kwargs)

    try:
        planning.refine = recording
        torch.manual_seed(3)
        result = plan(
            energy,
            prefix,
            goal,
            candidates,
            horizon=6,
            step_size=torch.tensor(1.0),
            n_steps=1,
            init=init,
            init_alpha=0.64,
        )
    finally:
        planning.refine = original
    assert result.chosen_goal_index[0] in (2, 3) and result.chosen_goal_index[1] in (4, 5)
    assert torch.equal(result.trajectory[torch.arange(2), result.chosen_goal_index], goal)
    torch.manual_seed(3)
    eps = torch.randn(4, 6, 5)
    free, _ = boundary_mask(candidates.reshape(-1), 6, 5, 1)
    expected = 0.8 * init.repeat_interleave(2, dim=0) + 0.6 * eps
    torch.testing.assert_close(starts[0][free], expected[free])
