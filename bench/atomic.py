"""Atomic folder writes: build the content in a temporary sibling, fsync, then swap it into place.

A crash or kill at any point leaves either the old folder or the new one, never a mixture; the
temporary sibling (a dot-name) is removed on error.
"""

from __future__ import annotations

import os
import shutil
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


def fsync_tree(folder: Path) -> None:
    for p in Path(folder).iterdir():
        if p.is_file():
            with open(p, "rb") as f:
                os.fsync(f.fileno())


def first_missing(path: str | Path) -> Path | None:
    """The topmost folder of `path` that does not exist yet (None if `path` exists): what a
    `mkdir(parents=True)` of it creates, so that an error can take it back."""
    path = Path(path).absolute()
    if path.exists():
        return None
    while not path.parent.exists():
        path = path.parent
    return path


def remove_empty_parents(folder: str | Path, top: Path | None) -> None:
    """Remove `folder` and its parents up to `top` (from `first_missing`) while they are empty
    (a folder someone else wrote into meanwhile stays)."""
    if top is None:
        return
    folder = Path(folder).absolute()
    for d in (folder, *folder.parents):
        if not d.is_relative_to(top):
            break
        try:
            d.rmdir()
        except OSError:
            break


@contextmanager
def atomic_folder(folder: str | Path) -> Iterator[Path]:
    """`with atomic_folder(dest) as tmp:` write into tmp; on a clean exit tmp replaces dest. On an
    error the temporary sibling goes, and so do the (empty) parent folders this call created."""
    folder = Path(folder)
    created = first_missing(folder.parent)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = folder.parent / f".{folder.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        yield tmp
        fsync_tree(tmp)
        if folder.exists():
            trash = folder.parent / f".{folder.name}.old-{uuid.uuid4().hex[:8]}"
            os.rename(folder, trash)
            os.rename(tmp, folder)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.rename(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        remove_empty_parents(folder.parent, created)
        raise


@contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """`with atomic_file(dest) as tmp:` write the file tmp (a dot-name beside dest, with dest's
    suffix, so tools that pick a format by extension still do); on a clean exit it replaces dest.
    On an error tmp goes, and so do the (empty) parent folders this call created."""
    path = Path(path)
    created = first_missing(path.parent)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.stem}.tmp-{uuid.uuid4().hex[:8]}{path.suffix}"
    try:
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        remove_empty_parents(path.parent, created)
        raise
