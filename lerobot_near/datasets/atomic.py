"""Write to a temporary sibling, rename on success: a failed or interrupted run never leaves a
half-written dataset at the destination, and an existing one is replaced only when asked."""

from __future__ import annotations

import contextlib
import os
import shutil
import uuid
from collections.abc import Iterator, Sequence
from pathlib import Path


class OutputExistsError(FileExistsError):
    """The destination exists and ``overwrite`` was not requested."""


def check_free(dest: Path, overwrite: bool) -> None:
    if dest.exists() and not overwrite:
        raise OutputExistsError(
            f"{dest} already exists; pass --overwrite=true to replace it (nothing was written)."
        )


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink()


@contextlib.contextmanager
def atomic_outputs(dests: Sequence[str | Path], overwrite: bool = False) -> Iterator[list[Path]]:
    """Yield one not-yet-existing temporary path per destination (file or folder); on success move them
    all into place, on any exception delete them. Temporaries sit next to their destination so the
    final ``os.replace`` is a same-filesystem rename."""
    dests = [Path(d).expanduser().absolute() for d in dests]
    for dest in dests:
        check_free(dest, overwrite)
    tag = uuid.uuid4().hex[:8]
    tmps = [dest.parent / f".{dest.name}.tmp-{tag}" for dest in dests]
    try:
        for dest in dests:
            dest.parent.mkdir(parents=True, exist_ok=True)
        yield tmps
        for tmp in tmps:
            if not tmp.exists():
                raise RuntimeError(f"internal error: {tmp} was never written")
        for tmp, dest in zip(tmps, dests, strict=True):
            check_free(dest, overwrite)  # something may have appeared while we worked
            old = dest.parent / f".{dest.name}.old-{tag}"
            if dest.exists() or dest.is_symlink():
                os.replace(dest, old)
            os.replace(tmp, dest)
            if old.exists() or old.is_symlink():
                _remove(old)
    finally:
        for tmp in tmps:
            if tmp.exists():
                _remove(tmp)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Replace one small file (a JSON report) in a single rename, so readers never see half of it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{uuid.uuid4().hex[:8]}"
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
