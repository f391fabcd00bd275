"""``lerobot-near-convert``: an OGBench manipulation npz (official or collected) -> LeRobotDataset v3.0.

Features: ``observation.state`` float32 (the env's width: cube-single 28, cube-double 37, scene 40,
puzzle-3x3 55) and ``action`` float32 (5,), each with per-dim names (``envs.layout``),
fps 20 (OGBench's 0.05 s control step), no videos. One LeRobot episode per OGBench episode as delimited
by ``terminals``, and every npz row becomes one frame, the last row of each episode included, so frame
``i`` equals npz row ``i`` bit for bit (checked after writing unless ``--verify=false``).

The val split (``<name>-val.npz``, OGBench's convention) becomes its own dataset at ``<root>-val``
with repo id ``<repo_id>-val``, so training can report a held-out loss on it.

Input by name (``--dataset_name=cube-single-play-v0``) looks in ``--dataset_dir`` (OGBench's cache,
``~/.ogbench/data``) and otherwise downloads through ``ogbench.download_datasets``; or give a file with
``--npz_path``. Output goes to ``--root`` (default ``$HF_LEROBOT_HOME/<repo_id>``) through a temporary
folder renamed on success; an existing dataset is replaced only with ``--overwrite=true``.

Example::

    lerobot-near-convert --dataset_name=cube-single-play-v0 --repo_id=local/cube-single-play \\
        --root=/data/cube-single-play    # writes /data/cube-single-play and /data/cube-single-play-val
"""

import contextlib
import json
import logging
import socket
import time
import urllib.error
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_near.core.atomic import atomic_outputs, check_free, is_lerobot_dataset
from lerobot_near.core.cli import run_cli
from lerobot_near.datasets.npz_format import (
    ACTION_DIM,
    ACTION_NAMES,
    DatasetFormatError,
    NpzLayout,
    episode_bounds,
    load_npz,
    val_path_for,
)

logger = logging.getLogger(__name__)

FPS = 20
ROBOT_TYPE = "ur5e_robotiq"


def features_of(layout: NpzLayout) -> dict:
    """LeRobot features of one env's dataset, with a name for every dim."""
    return {
        "observation.state": {
            "dtype": "float32",
            "shape": (layout.state_dim,),
            "names": list(layout.state_names),
        },
        "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": list(ACTION_NAMES)},
    }


DATASET_URL = "https://rail.eecs.berkeley.edu/datasets/ogbench"
DEFAULT_DATASET_DIR = "~/.ogbench/data"
VAL_SUFFIX = "-val"
# Seconds to wait on the network per socket operation: fail fast offline, yet let a real download run.
DOWNLOAD_TIMEOUT_S = 30


class DatasetNotFoundError(FileNotFoundError):
    """The npz is neither cached nor downloadable; the message says how to get or collect it."""


@dataclass
class ConvertConfig:
    # OGBench dataset name, e.g. cube-single-play-v0 or cube-double-noisy-v0 (or give --npz_path).
    dataset_name: str | None = None
    # A train npz in the OGBench layout; its val split is looked for at '<name>-val.npz'.
    npz_path: str | None = None
    # OGBench's download cache, searched first for --dataset_name.
    dataset_dir: str = DEFAULT_DATASET_DIR
    # Try ogbench.download_datasets when the name is not cached.
    download: bool = True
    # Default: local/<name without -v0>, e.g. local/cube-single-play. Val goes to '<repo_id>-val'.
    repo_id: str | None = None
    # Default: $HF_LEROBOT_HOME/<repo_id>. Val goes to '<root>-val'.
    root: str | None = None
    # Also convert the val split (to its own dataset, see above).
    val: bool = True
    # Task string stored with every frame. Default: the dataset name without -v0, e.g. cube-single-play.
    task: str | None = None
    # The OGBench env whose layout the npz has (e.g. cube-double-v0). Default: read from --dataset_name or the
    # npz file name (cube-double-play-1000ep.npz -> cube-double-v0).
    env: str | None = None
    # Stored in info.json: a UR5e arm with a Robotiq 2F-85 gripper, as in OGBench's manipspace.
    robot_type: str = ROBOT_TYPE
    # Replace existing output datasets.
    overwrite: bool = False
    # Re-read the written parquet files and compare them bit-exactly with the npz before committing.
    verify: bool = True
    # Upload both datasets with LeRobotDataset.push_to_hub (needs a HF token and a user/name repo_id).
    push_to_hub: bool = False
    # With --push_to_hub: create the hub repos as private.
    private: bool = False

    def __post_init__(self):
        if (self.dataset_name is None) == (self.npz_path is None):
            raise ValueError("give exactly one of --dataset_name and --npz_path")
        stem = self.dataset_name or Path(self.npz_path).name.removesuffix(".npz").removesuffix(VAL_SUFFIX)
        base = stem.removesuffix("-v0")
        self.repo_id = self.repo_id or f"local/{base}"
        self.task = self.task or base
        self.env = self.env or env_of_name(stem)


