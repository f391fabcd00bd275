"""Held-out errors of a NEaR checkpoint, split by its two parts: which one limits success?

A failed rollout can come from the plan (the energy model refines noise into a wrong or blurred next state)
or from acting on it (the inverse-dynamics model maps (s_t, s_{t+j}) to a wrong action). Both are measured on
episodes the model never saw (the ``-val`` dataset), normalized exactly as the policy sees them:

- ``inverse_dynamics_r2``: R^2 of the predicted action per action dim, for a target j = 1, stride/2 and
  stride env steps ahead (Eq. 7 and 13). Action noise in the data caps it below 1.
- ``plan_next_token_r2``: R^2 of the first planned (free) token against the true state one stride ahead,
  planning from pure noise as inference does (Eq. 9-11, goal clamped at the last token on the goal dims),
  per group of task-space dims (effector position, gripper, cube position) and over all dims that vary.
"""

from __future__ import annotations

import numpy as np
import torch
from lerobot.utils.constants import ACTION, OBS_STATE

from .energy import boundary_mask, refine
from .state_memory import StateMemory

# cube-single state layout (see README): the dims that decide what the arm does next.
STATE_GROUPS = {"effector_xyz": [12, 13, 14], "gripper": [17], "cube_xyz": [19, 20, 21]}


def _r2(pred: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """Per column: 1 - MSE / variance of the truth."""
    return 1 - (pred - true).pow(2).mean(0) / true.var(0).clamp_min(1e-12)


def held_out_errors(policy, preprocessor, dataset_root: str, n_samples: int = 2048, seed: int = 0) -> dict:
    """The two R^2 tables above for ``policy`` on the LeRobotDataset at ``dataset_root``."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(repo_id="local/held_out", root=dataset_root)
    raw_states = StateMemory.from_dataset_meta(meta)
    raw_actions = StateMemory.from_dataset_meta(meta, key=ACTION)
    cfg = policy.config
    if raw_states.states.shape[1] != cfg.state_dim:
        raise ValueError(
            f"{dataset_root} has {raw_states.states.shape[1]}-dim states, the checkpoint {cfg.state_dim}: "
            "pass the val split of the dataset it was trained on."
        )
    batch = preprocessor({OBS_STATE: raw_states.states, ACTION: raw_actions.states})
    states = batch[OBS_STATE].float().cpu()
    actions = batch[ACTION].float().cpu()
    memory = StateMemory(states, raw_states.episode_start, raw_states.episode_end)
    energy, inverse_dynamics = (m.cpu() for m in policy._acting_modules())
    gen = torch.Generator().manual_seed(seed)

    def frames_with(room: int) -> torch.Tensor:
        ok = torch.nonzero(memory.steps_to_episode_end(torch.arange(len(memory))) >= room)[:, 0]
        if len(ok) == 0:
            raise ValueError(f"No episode in {dataset_root} is longer than {room} frames.")
        return ok[torch.randint(len(ok), (n_samples,), generator=gen)]

    stride = cfg.state_stride
    id_r2 = {}
    with torch.no_grad():
        for j in sorted({1, max(stride // 2, 1), stride}):
            index = frames_with(j)
            target = memory.gather(index, torch.tensor([j]))[:, 0]
            pred = inverse_dynamics(states[index], target, torch.full((n_samples,), j / stride))
            id_r2[str(j)] = [round(float(v), 4) for v in _r2(pred, actions[index])]

    # Plan from pure noise toward the true state at the last token; compare the first free token.
    offsets = torch.as_tensor(cfg.token_offsets)
    index = frames_with(int(offsets[-1]))
    window = memory.gather(index, offsets)  # (N, L, D)
    p = cfg.prefix_length
    goal_index = torch.full((n_samples,), cfg.horizon - 1, dtype=torch.long)
    free, token_types = boundary_mask(goal_index, cfg.horizon, cfg.state_dim, p, policy.goal_dim_mask.cpu()
                                      if policy.goal_dim_mask is not None else None)  # fmt: skip
    start = torch.where(free, torch.randn(window.shape, generator=gen), window)
    with torch.inference_mode(False):
        planned = refine(
            energy, start.clone(), window.clone(), free, token_types, policy.step_size.detach().cpu().clone(),
            cfg.num_inference_refine_steps, create_graph=False,
        )[-1].states.detach()  # fmt: skip
    next_pred, next_true = planned[:, p], window[:, p]
    r2 = _r2(next_pred, next_true)
    plan_r2 = {name: round(float(r2[dims].mean()), 4) for name, dims in STATE_GROUPS.items() if max(dims) < cfg.state_dim}
    varying = next_true.var(0) > 1e-2  # near-constant dims (a wrist joint, the cube tilt) have no R^2 to speak of
    plan_r2["all_varying_dims"] = round(float(r2[varying].mean()), 4)
    return {
        "dataset_root": str(dataset_root),
        "n_samples": n_samples,
        "inverse_dynamics_r2": id_r2,
        "inverse_dynamics_r2_mean": {j: round(float(np.mean(v)), 4) for j, v in id_r2.items()},
        "plan_next_token_r2": plan_r2,
    }
