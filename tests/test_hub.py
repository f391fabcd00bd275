"""Hub path: lerobot-train's push (network intercepted) uploads exactly the checkpoint files, and a repo id
loads offline from the local hub cache with the same actions as the local checkpoint."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).parent

EXPECTED_MODEL_FILES = {"README.md", "config.json", "model.safetensors", "train_config.json"}
EXPECTED_PROCESSOR_FILES = {
    "policy_preprocessor.json",
    "policy_preprocessor_step_4_normalizer_processor.safetensors",
    "policy_preprocessor_step_5_goal_normalizer.safetensors",
    "policy_postprocessor.json",
    "policy_postprocessor_step_0_unnormalizer_processor.safetensors",
}


def _run(args, env=None):
    out = subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-4000:]
    return out.stdout


@pytest.mark.slow
def test_push_to_hub_and_offline_load_from_hub_cache(tiny_dataset, tmp_path):
    ds, _ = tiny_dataset
    _run([str(HERE / "_hub_script.py"), str(ds.root), str(tmp_path)])
    calls = json.loads((tmp_path / "calls.json").read_text())
    assert calls["create_repo"] == ["tester/near-tiny"] * 3
    uploads = calls["upload_folder"]
    assert [u["repo_id"] for u in uploads] == ["tester/near-tiny"] * 3
    assert set(uploads[0]["files"]) == EXPECTED_MODEL_FILES
    assert set(uploads[1]["files"]) | set(uploads[2]["files"]) == EXPECTED_PROCESSOR_FILES
    repo = tmp_path / "fake_hub" / "tester" / "near-tiny"
    # LeRobot's model card, filled from this run: the policy type and the dataset it was trained on
    header = (repo / "README.md").read_text().split("---")[1]
    assert "datasets: local/near_tiny" in header and "model_name: near" in header
    assert "library_name: lerobot" in header and "- near" in header

    # A hub cache laid out as huggingface_hub writes it: snapshots/<commit>/ + refs/main.
    cache = tmp_path / "hf_cache"
    commit = "0123456789abcdef0123456789abcdef01234567"
    snapshot = cache / "models--tester--near-tiny" / "snapshots" / commit
    shutil.copytree(repo, snapshot)
    (cache / "models--tester--near-tiny" / "refs").mkdir()
    (cache / "models--tester--near-tiny" / "refs" / "main").write_text(commit)
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HUB_CACHE": str(cache)}
    from_hub = json.loads(
        _run([str(HERE / "_hub_load_script.py"), "tester/near-tiny"], env).strip().splitlines()[-1]
    )
    local = tmp_path / "train" / "checkpoints" / "last" / "pretrained_model"
    from_disk = json.loads(
        _run([str(HERE / "_hub_load_script.py"), str(local)], env).strip().splitlines()[-1]
    )
    assert from_hub == from_disk
