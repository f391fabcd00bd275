"""A user's real path: lerobot-train (with its periodic sim eval), then lerobot-eval on every OGBench task."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import TINY_TRAIN_FLAGS
from safetensors.torch import load_file

from benchmarks import sweep_inference as sweep

BIN = Path(sys.executable).parent
TINY = [*TINY_TRAIN_FLAGS, "--policy.inverse_dynamics_hidden_dims=[32]"]


def _cli(args: list[str]) -> str:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
    out = subprocess.run(args, capture_output=True, text=True, timeout=900, env=env)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-5000:]
    return out.stdout + out.stderr


@pytest.mark.slow
def test_lerobot_train_then_lerobot_eval_on_every_task(tiny_dataset, tmp_path):
    ds, _ = tiny_dataset
    train_dir = tmp_path / "train"
    log = _cli(
        [
            str(BIN / "lerobot-train"),
            "--policy.type=near",
            "--policy.device=cpu",
            *TINY,
            "--dataset.repo_id=local/near_tiny",
            f"--dataset.root={ds.root}",
            "--steps=4",
            "--batch_size=8",
            "--num_workers=0",
            "--save_freq=4",
            "--log_freq=2",
            "--wandb.enable=false",
            f"--output_dir={train_dir}",
            "--env.type=ogbench",
            "--env.task=cube-single-play-v0",
            "--env.task_ids=[2]",
            "--env.episode_length=10",
            "--env.render_goal=false",
            "--env.video=false",
            "--env_eval_freq=4",
            "--eval.n_episodes=1",
            "--eval.batch_size=1",
        ]
    )
    # NEaR's logs reach LeRobot's
    assert "near_loss:" in log and "energy_drop:" in log and "step_size:" in log
    assert "Eval policy at step 4" in log  # the periodic sim eval ran, on the chosen task
    assert "'task_group': 'cube-single', 'task_id': 2" in log
    ckpt = train_dir / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((ckpt / "config.json").read_text())["type"] == "near"

    # LeRobot's resume continues NEaR's run: weights, optimizer, data order and the EMA counter
    log = _cli(
        [
            str(BIN / "lerobot-train"),
            f"--config_path={ckpt / 'train_config.json'}",
            "--resume=true",
            "--steps=6",
            "--env_eval_freq=0",
        ]
    )
    assert "Resuming data order" in log and "step:6" in log
    resumed = load_file(train_dir / "checkpoints" / "000006" / "pretrained_model" / "model.safetensors")
    assert int(resumed["ema_updates"]) == 6  # 4 before the resume + 2 after: the EMA state was restored

    eval_dir = tmp_path / "eval"
    _cli(
        [
            str(BIN / "lerobot-eval"),
            f"--policy.path={ckpt}",
            "--policy.device=cpu",
            "--env.type=ogbench",
            "--env.task=cube-single-v0",
            "--env.episode_length=12",
            "--env.render_goal=false",
            "--env.video=false",
            "--eval.n_episodes=1",
            "--eval.batch_size=1",
            f"--output_dir={eval_dir}",
        ]
    )
    info = json.loads((eval_dir / "eval_info.json").read_text())
    assert sorted(t["task_id"] for t in info["per_task"]) == [1, 2, 3, 4, 5]
    assert all(len(t["metrics"]["successes"]) == 1 for t in info["per_task"])
    assert info["overall"]["n_episodes"] == 5

    # benchmarks/sweep_inference.py: inference knobs swept through lerobot-eval on the same checkpoint
    # the flags reach the policy config
    with pytest.raises(RuntimeError, match="n_action_steps must be >= 1"):
        sweep.main(
            [
                f"--policy_paths={ckpt}",
                "--settings",
                "bad:--policy.n_action_steps=0 --env.episode_length=4",
                "--n_episodes=1",
                f"--out={tmp_path / 'sweep_bad'}",
            ]
        )
    rows = sweep.main(
        [
            f"--policy_paths={ckpt}",
            "--settings",
            "K=1:--policy.n_action_steps=1 --env.episode_length=4",
            "--n_episodes=1",
            f"--out={tmp_path / 'sweep'}",
        ]
    )
    assert [r["setting"] for r in rows] == ["K=1"]
    assert sorted(rows[0]["per_task"]) == ["1", "2", "3", "4", "5"]
    table = (tmp_path / "sweep" / "sweep.md").read_text()
    assert "| K=1 | `--policy.n_action_steps=1 --env.episode_length=4` |" in table
    # each evaluation went through benchmarks.profiled_eval: lerobot-eval's episodes, with steps and time
    episodes = json.loads((tmp_path / "sweep" / "ckpt0_K_1" / "episodes.json").read_text())["episodes"]
    assert sorted(e["task_id"] for e in episodes) == [1, 2, 3, 4, 5]
    assert all(e["steps"] == 4 and not e["success"] for e in episodes)  # 4 steps cannot lift a cube
    assert rows[0]["env_steps"] == 5 * 4 and rows[0]["median_steps_to_success"] is None
    assert rows[0]["seconds"]["select_action"] > 0 and rows[0]["seconds"]["env_step"] > 0
    assert "| median steps to success | episodes / min |" in table


def test_sweep_settings_are_validated():
    assert sweep.parse_setting("K=8:--policy.n_action_steps=8 --env.episode_length=50") == (
        "K=8",
        ("--policy.n_action_steps=8", "--env.episode_length=50"),
    )
    assert sweep.parse_setting("default:") == ("default", ())
    with pytest.raises(ValueError, match="label:--flag=value"):
        sweep.parse_setting("--policy.n_action_steps=8")
    with pytest.raises(ValueError, match="not lerobot-eval flags"):
        sweep.parse_setting("K=8:policy.n_action_steps=8")
