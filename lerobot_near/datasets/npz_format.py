"""The OGBench manipulation ``.npz`` layout (per env), and the checks that keep bad files out of LeRobot.

One row per environment step; episodes are concatenated and each one ends on the row whose
``terminals`` is True (OGBench's collection truncates by time, so every episode's last row is terminal).
``qpos``/``qvel`` (and ``button_states`` where the env has buttons) are the pre-step simulator state,
aligned with ``observations``. The converter needs only the first three keys; the others are checked when
present because the official files and ``lerobot-near-collect`` both write them. Widths differ per env
(cube-single 28 state dims, cube-double 37, scene 40, puzzle-3x3 55): ``NpzLayout.of_env`` reads them.
"""

from __future__ import annotations

import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_near.core.errors import DatasetFormatError  # noqa: F401  (raised here; re-exported for callers)
from lerobot_near.envs.layout import ACTION_NAMES, dims_of_groups


@dataclass(frozen=True)
class NpzLayout:
    """The arrays of one OGBench env's npz: widths and dim names, read from the env
    (``envs.ogbench.describe``).

    ``button_states`` (int64, one entry per button) is there for envs with buttons (scene, puzzle), as
    OGBench's ``generate_manipspace.py`` writes it.
    """

    env_id: str
    state_names: tuple[str, ...]
    qpos_dim: int
    qvel_dim: int
    num_buttons: int = 0

    @classmethod
    def of_env(cls, env: str) -> "NpzLayout":
        """Layout of an OGBench env or dataset name (``cube-double-play-v0`` -> cube-double-v0's)."""
        from lerobot_near.envs.ogbench import describe  # builds the env once (cached)

        spec = describe(env)
        return cls(spec.env_id, spec.state_names, spec.qpos_dim, spec.qvel_dim, spec.num_buttons)

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def required_keys(self) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
        """key -> (dtype, trailing shape): what the converter needs."""
        return {
            "observations": (np.dtype(np.float32), (self.state_dim,)),
            "actions": (np.dtype(np.float32), (ACTION_DIM,)),
            "terminals": (np.dtype(bool), ()),
        }

    @property
    def all_keys(self) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
        """The required keys plus the simulator state the collector and the official files store."""
        keys = dict(self.required_keys)
        keys["qpos"] = (np.dtype(np.float32), (self.qpos_dim,))
        keys["qvel"] = (np.dtype(np.float32), (self.qvel_dim,))
        if self.num_buttons:
            keys["button_states"] = (np.dtype(np.int64), (self.num_buttons,))
        return keys

    def state_dims(self, group: str) -> list[int]:
        """Indices of the state dims named ``<group>.*`` or ``group``, e.g. ``cube_pos`` -> [19, 20, 21]."""
        return dims_of_groups(self.state_names, [group])


ACTION_DIM = len(ACTION_NAMES)


def val_path_for(train_path: str | Path) -> Path:
    """OGBench's own convention: ``x.npz`` -> ``x-val.npz``."""
    train_path = Path(train_path)
    return train_path.with_name(train_path.name.removesuffix(".npz") + "-val.npz")


def load_npz(path: str | Path, layout: NpzLayout) -> dict[str, np.ndarray]:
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
    validate_arrays(arrays, layout, source=str(path))
    return arrays


def validate_arrays(arrays: dict[str, np.ndarray], layout: NpzLayout, source: str = "arrays") -> None:
    """Check keys, dtypes, shapes, finiteness and episode delimitation against ``layout``."""
    missing = [k for k in layout.required_keys if k not in arrays]
    if missing:
        raise DatasetFormatError(
            f"{source}: missing key(s) {missing}; an OGBench dataset needs {list(layout.required_keys)} "
            f"(found {sorted(arrays)})."
        )
    num_rows = len(arrays["observations"]) if arrays["observations"].ndim > 0 else 0
    if num_rows == 0:
        raise DatasetFormatError(f"{source}: 'observations' is empty.")
    for key, (dtype, trailing) in layout.all_keys.items():
        if key not in arrays:
            continue
        arr = arrays[key]
        if arr.dtype != dtype:
            raise DatasetFormatError(
                f"{source}: '{key}' has dtype {arr.dtype}, expected {dtype} (the official layout; cast it "
                f"explicitly, e.g. .astype(np.{dtype.name}), if that is what you mean)."
            )
        if arr.shape != (num_rows, *trailing):
            width = (
                f" (the layout of {layout.env_id}; is this a dataset of another env?)"
                if key == "observations"
                else ""
            )
            raise DatasetFormatError(
                f"{source}: '{key}' has shape {arr.shape}, expected {(num_rows, *trailing)} "
                f"({num_rows} rows as in 'observations'){width}."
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


def save_npz(path: str | Path, arrays: dict[str, np.ndarray], layout: NpzLayout) -> None:
    """Write a compressed npz that ``np.load`` reads like ``np.savez_compressed``, but byte-reproducible.

    ``np.savez_compressed`` stamps each member with the current time, so the same data gives different
    bytes; a fixed timestamp makes "same seed, same bytes" checkable with a file hash.
    """
    validate_arrays(arrays, layout, source=str(path))
    with zipfile.ZipFile(path, mode="w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for key, arr in arrays.items():
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            with zf.open(info, mode="w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.ascontiguousarray(arr), allow_pickle=False)
