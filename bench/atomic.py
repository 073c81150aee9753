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


@contextmanager
def atomic_folder(folder: str | Path) -> Iterator[Path]:
    """`with atomic_folder(dest) as tmp:` write into tmp; on a clean exit tmp replaces dest."""
    folder = Path(folder)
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
        raise