def env_of_name(name: str) -> str:
    """The OGBench env a dataset or file name starts with (longest match); ConfigError naming them if none."""
    from lerobot_near.core.errors import ConfigError
    from lerobot_near.envs.names import supported_env_ids

    supported = supported_env_ids()
    matches = [e for e in supported if name == e or name.startswith(e.rsplit("-", 1)[0] + "-")]
    if not matches:
        raise ConfigError(
            f"cannot tell which OGBench env {name!r} holds data of; pass --env=<env id>, "
            f"one of {', '.join(supported)}."
        )
    return max(matches, key=len)


# ---- finding the npz -----------------------------------------------------------------------------------


def _how_to_get(name: str, dataset_dir: Path) -> str:
    dataset_type = "noisy" if "noisy" in name else "play"
    env_stem = name.rsplit("-", 2)[0]
    return (
        f"Either download {DATASET_URL}/{name}.npz and {DATASET_URL}/{name}{VAL_SUFFIX}.npz into "
        f"{dataset_dir} (the ~/.ogbench/data cache), or collect it locally with OGBench's oracles: "
        f"lerobot-near-collect --env={env_stem} --dataset_type={dataset_type} --save_path=data/{name}.npz "
        f"and then lerobot-near-convert --npz_path=data/{name}.npz"
    )


@contextlib.contextmanager
def _socket_timeout(seconds: float):
    previous = socket.getdefaulttimeout()
    socket.setdefaulttimeout(seconds)
    try:
        yield
    finally:
        socket.setdefaulttimeout(previous)


def resolve_dataset_name(name: str, dataset_dir: str = DEFAULT_DATASET_DIR, download: bool = True) -> Path:
    """Path of the cached train npz for ``name``, downloading it (and its val file) if needed and allowed."""
    words = name.split("-")
    if name.startswith("visual-") or len(words) < 3 or words[-2] not in ("play", "noisy"):
        raise DatasetFormatError(
            f"{name!r}: only OGBench's state-based manipulation datasets are supported, "
            "<env>-<play|noisy>-v0, e.g. cube-single-play-v0 or cube-double-noisy-v0."
        )
    directory = Path(dataset_dir).expanduser()
    train, val = directory / f"{name}.npz", directory / f"{name}{VAL_SUFFIX}.npz"
    if train.is_file() and val.is_file():
        return train
    if not download:
        raise DatasetNotFoundError(
            f"{train} (or its val file) is not cached and --download=false. " + _how_to_get(name, directory)
        )
    from lerobot_near.envs.headless import import_ogbench

    ogbench = import_ogbench()
    try:
        with _socket_timeout(DOWNLOAD_TIMEOUT_S):
            ogbench.download_datasets([name], dataset_dir=str(directory))
    except (urllib.error.URLError, OSError) as e:  # HTTPError (e.g. 404) is a URLError
        raise DatasetNotFoundError(
            f"could not download {name!r} ({type(e).__name__}: {getattr(e, 'reason', e)}). "
            + _how_to_get(name, directory)
        ) from e
    return train


