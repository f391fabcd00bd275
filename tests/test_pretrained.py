"""The shipped release checkpoints (pretrained/): they keep giving the stored actions at fixed observations
and seed (so a change that silently alters planning or loading fails here), they stay small, and they load
by hub repo id from a local hub cache with HF_HUB_OFFLINE=1."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from lerobot_near.tools.release import actions_at

ROOT = Path(__file__).parents[1]
RELEASES = [
    "near-cube-single-play",
    "near-cube-single-noisy",
    "near-graph-cube-double-play",
    "near-graph-puzzle-3x3-play",
    "near-graph-scene-play",
    "near-landmarks-cube-double-play",
]
GOLDEN = Path(__file__).parent / "golden"


@pytest.mark.parametrize("name", RELEASES)
def test_shipped_checkpoint_gives_the_stored_actions(name):
    folder = ROOT / "pretrained" / name
    fixture = json.loads((GOLDEN / f"{name}.json").read_text())
    actions = torch.tensor(actions_at(folder, fixture["observations"], seed=fixture["seed"]))
    expected = torch.tensor(fixture["actions"])
    assert actions.shape == expected.shape == (5, 3, 5)
    assert torch.allclose(actions, expected, atol=1e-4), (actions - expected).abs().max()
    assert sum(f.stat().st_size for f in folder.iterdir()) < 5 * 2**20


HUB_LOADED = [*RELEASES[:2], "near-graph-puzzle-3x3-play", "near-landmarks-cube-double-play"]  # NEaR, layers


@pytest.mark.slow
def test_shipped_checkpoints_load_by_hub_id_offline(tmp_path):
    """What `--policy.path=<org>/<name>` resolves to once uploaded: huggingface_hub's cache layout
    (snapshots/<commit>/ and refs/main), read with no network, in one fresh process for all of them."""
    commit = "0123456789abcdef0123456789abcdef01234567"
    for name in HUB_LOADED:
        repo = tmp_path / "hf_cache" / f"models--lerobot-near--{name}"
        shutil.copytree(ROOT / "pretrained" / name, repo / "snapshots" / commit)
        (repo / "refs").mkdir()
        (repo / "refs" / "main").write_text(commit)
    code = (
        "import json, sys\nfrom lerobot_near.tools.release import actions_at\n"
        f"golden = {str(GOLDEN)!r}\nout = {{}}\n"
        "for name in sys.argv[1:]:\n"
        "    fixture = json.load(open(f'{golden}/{name}.json'))\n"
        "    out[name] = actions_at(f'lerobot-near/{name}', fixture['observations'], seed=fixture['seed'])\n"
        "print(json.dumps(out))"
    )
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HUB_CACHE": str(tmp_path / "hf_cache")}
    out = subprocess.run(
        [sys.executable, "-c", code, *HUB_LOADED], capture_output=True, text=True, env=env, timeout=600
    )
    assert out.returncode == 0, out.stderr[-3000:]
    from_hub = json.loads(out.stdout.strip().splitlines()[-1])
    assert sorted(from_hub) == sorted(HUB_LOADED)
    for name in HUB_LOADED:
        expected = torch.tensor(json.loads((GOLDEN / f"{name}.json").read_text())["actions"])
        assert torch.allclose(torch.tensor(from_hub[name]), expected, atol=1e-4), name
