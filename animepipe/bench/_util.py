"""Helpers shared by benchmarks: timing, peak memory, scratch folders, the shared data."""

from __future__ import annotations

import contextlib
import os
import resource
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path


def peak_rss_mb() -> float:
    """Peak resident set size of this process (and waited-for children) in MiB.

    Linux keeps a process's ``ru_maxrss`` across ``exec`` from the image it was forked from, so
    a benchmark subprocess started by a large parent would report the parent's size; the
    process's own high-water mark (``VmHWM``) is read where /proc has it.
    """
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    try:
        with open("/proc/self/status") as fh:
            own = next(int(line.split()[1]) for line in fh if line.startswith("VmHWM:"))
    except (OSError, StopIteration, ValueError):
        pass
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, kids) / 1024.0


@contextlib.contextmanager
def timer() -> Iterator[dict]:
    """``with timer() as t: ...`` then ``t["seconds"]``."""
    out: dict = {}
    t0 = time.perf_counter()
    try:
        yield out
    finally:
        out["seconds"] = time.perf_counter() - t0


@contextlib.contextmanager
def workdir(path: str | None) -> Iterator[Path]:
    """The given folder (created) or a temporary one removed afterwards."""
    if path:
        p = Path(path)
        p.mkdir(parents=True, exist_ok=True)
        yield p
    else:
        with tempfile.TemporaryDirectory(prefix="animepipe-bench-") as tmp:
            yield Path(tmp)


#: where ``animepipe bench --shared`` looks by default: beside the checkout one works in
SHARED_DEFAULT = "../shared/data"


def shared_data(path: str | os.PathLike | None = SHARED_DEFAULT) -> Path | None:
    """The shared reference data folder (``bench --shared``), or None when absent.

    Parameters
    ----------
    path : str or os.PathLike, optional
        The folder; relative to the working directory. Default ``../shared/data``.
    """
    p = Path(path) if path else None
    return p if p is not None and p.is_dir() else None
