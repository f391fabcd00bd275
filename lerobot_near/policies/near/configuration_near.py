"""NEaRConfig: every knob of NEaR, registered with LeRobot as policy type ``near``.

Token k of a planning window holds the state at env time ``t + (k - (P - 1)) * state_stride``, where
``t`` is the current step and ``P = prefix_length``: tokens ``0..P-1`` are the fixed prefix (token
``P - 1`` is the current state), one goal token ``t_g`` is fixed to the goal state, and every other token
is free (refined). The paper gives no hyperparameters; the defaults follow the measured starting point in
the project's method notes (IRED/EBT-style energy, Diffusion-Veteran-style strided state tokens).

Departures from the paper's description (measured effects: benchmarks/reports/README.md):

* ``energy_head="ae"``: E = 0.5 ||s - f(s; M)||^2, a scalar energy built from a denoiser's output, instead of
  a linear scalar head (``"scalar"``, kept as an option): O(1) gradients at initialisation, bounded below.
* ``goal_groups=["objects"]``: the shipped configs clamp only the goal's object state (cube positions, button
  states, drawer and window: what OGBench's success tests read), not every dim, since OGBench's goal states
  carry a random arm pose that the task does not ask for.
* ``pure_noise_prob``: a share of training samples starts from pure noise (alpha = 0), the state inference
  starts from; the logit-normal alone almost never draws it.
* ``n_action_steps = state_stride``: replanning as the plan's next token is reached.
* ``use_ema``: planning and acting with an average of the weights; ``learnable_step_size``: eta is learnt.
* Strided tokens (``state_stride``): a token every 8 env steps, so 16 tokens cover 120 steps.
* ``train_refine_warmup_steps`` (off by default, for short budgets): the first optimizer steps train with
  T = 1 refinement step, the rest with ``num_train_refine_steps``; the objective is Eq. 6 at every step, only
  its number of refinement terms changes.
* ``warm_start_alpha`` (off by default, for planning speed): after an episode's first plan, a replanning call
  starts from the previous plan moved on by the tokens elapsed since, corrupted as in training (Eq. 3 with
  alpha = ``warm_start_alpha``) rather than from pure noise (Eq. 9), and refines only the goal indices
  ``warm_start_goal_offsets`` around the previous choice.
* The dtype (fp32, or bf16 autocast through LeRobot's ``--policy.use_amp``) follows the CPU's bf16 support.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig, CosineDecayWithWarmupSchedulerConfig

from lerobot_near.core.errors import ConfigError
from lerobot_near.core.memory_fed_config import MemoryFedPolicyConfig
from lerobot_near.policies.near.energy import ENERGY_GRADS

ENERGY_HEADS = ("ae", "scalar")


@PreTrainedConfig.register_subclass("near")
@dataclass
class NEaRConfig(MemoryFedPolicyConfig, PreTrainedConfig):
    # --- Planning window (Eq. 1) ----------------------------------------------------------------------
    # L tokens: 16 strided tokens span 120 env steps, enough for one reach-grasp-place of cube-single.
    horizon: int = 16
    # Env steps between tokens: 8 keeps a token gap small enough for a deterministic inverse model.
    state_stride: int = 8
    # P fixed prefix tokens (the current state last); the 28-d state already holds joint velocities.
    prefix_length: int = 1

    # --- Training mask and corruption (Eq. 3) ---------------------------------------------------------
    # Goal token range used in training, inclusive; None means every token after the first free one
    # (P + 1 .. L - 1), so that all inference candidates are seen in training.
    train_goal_index_range: tuple[int, int] | None = None
    # alpha = sigmoid(N(mean, std)): the SD3 logit-normal, a curriculum over corruption levels.
    alpha_logit_mean: float = 0.0
    alpha_logit_std: float = 1.0
    # Share of samples corrupted with alpha = 0 (pure noise), the condition inference starts from (Eq. 9);
    # the logit-normal alone puts ~1 % of its mass below alpha = 0.1.
    pure_noise_prob: float = 0.25

    # --- Refinement (Eq. 4-6, 11) ---------------------------------------------------------------------
    # T gradient steps per training sample; 2 is the EBT default and the cost grows linearly with it.
    num_train_refine_steps: int = 2
    # Optimizer steps trained with T = 1 before num_train_refine_steps applies (0: none). T = 1 costs half the
    # step and learns faster early; T = 2 ends higher (benchmarks/reports/cpu-1h/ablations.md). The policy
    # counts its own optimizer steps in a checkpointed buffer, so a resumed run keeps its place in the
    # schedule.
    train_refine_warmup_steps: int = 0
    # T at inference; sweep it at eval time (cheap) with --policy.num_inference_refine_steps.
    num_inference_refine_steps: int = 2
    # eta. With the autoencoder energy, grad E ~ (x - f(x)) at init, so eta = 1 is one denoiser step.
    refine_step_size: float = 1.0
    # Learn eta (EBT S1 does); it is kept >= min_refine_step_size and excluded from weight decay.
    learnable_step_size: bool = True
    min_refine_step_size: float = 1e-3
    # How grad_s E is computed: "autograd" (torch's double backward in training), "analytic" (the network's
    # vector-Jacobian product written out as ops, energy.py: the same gradient, first-order autograd only) or
    # "compiled" (the analytic form through torch.compile, which cannot compile a double backward).
    energy_grad: str = "autograd"
    # Smooth L1 transition point (Eq. 6), in normalized state units.
    smooth_l1_beta: float = 1.0

    # --- Energy E_theta(s; M) (Eq. 2) -----------------------------------------------------------------
    # "ae": E = 0.5 * ||s - f(s; M)||^2 (IRED/RRR style, O(1) gradients at init, bounded below);
    # "scalar": E = sum_k w . h_k with a zero-initialised head (EBT style; needs a large eta).
    energy_head: str = "ae"
    dim_model: int = 128
    # The shipped recipe: 2 layers at lr 1e-3 beat 4 at 3e-4 on cube-single for the same hour
    # (benchmarks/reports/).
    n_layers: int = 2
    n_heads: int = 4
    dim_feedforward: int = 512
    dropout: float = 0.0

    # --- Inverse dynamics (Eq. 7, 13) -----------------------------------------------------------------
    # f(s_t, s_{t+j}, j / stride) -> a_t with j ~ U{1..stride}: it follows the plan's next token from
    # any step between two replanning calls, so control stays closed-loop.
    inverse_dynamics_hidden_dims: tuple[int, ...] = (256, 256, 256)
    # Weight of the action loss in L = L_NEaR + w * L_action (Eq. 8); the paper uses 1.
    action_loss_weight: float = 1.0

    # --- Inference (Eq. 9-13) -------------------------------------------------------------------------
    # Candidate goal indices t_g refined in parallel; None means P + 1 .. L - 1.
    candidate_goal_indices: list[int] | None = None
    # Noise draws per candidate (Fig. 4 uses 12); the plan with the lowest energy over all draws wins.
    samples_per_candidate: int = 1
    # K: replan every K env steps (receding horizon). K = state_stride replans as the plan's next token
    # is reached, so the inverse model also acts on the short gaps j < stride and a plan is followed to its
    # next waypoint before being redrawn (measured: benchmarks/reports/cpu/ablations.md).
    n_action_steps: int = 8
    # State dimensions clamped at the goal token; None means all (as in the paper). OGBench goals carry a
    # random arm pose that the task does not ask for, so the shipped configs clamp only the objects
    # (measured: benchmarks/reports/cpu/ablations.md), through goal_groups.
    goal_dims: list[int] | None = None
    # The same by name: groups of the dataset's `observation.state` names (lerobot_near.envs.layout), e.g.
    # ["cube_pos"], or ["objects"] for every object group an OGBench success test reads. Resolved into
    # goal_dims when lerobot-train builds the policy on a dataset, so the saved config holds both.
    goal_groups: list[str] | None = None

    # Warm-started replanning (a departure, for planning speed; None: every plan starts from noise, Eq. 9).
    # With alpha in (0, 1), a replanning call after the episode's first starts its free states at
    # sqrt(alpha) s_prev + sqrt(1 - alpha) eps, s_prev the previous plan moved on by the tokens elapsed since
    # (the corruption of Eq. 3, which training draws alpha for), so fewer refinement steps can do.
    warm_start_alpha: float | None = None
    # ... and refines only these goal indices relative to the previous plan's, moved on the same way.
    warm_start_goal_offsets: list[int] = field(default_factory=lambda: [-1, 0, 1])

    # --- Weight averaging --------------------------------------------------------------------------------
    # Plan and act with an exponential moving average of the weights (updated after every optimizer step);
    # short CPU-budget runs end mid-descent, and the average is the steadier model.
    use_ema: bool = True
    # EMA decay, warmed up as min(decay, (1 + n) / (10 + n)) so brief runs are not dominated by the init.
    ema_decay: float = 0.999
    # False: plan and act with the live weights, which an EMA checkpoint holds beside the average, so one run
    # can be evaluated both ways (``lerobot-eval --policy.path=<ckpt> --policy.act_with_ema=false``), the
    # EMA's measured effect: with the warm-up above, the average after n steps spans about the last n / 9 of
    # them.
    act_with_ema: bool = True

    # --- Normalization ----------------------------------------------------------------------------------
    # z-scored states match the variance-preserving corruption sqrt(a) s + sqrt(1 - a) eps.
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )
    # (state_std_floor, optimizer_betas and push_to_hub=False come from MemoryFedPolicyConfig.)
    optimizer_lr: float = 1e-3

    # --- Optimizer / scheduler presets (used unless --use_policy_training_preset=false) ---------------
    # AdamW with clipping, cosine decay after a warm-up (the second-order step's gradients are spiky early).
    optimizer_weight_decay: float = 0.01
    optimizer_grad_clip_norm: float = 1.0
    scheduler_warmup_steps: int = 500
    scheduler_decay_steps: int = 100_000
    scheduler_decay_lr: float = 3e-5

    def __post_init__(self):
        super().__post_init__()
        L, P = self.horizon, self.prefix_length
        if P < 1 or L < P + 2:
            raise ConfigError(
                f"NEaR needs horizon >= prefix_length + 2 (a prefix, a free token and a goal token); got "
                f"horizon={L}, prefix_length={P}."
            )
        if self.state_stride < 1:
            raise ConfigError(f"state_stride must be >= 1, got {self.state_stride}.")
        lo, hi = self.goal_index_bounds
        if not P + 1 <= lo <= hi <= L - 1:
            raise ConfigError(
                f"train_goal_index_range={self.train_goal_index_range} must lie in [{P + 1}, {L - 1}] "
                f"(after the prefix and at least one free token)."
            )
        bad = [i for i in self.planning_goal_indices if not P + 1 <= i <= L - 1]
        if bad:
            raise ConfigError(f"candidate_goal_indices {bad} are outside [{P + 1}, {L - 1}].")
        if self.energy_grad not in ENERGY_GRADS:
            raise ConfigError(f"energy_grad must be one of {ENERGY_GRADS}, got {self.energy_grad!r}.")
        if self.energy_head not in ENERGY_HEADS:
            raise ConfigError(f"energy_head must be one of {ENERGY_HEADS}, got {self.energy_head!r}.")
        if self.dim_model % self.n_heads:
            raise ConfigError(f"dim_model={self.dim_model} must be divisible by n_heads={self.n_heads}.")
        if self.num_train_refine_steps < 1 or self.num_inference_refine_steps < 1:
            raise ConfigError("num_train_refine_steps and num_inference_refine_steps must be >= 1.")
        if self.train_refine_warmup_steps < 0:
            raise ConfigError(
                "train_refine_warmup_steps must be >= 0 (0: T = num_train_refine_steps from the first "
                f"step), got {self.train_refine_warmup_steps}."
            )
        if not 1 <= self.n_action_steps:
            raise ConfigError(f"n_action_steps must be >= 1, got {self.n_action_steps}.")
        if not 0.0 <= self.pure_noise_prob <= 1.0:
            raise ConfigError(f"pure_noise_prob must be in [0, 1], got {self.pure_noise_prob}.")
        if self.samples_per_candidate < 1:
            raise ConfigError(f"samples_per_candidate must be >= 1, got {self.samples_per_candidate}.")
        # Between replanning calls the policy heads for the next planned token, at most state_stride steps
        # away (the inverse model's gaps), as long as the plan has one.
        span = self.token_offsets[-1]
        if self.n_action_steps > span:
            raise ConfigError(
                f"n_action_steps={self.n_action_steps} is longer than the plan ({span} env steps), so the "
                f"policy would act past its plan: use <= {span}."
            )
        if self.warm_start_alpha is not None:
            self._check_warm_start()
        if not (self.refine_step_size > 0 and self.min_refine_step_size > 0):
            raise ConfigError(
                f"refine_step_size and min_refine_step_size must be > 0 (eta of Eq. 4), got "
                f"{self.refine_step_size} and {self.min_refine_step_size}."
            )
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError(f"ema_decay must be in [0, 1), got {self.ema_decay}.")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"dropout must be in [0, 1), got {self.dropout}.")

    def _check_warm_start(self) -> None:
        if not 0.0 < self.warm_start_alpha < 1.0:
            raise ConfigError(
                f"warm_start_alpha must be in (0, 1) (or None: no warm start), got {self.warm_start_alpha}."
            )
        if self.n_action_steps % self.state_stride:
            raise ConfigError(
                "warm_start_alpha moves the previous plan on by whole tokens: it needs n_action_steps a "
                f"multiple of state_stride={self.state_stride} (got n_action_steps={self.n_action_steps})."
            )
        if not self.warm_start_goal_offsets:
            raise ConfigError(
                "warm_start_goal_offsets must name at least one goal index offset, e.g. [-1, 0, 1]."
            )

    # --- Derived -------------------------------------------------------------------------------------
    @property
    def goal_index_bounds(self) -> tuple[int, int]:
        if self.train_goal_index_range is None:
            return self.prefix_length + 1, self.horizon - 1
        lo, hi = self.train_goal_index_range
        return int(lo), int(hi)

    @property
    def planning_goal_indices(self) -> list[int]:
        if self.candidate_goal_indices is None:
            return list(range(self.prefix_length + 1, self.horizon))
        return [int(i) for i in self.candidate_goal_indices]

    @property
    def token_offsets(self) -> list[int]:
        """Env-step offset of each token from the current state (prefix tokens are negative or zero)."""
        P, stride = self.prefix_length, self.state_stride
        return [(k - (P - 1)) * stride for k in range(self.horizon)]

    def next_token(self, steps_since_plan: int) -> tuple[int, int]:
        """The planned token the policy heads for ``steps_since_plan`` (< the plan's span) steps after a plan,
        and its distance in env steps."""
        offsets = self.token_offsets
        k = next(k for k in range(self.prefix_length, self.horizon) if offsets[k] > steps_since_plan)
        return k, offsets[k] - steps_since_plan

    @property
    def drop_n_last_frames(self) -> int:
        # LeRobot's EpisodeAwareSampler skips these, so every sampled frame starts a full window.
        return self.token_offsets[-1]

    # --- LeRobot contract -------------------------------------------------------------------------------
    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            betas=self.optimizer_betas,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return CosineDecayWithWarmupSchedulerConfig(
            peak_lr=self.optimizer_lr,
            decay_lr=self.scheduler_decay_lr,
            num_warmup_steps=self.scheduler_warmup_steps,
            num_decay_steps=self.scheduler_decay_steps,
        )

    def set_dataset_feature_metadata(self, features: dict) -> None:
        """LeRobot's make_policy hands over the dataset's features: resolve ``goal_groups`` by dim name."""
        if not self.goal_groups:
            return
        from lerobot.utils.constants import OBS_STATE

        from lerobot_near.envs.layout import dims_of_groups

        names = (features.get(OBS_STATE) or {}).get("names")
        if not names:
            raise ConfigError(
                f"goal_groups={self.goal_groups} needs a dataset whose '{OBS_STATE}' has per-dim names "
                "(lerobot-near-convert writes them); this one has none: give --policy.goal_dims instead."
            )
        try:
            dims = dims_of_groups(list(names), self.goal_groups)
        except KeyError as e:
            raise ConfigError(
                f"goal_groups={self.goal_groups} do not fit this dataset: {e.args[0]}."
            ) from None
        if self.goal_dims is not None and sorted(self.goal_dims) != dims:
            raise ConfigError(
                f"goal_dims={self.goal_dims} and goal_groups={self.goal_groups} disagree on this dataset "
                f"(the groups are dims {dims}): give one of them."
            )
        self.goal_dims = dims

    def goal_success_radii(self, features: dict, why: str, instead: str) -> list[float]:
        """OGBench's success radius of each goal dim's object (observation units), from the dataset's dim
        names; a goal dim of no object is refused, saying ``why`` the layer needs the radii and what to give
        ``instead``."""
        from lerobot.utils.constants import OBS_STATE

        from lerobot_near.envs.layout import group_of, success_radius

        names = features[OBS_STATE]["names"]
        try:
            return [success_radius(group_of(names[d])) for d in self.goal_dims]
        except KeyError as e:
            raise ConfigError(
                f"{why}: {e.args[0]}; clamp only object groups (--policy.goal_groups='[objects]') or give "
                f"{instead}."
            ) from None

    def validate_features(self) -> None:
        self.check_state_and_action("plans over states")
        if self.goal_groups and self.goal_dims is None:
            raise ConfigError(
                f"goal_groups={self.goal_groups} are resolved against a dataset's dim names when "
                "lerobot-train builds the policy; without a dataset give --policy.goal_dims (a list of state "
                "dims) instead."
            )
        if self.goal_dims is not None:
            bad = [d for d in self.goal_dims if not 0 <= d < self.state_dim]
            if bad or not self.goal_dims:
                raise ConfigError(
                    f"goal_dims={self.goal_dims} must be a non-empty list of state dims in "
                    f"[0, {self.state_dim}) (this policy's states have {self.state_dim} dims: does the "
                    "config belong to another env?)."
                )
