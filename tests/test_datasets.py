"""OGBench cube-single npz <-> LeRobotDataset: collection, conversion, and every bad-input path.

Short episodes (tens of steps) keep this fast; the protocol code path is the same as for 1001 steps.
"""

import hashlib
import sys
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from lerobot_near.core.atomic import OutputExistsError
from lerobot_near.datasets import collect as collect_mod
from lerobot_near.datasets import convert as convert_mod
from lerobot_near.datasets.collect import CollectConfig, collect_dataset
from lerobot_near.datasets.convert import (
    FPS,
    DatasetNotFoundError,
    convert_npz_to_lerobot,
    features_of,
    resolve_dataset_name,
)
from lerobot_near.datasets.npz_format import (
    ACTION_NAMES,
    DatasetFormatError,
    NpzLayout,
    episode_bounds,
    save_npz,
)
from lerobot_near.datasets.npz_format import load_npz as _load_npz

LAYOUT = NpzLayout.of_env("cube-single-v0")
STATE_NAMES = list(LAYOUT.state_names)
FEATURES = features_of(LAYOUT)
state_dims = LAYOUT.state_dims


def load_npz(path, layout=LAYOUT):
    return _load_npz(path, layout)


EP_LEN = 40


def _collect(
    tmp: Path, dataset_type: str, seed: int = 0, num_workers: int = 0, name: str | None = None, **kw
):
    cfg = CollectConfig(
        dataset_type=dataset_type,
        save_path=str(tmp / f"{name or dataset_type}.npz"),
        num_episodes=kw.pop("num_episodes", 3),
        num_val_episodes=kw.pop("num_val_episodes", 1),
        episode_length=kw.pop("episode_length", EP_LEN),
        seed=seed,
        num_workers=num_workers,
        **kw,
    )
    return collect_dataset(cfg)


