"""Atomic output sets: an interruption at any point of a commit leaves the old set or the new set, the next
run cleans up after a killed one, concurrent writers are refused, and --overwrite replaces only our output."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from lerobot_near.core import atomic
from lerobot_near.core.atomic import (
    OutputExistsError,
    OutputLockedError,
    atomic_outputs,
    is_lerobot_dataset,
)


def _write_dataset(folder: Path, label: str) -> None:
    (folder / "meta").mkdir(parents=True)
    (folder / "meta" / "info.json").write_text(label)


def _label(folder: Path) -> str | None:
    info = folder / "meta" / "info.json"
    return info.read_text() if info.exists() else None


def _pair(tmp_path: Path) -> list[Path]:
    return [tmp_path / "ds", tmp_path / "ds-val"]


def _hidden(tmp_path: Path) -> list[str]:
    return sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("."))


def _write_pair_in_subprocess(tmp_path: Path, label: str, kill_at: str | None) -> int:
    """Replace the pair with a new one in a fresh process that dies (os._exit, like kill -9: no cleanup runs)
    when the commit reaches ``kill_at``."""
    code = textwrap.dedent(f"""
        import os
        from pathlib import Path
        from lerobot_near.core import atomic
        atomic._commit_fault_hook = lambda label: os._exit(9) if label == {kill_at!r} else None
        dests = [Path({str(tmp_path / "ds")!r}), Path({str(tmp_path / "ds-val")!r})]
        with atomic.atomic_outputs(dests, True, atomic.is_lerobot_dataset) as tmps:
            for tmp in tmps:
                (tmp / "meta").mkdir(parents=True)
                (tmp / "meta" / "info.json").write_text({label!r})
    """)
    return subprocess.run([sys.executable, "-c", code]).returncode


@pytest.mark.slow
@pytest.mark.parametrize("kill_at", ["old-moved-0", "moved-0", "old-moved-1", "moved-1", "journal-moved"])
def test_kill_during_commit_leaves_old_or_new_pair_and_next_run_cleans_up(tmp_path, kill_at):
    for dest in _pair(tmp_path):
        _write_dataset(dest, "old")
    assert _write_pair_in_subprocess(tmp_path, "new", kill_at) == 9
    # a killed commit is resolved by the next run on the same destinations: the old pair, whole ...
    with atomic_outputs(_pair(tmp_path), overwrite=True, replaceable=is_lerobot_dataset) as tmps:
        state = [_label(d) for d in _pair(tmp_path)]
        for tmp in tmps:
            _write_dataset(tmp, "third")
    expected = ["new", "new"] if kill_at == "journal-moved" else ["old", "old"]
    assert state == expected, f"killed at {kill_at}: the pair read {state}"
    assert [_label(d) for d in _pair(tmp_path)] == ["third", "third"]
    assert _hidden(tmp_path) == []  # no .tmp-, .old-, journal or lock left


@pytest.mark.slow
def test_a_write_killed_before_its_commit_leaves_the_old_pair_and_its_temporaries_are_removed(tmp_path):
    for dest in _pair(tmp_path):
        _write_dataset(dest, "old")
    code = textwrap.dedent(f"""
        import os
        from pathlib import Path
        from lerobot_near.core import atomic
        dests = [Path({str(tmp_path / "ds")!r}), Path({str(tmp_path / "ds-val")!r})]
        with atomic.atomic_outputs(dests, True) as tmps:
            tmps[0].mkdir(); (tmps[0] / "half").write_text("x")
            os._exit(9)
    """)
    assert subprocess.run([sys.executable, "-c", code]).returncode == 9
    assert [_label(d) for d in _pair(tmp_path)] == ["old", "old"]
    assert any(".tmp-" in name for name in _hidden(tmp_path))
    with atomic_outputs(_pair(tmp_path), overwrite=True) as tmps:
        for tmp in tmps:
            _write_dataset(tmp, "new")
    assert [_label(d) for d in _pair(tmp_path)] == ["new", "new"] and _hidden(tmp_path) == []


def test_a_second_writer_on_the_same_destination_is_refused(tmp_path):
    with atomic_outputs(_pair(tmp_path)) as tmps:
        with pytest.raises(OutputLockedError, match="another run is writing"):
            with atomic_outputs(_pair(tmp_path), overwrite=True):
                pass
        for tmp in tmps:
            _write_dataset(tmp, "first")
    assert [_label(d) for d in _pair(tmp_path)] == ["first", "first"]


def test_overwrite_replaces_only_what_it_may(tmp_path):
    user = tmp_path / "ds"
    (user / "sub").mkdir(parents=True)
    (user / "notes.txt").write_text("mine")
    with pytest.raises(OutputExistsError, match="not a LeRobotDataset"):
        with atomic_outputs([user], overwrite=True, replaceable=is_lerobot_dataset, what="a LeRobotDataset"):
            pytest.fail("the body must not run")
    assert (user / "notes.txt").read_text() == "mine" and (user / "sub").is_dir()
    assert _hidden(tmp_path) == []


def test_a_failure_inside_removes_the_temporaries(tmp_path):
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_outputs(_pair(tmp_path)) as tmps:
            tmps[0].mkdir()
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    assert atomic._commit_fault_hook is None
