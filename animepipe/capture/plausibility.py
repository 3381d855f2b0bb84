"""Plausibility of a capture's marker coordinates: is this a face, in millimetres?

A file can be well formed and still impossible: coordinates in metres labelled millimetres,
a capture scaled by 10^4, one marker kilometres from the others, every marker at the origin,
markers that jump further in one frame than a face can move. :func:`check_plausible` finds
these before cleaning, with thresholds from the ``clean`` settings
(:class:`animepipe.capture.ingest.IngestParams`).
"""

from __future__ import annotations

import os
import warnings

import numpy as np

from animepipe.errors import InputError


def face_geometry(markers: np.ndarray) -> tuple[np.ndarray, float]:
    """Each marker's median distance to the face's centre and the face's size.

    Parameters
    ----------
    markers : ndarray (n_frames, n_markers, 3)
        World coordinates, mm, NaN gaps.

    Returns
    -------
    distance : ndarray (n_markers,)
        Median over frames of each marker's distance to the frame's median marker, mm (NaN
        for a marker never seen).
    size : float
        Median over frames of the markers' bounding-box diagonal, mm.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN frames and markers
        centre = np.nanmedian(markers, axis=1, keepdims=True)
        distance = np.nanmedian(np.linalg.norm(markers - centre, axis=2), axis=0)
        diag = np.linalg.norm(np.nanmax(markers, axis=1) - np.nanmin(markers, axis=1), axis=1)
        size = float(np.nanmedian(diag)) if np.isfinite(diag).any() else float("nan")
    return distance, size


def check_plausible(markers: np.ndarray, names: list[str], *, rate: float, path: str | os.PathLike,
                    min_face_mm: float, max_face_mm: float, max_marker_distance_mm: float,
                    max_speed_mm_s: float, max_jump_share: float) -> None:
    """InputError when the markers cannot be a face recorded in millimetres.

    Parameters
    ----------
    markers : ndarray (n_frames, n_markers, 3)
        World coordinates, mm, NaN gaps.
    names : list of str
        Marker labels (named in the message).
    rate : float
        Frame rate, Hz.
    min_face_mm, max_face_mm : float
        Bounds of the face's size (:func:`face_geometry`), mm.
    max_marker_distance_mm : float
        Farthest a marker may lie from the face's centre, mm.
    max_speed_mm_s : float
        A frame step faster than this (mm/s) is a jump.
    max_jump_share : float
        Largest share of a marker's visible frame steps that may be jumps.
    """
    distance, size = face_geometry(markers)
    far = np.nan_to_num(distance, nan=0.0) > max_marker_distance_mm
    if far.any() and far.sum() < len(names) / 2:
        m = int(np.argmax(np.nan_to_num(distance, nan=0.0)))
        raise InputError(path, f"marker {names[m]} lies {distance[m]:.4g} mm from the face's centre "
                               f"(more than clean.max_marker_distance_mm = {max_marker_distance_mm:g}): "
                               "a wrong marker?")
    if not np.isfinite(size) or size < min_face_mm:
        hint = "every marker at one point" if not size > 1e-6 else "metres labelled as millimetres?"
        raise InputError(path, f"the markers span {size:.3g} mm, less than a face "
                               f"(clean.min_face_mm = {min_face_mm:g}): {hint}")
    if size > max_face_mm:
        raise InputError(path, f"the markers span {size:.4g} mm, more than a face "
                               f"(clean.max_face_mm = {max_face_mm:g}): wrong units or scale?")
    step = np.linalg.norm(np.diff(markers, axis=0), axis=2) * float(rate)  # (n_frames - 1, n_markers)
    seen = np.isfinite(step)
    with np.errstate(invalid="ignore"):
        jumps = (np.where(seen, step, 0.0) > max_speed_mm_s).sum(axis=0) / np.maximum(seen.sum(axis=0), 1)
    worst = int(np.argmax(jumps))
    if jumps[worst] > max_jump_share:
        raise InputError(path, f"marker {names[worst]} jumps faster than {max_speed_mm_s:g} mm/s in "
                               f"{100 * jumps[worst]:.1f}% of its frames (clean.max_jump_share = "
                               f"{max_jump_share:g})")
