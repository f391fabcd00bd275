"""GCIQLConfig: goal-conditioned implicit Q-learning, registered with LeRobot as policy type ``gciql``.

Follows OGBench's ``impls/agents/gciql.py`` (``get_config``), ``impls/utils/datasets.py`` (GCDataset) and
the cube-single lines of ``impls/hyperparameters.sh``:

* value V(s, g) and two critics Q_1,2(s, g, a), MLPs 3 x 512 (+ scalar head), GELU then LayerNorm; a Polyak
  target copy of the critics (tau 0.005) updated after every optimizer step (LeRobot's ``update()`` hook);
* value loss: expectile (0.9) regression of V(s, g) on min_i Q_target,i(s, g, a);
  critic loss: sum_i (Q_i(s, g, a) - (r + discount * mask * V(s', g)))^2, discount 0.99;
* value goals: current 0.2 / future-geometric 0.5 / random 0.3; reward = 0 if the goal *frame* is the
  current frame else -1 (``gc_negative``), mask = 0 on that success (index equality, as OGBench);
* actor: Gaussian, constant std, on future-uniform goals, trained by DDPG+BC:
  -min_i Q_i(s, g, clip(mu)) / mean|Q| (critic parameters held fixed) - alpha * log pi(a | s, g);
  alpha = 1.0 on cube-single-play, 0.03 on cube-single-noisy, set by the shipped configs as OGBench sets
  them on its command line (the agent's own default is 0.3). AWR (``actor_loss="awr"``, alpha = inverse
  temperature) is available as in the reference.
* one Adam (lr 3e-4) over value, critics and actor on the summed loss; eval takes the mean action, clipped.

Deliberate differences from the reference:

* PyTorch + LeRobot's training loop. Frames come from LeRobot's EpisodeAwareSampler (shuffled, without
  replacement, epoch after epoch) instead of i.i.d. uniform draws with replacement; with
  ``batch_multiplier = k > 1`` the other (k - 1) / k of each batch are OGBench's i.i.d. draws, from memory.
  Relabelling uses torch's RNG (seeded by ``lerobot-train --seed``).
* Batch size and step count are ``lerobot-train``'s ``--batch_size`` / ``--steps`` (OGBench: 1M x 1024; the
  CPU budget of this package uses far fewer, see the benchmark configs).
* Actions go through LeRobot's MIN_MAX normalization with the dataset's min/max (OGBench: raw). On OGBench
  data the actions span [-1, 1], so this is the identity up to float error; the [-1, 1] clip (eval and the
  DDPG action) is applied in normalized space. States are raw as in OGBench (STATE = IDENTITY).
* The last frame of each episode is never a training frame (``drop_n_last_frames = 1``); it is the next
  state of the frame before it, which is the latest future goal: OGBench's compact-dataset layout.
  Random goals are drawn from every other frame of the *whole* LeRobot dataset, so with
  ``--dataset.eval_split > 0`` they may include states of held-out episodes (never their actions).
* Only the state-based, continuous-action path: no visual encoder, frame stacking, augmentation or
  discrete critic.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig

from lerobot_near.core.errors import ConfigError
from lerobot_near.policies.baselines_common.config_common import GoalConditionedBaselineConfig
from lerobot_near.policies.baselines_common.goal_relabeling import GoalMix

ACTOR_LOSSES = ("ddpgbc", "awr")


@PreTrainedConfig.register_subclass("gciql")
@dataclass
class GCIQLConfig(GoalConditionedBaselineConfig):
    # --- Value V(s, g) and critics Q(s, g, a) (OGBench GCValue) -----------------------------------------
    # Hidden layers of V and of each of the 2 critics (a scalar head follows).
    value_hidden_dims: tuple[int, ...] = (512, 512, 512)
    # LayerNorm after each hidden activation of V and Q (OGBench: on); it keeps offline Q-values bounded.
    layer_norm: bool = True

    # --- IQL -----------------------------------------------------------------------------------------------
    # Expectile of V's regression on Q: 0.9 approximates an in-support max over actions.
    expectile: float = 0.9
    # Polyak rate of the target critics, applied after every optimizer step.
    tau: float = 0.005
    # Reward 0 on success / -1 otherwise (True) or 1 / 0 (False); mask = 0 on success either way.
    gc_negative: bool = True

    # --- Value goals (OGBench GCDataset) -----------------------------------------------------------------
    # Current goals give the only successes (reward 0) and anchor V(g, g) = 0; random goals teach
    # -1 / (1 - gamma).
    value_p_curgoal: float = 0.2
    value_p_trajgoal: float = 0.5
    value_p_randomgoal: float = 0.3
    # Future value goals at geometric offsets (parameter 1 - discount), matching the discounted horizon.
    value_geom_sample: bool = True

    # --- Actor loss ----------------------------------------------------------------------------------------
    # "ddpgbc" (OGBench's default) or "awr".
    actor_loss: str = "ddpgbc"
    # DDPG+BC: BC weight; AWR: inverse temperature. OGBench's default; its cube-single runs (and the shipped
    # configs) use 1.0 on play and 0.03 on noisy (impls/hyperparameters.sh).
    alpha: float = 0.3

    def __post_init__(self):
        super().__post_init__()
        self.value_goal_mix  # noqa: B018  (validates the probabilities)
        if self.actor_loss not in ACTOR_LOSSES:
            raise ConfigError(f"actor_loss must be one of {ACTOR_LOSSES}, got {self.actor_loss!r}.")
        if not 0.0 < self.expectile < 1.0:
            raise ConfigError(f"expectile must be in (0, 1), got {self.expectile}.")
        if not 0.0 < self.tau <= 1.0:
            raise ConfigError(f"tau must be in (0, 1], got {self.tau}.")
        if self.alpha < 0:
            raise ConfigError(f"alpha must be >= 0, got {self.alpha}.")
        if not self.value_hidden_dims:
            raise ConfigError("value_hidden_dims must name at least one hidden layer.")

    @property
    def value_goal_mix(self) -> GoalMix:
        return GoalMix(
            self.value_p_curgoal, self.value_p_trajgoal, self.value_p_randomgoal, self.value_geom_sample
        )
