"""GCBCConfig: goal-conditioned behaviour cloning, registered with LeRobot as policy type ``gcbc``.

Follows OGBench's ``impls/agents/gcbc.py`` (``get_config``) and ``impls/utils/datasets.py`` (GCDataset):
a Gaussian actor pi(a | s, g) (MLP 3 x 512, GELU, constant std 1, mean head initialised at scale 1e-2)
trained by maximum likelihood on the dataset action, with goals relabelled as a uniformly drawn future
state of the same episode (actor goals: current 0 / future-uniform 1 / random 0). Eval takes the mean
action (OGBench's ``eval_temperature=0``), clipped to [-1, 1]. Adam, lr 3e-4. OGBench's cube-single
command (``impls/hyperparameters.sh``) sets no GCBC override, so play and noisy share these defaults.

Deliberate differences from the reference:

* PyTorch + LeRobot's training loop. Frames come from LeRobot's EpisodeAwareSampler (shuffled, without
  replacement, one epoch after another) instead of i.i.d. uniform draws with replacement; with
  ``batch_multiplier = k > 1`` the other (k - 1) / k of each batch are OGBench's i.i.d. draws, from memory.
  Relabelling uses torch's RNG (seeded by ``lerobot-train --seed``) instead of numpy's.
* Batch size and step count are ``lerobot-train``'s ``--batch_size`` / ``--steps``: OGBench trains 1M steps x
  1024; the CPU budget of this package uses far fewer (see the benchmark configs).
* Actions go through LeRobot's MIN_MAX normalization with the dataset's min/max (OGBench uses them raw). On
  OGBench data the actions span [-1, 1], so this is the identity up to float error; the [-1, 1] clip is
  applied in normalized space and the postprocessor maps it back. States are raw, as in OGBench
  (``normalization_mapping`` STATE = IDENTITY); MEAN_STD (with ``state_std_floor``) is available.
* The last frame of each episode is never a training frame (``drop_n_last_frames = 1``) and the latest
  future goal is the frame before it: this is OGBench's compact-dataset layout, where that last row only
  serves as a next observation. If a converted dataset already dropped the final observation, one more
  frame per episode (0.1 % of cube-single) goes unused.
* Only the state-based, continuous-action path: no visual encoder, frame stacking, augmentation or
  discrete actor.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig

from lerobot_near.policies.baselines_common.config_common import GoalConditionedBaselineConfig


@PreTrainedConfig.register_subclass("gcbc")
@dataclass
class GCBCConfig(GoalConditionedBaselineConfig):
    """Every knob is inherited from GoalConditionedBaselineConfig; the defaults are OGBench's GCBC."""
