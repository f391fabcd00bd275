"""Run by test_hub.py in a fresh process: lerobot-train with --policy.push_to_hub=true and the hub's network
calls intercepted (uploads land in a fake hub folder), then a load of that repo id through a populated
local hub cache with HF_HUB_OFFLINE=1."""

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


def upload_folder(
    self, *, repo_id, folder_path, path_in_repo=None, allow_patterns=None, ignore_patterns=None, **kwargs
):
    """HfApi.upload_folder without the network: the files are chosen by huggingface_hub's own
    `_prepare_upload_folder_additions` (its allow/ignore filtering), so the test checks the patterns LeRobot
    passes, not a re-implementation of the filter."""
    additions = self._prepare_upload_folder_additions(
        folder_path, path_in_repo or "", allow_patterns=allow_patterns, ignore_patterns=ignore_patterns
    )
    uploaded = []
    for op in additions:
        (fake_hub / repo_id / op.path_in_repo).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(op.path_or_fileobj, fake_hub / repo_id / op.path_in_repo)
        uploaded.append(op.path_in_repo)
    calls["upload_folder"].append({"repo_id": repo_id, "files": sorted(uploaded)})
    return SimpleNamespace(repo_url=SimpleNamespace(url=f"https://huggingface.co/{repo_id}"))


huggingface_hub.HfApi.create_repo = create_repo
huggingface_hub.HfApi.upload_folder = upload_folder
huggingface_hub.HfApi._validate_yaml = lambda self, *a, **k: None  # a POST to the hub in real life
huggingface_hub.RepoCard.validate = lambda self, *a, **k: None  # the same

from helpers import TINY_TRAIN_FLAGS  # noqa: E402  (tests/ is this script's folder)
from lerobot.scripts import lerobot_train  # noqa: E402

sys.argv = [
    "lerobot-train",
    "--policy.type=near",
    "--policy.device=cpu",
    "--policy.push_to_hub=true",
    "--policy.repo_id=tester/near-tiny",
    *TINY_TRAIN_FLAGS,
    "--policy.inverse_dynamics_hidden_dims=[32]",
    "--dataset.repo_id=local/near_tiny",
    f"--dataset.root={dataset_root}",
    "--steps=2",
    "--batch_size=8",
    "--num_workers=0",
    "--save_freq=2",
    "--log_freq=1",
    "--wandb.enable=false",
    f"--output_dir={work / 'train'}",
]
lerobot_train.main()
(work / "calls.json").write_text(json.dumps(calls))
