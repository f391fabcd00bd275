"""Importing OGBench (and so MuJoCo) on a machine without a display."""

from __future__ import annotations

import os


def import_ogbench():
    """OGBench, with MuJoCo's GL backend chosen first: MuJoCo picks it when it is first imported, and on a
    headless machine only EGL works, so EGL is the default unless the user set ``MUJOCO_GL``. Done here, where
    OGBench is imported, and not when the plugin is imported, so no other LeRobot command is affected."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import ogbench

    return ogbench
