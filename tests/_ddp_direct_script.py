"""Run by test_distributed.py under ``torchrun --nproc_per_node=2``: each policy wrapped by hand in
``DistributedDataParallel(find_unused_parameters=False)`` (gloo, CPU), three training steps through the
wrapper on each rank's own batches, then every rank's weights and local losses saved beside the run.

Argv: the output folder, the dataset root. DDP raises on a step when a parameter got no gradient in the step
before; the script also checks every trainable parameter's gradient after each backward, which catches the
last step too and names the parameter."""

import json
import os
import random
import sys
from pathlib import Path

import torch
import torch.distributed as dist
from lerobot.datasets import LeRobotDataset
from lerobot.policies.factory import make_policy, make_pre_post_processors
from safetensors.torch import save_file
from torch.nn.parallel import DistributedDataParallel

sys.path.insert(0, str(Path(__file__).parent))
from helpers import tiny_config  # noqa: E402

from lerobot_near.policies.gcbc.configuration_gcbc import GCBCConfig  # noqa: E402
from lerobot_near.policies.gciql.configuration_gciql import GCIQLConfig  # noqa: E402

STEPS = 3
BASELINE = dict(actor_hidden_dims=(32, 32), device="cpu")
CONFIGS = {
    # steps 1-2 train with T = 1 refinement step, step 3 with T = 2; EMA and a learnt step size
    "near": lambda: tiny_config(n_layers=1, inverse_dynamics_hidden_dims=(32,), train_refine_warmup_steps=2),
    # the scalar energy head (no final norm bias, a bias-free head) through the written-out gradient
    "near_scalar": lambda: tiny_config(
        n_layers=1, inverse_dynamics_hidden_dims=(32,), energy_head="scalar", energy_grad="analytic"
    ),
    "gcbc": lambda: GCBCConfig(**BASELINE, const_std=False, batch_multiplier=2),  # a learnt std too
    "gciql": lambda: GCIQLConfig(**BASELINE, value_hidden_dims=(32, 32)),  # DDPG+BC actor, target critics
    "gciql_awr": lambda: GCIQLConfig(**BASELINE, value_hidden_dims=(32, 32), actor_loss="awr"),
}


def train(name: str, dataset, rank: int, out: Path) -> dict:
    torch.manual_seed(0)  # alike on every rank; DDP broadcasts rank 0's weights anyway
    random.seed(0)  # rank_draws derives each step's per-rank seed from it, alike on every rank
    cfg = CONFIGS[name]()
    policy = make_policy(cfg, ds_meta=dataset.meta)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=dataset.meta.stats)
    ddp = DistributedDataParallel(policy, find_unused_parameters=False)
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-3)
    # each rank its own batches: the weights agree afterwards only through DDP's gradient all-reduce
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=8, shuffle=True, generator=torch.Generator().manual_seed(rank)
    )
    batches, losses = iter(loader), []
    ddp.train()
    for _ in range(STEPS):
        loss, _ = ddp(pre(next(batches)))
        loss.backward()
        missing = [n for n, p in policy.named_parameters() if p.requires_grad and p.grad is None]
        assert not missing, f"{name}: no gradient this step for {missing}"
        opt.step()
        opt.zero_grad()
        if hasattr(policy, "update"):
            policy.update()
        losses.append(loss.item())
    state = {k: v.detach().contiguous().clone() for k, v in policy.state_dict().items()}
    save_file(state, str(out / f"{name}_rank{rank}.safetensors"))
    return {"losses": losses}


def main() -> None:
    out, root = Path(sys.argv[1]), sys.argv[2]
    dist.init_process_group("gloo")
    rank = dist.get_rank()
    dataset = LeRobotDataset("local/near_tiny", root=root)
    record = {name: train(name, dataset, rank, out) for name in CONFIGS}
    (out / f"rank{rank}.json").write_text(json.dumps(record))
    dist.barrier()
    dist.destroy_process_group()


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    sys.stderr.flush()
    # as _ddp_script.py: leave without the interpreter's teardown, which a live gloo thread can abort
    os._exit(0)
