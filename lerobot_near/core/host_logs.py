"""A training step's log scalars, copied to the host in one go.

LeRobot's MetricsTracker keeps only int and float values, so the logs must leave the device; an ``.item()``
per value would make a GPU wait once each, one stacked ``.tolist()`` waits once: the step's only host sync.
"""

from __future__ import annotations

import torch
from torch import Tensor


def host_logs(logs: dict[str, Tensor]) -> dict[str, float]:
    """{name: 0-dim tensor} -> {name: float}, through one device-to-host copy."""
    values = torch.stack([v.detach().float() for v in logs.values()]).tolist()
    return dict(zip(logs, values, strict=True))
