"""One precision switch, ``--policy.use_amp``, meaning bf16 on every device, read the way LeRobot reads it.

LeRobot 0.6 takes the precision from two places. ``lerobot-train`` reads a policy config's ``dtype`` (it maps
"bfloat16" to Accelerate's bf16 and "float32" to "no"); a config without one falls back to
``torch.get_autocast_dtype(device)`` under ``use_amp``, which is float16 on CUDA with a GradScaler, and to
``ACCELERATE_MIXED_PRECISION`` without it, so an ``accelerate config`` could turn fp16 on unasked.
``lerobot-eval`` wraps the rollout in ``torch.autocast(device)`` under ``use_amp``: float16 on CUDA again.

NEaR's training step differentiates through ``autograd.grad(..., create_graph=True)`` (Eq. 4 inside Eq. 6):
under fp16 that inner gradient is not loss-scaled, and a skipped scaler step would still advance the T and EMA
warm-up counters. bf16 has fp32's range, needs no scaler, and is what every measurement here used. So the
policies of this package derive ``dtype`` from ``use_amp`` (a read-only attribute, not a second field that
could disagree with it after a checkpoint's config meets a command-line override), refuse ``use_amp`` on a GPU
without bf16, and turn an fp16 autocast around their rollout into bf16.
"""

from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext

import torch

from lerobot_near.core.errors import ConfigError

AUTOCAST_DTYPE = torch.bfloat16


def lerobot_dtype(use_amp: bool) -> str:
    """The ``dtype`` lerobot-train maps to Accelerate's mixed precision: never None (the env's choice)."""
    return "bfloat16" if use_amp else "float32"


def check_autocast_device(device: str | None, use_amp: bool, policy: str) -> None:
    """Refuse bf16 autocast on a CUDA GPU without bf16 (before Ampere), where only fp16 would be left."""
    if not (use_amp and device and torch.device(device).type == "cuda" and torch.cuda.is_available()):
        return
    if not torch.cuda.is_bf16_supported():
        raise ConfigError(
            f"{policy} trains and plans in bf16 under --policy.use_amp=true, and this GPU "
            f"({torch.cuda.get_device_name()}) has no bf16. fp16 is not offered: its second-order refinement "
            "gradient is not loss-scaled. Pass --policy.use_amp=false (float32)."
        )


def bf16_if_autocast(device_type: str) -> AbstractContextManager:
    """Inside a rollout: lerobot-eval's ``torch.autocast(device)`` is fp16 on CUDA; make it the bf16 the
    policy trained in. Leaves full precision and a bf16 autocast as they are."""
    if torch.is_autocast_enabled(device_type) and torch.get_autocast_dtype(device_type) != AUTOCAST_DTYPE:
        return torch.autocast(device_type, dtype=AUTOCAST_DTYPE)
    return nullcontext()
