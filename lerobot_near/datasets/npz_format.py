"""The OGBench cube-single ``.npz`` layout, and the checks that keep bad files out of LeRobot.

One row per environment step; episodes are concatenated and each one ends on the row whose
``terminals`` is True (OGBench's collection truncates by time, so every episode's last row is terminal).
``qpos``/``qvel`` are the pre-step simulator state, aligned with ``observations``. The converter needs
only the first three keys; the other two are checked when present because the official files and
``lerobot-near-collect`` both write them.
"""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path

import numpy as np

STATE_DIM = 28
ACTION_DIM = 5

# key -> (dtype, trailing shape). The first three are required.
REQUIRED_KEYS: dict[str, tuple[np.dtype, tuple[int, ...]]] = {
    "observations": (np.dtype(np.float32), (STATE_DIM,)),
    "actions": (np.dtype(np.float32), (ACTION_DIM,)),
    "terminals": (np.dtype(bool), ()),
}
OPTIONAL_KEYS: dict[str, tuple[np.dtype, tuple[int, ...]]] = {
    "qpos": (np.dtype(np.float32), (21,)),
    "qvel": (np.dtype(np.float32), (20,)),
}
ALL_KEYS = {**REQUIRED_KEYS, **OPTIONAL_KEYS}

_UR5E_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
# Dim names for LeRobot's `names` metadata, following CubeEnv.compute_observation (positions are
# (p - (0.425, 0, 0)) * 10; the gripper opening is 0 = open, 3 = closed).
STATE_NAMES: list[str] = [
    *(f"joint_pos.{j}" for j in _UR5E_JOINTS),
    *(f"joint_vel.{j}" for j in _UR5E_JOINTS),
    "effector_pos.x", "effector_pos.y", "effector_pos.z",
    "effector_yaw.cos", "effector_yaw.sin",
    "gripper_opening",
    "gripper_contact",
    "cube_pos.x", "cube_pos.y", "cube_pos.z",
    "cube_quat.w", "cube_quat.x", "cube_quat.y", "cube_quat.z",
    "cube_yaw.cos", "cube_yaw.sin",
]  # fmt: skip
# Normalised deltas in [-1, 1]: x/y/z (x0.05 m), yaw (x0.3 rad), gripper closedness (x1).
ACTION_NAMES: list[str] = ["delta_x", "delta_y", "delta_z", "delta_yaw", "delta_gripper"]
assert len(STATE_NAMES) == STATE_DIM and len(ACTION_NAMES) == ACTION_DIM


def state_dims(group: str) -> list[int]:
    """Indices of the state dims named ``<group>.*`` (or exactly ``group``), e.g. ``cube_pos`` -> [19, 20, 21]."""
    dims = [i for i, name in enumerate(STATE_NAMES) if name == group or name.startswith(group + ".")]
    if not dims:
        raise KeyError(f"no state dim is named {group!r}; the groups are {sorted({n.split('.')[0] for n in STATE_NAMES})}")
    return dims


class DatasetFormatError(ValueError):
    """Input or output that does not match the OGBench layout; the message names the problem and the fix."""


def val_path_for(train_path: str | Path) -> Path:
    """OGBench's own convention: ``x.npz`` -> ``x-val.npz``."""
    train_path = Path(train_path)
    return train_path.with_name(train_path.name.removesuffix(".npz") + "-val.npz")


def load_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Read and validate every array of ``path``; raises DatasetFormatError, never a raw zip error."""
    path = Path(path)
    if not path.is_file():
        raise DatasetFormatError(f"{path}: no such file.")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as e:
        raise DatasetFormatError(
            f"{path}: not a readable .npz ({type(e).__name__}: {e}); the file is truncated or corrupt. "
            "Download it again or re-run lerobot-near-collect."
        ) from e
    validate_arrays(arrays, source=str(path))
    return arrays


def validate_arrays(arrays: dict[str, np.ndarray], source: str = "arrays") -> None:
    """Check keys, dtypes, shapes, finiteness and episode delimitation against the OGBench layout."""
    missing = [k for k in REQUIRED_KEYS if k not in arrays]
    if missing:
        raise DatasetFormatError(
            f"{source}: missing key(s) {missing}; an OGBench dataset needs {list(REQUIRED_KEYS)} "
            f"(found {sorted(arrays)})."
        )
    num_rows = len(arrays["observations"]) if arrays["observations"].ndim > 0 else 0
    if num_rows == 0:
        raise DatasetFormatError(f"{source}: 'observations' is empty.")
    for key, (dtype, trailing) in ALL_KEYS.items():
        if key not in arrays:
            continue
        arr = arrays[key]
        if arr.dtype != dtype:
            raise DatasetFormatError(
                f"{source}: '{key}' has dtype {arr.dtype}, expected {dtype} (the official layout; cast it "
                f"explicitly, e.g. .astype(np.{dtype.name}), if that is what you mean)."
            )
        if arr.shape != (num_rows, *trailing):
            raise DatasetFormatError(
                f"{source}: '{key}' has shape {arr.shape}, expected {(num_rows, *trailing)} "
                f"({num_rows} rows as in 'observations')."
            )
        if dtype.kind == "f":
            bad = ~np.isfinite(arr)
            if bad.any():
                row = int(np.flatnonzero(bad.reshape(num_rows, -1).any(axis=1))[0])
                raise DatasetFormatError(
                    f"{source}: '{key}' has {int(bad.sum())} NaN/inf value(s), first at row {row}."
                )
    if not arrays["terminals"][-1]:
        raise DatasetFormatError(
            f"{source}: the last row is not terminal, so the final episode is incomplete "
            "(every OGBench episode ends on a row with terminals=True)."
        )


def episode_bounds(terminals: np.ndarray) -> np.ndarray:
    """(num_episodes, 2) array of [start, end) row indices, one per episode as delimited by ``terminals``."""
    ends = np.flatnonzero(terminals) + 1
    starts = np.concatenate([[0], ends[:-1]])
    return np.stack([starts, ends], axis=1)


def save_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """Write a compressed npz that ``np.load`` reads like ``np.savez_compressed``, but byte-reproducible.

    ``np.savez_compressed`` stamps each member with the current time, so the same data gives different
    bytes; a fixed timestamp makes "same seed, same bytes" checkable with a file hash.
    """
    validate_arrays(arrays, source=str(path))
    with zipfile.ZipFile(path, mode="w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for key, arr in arrays.items():
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            with zf.open(info, mode="w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.ascontiguousarray(arr), allow_pickle=False)
