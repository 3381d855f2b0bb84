"""A small on-disk cache of derived values, keyed by the content they are derived from.

What a process would otherwise recompute (or import a heavy library for) at every start, e.g.
the smoother's filter coefficients, is stored as JSON under :func:`cache_dir`, one file per
key: the sha256 of the inputs' JSON. A value is only ever a function of its key, so a stale
entry cannot exist; an unreadable or unwritable cache is skipped (the value is recomputed).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

_MEMORY: dict[str, Any] = {}


def cache_dir() -> Path:
    """``$ANIMEPIPE_CACHE``, else ``$XDG_CACHE_HOME/animepipe``, else ``~/.cache/animepipe``."""
    if os.environ.get("ANIMEPIPE_CACHE"):
        return Path(os.environ["ANIMEPIPE_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base, "animepipe")


def key_of(kind: str, inputs: Any) -> str:
    """The cache key of ``inputs`` (JSON-serialisable) for values of ``kind``."""
    text = json.dumps({"kind": kind, "inputs": inputs}, sort_keys=True, separators=(",", ":"))
    return f"{kind}-{hashlib.sha256(text.encode()).hexdigest()[:32]}"


def cached(kind: str, inputs: Any, compute: Callable[[], Any]) -> Any:
    """``compute()``'s JSON-serialisable value for ``inputs``, from memory, disk or computed.

    Parameters
    ----------
    kind : str
        What is cached (part of the key and of the file name).
    inputs : JSON-serialisable
        Everything the value depends on (with the versions of the code that computes it).
    compute : callable
        Computes the value when it is not cached.
    """
    key = key_of(kind, inputs)
    if key in _MEMORY:
        return _MEMORY[key]
    path = cache_dir() / f"{key}.json"
    try:
        value = json.loads(path.read_text(encoding="utf-8"))["value"]
    except (OSError, ValueError, KeyError, TypeError):
        value = compute()
        try:
            from animepipe.atomic import atomic_path

            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as tmp:
                tmp.write_text(json.dumps({"inputs": inputs, "value": value}), encoding="utf-8")
        except OSError as exc:  # a read-only home: recompute next time
            log.debug("cache %s not written: %s", path, exc)
        value = json.loads(json.dumps(value))  # the same value whether computed or read
    _MEMORY[key] = value
    return value
