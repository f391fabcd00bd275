"""LeRobot's distributed training path, on the CPU: ``torchrun --nproc_per_node=2`` runs lerobot-train in
two processes (gloo), each on its own batches and its own random draws; both must end with the same weights
(NEaR's EMA included) and the saved checkpoint must load. And each policy in DDP by hand, without its
search for unused parameters."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

HERE = Path(__file__).parent
TORCHRUN = Path(sys.executable).parent / "torchrun"
POLICY_ARGS = {
    "near": [
        "--policy.type=near",
        "--policy.horizon=6",
        "--policy.state_stride=2",
        "--policy.n_action_steps=2",
        "--policy.dim_model=32",
        "--policy.n_layers=1",
        "--policy.n_heads=2",
        "--policy.dim_feedforward=64",
        "--policy.inverse_dynamics_hidden_dims=[32]",
    ],
    "gcbc": ["--policy.type=gcbc", "--policy.actor_hidden_dims=[32,32]", "--policy.batch_multiplier=2"],
}


def _torchrun(script: str, *argv: str, cwd: Path) -> str:
    """tests/<script> in two gloo processes: its output, once it has succeeded."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    command = [str(TORCHRUN), "--standalone", "--nproc_per_node=2", str(HERE / script), *argv]
    out = subprocess.run(command, capture_output=True, text=True, timeout=600, env=env, cwd=cwd)
    log = out.stdout + out.stderr
    assert out.returncode == 0, log[-4000:]
    return log


@pytest.mark.slow
@pytest.mark.parametrize("method", sorted(POLICY_ARGS))
def test_two_processes_train_the_same_weights_and_save_a_loadable_checkpoint(method, tiny_dataset, tmp_path):
    from lerobot.policies.factory import get_policy_class

    ds, _ = tiny_dataset
    train_dir = tmp_path / "train"
    args = [
        *POLICY_ARGS[method],
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--dataset.repo_id=local/near_tiny",
        f"--dataset.root={ds.root}",
        "--steps=6",
        "--batch_size=8",
        "--num_workers=0",
        "--save_freq=6",
        "--log_freq=2",
        "--wandb.enable=false",
        f"--output_dir={train_dir}",
    ]
    log = _torchrun("_ddp_script.py", str(tmp_path), *args, cwd=tmp_path)
    assert "8 x 2 = 16" in log  # LeRobot's effective batch size line: two processes really trained
    ranks = [load_file(str(tmp_path / f"rank{r}.safetensors")) for r in (0, 1)]
    assert ranks[0].keys() == ranks[1].keys() and ranks[0]
    if method == "near":
        assert any(k.startswith("ema.") for k in ranks[0]) and int(ranks[0]["ema_updates"]) == 6
    for key in ranks[0]:
        torch.testing.assert_close(ranks[0][key], ranks[1][key], rtol=0, atol=0, msg=key)
    # LeRobot seeds every rank alike; the draws of a step (NEaR's goal indices, GCBC's memory frames) are not
    draws = [load_file(str(tmp_path / f"rank{r}_draws.safetensors"))["first_step"] for r in (0, 1)]
    assert draws[0].shape == draws[1].shape and not torch.equal(draws[0], draws[1])
    last = train_dir / "checkpoints" / "last" / "pretrained_model"
    policy = get_policy_class(method).from_pretrained(last)
    saved = policy.state_dict()
    for key, value in ranks[0].items():
        torch.testing.assert_close(saved[key], value, msg=key)
    shutil.rmtree(train_dir)


DIRECT = ("near", "near_scalar", "gcbc", "gciql", "gciql_awr")  # as tests/_ddp_direct_script.py names them


@pytest.mark.slow
def test_every_parameter_gets_a_gradient_so_ddp_needs_no_unused_parameter_search(tiny_dataset, tmp_path):
    """lerobot-train wraps the policy with find_unused_parameters=True, which walks the whole
    (double-backward) graph after every forward; False is safe only if every trainable parameter gets a
    gradient at every step (EMA weights and target critics are not trainable). Two gloo processes, every
    policy by hand in DistributedDataParallel(find_unused_parameters=False), three steps on each rank's own
    batches."""
    ds, _ = tiny_dataset
    _torchrun("_ddp_direct_script.py", str(tmp_path), str(ds.root), cwd=tmp_path)
    records = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert sorted(records[0]) == sorted(DIRECT)
    for name in DIRECT:
        # different batches and draws on the two ranks: their losses differ, their weights must not
        assert records[0][name]["losses"] != records[1][name]["losses"], name
        ranks = [load_file(str(tmp_path / f"{name}_rank{r}.safetensors")) for r in (0, 1)]
        assert ranks[0].keys() == ranks[1].keys() and ranks[0]
        for key in ranks[0]:
            torch.testing.assert_close(ranks[0][key], ranks[1][key], rtol=0, atol=0, msg=f"{name}: {key}")