def _sha(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _leftovers(parent: Path) -> list[str]:
    """Temporary siblings that a failed write must not leave behind."""
    return sorted(p.name for p in parent.iterdir() if ".tmp-" in p.name or ".old-" in p.name)


@pytest.fixture(scope="module")
def datasets_collected(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("collected")
    return {t: _collect(tmp, t) for t in ("play", "noisy")}


@pytest.fixture
def datasets_good_arrays(datasets_collected):
    return load_npz(datasets_collected["play"]["train_path"])


# ---- collection ----------------------------------------------------------------------------------


@pytest.mark.parametrize("dataset_type", ["play", "noisy"])
def test_collected_npz_has_official_layout(datasets_collected, dataset_type):
    report = datasets_collected[dataset_type]
    for path, n_eps in ((report["train_path"], 3), (report["val_path"], 1)):
        with np.load(path) as npz:
            arrays = {k: npz[k] for k in npz.files}
        assert sorted(arrays) == ["actions", "observations", "qpos", "qvel", "terminals"]
        rows = n_eps * EP_LEN
        expected = {
            "observations": (np.float32, (rows, 28)),
            "actions": (np.float32, (rows, 5)),
            "terminals": (np.bool_, (rows,)),
            "qpos": (np.float32, (rows, 21)),
            "qvel": (np.float32, (rows, 20)),
        }
        for key, (dtype, shape) in expected.items():
            assert arrays[key].dtype == dtype and arrays[key].shape == shape, key
        # terminals=True exactly on each episode's last row, as TimeLimit truncation gives
        assert np.array_equal(np.flatnonzero(arrays["terminals"]), np.arange(1, n_eps + 1) * EP_LEN - 1)
        assert np.abs(arrays["actions"]).max() <= 1.0
        # the state is the env's observation: cube position = (qpos cube xyz - centre) * 10
        centre = np.array([0.425, 0.0, 0.0], dtype=np.float32)
        np.testing.assert_allclose(
            arrays["observations"][:, state_dims("cube_pos")],
            (arrays["qpos"][:, 14:17] - centre) * 10,
            atol=1e-4,
        )


def test_play_and_noisy_share_resets_but_not_oracles(datasets_collected):
    play, noisy = (load_npz(datasets_collected[t]["train_path"]) for t in ("play", "noisy"))
    # the same (seed, episode) gives the same env reset whatever the dataset type ...
    starts = np.arange(3) * EP_LEN
    assert np.array_equal(play["observations"][starts], noisy["observations"][starts])
    # ... and a different oracle acts from there
    assert not np.array_equal(play["actions"][starts], noisy["actions"][starts])


def test_same_seed_same_bytes_other_seed_differs_workers_do_not_matter(tmp_path, datasets_collected):
    ref = datasets_collected["noisy"]
    again = _collect(tmp_path, "noisy", seed=0, name="again")
    assert _sha(again["train_path"]) == _sha(ref["train_path"])
    assert _sha(again["val_path"]) == _sha(ref["val_path"])
    other = _collect(tmp_path, "noisy", seed=1, name="other", num_episodes=1, num_val_episodes=1)
    assert not np.array_equal(
        load_npz(other["train_path"])["observations"], load_npz(ref["train_path"])["observations"][:EP_LEN]
    )
    # two spawned workers interleave episodes differently but must write the same bytes
    parallel = _collect(
        tmp_path, "play", seed=0, name="parallel", num_workers=2, num_episodes=2, episode_length=20
    )
    serial = _collect(
        tmp_path, "play", seed=0, name="serial", num_workers=0, num_episodes=2, episode_length=20
    )
    assert _sha(parallel["train_path"]) == _sha(serial["train_path"])
    assert _sha(parallel["val_path"]) == _sha(serial["val_path"])


def test_collect_refuses_to_overwrite(tmp_path):
    first = _collect(tmp_path, "play", num_episodes=1, episode_length=10)
    before = _sha(first["train_path"])
    with pytest.raises(OutputExistsError, match="--overwrite=true"):
        _collect(tmp_path, "play", num_episodes=1, episode_length=10, seed=5)
    assert _sha(first["train_path"]) == before
    _collect(tmp_path, "play", num_episodes=1, episode_length=10, seed=5, overwrite=True)
    assert _sha(first["train_path"]) != before
    assert _leftovers(tmp_path) == []


def test_collect_failure_leaves_nothing(tmp_path, monkeypatch):
    def boom(*args, **kwargs):
        raise RuntimeError("simulated crash mid-collection")

    monkeypatch.setattr(collect_mod, "collect_episode", boom)
    with pytest.raises(RuntimeError, match="simulated"):
        _collect(tmp_path, "play", num_episodes=1, episode_length=10)
    assert list(tmp_path.iterdir()) == []


# ---- conversion ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dataset_type", ["play", "noisy"])
def test_convert_roundtrip_is_bit_exact(tmp_path, datasets_collected, dataset_type):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    npz_path = datasets_collected[dataset_type]["train_path"]
    root = tmp_path / "ds"
    report = convert_npz_to_lerobot(
        npz_path, f"local/{dataset_type}", root, task=f"cube-single-{dataset_type}"
    )
    assert [d["root"] for d in report["datasets"]] == [str(root), str(root) + "-val"]

    val_npz = datasets_collected[dataset_type]["val_path"]
    outputs = [
        (npz_path, f"local/{dataset_type}", root),
        (val_npz, f"local/{dataset_type}-val", f"{root}-val"),
    ]
    for path, repo_id, out in outputs:
        arrays = load_npz(path)
        ds = LeRobotDataset(repo_id, root=out)
        bounds = episode_bounds(arrays["terminals"])
        assert ds.meta.total_episodes == len(bounds) and len(ds) == len(arrays["terminals"])
        assert list(ds.meta.episodes["length"]) == list(bounds[:, 1] - bounds[:, 0])
        assert ds.fps == FPS and ds.meta.robot_type == "ur5e_robotiq"
        assert ds.meta.features["observation.state"]["names"] == STATE_NAMES
        assert ds.meta.features["action"]["names"] == list(ACTION_NAMES)
        shapes = {k: tuple(v["shape"]) for k, v in ds.meta.features.items() if k in FEATURES}
        assert shapes == {"observation.state": (28,), "action": (5,)}
        frames = [ds[i] for i in range(len(ds))]
        state = np.stack([f["observation.state"].numpy() for f in frames])
        action = np.stack([f["action"].numpy() for f in frames])
        assert state.dtype == np.float32 and action.dtype == np.float32
        assert np.array_equal(state, arrays["observations"]) and np.array_equal(action, arrays["actions"])
        assert [int(f["episode_index"]) for f in frames] == list(np.repeat(np.arange(len(bounds)), EP_LEN))
        assert {f["task"] for f in frames} == {f"cube-single-{dataset_type}"}
        for key, npz_key in (("observation.state", "observations"), ("action", "actions")):
            stats = ds.meta.stats[key]
            np.testing.assert_allclose(stats["mean"], arrays[npz_key].mean(0), rtol=1e-5, atol=1e-5)
            assert {"min", "max", "std", "count"} <= set(stats)


def test_convert_existing_output_needs_overwrite(tmp_path, datasets_collected):
    npz_path = datasets_collected["play"]["train_path"]
    root = tmp_path / "ds"
    convert_npz_to_lerobot(npz_path, "local/p", root, task="a")
    info_before = (root / "meta" / "info.json").read_text()
    with pytest.raises(OutputExistsError, match="already exists"):
        convert_npz_to_lerobot(npz_path, "local/p", root, task="b")
    assert (root / "meta" / "info.json").read_text() == info_before
    # only the val folder existing is also refused, and the train one is not created
    other = tmp_path / "other"
    Path(f"{other}-val").mkdir()
    with pytest.raises(OutputExistsError):
        convert_npz_to_lerobot(npz_path, "local/p", other, task="b")
    assert not other.exists()
    convert_npz_to_lerobot(npz_path, "local/p", root, task="b", overwrite=True)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    assert LeRobotDataset("local/p", root=root)[0]["task"] == "b"
    assert _leftovers(tmp_path) == []


def test_convert_failure_mid_write_leaves_nothing(tmp_path, datasets_collected, monkeypatch):
    original = convert_mod.write_lerobot_dataset
    calls = []

    def write_then_fail(arrays, root, *args, **kwargs):
        calls.append(root)
        original(arrays, root, *args, **kwargs)
        if len(calls) == 2:  # the val dataset, after the train one was fully written
            raise RuntimeError("simulated crash")

    monkeypatch.setattr(convert_mod, "write_lerobot_dataset", write_then_fail)
    with pytest.raises(RuntimeError, match="simulated"):
        convert_npz_to_lerobot(datasets_collected["play"]["train_path"], "local/p", tmp_path / "ds", task="t")
    assert list(tmp_path.iterdir()) == []


def _bad_npz(tmp_path: Path, arrays: dict) -> Path:
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    np.savez(tmp_path / "bad-val.npz", **arrays)
    return path


def _with(arrays, **changes):
    out = {k: v.copy() for k, v in arrays.items()}
    for key, value in changes.items():
        if value is None:
            del out[key]
        else:
            out[key] = value
    return out


def _nan_at(arrays, key, row, value):
    arr = arrays[key].copy()
    arr[row, 2] = value
    return arr


BAD_CASES = {
    "missing key": (lambda a: _with(a, actions=None), "missing key"),
    "state shape": (lambda a: _with(a, observations=a["observations"][:, :27]), r"'observations' has shape"),
    "row count": (lambda a: _with(a, actions=a["actions"][:-1]), r"'actions' has shape"),
    "state dtype": (lambda a: _with(a, observations=a["observations"].astype(np.float64)), "dtype float64"),
    "terminal dtype": (
        lambda a: _with(a, terminals=a["terminals"].astype(np.float32)),
        "'terminals' has dtype",
    ),
    "nan": (lambda a: _with(a, observations=_nan_at(a, "observations", 7, np.nan)), "NaN/inf.*row 7"),
    "inf": (lambda a: _with(a, actions=_nan_at(a, "actions", 3, np.inf)), "'actions' has 1 NaN/inf.*row 3"),
    "qpos nan": (lambda a: _with(a, qpos=_nan_at(a, "qpos", 11, -np.inf)), "'qpos'"),
    "unterminated": (lambda a: _with(a, terminals=np.zeros_like(a["terminals"])), "not terminal"),
    "empty": (lambda a: {k: v[:0] for k, v in a.items()}, "empty"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_arrays_are_rejected_before_writing(tmp_path, datasets_good_arrays, case):
    make, message = BAD_CASES[case]
    path = _bad_npz(tmp_path, make(datasets_good_arrays))
    out = tmp_path / "out"
    with pytest.raises(DatasetFormatError, match=message):
        convert_npz_to_lerobot(path, "local/bad", out, task="t")
    assert not out.exists() and not Path(f"{out}-val").exists() and _leftovers(tmp_path) == []


@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_corrupt_npz_is_rejected(tmp_path, datasets_collected, damage):
    good = Path(datasets_collected["play"]["train_path"]).read_bytes()
    data = good[: len(good) // 2] if damage == "truncated" else b"\x00not a zip file" * 100
    (tmp_path / "bad.npz").write_bytes(data)
    (tmp_path / "bad-val.npz").write_bytes(Path(datasets_collected["play"]["val_path"]).read_bytes())
    out = tmp_path / "out"
    with pytest.raises(DatasetFormatError, match="truncated or corrupt"):
        convert_npz_to_lerobot(tmp_path / "bad.npz", "local/bad", out, task="t")
    assert not out.exists() and _leftovers(tmp_path) == []


def test_save_npz_rejects_bad_arrays(tmp_path, datasets_good_arrays):
    with pytest.raises(DatasetFormatError, match="dtype"):
        save_npz(
            tmp_path / "x.npz",
            _with(datasets_good_arrays, actions=datasets_good_arrays["actions"].astype(np.float16)),
            LAYOUT,
        )


def test_missing_val_split_is_explained(tmp_path, datasets_collected):
    path = tmp_path / "only.npz"
    path.write_bytes(Path(datasets_collected["play"]["train_path"]).read_bytes())
    with pytest.raises(DatasetNotFoundError, match="--val=false"):
        convert_npz_to_lerobot(path, "local/x", tmp_path / "out", task="t")
    report = convert_npz_to_lerobot(path, "local/x", tmp_path / "out", task="t", val=False)
    assert len(report["datasets"]) == 1 and not (tmp_path / "out-val").exists()


# ---- finding official files by name --------------------------------------------------------------------


def test_uncached_name_offline_fails_fast_with_instructions(tmp_path, monkeypatch):
    def offline(*args, **kwargs):
        raise urllib.error.URLError("[Errno -2] Name or service not known")

    monkeypatch.setattr(urllib.request, "urlopen", offline)  # what ogbench.download_datasets calls
    with pytest.raises(DatasetNotFoundError) as err:
        resolve_dataset_name("cube-single-play-v0", str(tmp_path))
    message = str(err.value)
    assert "https://rail.eecs.berkeley.edu/datasets/ogbench/cube-single-play-v0.npz" in message
    assert (
        str(tmp_path) in message and "lerobot-near-collect --env=cube-single --dataset_type=play" in message
    )
    assert [p.name for p in tmp_path.iterdir()] == []  # no partial download
    with pytest.raises(DatasetNotFoundError, match="--download=false"):
        resolve_dataset_name("cube-single-noisy-v0", str(tmp_path), download=False)
    for other in ("antmaze-large-navigate-v0", "visual-cube-double-play-v0"):
        with pytest.raises(DatasetFormatError, match="state-based manipulation datasets"):
            resolve_dataset_name(other, str(tmp_path))


def test_cached_name_needs_no_network(tmp_path, datasets_collected, monkeypatch):
    def no_network(*args, **kwargs):
        raise AssertionError("must not touch the network when the files are cached")

    monkeypatch.setattr(urllib.request, "urlopen", no_network)
    for src, dst in (
        ("train_path", "cube-single-noisy-v0.npz"),
        ("val_path", "cube-single-noisy-v0-val.npz"),
    ):
        (tmp_path / dst).write_bytes(Path(datasets_collected["noisy"][src]).read_bytes())
    assert (
        resolve_dataset_name("cube-single-noisy-v0", str(tmp_path)) == tmp_path / "cube-single-noisy-v0.npz"
    )


# ---- command lines ---------------------------------------------------------------------------------------


def test_cli_collect_then_convert(tmp_path, monkeypatch, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    save = tmp_path / "c.npz"
    root = tmp_path / "lr"
    argv = [
        "lerobot-near-collect",
        "--dataset_type=noisy",
        f"--save_path={save}",
        "--num_episodes=2",
        "--num_val_episodes=1",
        "--episode_length=15",
        "--num_workers=0",
        "--convert=true",
        "--repo_id=local/c",
        f"--root={root}",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    collect_mod.main()
    assert len(LeRobotDataset("local/c", root=root)) == 30
    assert len(LeRobotDataset("local/c-val", root=f"{root}-val")) == 15
    # a file name that names no env: the converter cannot know the layout, and says how to give it
    monkeypatch.setattr(sys, "argv", ["lerobot-near-convert", f"--npz_path={save}", f"--root={root}"])
    with pytest.raises(SystemExit) as exit_info:
        convert_mod.main()
    assert exit_info.value.code == 1 and "pass --env=<env id>" in capsys.readouterr().err
    # the same conversion again without --overwrite: a one-line error, exit status 1
    argv = ["lerobot-near-convert", f"--npz_path={save}", "--env=cube-single-v0", f"--root={root}"]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as exit_info:
        convert_mod.main()
    assert exit_info.value.code == 1
    assert "already exists; pass --overwrite=true" in capsys.readouterr().err


# ---- nothing lost, checked before the work ---------------------------------------------------------------


def test_convert_overwrite_never_deletes_a_folder_that_is_not_a_dataset(tmp_path, datasets_collected):
    user = tmp_path / "userdir"
    (user / "sub").mkdir(parents=True)
    (user / "notes.txt").write_text("x")
    with pytest.raises(OutputExistsError, match="not a LeRobotDataset"):
        convert_npz_to_lerobot(
            datasets_collected["play"]["train_path"], "local/p", user, val=False, overwrite=True
        )
    assert (user / "notes.txt").read_text() == "x" and (user / "sub").is_dir()


def _no_episodes_allowed(monkeypatch):
    def fail(*args, **kwargs):
        raise AssertionError("an episode was collected before the inputs were checked")

    monkeypatch.setattr(collect_mod, "collect_episode", fail)


def test_collect_checks_every_output_before_the_first_episode(tmp_path, monkeypatch, capsys):
    root = tmp_path / "lr"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text("{}")
    _no_episodes_allowed(monkeypatch)
    argv = [
        "lerobot-near-collect",
        f"--save_path={tmp_path / 'c.npz'}",
        "--num_episodes=2",
        "--episode_length=15",
        "--num_workers=0",
        "--convert=true",
        f"--root={root}",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as exit_info:
        collect_mod.main()
    assert exit_info.value.code == 1 and "already exists; pass --overwrite=true" in capsys.readouterr().err
    assert not (tmp_path / "c.npz").exists()
    (tmp_path / "taken.npz").mkdir()  # an npz path that is a folder is never replaced
    with pytest.raises(OutputExistsError, match="is not a file"):
        _collect(tmp_path, "play", name="taken", overwrite=True)
    with pytest.raises(ValueError, match="num_val_episodes must be >= 0"):
        CollectConfig(num_val_episodes=-1)


def test_collect_train_only_with_zero_val_episodes(tmp_path, monkeypatch):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "lr"
    argv = [
        "lerobot-near-collect",
        f"--save_path={tmp_path / 'c.npz'}",
        "--num_episodes=2",
        "--num_val_episodes=0",
        "--episode_length=15",
        "--num_workers=0",
        "--convert=true",
        "--repo_id=local/c",
        f"--root={root}",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    collect_mod.main()
    assert len(LeRobotDataset("local/c", root=root)) == 30
    assert not Path(f"{root}-val").exists() and not (tmp_path / "c-val.npz").exists()
