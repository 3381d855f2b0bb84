"""Marker trajectories as CSV."""

from __future__ import annotations

import os

import numpy as np

from animepipe.atomic import atomic_path


def write_markers_csv(path: str | os.PathLike, track, *, world: bool = True) -> None:
    """Marker trajectories as CSV: ``frame, time_s`` then ``{label}_x/_y/_z`` (mm; empty = gap)."""
    m = track.world() if world else track.markers
    header = ["frame", "time_s"] + [f"{n}_{a}" for n in track.names for a in "xyz"]
    flat = m.reshape(len(m), -1)
    lines = [",".join(header)]
    for i, row in enumerate(flat):
        vals = ["" if not np.isfinite(v) else f"{v:.4f}" for v in row]
        lines.append(",".join([str(i), f"{i / track.rate:.6f}", *vals]))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
