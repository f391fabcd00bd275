"""The knobs and the LeRobot contract shared by the goal-conditioned baselines (GCBC, GCIQL).

Not registered itself: ``GCBCConfig`` and ``GCIQLConfig`` subclass it and register as ``gcbc`` / ``gciql``.
Defaults are OGBench's (``impls/agents/gcbc.py`` / ``gciql.py`` ``get_config``); each baseline's module
docstring lists where this package deliberately differs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig

from lerobot_near.core.errors import ConfigError
from lerobot_near.core.memory_fed_config import MemoryFedPolicyConfig
from lerobot_near.policies.baselines_common.goal_relabeling import GoalMix


@dataclass
class GoalConditionedBaselineConfig(MemoryFedPolicyConfig, PreTrainedConfig):
    # --- Actor pi(a | s, g) (OGBench GCActor) -------------------------------------------------------------
    # Hidden layers of the actor MLP (GELU, no LayerNorm); OGBench uses 3 x 512 for every state-based task.
    actor_hidden_dims: tuple[int, ...] = (512, 512, 512)
    # std = 1 fixed (OGBench default): the BC log-likelihood is then an MSE up to a constant.
    const_std: bool = True

    # --- Actor goals (OGBench GCDataset) ------------------------------------------------------------------
    # Current / future / random goal probabilities; OGBench trains actors on future goals only.
    actor_p_curgoal: float = 0.0
    actor_p_trajgoal: float = 1.0
    actor_p_randomgoal: float = 0.0
    # Future actor goals uniform over the rest of the episode (OGBench); True draws them geometrically.
    actor_geom_sample: bool = False
    # Discount: the RL discount for GCIQL, and the geometric goal-offset parameter for both.
    discount: float = 0.99

    # --- Memory-fed batches ---------------------------------------------------------------------------------
    # Each training step uses batch_size x batch_multiplier frames: LeRobot's loader delivers batch_size, and
    # the rest are drawn uniformly (with replacement, like OGBench's sampler) from the in-memory dataset and
    # normalized exactly like the batch. LeRobot's per-frame loader cost is most of a baseline MLP step
    # (benchmarks/reports/cpu-1h/README.md), so k > 1 cuts the wait k-fold. LeRobot's own logs count
    # batch_size samples per step; the samples a step trains on are batch_size x batch_multiplier.
    batch_multiplier: int = 1

    # --- Normalization --------------------------------------------------------------------------------------
    # OGBench feeds raw states (IDENTITY); actions already span [-1, 1], so MIN_MAX on the data's min/max is
    # (near) the identity and keeps the [-1, 1] clip meaningful on any dataset.
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )
    # Optimizer: OGBench's optax.adam(3e-4), no weight decay, no clipping, no schedule:
    # MemoryFedPolicyConfig's defaults (state_std_floor, optimizer_lr/betas/grad_clip_norm,
    # push_to_hub=False) as they are.

    def __post_init__(self):
        super().__post_init__()
        self.actor_goal_mix  # noqa: B018  (validates the probabilities)
        if not 0.0 <= self.discount < 1.0:
            raise ConfigError(f"discount must be in [0, 1), got {self.discount}.")
        if not (isinstance(self.batch_multiplier, int) and self.batch_multiplier >= 1):
            raise ConfigError(f"batch_multiplier must be an integer >= 1, got {self.batch_multiplier!r}.")
        if not self.actor_hidden_dims:
            raise ConfigError("actor_hidden_dims must name at least one hidden layer.")

    # --- Derived -------------------------------------------------------------------------------------------
    @property
    def actor_goal_mix(self) -> GoalMix:
        return GoalMix(
            self.actor_p_curgoal, self.actor_p_trajgoal, self.actor_p_randomgoal, self.actor_geom_sample
        )

    @property
    def drop_n_last_frames(self) -> int:
        # OGBench never samples an episode's last row (it is only a next observation; `valids` = 0 there).
        return 1

    # --- LeRobot contract -----------------------------------------------------------------------------------
    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(
            lr=self.optimizer_lr,
            betas=self.optimizer_betas,
            weight_decay=0.0,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        self.check_state_and_action("conditions on states")
