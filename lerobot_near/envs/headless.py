"""Importing OGBench (and so MuJoCo) on a machine without a display."""

from __future__ import annotations

import os
import warnings


def import_ogbench():
    """OGBench, with MuJoCo's GL backend chosen first: MuJoCo picks it when it is first imported, and on a
    headless machine only EGL works, so EGL is the default unless the user set ``MUJOCO_GL``. Done here, where
    OGBench is imported, and not when the plugin is imported, so no other LeRobot command is affected."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    # OGBench's envs declare float64 Box bounds and build a fresh Box at every `action_space` access, so
    # gymnasium warns "precision lowered by casting to float32" in every process that touches one (58 lines in
    # one quickstart). Only that message of gymnasium's Box is silenced, once our code has imported OGBench.
    warnings.filterwarnings(
        "ignore",
        message=r".*precision lowered by casting to float32",
        category=UserWarning,
        module=r"gymnasium\.spaces\.box",
    )
    import ogbench

    return ogbench
