"""Run by test_hub.py with HF_HUB_OFFLINE=1 and HF_HUB_CACHE set: load a repo id from the local hub cache and
print the actions of a short seeded rollout."""

import json
import sys

import torch
from lerobot.policies.factory import make_pre_post_processors

import lerobot_near  # noqa: F401
from lerobot_near.policies.near.modeling_near import NEaRPolicy

source = sys.argv[1]
policy = NEaRPolicy.from_pretrained(source)
policy.config.pretrained_path = source
pre, post = make_pre_post_processors(policy.config, pretrained_path=source)
g = torch.Generator().manual_seed(0)
torch.manual_seed(3)
actions = []
with torch.inference_mode():
    for _ in range(3):
        obs = {
            "observation.state": torch.randn(1, 28, generator=g),
            "observation.goal": torch.randn(1, 28, generator=g),
        }
        actions.append(post(policy.select_action(pre(obs))).tolist())
print(json.dumps(actions))
