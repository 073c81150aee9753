"""glibc malloc settings that keep XLA's host buffers cheap to reuse (Linux, CPU backend).

XLA on CPU allocates each execution's temporary buffers (tens to hundreds of MB for a training
step) with malloc and frees them when the step ends. With glibc's defaults the large blocks are
mmap'd (a thread arena cannot hold a block above 64 MB) and unmapped on free, so every step faults
its buffers in again, 4 KB at a time: a small model's training step can spend as long in the
kernel, zeroing fresh pages, as in the model (benchmarks/host_allocator.py measures it). Two
remedies, both applied on `import bench`:

- processes started from this one (the pipeline's pool workers, subprocesses) inherit
  GLIBC_TUNABLES=glibc.malloc.hugetlb=1: glibc asks for transparent huge pages, so a fault maps
  2 MB. glibc reads its tunables only when a process starts, so this cannot help the process
  that sets it;
- a process started without that tunable (the `bench` command itself, pytest, a user's script)
  gets three mallopt settings instead: one arena (M_ARENA_MAX 1, so XLA's threads allocate from
  the main heap), no mmap'd chunks (M_MMAP_MAX 0) and no trimming (M_TRIM_THRESHOLD at its
  maximum). Freed buffers then stay in the heap and are reused; the process keeps its peak heap
  until it exits.

Neither changes a result, only where memory comes from. The mallopt settings must be made before
XLA's threads first allocate, hence on import. `BENCH_HOST_ALLOCATOR=system` leaves glibc's
defaults everywhere; on another C library (macOS, musl) nothing is changed.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

ENV = "BENCH_HOST_ALLOCATOR"
# mallopt parameter numbers, from glibc's malloc.h
M_TRIM_THRESHOLD, M_MMAP_MAX, M_ARENA_MAX = -1, -4, -8
SETTINGS = ((M_ARENA_MAX, 1), (M_MMAP_MAX, 0), (M_TRIM_THRESHOLD, 2**31 - 1))

TUNABLE = "glibc.malloc.hugetlb"
# whether this process was started with the huge-page tunable (glibc read it then, or never will)
STARTED_WITH_HUGE_PAGES = TUNABLE in os.environ.get("GLIBC_TUNABLES", "")

_applied: str | None = None


def tunables_with_huge_pages(tunables: str, huge_pages: bool = True) -> str:
    """A GLIBC_TUNABLES value: the other tunables of `tunables` kept, the huge-page one set or removed."""
    kept = [t for t in tunables.split(":") if t and not t.startswith(TUNABLE)]
    return ":".join(kept + ([f"{TUNABLE}=1"] if huge_pages else []))


def configure_host_allocator() -> str:
    """Configure this process and its future children once; returns what this process runs on:
    "huge pages" (started with the tunable), "reuse" (the mallopt settings), or "system"."""
    global _applied
    if _applied is not None:
        return _applied
    choice = os.environ.get(ENV, "reuse").strip().lower()
    if choice not in ("reuse", "system"):
        raise ValueError(f"{ENV}={choice!r}: use 'reuse' (the default) or 'system' (glibc's own settings)")
    _applied = "system"
    if choice == "system" or not sys.platform.startswith("linux"):
        return _applied
    if STARTED_WITH_HUGE_PAGES:
        _applied = "huge pages"
        return _applied
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return _applied
    os.environ["GLIBC_TUNABLES"] = tunables_with_huge_pages(os.environ.get("GLIBC_TUNABLES", ""))
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    # mallopt returns 1 on success; a C library that refuses one setting keeps its defaults for it
    if all(mallopt(param, value) == 1 for param, value in SETTINGS):
        _applied = "reuse"
    return _applied
