"""Run by test_hub.py in a fresh process: lerobot-train with --policy.push_to_hub=true and the hub's network
calls intercepted (uploads land in a fake hub folder), then a load of that repo id through a populated
local hub cache with HF_HUB_OFFLINE=1."""

import fnmatch
import json
import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

import huggingface_hub

dataset_root, work = Path(sys.argv[1]), Path(sys.argv[2])
fake_hub = work / "fake_hub"
calls = {"create_repo": [], "upload_folder": []}


def create_repo(self, repo_id, **kwargs):
    calls["create_repo"].append(repo_id)
    return SimpleNamespace(repo_id=repo_id)


def upload_folder(self, *, repo_id, folder_path, allow_patterns=None, ignore_patterns=None, **kwargs):
    allow = [allow_patterns] if isinstance(allow_patterns, str) else allow_patterns
    ignore = [ignore_patterns] if isinstance(ignore_patterns, str) else (ignore_patterns or [])
    uploaded = []
    for f in sorted(Path(folder_path).rglob("*")):
        name = f.relative_to(folder_path).as_posix()
        if f.is_file() and (allow is None or any(fnmatch.fnmatch(name, p) for p in allow)):
            if not any(fnmatch.fnmatch(name, p) for p in ignore):
                (fake_hub / repo_id / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(f, fake_hub / repo_id / name)
                uploaded.append(name)
    calls["upload_folder"].append({"repo_id": repo_id, "files": uploaded})
    return SimpleNamespace(repo_url=SimpleNamespace(url=f"https://huggingface.co/{repo_id}"))


huggingface_hub.HfApi.create_repo = create_repo
huggingface_hub.HfApi.upload_folder = upload_folder
huggingface_hub.RepoCard.validate = lambda self, *a, **k: None  # a POST to the hub in real life

from lerobot.scripts import lerobot_train  # noqa: E402

sys.argv = [
    "lerobot-train", "--policy.type=near", "--policy.device=cpu", "--policy.push_to_hub=true",
    "--policy.repo_id=tester/near-tiny", "--policy.horizon=6", "--policy.state_stride=2",
    "--policy.dim_model=32", "--policy.n_layers=1", "--policy.n_heads=2", "--policy.dim_feedforward=64",
    "--policy.inverse_dynamics_hidden_dims=[32]",
    "--dataset.repo_id=local/near_tiny", f"--dataset.root={dataset_root}", "--steps=2", "--batch_size=8",
    "--num_workers=0", "--save_freq=2", "--log_freq=1", "--wandb.enable=false", f"--output_dir={work / 'train'}",
]  # fmt: skip
lerobot_train.main()
(work / "calls.json").write_text(json.dumps(calls))