# ---- writing ---------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _fast_state_only_writes(ds):
    """Remove two per-frame costs of LeRobot's episode writer that do nothing for this data, only while we
    write. Both were measured: they are most of the time for 1M state-only frames.

    * ``io_utils.embed_images`` runs a per-row ``datasets.map`` on every episode; it matters only for image
      features and is an identity without them (the reference profile: ~1 ms per frame).
    * ``save_episode`` looks each frame's task up with a pandas ``.loc`` (~0.25 ms per frame); we memoise
      the answer on this dataset's metadata object (only known tasks, which never change index).
    """
    from lerobot.datasets import dataset_writer

    state_only = not any(ft["dtype"] in ("image", "video") for ft in ds.meta.features.values())
    original_embed = dataset_writer.embed_images
    lookup = ds.meta.get_task_index
    known: dict[str, int] = {}

    def cached_task_index(task: str) -> int | None:
        if task not in known:
            index = lookup(task)
            if index is None:
                return None
            known[task] = index
        return known[task]

    if state_only:
        dataset_writer.embed_images = lambda dataset: dataset
    ds.meta.get_task_index = cached_task_index
    try:
        yield
    finally:
        dataset_writer.embed_images = original_embed
        del ds.meta.get_task_index  # back to the class method


def write_lerobot_dataset(
    arrays: dict[str, np.ndarray],
    root: Path,
    repo_id: str,
    task: str,
    layout: NpzLayout,
    robot_type: str = ROBOT_TYPE,
) -> None:
    """Write validated npz arrays as a LeRobotDataset at ``root`` (which must not exist yet)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    bounds = episode_bounds(arrays["terminals"])
    obs, act = arrays["observations"], arrays["actions"]
    ds = LeRobotDataset.create(
        repo_id=repo_id,
        fps=FPS,
        features=features_of(layout),
        root=root,
        robot_type=robot_type,
        use_videos=False,
    )
    with _fast_state_only_writes(ds):
        for ep_idx, (start, end) in enumerate(tqdm(bounds, desc=f"convert {repo_id}", unit="ep")):
            length = int(end - start)
            frame_index = np.arange(length)
            # The bulk form of add_frame x length + save_episode: same files, without per-frame checks.
            ds.save_episode(
                episode_data={
                    "size": length,
                    "task": [task] * length,
                    "observation.state": obs[start:end],
                    "action": act[start:end],
                    "timestamp": frame_index / FPS,
                    "frame_index": frame_index,
                    "episode_index": ep_idx,
                    "index": None,
                    "task_index": None,
                }
            )
    ds.finalize()


def _column(table, name: str, width: int) -> np.ndarray:
    return table.column(name).combine_chunks().flatten().to_numpy().reshape(-1, width)


def verify_lerobot_dataset(root: Path, arrays: dict[str, np.ndarray], layout: NpzLayout) -> None:
    """Re-read what was written (parquet and metadata) and compare with the npz; raise if anything differs."""
    import pyarrow.parquet as pq

    files = sorted((root / "data").rglob("*.parquet"))
    table = pq.read_table(files[0]) if len(files) == 1 else None
    if table is None:
        import pyarrow as pa

        table = pa.concat_tables([pq.read_table(f) for f in files])
    bounds = episode_bounds(arrays["terminals"])
    expected_episode = np.repeat(np.arange(len(bounds)), bounds[:, 1] - bounds[:, 0])
    checks = {
        "observation.state": np.array_equal(
            _column(table, "observation.state", layout.state_dim).view(np.uint32),
            arrays["observations"].view(np.uint32),
        ),
        "action": np.array_equal(
            _column(table, "action", ACTION_DIM).view(np.uint32), arrays["actions"].view(np.uint32)
        ),
        "episode_index": np.array_equal(table.column("episode_index").to_numpy(), expected_episode),
        "index": np.array_equal(table.column("index").to_numpy(), np.arange(len(expected_episode))),
    }
    info = json.loads((root / "meta" / "info.json").read_text())
    stats = json.loads((root / "meta" / "stats.json").read_text())
    checks["info.json counts"] = (info["total_episodes"], info["total_frames"]) == (
        len(bounds),
        len(expected_episode),
    )
    checks["stats.json"] = all(
        k in stats and {"mean", "std", "min", "max"} <= set(stats[k]) for k in features_of(layout)
    )
    failed = [name for name, ok in checks.items() if not ok]
    if failed:
        raise DatasetFormatError(
            f"{root}: the written dataset does not match the npz ({failed}); nothing was kept."
        )


def _disk_bytes(root: Path) -> int:
    return sum(f.stat().st_size for f in root.rglob("*") if f.is_file())


DATASET_WHAT = "a LeRobotDataset (it has no meta/info.json)"


def output_roots(repo_id: str, root: str | Path | None, val: bool) -> list[Path]:
    """The train dataset's folder (``root``, default LeRobot's home / ``repo_id``) and, with ``val``, its
    ``<root>-val`` sibling."""
    from lerobot.utils.constants import HF_LEROBOT_HOME

    train = Path(root).expanduser() if root is not None else HF_LEROBOT_HOME / repo_id
    return [train, train.with_name(train.name + VAL_SUFFIX)] if val else [train]


def check_outputs_free(roots: list[Path], overwrite: bool) -> None:
    for root in roots:
        check_free(root, overwrite, is_lerobot_dataset, DATASET_WHAT)


def convert_npz_to_lerobot(
    npz_path: str | Path,
    repo_id: str,
    root: str | Path | None = None,
    *,
    val: bool = True,
    task: str = "cube-single",
    env: str = "cube-single-v0",
    robot_type: str = ROBOT_TYPE,
    overwrite: bool = False,
    verify: bool = True,
) -> dict:
    """Convert ``npz_path`` (and, with ``val``, its ``-val.npz``) into LeRobotDatasets; return a report.

    Both inputs are read and validated before anything is written, and both outputs are committed
    together, so a failure leaves neither behind.
    """
    roots = output_roots(repo_id, root, val)
    outputs = [(Path(npz_path), repo_id, roots[0])]
    if val:
        val_npz = val_path_for(npz_path)
        if not val_npz.is_file():
            raise DatasetNotFoundError(
                f"{val_npz}: val split not found (pass --val=false to convert only {npz_path})."
            )
        outputs.append((val_npz, repo_id + VAL_SUFFIX, roots[1]))
    check_outputs_free(roots, overwrite)  # fail before the (slow) read
    layout = NpzLayout.of_env(env)
    loaded = [load_npz(path, layout) for path, _, _ in outputs]
    report = {"datasets": []}
    out_roots = [out_root for _, _, out_root in outputs]
    with atomic_outputs(out_roots, overwrite, is_lerobot_dataset, DATASET_WHAT) as tmps:
        for (path, rid, out_root), arrays, tmp in zip(outputs, loaded, tmps, strict=True):
            start = time.perf_counter()
            write_lerobot_dataset(arrays, tmp, rid, task, layout, robot_type)
            write_s = time.perf_counter() - start
            if verify:
                verify_lerobot_dataset(tmp, arrays, layout)
            report["datasets"].append(
                {
                    "npz": str(path),
                    "repo_id": rid,
                    "root": str(out_root),
                    "episodes": len(episode_bounds(arrays["terminals"])),
                    "frames": len(arrays["terminals"]),
                    "write_seconds": round(write_s, 2),
                    "total_seconds": round(time.perf_counter() - start, 2),
                    "bytes_on_disk": _disk_bytes(tmp),
                }
            )
    return report


def push_lerobot_dataset(repo_id: str, root: str | Path, private: bool = False) -> None:
    """Upload with LeRobot's own ``push_to_hub`` (dataset card, version tag)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    LeRobotDataset(repo_id, root=root).push_to_hub(private=private)


def convert_dataset(cfg: ConvertConfig) -> dict:
    """The CLI's work: resolve the input, convert, optionally push."""
    if cfg.npz_path is not None:
        npz_path = Path(cfg.npz_path).expanduser()
    else:
        npz_path = resolve_dataset_name(cfg.dataset_name, cfg.dataset_dir, cfg.download)
    report = convert_npz_to_lerobot(
        npz_path,
        cfg.repo_id,
        cfg.root,
        val=cfg.val,
        task=cfg.task,
        env=cfg.env,
        robot_type=cfg.robot_type,
        overwrite=cfg.overwrite,
        verify=cfg.verify,
    )
    if cfg.push_to_hub:
        for entry in report["datasets"]:
            push_lerobot_dataset(entry["repo_id"], entry["root"], private=cfg.private)
    print(json.dumps(report, indent=2))
    return report


def main() -> None:
    run_cli(ConvertConfig, convert_dataset)


if __name__ == "__main__":
    main()
