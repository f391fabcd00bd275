"""The LeRobot config contract shared by every policy of this package that trains from StateMemory.

NEaR and the goal-conditioned baselines all take single frames from LeRobot's dataloader and gather
windows, next states and relabelled goals from the in-memory copy of the dataset (state_memory.py), so
none asks LeRobot for delta windows, and all need a state input and an action output.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_near.core.precision import check_autocast_device, lerobot_dtype


@dataclass
class MemoryFedPolicyConfig:
    """Mixin placed before ``PreTrainedConfig`` in a policy config's bases: the contract, and the fields every
    policy here has (a policy redefines a field to change its default)."""

    # Added to each state std, (s - mean) / (std + floor), so near-constant dims (a wrist joint, the cube
    # quaternion) do not explode; it is the normalizers' eps, so it survives fine-tuning.
    state_std_floor: float = 1e-2
    # The optimizer preset's basics (each policy's get_optimizer_preset builds its optimizer from them).
    optimizer_lr: float = 3e-4
    optimizer_betas: tuple[float, float] = (0.9, 0.999)
    # 0 disables clipping (LeRobot then only logs the grad norm).
    optimizer_grad_clip_norm: float = 0.0
    # Runs without a hub repo id must work: upload is opt-in.
    push_to_hub: bool = False

    def __post_init__(self):
        super().__post_init__()  # PreTrainedConfig's: resolves the device first
        check_autocast_device(self.device, self.use_amp, self.type)

    @property
    def dtype(self) -> str:
        """What lerobot-train reads for Accelerate's mixed precision: bf16 under use_amp, else float32
        (core/precision.py says why it is derived, not a field)."""
        return lerobot_dtype(self.use_amp)

    @property
    def state_dim(self) -> int:
        return self.robot_state_feature.shape[0]

    @property
    def action_dim(self) -> int:
        return self.action_feature.shape[0]

    def check_state_and_action(self, purpose: str) -> None:
        """The state input and action output every memory-fed policy needs; ``purpose`` says why."""
        if self.robot_state_feature is None:
            raise ValueError(
                f"{self.type} {purpose} and needs a '{OBS_STATE}' input feature; the dataset or env provides "
                f"{sorted(self.input_features)}."
            )
        if self.action_feature is None:
            raise ValueError(f"{self.type} needs an '{ACTION}' output feature.")

    # Windows of 16 frames through LeRobot's delta timestamps cost ~4 ms per item and would make training
    # data-bound; memory gathers cost microseconds per batch.
    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None
