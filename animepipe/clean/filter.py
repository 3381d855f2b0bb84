"""Spike removal and zero-phase low-pass filtering of marker trajectories."""

from __future__ import annotations

import numpy as np


def find_spikes(markers: np.ndarray, *, min_mm: float, n_sigma: float, half_window: int = 2) -> np.ndarray:
    """Frames where a marker jumps away from its own trajectory and back.

    A sample is a spike when it lies far from the median of its temporal neighbourhood: more
    than ``min_mm`` and more than ``n_sigma`` robust standard deviations of that marker's
    distances to its running median. Gaps (NaN) are ignored.

    Parameters
    ----------
    markers : ndarray, shape (n_frames, n_markers, 3)
        Positions, mm, NaN in gaps.
    min_mm : float
        Smallest distance from the running median that can count as a spike, mm.
    n_sigma : float
    half_window : int
        The running median spans ``2 * half_window + 1`` frames.

    Returns
    -------
    ndarray of bool, shape (n_frames, n_markers)
    """
    f = markers.shape[0]
    w = 2 * half_window + 1
    if f < w:
        return np.zeros(markers.shape[:2], dtype=bool)
    pad = np.pad(markers, ((half_window, half_window), (0, 0), (0, 0)), mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(pad, w, axis=0)  # (F, M, 3, w)
    med = _nanmedian_last(win)
    dist = np.linalg.norm(markers - med, axis=-1)  # (F, M)
    mad = np.nanmedian(dist, axis=0)
    thresh = np.maximum(min_mm, n_sigma * 1.4826 * mad)
    with np.errstate(invalid="ignore"):
        return dist > thresh[None, :]


def nanmedian(a: np.ndarray, axis: int = -1) -> np.ndarray:
    """Median ignoring NaN (NaN where all are NaN); a sort, much faster than ``np.nanmedian``."""
    return _nanmedian_last(np.moveaxis(np.asarray(a, dtype=np.float64), axis, -1))


def _nanmedian_last(a: np.ndarray) -> np.ndarray:
    s = np.sort(a, axis=-1)  # NaN sort last
    n = (~np.isnan(a)).sum(axis=-1)
    lo = np.clip((n - 1) // 2, 0, a.shape[-1] - 1)
    hi = np.clip(n // 2, 0, a.shape[-1] - 1)
    med = 0.5 * (np.take_along_axis(s, lo[..., None], -1)[..., 0] + np.take_along_axis(s, hi[..., None], -1)[..., 0])
    med[n == 0] = np.nan
    return med


def lowpass(x: np.ndarray, *, rate: float, cutoff_hz: float, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass along axis 0 (forward-backward, so no lag).

    Parameters
    ----------
    x : ndarray, shape (n_frames, ...)
        Gap-free signal.
    rate : float
        Sampling rate, Hz.
    cutoff_hz : float
        -3 dB point of one pass (the forward-backward pair is -6 dB there).
    order : int

    Returns
    -------
    ndarray, same shape as ``x``
    """
    from scipy.signal import butter, sosfiltfilt

    if cutoff_hz <= 0 or cutoff_hz >= rate / 2 or x.shape[0] < 4:
        return x.copy()
    sos = butter(order, cutoff_hz, btype="low", fs=rate, output="sos")
    padlen = min(3 * (2 * len(sos) + 1), x.shape[0] - 1)
    return sosfiltfilt(sos, x, axis=0, padlen=padlen)
