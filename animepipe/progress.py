"""Progress of long loops: a tqdm bar on a terminal, a few log lines in a rule's log.

Snakemake sends a rule's stderr to its log file, where a tqdm bar would be a few hundred
carriage-return updates on one line. So every long loop of the package goes through
:func:`progress`: when the CLI runs on a terminal (:func:`use_bars`) it draws a bar; otherwise it
logs one INFO line at the start, then whenever another ``step`` share of the work is done (but
at most one a second) or ``interval_s`` has passed, and one at the end, each with the count,
the elapsed time and an estimate of the time left::

    12:01:07 INFO animepipe.progress: graph: 28/140 utterances (20%), 3.1 s, ~12 s left

Library callers see the lines only when they configure logging (the CLI does).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

log = logging.getLogger(__name__)
T = TypeVar("T")

_BARS = False


def use_bars(enabled: bool) -> None:
    """Draw tqdm bars (``True``: stderr is a terminal) instead of log lines."""
    global _BARS
    _BARS = bool(enabled)


def bars_enabled() -> bool:
    """Whether :func:`progress` draws bars (see :func:`use_bars`)."""
    return _BARS


def progress(items: Iterable[T], *, desc: str, total: int | None = None, unit: str = "item",
             step: float = 0.1, interval_s: float = 30.0, min_interval_s: float = 1.0,
             clock=time.monotonic) -> Iterator[T]:
    """Iterate over ``items``, reporting progress.

    Parameters
    ----------
    items : iterable
        The work; ``len(items)`` is used when ``total`` is not given and it has one.
    desc : str
        What is being done (the line's prefix), e.g. ``"graph"``.
    total : int, optional
        Number of items; without it the lines give counts only.
    unit : str
        Plural noun for the items (``"utterances"``, ``"frames"``).
    step : float
        Log a line each time this share of ``total`` more is done (0.1: every 10%).
    interval_s : float
        ... or when this many seconds have passed since the last line, s.
    min_interval_s : float
        Never two lines closer than this, s (a fast loop logs its start and its end only).
    clock : callable
        Time source in seconds (tests pass a fake one).

    Yields
    ------
    The items of ``items``, unchanged.
    """
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    if _BARS:
        from tqdm import tqdm

        yield from tqdm(items, desc=desc, total=total, unit=unit.rstrip("s") or unit, leave=False)
        return
    t0 = last_t = clock()
    next_share = step
    done = 0
    log.info("%s: %s", desc, f"0/{total} {unit}" if total is not None else f"started ({unit})")
    for item in items:
        yield item
        done += 1
        now = clock()
        share = done / total if total else None
        if done == total:
            continue  # the final line follows the loop
        since = now - last_t
        if (share is not None and share >= next_share and since >= min_interval_s) or since >= interval_s:
            log.info("%s", _line(desc, done, total, unit, now - t0))
            last_t = now
            if share is not None:
                while next_share <= share:
                    next_share += step
    log.info("%s", _line(desc, done, total, unit, clock() - t0, finished=True))


def _line(desc: str, done: int, total: int | None, unit: str, elapsed: float, *,
          finished: bool = False) -> str:
    if total is None:
        head = f"{desc}: {done} {unit}"
    else:
        head = f"{desc}: {done}/{total} {unit} ({100.0 * done / total:.0f}%)" if total else \
            f"{desc}: 0/0 {unit}"
    if finished:
        return f"{head}, done in {elapsed:.1f} s"
    if total and done:
        return f"{head}, {elapsed:.1f} s, ~{elapsed * (total - done) / done:.0f} s left"
    return f"{head}, {elapsed:.1f} s"
