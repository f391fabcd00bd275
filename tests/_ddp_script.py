"""Run by test_distributed.py under ``torchrun --nproc_per_node=2``: LeRobot's own lerobot-train (gloo on the
CPU), with each rank's final weights and its first training step's random draws (NEaR's goal indices, the
baselines' frames drawn from memory) saved beside the run, so the test can compare the ranks."""

import os
import sys
from pathlib import Path

from lerobot.scripts import lerobot_train
from safetensors.torch import save_file

work = Path(sys.argv[1])
captured = {}
update_policy = lerobot_train.update_policy


def capturing_update_policy(train_metrics, policy, *args, **kwargs):
    captured["policy"] = policy
    return update_policy(train_metrics, policy, *args, **kwargs)


lerobot_train.update_policy = capturing_update_policy
draws = []


def recording(fn, pick):
    def wrapper(*args, **kwargs):
        out = fn(*args, **kwargs)
        if not draws:
            draws.append(pick(args, out).detach().cpu().clone())
        return out

    return wrapper


from lerobot_near.policies.baselines_common import goal_relabeling  # noqa: E402
from lerobot_near.policies.near import modeling_near  # noqa: E402

# NEaR's goal indices
modeling_near.boundary_mask = recording(modeling_near.boundary_mask, lambda args, out: args[0])
# the baselines' frames drawn from memory (--policy.batch_multiplier)
goal_relabeling.GoalRelabeler.random_index = recording(
    goal_relabeling.GoalRelabeler.random_index, lambda a, out: out
)
sys.argv = ["lerobot-train", *sys.argv[2:]]
lerobot_train.main()
policy = captured["policy"]
policy = getattr(policy, "module", policy)  # DistributedDataParallel wraps the policy
state = {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
save_file(state, str(work / f"rank{os.environ['RANK']}.safetensors"))
save_file({"first_step": draws[0].contiguous()}, str(work / f"rank{os.environ['RANK']}_draws.safetensors"))
sys.stdout.flush()
sys.stderr.flush()
# Leave without the interpreter's teardown: once in 3 runs here a gloo thread still alive at exit aborted a
# rank ("terminate called without an active exception") after training had ended and the files were written.
os._exit(0)
