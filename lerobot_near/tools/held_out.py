"""Held-out errors of a NEaR checkpoint, split by its two parts: which one limits success?

A failed rollout can come from the plan (the energy model refines noise into a wrong or blurred next state)
or from acting on it (the inverse-dynamics model maps (s_t, s_{t+j}) to a wrong action). Both are measured on
episodes the model never saw (the ``-val`` dataset), normalized exactly as the policy sees them:

- ``inverse_dynamics_r2``: R^2 of the predicted action per action dim, for a target j = 1, stride/2 and
  stride env steps ahead (Eq. 7 and 13). Action noise in the data caps it below 1.
- ``plan_next_token_r2``: R^2 of the first planned (free) token against the true state one stride ahead,
  planning from pure noise as inference does (Eq. 9-11, goal clamped at the last token on the goal dims),
  per group of task-space dims (effector position, gripper, the objects a success test reads; cube-single's
  cube position also as ``cube_xyz``) and over all dims that vary.
"""

from __future__ import annotations

import numpy as np
import torch
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_near.core.state_memory import StateMemory
from lerobot_near.envs.layout import dims_of_groups, object_goal_dims
from lerobot_near.policies.near.planning import plan


def state_groups(names: list[str]) -> dict[str, list[int]]:
    """The dims that decide what the arm does next, by the dataset's dim names."""
    groups = {
        "effector_xyz": dims_of_groups(names, ["effector_pos"]),
        "gripper": dims_of_groups(names, ["gripper_opening"]),
        "objects": object_goal_dims(names),
    }
    if "cube_pos.x" in names:  # cube-single and scene: the name the earlier reports use
        groups["cube_xyz"] = dims_of_groups(names, ["cube_pos"])
    return groups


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
    # The policy's own preprocessor: its normalization, and its device.
    batch = preprocessor({OBS_STATE: raw_states.states, ACTION: raw_actions.states})
    states, actions = batch[OBS_STATE].float(), batch[ACTION].float()
    device = states.device
    memory = StateMemory(states, raw_states.episode_start, raw_states.episode_end).to(device)
    energy, inverse_dynamics = policy._acting_modules()

    def frames_with(room: int) -> torch.Tensor:
        steps_left = memory.steps_to_episode_end(torch.arange(len(memory), device=device))
        ok = torch.nonzero(steps_left >= room)[:, 0]
        if len(ok) == 0:
            raise ValueError(f"No episode in {dataset_root} is longer than {room} frames.")
        return ok[torch.randint(len(ok), (n_samples,), device=device)]

    stride = cfg.state_stride
    # Seeded draws (frames, planning noise) without touching the caller's RNG state.
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(seed)
        id_r2 = {}
        with torch.no_grad():
            for j in sorted({1, max(stride // 2, 1), stride}):
                index = frames_with(j)
                target = memory.gather(index, torch.tensor([j], device=device))[:, 0]
                pred = inverse_dynamics(
                    states[index], target, torch.full((n_samples,), j / stride, device=device)
                )
                id_r2[str(j)] = [round(float(v), 4) for v in _r2(pred, actions[index])]

        # Plan exactly as inference does (Eq. 9-12), one candidate: the true state at the last token as goal.
        p = cfg.prefix_length
        window = memory.gather(
            frames_with(cfg.token_offsets[-1]), torch.tensor(cfg.token_offsets, device=device)
        )
        planned = plan(
            energy,
            window[:, :p],
            window[:, -1],
            [cfg.horizon - 1],
            cfg.horizon,
            policy.step_size.detach(),
            cfg.num_inference_refine_steps,
            goal_dims=policy.goal_dim_mask,
            energy_grad=cfg.energy_grad,
        ).trajectory
    names = meta.features[OBS_STATE].get("names")
    groups = state_groups(list(names)) if names and len(names) == cfg.state_dim else {}

    def grouped_r2(pred: torch.Tensor, true: torch.Tensor) -> dict[str, float]:
        r2 = _r2(pred, true)
        out = {name: round(float(r2[dims].mean()), 4) for name, dims in groups.items()}
        # near-constant dims (a wrist joint, the cube tilt) have no R^2 to speak of
        varying = true.var(0) > 1e-2
        out["all_varying_dims"] = round(float(r2[varying].mean()), 4)
        return out

    plan_r2 = grouped_r2(planned[:, p], window[:, p])
    return {
        "dataset_root": str(dataset_root),
        "n_samples": n_samples,
        "inverse_dynamics_r2": id_r2,
        "inverse_dynamics_r2_mean": {j: round(float(np.mean(v)), 4) for j, v in id_r2.items()},
        "plan_next_token_r2": plan_r2,
    }
