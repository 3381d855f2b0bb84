"""Spike removal and zero-phase low-pass filtering of marker trajectories."""

from __future__ import annotations

import numpy as np


def find_spikes(markers: np.ndarray, *, min_mm: float, n_sigma: float, min_cos: float = 0.5) -> np.ndarray:
    """Frames where a marker jumps away from its trajectory and straight back.

    A spike at frame t: the marker is far from where it is at t-1 and at t+1 (more than
    ``min_mm`` and than ``n_sigma`` robust standard deviations of that marker's frame-to-frame
    steps), and both neighbours lie on the same side (the two steps point back the same way,
    cosine above ``min_cos``). Fast but smooth motion moves a little every frame and never
    jumps back, so it is not taken for spikes. Frames next to a gap are not tested.

    Parameters
    ----------
    markers : ndarray, shape (n_frames, n_markers, 3)
        Positions, mm, NaN in gaps.
    min_mm : float
    n_sigma : float
    min_cos : float

    Returns
    -------
    ndarray of bool, shape (n_frames, n_markers)
    """
    f = markers.shape[0]
    out = np.zeros(markers.shape[:2], dtype=bool)
    if f < 3:
        return out
    back = markers[:-2] - markers[1:-1]  # x(t-1) - x(t), for t = 1 .. f-2
    fwd = markers[2:] - markers[1:-1]  # x(t+1) - x(t)
    nb, nf = norm3(back), norm3(fwd)
    step = norm3(np.diff(markers, axis=0))
    sigma = 1.4826 * nanmedian(step, axis=0)  # robust scale of one step, per marker
    thresh = np.maximum(min_mm, n_sigma * np.nan_to_num(sigma))[None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.einsum("fmd,fmd->fm", back, fwd) / (nb * nf)
        out[1:-1] = (nb > thresh) & (nf > thresh) & (cos > min_cos)
    return out


def norm3(v: np.ndarray) -> np.ndarray:
    """Length of 3-vectors along the last axis (NaN in, NaN out); faster than ``np.linalg.norm``."""
    return np.sqrt(np.einsum("...d,...d->...", v, v))


def nanmedian(a: np.ndarray, axis: int = -1) -> np.ndarray:
    """Median ignoring NaN (NaN where all are NaN); a sort, much faster than ``np.nanmedian``."""
    return _nanmedian_last(np.moveaxis(np.asarray(a, dtype=np.float64), axis, -1))


def _nanmedian_last(a: np.ndarray) -> np.ndarray:
    s = np.sort(a, axis=-1)  # NaN sort last
    n = (~np.isnan(a)).sum(axis=-1)
    lo = np.clip((n - 1) // 2, 0, a.shape[-1] - 1)
    hi = np.clip(n // 2, 0, a.shape[-1] - 1)
    med = 0.5 * (
        np.take_along_axis(s, lo[..., None], -1)[..., 0] + np.take_along_axis(s, hi[..., None], -1)[..., 0]
    )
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
