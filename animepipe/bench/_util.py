"""Helpers shared by benchmarks: timing, peak memory, scratch folders."""

from __future__ import annotations

import contextlib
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


def shared_data() -> Path | None:
    """``../shared/data`` beside the project root, or None when absent."""
    root = Path(__file__).resolve().parents[2]
    p = root.parent / "shared" / "data"
    return p if p.is_dir() else None
