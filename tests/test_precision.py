"""One precision switch: ``--policy.use_amp`` is bf16 in lerobot-train and in lerobot-eval, on any device, and
float32 without it whatever Accelerate's environment says; a GPU without bf16 is refused before any work."""

from __future__ import annotations

import pytest
import torch
from helpers import make_tiny_policy, tiny_config
from lerobot.utils.constants import OBS_STATE
from torch import nn

from lerobot_near.core.constants import OBS_GOAL
from lerobot_near.core.errors import ConfigError
from lerobot_near.policies.gcbc.configuration_gcbc import GCBCConfig
from lerobot_near.policies.gciql.configuration_gciql import GCIQLConfig
from lerobot_near.policies.near.configuration_near import NEaRConfig
from lerobot_near.policies.near.energy import TrajectoryEnergy, boundary_mask, refine


class _AcceleratorCalled(Exception):
    pass


@pytest.mark.parametrize("use_amp, expected", [(False, "no"), (True, "bf16")])
def test_lerobot_train_trains_in_bf16_or_full_precision_never_the_environments_fp16(
    use_amp, expected, tiny_dataset, tmp_path, monkeypatch
):
    """lerobot-train reads ``policy.dtype`` for Accelerate's mixed precision; without one, an
    ``accelerate config`` (ACCELERATE_MIXED_PRECISION) would decide, and CUDA's autocast default is fp16."""
    import accelerate
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.scripts import lerobot_train

    ds, _ = tiny_dataset
    seen = {}

    def fake_accelerator(**kwargs):
        seen.update(kwargs)
        raise _AcceleratorCalled

    monkeypatch.setenv("ACCELERATE_MIXED_PRECISION", "fp16")
    monkeypatch.setattr(accelerate, "Accelerator", fake_accelerator)
    cfg = TrainPipelineConfig(
        dataset=DatasetConfig(repo_id="local/near_tiny", root=str(ds.root)),
        policy=tiny_config(use_amp=use_amp),
        output_dir=tmp_path / "run",
    )
    with pytest.raises(_AcceleratorCalled):
        lerobot_train.train(cfg)
    assert seen["mixed_precision"] == expected


def _dtypes_inside(policy, call) -> set[torch.dtype]:
    """The output dtypes of every Linear layer the call runs."""
    seen: set[torch.dtype] = set()
    hooks = [
        m.register_forward_hook(lambda _m, _i, out: seen.add(out.dtype))
        for m in policy.modules()
        if isinstance(m, nn.Linear)
    ]
    try:
        call()
    finally:
        for h in hooks:
            h.remove()
    return seen


def test_lerobot_evals_fp16_autocast_runs_the_policies_in_bf16(tiny_dataset):
    """lerobot-eval wraps the rollout in ``torch.autocast(device)`` under use_amp: fp16 on CUDA. The policies
    plan and act in the bf16 they trained in (fp16 autocast on the CPU stands in for CUDA's)."""
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    ds, _ = tiny_dataset
    near, near_pre, _ = make_tiny_policy(ds, use_amp=True)
    small = dict(device="cpu", use_amp=True, actor_hidden_dims=(32, 32))
    gcbc_cfg = GCBCConfig(**small)
    gcbc = make_policy(gcbc_cfg, ds_meta=ds.meta)
    gcbc_pre, _ = make_pre_post_processors(gcbc_cfg, dataset_stats=ds.meta.stats)
    for policy, pre in ((near, near_pre), (gcbc, gcbc_pre)):
        policy.eval()
        obs = {OBS_STATE: torch.randn(2, ds.meta.features[OBS_STATE]["shape"][0])}
        obs[OBS_GOAL] = obs[OBS_STATE] + 1.0
        obs = pre(obs)
        policy.reset()
        with torch.autocast("cpu", dtype=torch.float16):
            dtypes = _dtypes_inside(policy, lambda p=policy, o=obs: p.select_action(dict(o)))
            action = policy.select_action(dict(obs))
        assert dtypes == {torch.bfloat16}, f"{policy.name}: {dtypes}"
        assert action.dtype == torch.float32 and torch.isfinite(action).all()
        # a bf16 autocast and full precision are left as they are
        with torch.autocast("cpu", dtype=torch.bfloat16):
            assert _dtypes_inside(policy, lambda p=policy, o=obs: p.select_action(dict(o))) == {
                torch.bfloat16
            }
        assert _dtypes_inside(policy, lambda p=policy, o=obs: p.select_action(dict(o))) == {torch.float32}


@pytest.mark.parametrize("config_class", [NEaRConfig, GCBCConfig, GCIQLConfig])
def test_use_amp_on_a_gpu_without_bf16_is_refused_when_the_config_is_made(config_class, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda *a, **k: "Tesla V100")
    with pytest.raises(ConfigError, match=r"V100\) has no bf16.*--policy.use_amp=false"):
        config_class(device="cuda", use_amp=True)
    config = config_class(device="cuda", use_amp=False)  # float32 is always there
    assert config.dtype == "float32"
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)
    assert config_class(device="cuda", use_amp=True).dtype == "bfloat16"


def test_the_analytic_energy_gradient_under_bf16_autocast_tracks_float32():
    """What a bf16 run trains on: refined states and parameter gradients of the analytic (and autograd) step
    under bf16 autocast, against the same step in float32."""
    torch.manual_seed(5)
    energy = TrajectoryEnergy(state_dim=5, horizon=6, dim=32, n_layers=2, n_heads=2, dim_feedforward=64)
    with torch.no_grad():
        for p in energy.parameters():
            p.add_(0.1 * torch.randn_like(p))
    target = torch.randn(8, 6, 5)
    free, types = boundary_mask(torch.tensor([2, 3, 4, 5] * 2), 6, 5, 1)
    start = torch.where(free, torch.randn_like(target), target)

    def step(grad_mode: str, bf16: bool):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            eta = torch.tensor(0.3)
            steps = refine(
                energy, start, target, free, types, eta, 2, create_graph=True, energy_grad=grad_mode
            )
            loss = sum(
                torch.nn.functional.smooth_l1_loss(s.states[free].float(), target[free]) for s in steps
            )
        return steps[-1].states.float(), torch.autograd.grad(loss, list(energy.parameters()))

    reference_states, reference_grads = step("autograd", bf16=False)
    for grad_mode in ("analytic", "autograd"):
        states, grads = step(grad_mode, bf16=True)
        assert states.dtype == torch.float32 and torch.isfinite(states).all()
        torch.testing.assert_close(states, reference_states, rtol=0.05, atol=0.05)
        flat, reference = (
            torch.cat([g.flatten() for g in grads]),
            torch.cat([g.flatten() for g in reference_grads]),
        )
        assert torch.isfinite(flat).all()
        cosine = torch.nn.functional.cosine_similarity(flat.double(), reference.double(), dim=0)
        assert cosine > 0.99, f"{grad_mode}: cosine {cosine:.4f} against float32"
        assert (flat.norm() / reference.norm() - 1).abs() < 0.05, grad_mode
