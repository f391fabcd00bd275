"""LeRobot's distributed training path, on the CPU: ``torchrun --nproc_per_node=2`` runs lerobot-train in two
processes (gloo), each on its own batches and its own random draws; both must end with the same weights (NEaR's
EMA included) and the saved checkpoint must load."""

from __future__ import annotations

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
    "near": ["--policy.type=near", "--policy.horizon=6", "--policy.state_stride=2", "--policy.n_action_steps=2",
             "--policy.dim_model=32", "--policy.n_layers=1", "--policy.n_heads=2", "--policy.dim_feedforward=64",
             "--policy.inverse_dynamics_hidden_dims=[32]"],
    "gcbc": ["--policy.type=gcbc", "--policy.actor_hidden_dims=[32,32]", "--policy.batch_multiplier=2"],
}  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("method", sorted(POLICY_ARGS))
def test_two_processes_train_the_same_weights_and_save_a_loadable_checkpoint(method, tiny_dataset, tmp_path):
    from lerobot.policies.factory import get_policy_class

    ds, _ = tiny_dataset
    train_dir = tmp_path / "train"
    args = [*POLICY_ARGS[method], "--policy.device=cpu", "--policy.push_to_hub=false",
            "--dataset.repo_id=local/near_tiny", f"--dataset.root={ds.root}", "--steps=6", "--batch_size=8",
            "--num_workers=0", "--save_freq=6", "--log_freq=2", "--wandb.enable=false", f"--output_dir={train_dir}"]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    out = subprocess.run(
        [str(TORCHRUN), "--standalone", "--nproc_per_node=2", str(HERE / "_ddp_script.py"), str(tmp_path), *args],
        capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path,
    )  # fmt: skip
    log = out.stdout + out.stderr
    assert out.returncode == 0, log[-4000:]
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
