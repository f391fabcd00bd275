"""Write to temporary siblings, commit them together: a failed, interrupted or concurrent run never leaves
half-written output, a set of outputs (a train/val pair) is replaced as a whole, and only what this
project wrote is ever replaced.

The commit of several outputs cannot be one rename, so it is journalled: ``.<first>.commit-<tag>.json``
lists every (temporary, destination, old copy) and whether the moves are done. The next run on the same
destinations (under the same lock) rolls an unfinished commit back to the old set, or finishes removing the
old copies of a finished one, and deletes every temporary an interrupted run left behind.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

# Test hook: called with a label at each step of a commit ("moved-0", ...), so a test can kill the process
# exactly there (os._exit) instead of racing a kill -9.
_commit_fault_hook: Callable[[str], None] | None = None


class OutputExistsError(FileExistsError):
    """The destination exists and ``overwrite`` was not requested, or it is not ours to replace."""


class OutputLockedError(FileExistsError):
    """Another run is writing the same destination."""


def is_lerobot_dataset(path: Path) -> bool:
    """A folder LeRobot (and so this project's converter) wrote: it has ``meta/info.json``."""
    return (path / "meta" / "info.json").is_file()


def is_regular_file(path: Path) -> bool:
    return path.is_file() and not path.is_symlink()


def check_free(
    dest: Path, overwrite: bool, replaceable: Callable[[Path], bool] | None = None, what: str = "output"
) -> None:
    """Fail, naming the fix, unless ``dest`` is absent or (with ``overwrite``) something we may replace."""
    if not (dest.exists() or dest.is_symlink()):
        return
    if not overwrite:
        raise OutputExistsError(
            f"{dest} already exists; pass --overwrite=true to replace it (nothing was written)."
        )
    if replaceable is not None and not replaceable(dest):
        raise OutputExistsError(
            f"{dest} exists and is not {what}, so --overwrite=true will not replace it (it only replaces "
            "what this tool wrote): choose another path, or move that one away yourself (nothing was "
            "written)."
        )


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _exists(path: Path) -> bool:
    return path.exists() or path.is_symlink()


@contextlib.contextmanager
def _locked(dest: Path) -> Iterator[None]:
    """An exclusive, non-blocking lock on ``dest``: a hidden sibling file, flock'ed (the kernel frees it when
    the process dies, however it dies) and removed on release."""
    lock_path = dest.parent / f".{dest.name}.lock"
    busy = OutputLockedError(
        f"another run is writing {dest} right now (lock {lock_path}); wait for it to finish or choose "
        "another output path (nothing was written)."
    )
    with open(lock_path, "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise busy from None
        try:
            # the holder before us may have removed the file after we opened it: then ours is no lock
            if not lock_path.exists() or os.stat(lock_path).st_ino != os.fstat(f.fileno()).st_ino:
                raise busy
            yield
        finally:
            with contextlib.suppress(FileNotFoundError):
                if os.stat(lock_path).st_ino == os.fstat(f.fileno()).st_ino:
                    lock_path.unlink()
            fcntl.flock(f, fcntl.LOCK_UN)


def _journal_glob(dests: Sequence[Path]) -> list[Path]:
    return sorted(dests[0].parent.glob(f".{dests[0].name}.commit-*.json"))


def recover(dests: Sequence[Path]) -> None:
    """Undo or finish what an interrupted run left at ``dests`` (call under their lock)."""
    for journal in _journal_glob(dests):
        try:
            record = json.loads(journal.read_text())
        except (OSError, ValueError):
            journal.unlink(missing_ok=True)  # a journal write was cut short: no move had started
            continue
        entries = [{k: Path(v) if k != "had_old" else v for k, v in e.items()} for e in record["entries"]]
        if record["state"] == "moving":  # roll back to the old set
            for e in reversed(entries):
                if not _exists(e["tmp"]) and _exists(e["dest"]):
                    _remove(e["dest"])  # the new output had been moved in
                if e["had_old"] and _exists(e["old"]) and not _exists(e["dest"]):
                    os.replace(e["old"], e["dest"])
        for e in entries:  # "moved": the new set is in place, only the old copies remain
            for leftover in (e["tmp"], e["old"]):
                if _exists(leftover):
                    _remove(leftover)
        journal.unlink()
    for dest in dests:  # temporaries of runs killed before their commit
        for stale in [*dest.parent.glob(f".{dest.name}.tmp-*"), *dest.parent.glob(f".{dest.name}.old-*")]:
            _remove(stale)


def _write_journal(path: Path, state: str, entries: list[dict]) -> None:
    record = {
        "state": state,
        "entries": [{k: str(v) if isinstance(v, Path) else v for k, v in e.items()} for e in entries],
    }
    write_text_atomic(path, json.dumps(record))


def _commit(tmps: Sequence[Path], dests: Sequence[Path], tag: str) -> None:
    entries = [
        {"tmp": tmp, "dest": dest, "old": dest.parent / f".{dest.name}.old-{tag}", "had_old": _exists(dest)}
        for tmp, dest in zip(tmps, dests, strict=True)
    ]
    journal = dests[0].parent / f".{dests[0].name}.commit-{tag}.json"
    _write_journal(journal, "moving", entries)
    for i, e in enumerate(entries):
        if e["had_old"]:
            os.replace(e["dest"], e["old"])
            _fault(f"old-moved-{i}")
        os.replace(e["tmp"], e["dest"])
        _fault(f"moved-{i}")
    _write_journal(journal, "moved", entries)
    _fault("journal-moved")
    for e in entries:
        if _exists(e["old"]):
            _remove(e["old"])
    journal.unlink()


def _fault(label: str) -> None:
    if _commit_fault_hook is not None:
        _commit_fault_hook(label)


@contextlib.contextmanager
def atomic_outputs(
    dests: Sequence[str | Path],
    overwrite: bool = False,
    replaceable: Callable[[Path], bool] | None = None,
    what: str = "output",
) -> Iterator[list[Path]]:
    """Yield one not-yet-existing temporary path per destination (file or folder); on success commit them
    all, on any exception delete them. While inside, the destinations are locked against other runs.

    ``replaceable(dest)`` says whether an existing destination is ours to replace with ``overwrite`` (e.g.
    ``is_lerobot_dataset``); ``what`` names it in the error. Temporaries sit next to their destination so
    every move is a same-filesystem rename.
    """
    dests = [Path(d).expanduser().absolute() for d in dests]
    for dest in dests:
        dest.parent.mkdir(parents=True, exist_ok=True)
    with _locked(dests[0]):
        recover(dests)
        for dest in dests:
            check_free(dest, overwrite, replaceable, what)
        tag = uuid.uuid4().hex[:8]
        tmps = [dest.parent / f".{dest.name}.tmp-{tag}" for dest in dests]
        try:
            yield tmps
            for tmp in tmps:
                if not tmp.exists():
                    raise RuntimeError(f"internal error: {tmp} was never written")
            for dest in dests:
                check_free(dest, overwrite, replaceable, what)
            _commit(tmps, dests, tag)
        finally:
            for tmp in tmps:
                if _exists(tmp):
                    _remove(tmp)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Replace one small file (a JSON report) in a single rename, so readers never see half of it."""
    write_bytes_atomic(path, text.encode())


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """``write_text_atomic`` for bytes (a checkpoint's weights rewritten in place)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{uuid.uuid4().hex[:8]}"
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
