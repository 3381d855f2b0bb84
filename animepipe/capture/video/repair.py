"""Frames of a video take where no face was found: bridged for the motion database.

A C3D capture from video marks a frame with no face as a gap of every marker. The cleaning
stage fills gaps by regression from the markers still visible; in a frame with none visible
(a profile turn, a cut) there is nothing to regress from, and its low-rank fill of a long
whole-frame gap can leave the face far from any real pose (LRS2 00009: a 0.48 s gap filled
95 mm RMS away from the take's median, which then dominated every fold's lip PCA). Such frames
carry no measurement, so the database gets the plainest motion consistent with the tracked
frames around them: a straight line in head coordinates between the last tracked frame before
and the first after (the nearest tracked frame held at the take's ends). The cleaning stage's
low-pass spreads a bad fill a little into tracked frames, so a margin of frames each side is
bridged too. Evaluation never uses these frames as ground truth.
"""

from __future__ import annotations

import numpy as np

from animepipe.track import Track, interp_gaps


def untracked_mask(raw_markers: np.ndarray, n_frames: int) -> np.ndarray:
    """Frames (n_frames,) bool where the raw capture has no marker at all (no face found).

    Frames past the raw capture's end count as tracked (the video shows its last frame).
    """
    raw = np.asarray(raw_markers, dtype=np.float64)
    out = np.zeros(int(n_frames), dtype=bool)
    n = min(len(raw), int(n_frames))
    out[:n] = ~np.isfinite(raw[:n]).any(axis=(1, 2))
    return out


def bridge_untracked(track: Track, untracked: np.ndarray, *, margin_frames: int = 0) -> Track:
    """A cleaned track with its untracked frames replaced by linear interpolation.

    Parameters
    ----------
    track : Track
        Cleaned take (markers in head coordinates, mm, no NaN), shape (n_frames, n_markers, 3).
    untracked : ndarray of bool, shape (n_frames,)
        Frames without a face (:func:`untracked_mask`).
    margin_frames : int
        Tracked frames next to each untracked run that are bridged as well.

    Returns
    -------
    Track
        The same track where nothing is untracked; otherwise a copy whose bridged frames lie on
        the line between the nearest kept frames, and whose head transforms there are
        interpolated the same way (rotations by slerp): the cleaning stage's pose of a frame with
        no head marker is no measurement either. ``meta["bridged_frames"]`` counts them.

    Raises
    ------
    ValueError
        When no frame of the take is tracked.
    """
    bad = np.asarray(untracked, dtype=bool).copy()
    if bad.shape != (track.n_frames,):
        raise ValueError(f"untracked must be ({track.n_frames},), got {bad.shape}")
    if not bad.any():
        return track
    if bad.all():
        raise ValueError("no tracked frame to bridge from")
    if margin_frames > 0:
        # dilate: a frame within margin_frames of an untracked one is bridged too
        idx = np.flatnonzero(bad)
        lo = np.maximum(idx - margin_frames, 0)
        hi = np.minimum(idx + margin_frames + 1, len(bad))
        cover = np.zeros(len(bad) + 1, dtype=np.int64)
        np.add.at(cover, lo, 1)
        np.add.at(cover, hi, -1)
        widened = np.cumsum(cover[:-1]) > 0
        if not widened.all():
            bad = widened
    meta = {**track.meta, "bridged_frames": int(bad.sum())}
    head = None if track.head is None else _bridge_poses(track.head, bad)
    return track.with_markers(interp_gaps(track.markers, bad), head=head, meta=meta)


def _bridge_poses(head: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """Head transforms (n_frames, 4, 4) with the ``bad`` frames slerped / lerped from the kept ones."""
    from scipy.spatial.transform import Rotation, Slerp

    keep = np.flatnonzero(~bad)
    out = head.copy()
    t = np.flatnonzero(bad)
    if len(keep) == 1:
        out[t] = head[keep[0]]
        return out
    tc = np.clip(t, keep[0], keep[-1])  # hold the nearest kept pose beyond the ends
    out[t, :3, :3] = Slerp(keep, Rotation.from_matrix(head[keep, :3, :3]))(tc).as_matrix()
    for j in range(3):
        out[t, j, 3] = np.interp(t, keep, head[keep, j, 3])
    return out


def bridge_capture_gaps(track: Track, raw_markers: np.ndarray, *, margin_s: float | None) -> Track:
    """The motion database's version of a cleaned video take: frames with no face bridged.

    The one step ``animepipe bench video`` and the workflow's ``normalise-articulation`` share:
    :func:`untracked_mask` of the raw capture, then :func:`bridge_untracked` with a margin of
    ``round(margin_s * track.rate)`` frames.

    Parameters
    ----------
    track : Track
        Cleaned take (markers in head coordinates, mm, no NaN), shape (n_frames, n_markers, 3).
    raw_markers : ndarray, shape (n_raw_frames, n_raw_markers, 3)
        The capture's markers before cleaning (the C3D's, NaN where missing), same frame rate.
    margin_s : float or None
        Config ``video.bridge_margin_s``; None: no bridging (the cleaning stage's fill is kept).

    Returns
    -------
    Track
        ``track`` itself when ``margin_s`` is None, no frame is untracked, or the track is
        bridged already (``meta["bridge_margin_s"]`` set); else the bridged copy, with
        ``meta["bridge_margin_s"] = margin_s`` and ``meta["bridged_frames"]``.

    Raises
    ------
    ValueError
        When no frame of the take is tracked.
    """
    if margin_s is None or "bridge_margin_s" in track.meta:
        return track
    bad = untracked_mask(raw_markers, track.n_frames)
    if not bad.any():
        return track
    out = bridge_untracked(track, bad, margin_frames=int(round(float(margin_s) * track.rate)))
    out.meta["bridge_margin_s"] = float(margin_s)
    return out
