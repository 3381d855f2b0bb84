"""Zero-phase Butterworth filtering with scipy's arithmetic, without importing scipy.signal.

``scipy.signal`` takes seconds to import (more than synthesizing a clip), and the synthesis
process only needs ``butter`` coefficients, which depend on settings alone, and
``sosfiltfilt``. :func:`butter_sos` computes the coefficients with scipy once and caches them
(:mod:`animepipe.cache`); :func:`sosfiltfilt` is scipy's ``sosfiltfilt`` (odd padding) with the
same floating-point operations in the same order (its ``_sosfilt`` loop compiled with numba,
no fast-math), so the results are bit-identical to scipy's (tests compare them).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np


@functools.lru_cache(maxsize=1)
def _scipy_version() -> str:
    from importlib.metadata import version

    return version("scipy")


def butter_sos(order: int, wn: float | Sequence[float], *,
               btype: str = "low") -> tuple[np.ndarray, np.ndarray]:
    """scipy's ``butter(order, wn, btype=btype, output="sos")`` and its ``sosfilt_zi``, cached.

    Parameters
    ----------
    order : int
    wn : float or (float, float)
        Critical frequencies as fractions of the Nyquist frequency (``butter(..., fs=fs)`` uses
        ``2 * f / fs``: pass that for the same coefficients).
    btype : str
        ``"low"``, ``"high"``, ``"bandpass"`` or ``"bandstop"``.

    Returns
    -------
    sos : ndarray, shape (n_sections, 6)
    zi : ndarray, shape (n_sections, 2)
        Initial state for a step response at unit input (``sosfilt_zi``).
    """
    from animepipe.cache import cached

    w = [float(v) for v in np.atleast_1d(wn)]

    def compute():
        from scipy.signal import butter, sosfilt_zi

        sos = butter(int(order), w[0] if np.ndim(wn) == 0 else w, btype=btype, output="sos")
        return {"sos": sos.tolist(), "zi": sosfilt_zi(sos).tolist()}

    key = {"order": int(order), "wn": [v.hex() for v in w], "scalar": np.ndim(wn) == 0, "btype": btype,
           "scipy": _scipy_version()}
    v = cached("butter-sos", key, compute)
    return np.asarray(v["sos"], dtype=np.float64), np.asarray(v["zi"], dtype=np.float64)


def default_padlen(sos: np.ndarray) -> int:
    """scipy's ``sosfiltfilt`` default ``padlen``: three times the taps (less the zero ones)."""
    n_sections = sos.shape[0]
    ntaps = 2 * n_sections + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    return 3 * ntaps


def sosfiltfilt(sos: np.ndarray, zi: np.ndarray, x: np.ndarray, *, padlen: int | None = None) -> np.ndarray:
    """scipy's ``sosfiltfilt(sos, x, padlen=padlen)`` (odd padding) with the same arithmetic.

    Parameters
    ----------
    sos : ndarray, shape (n_sections, 6)
    zi : ndarray, shape (n_sections, 2)
        ``sosfilt_zi(sos)``.
    x : ndarray, shape (T,)
        Longer than ``padlen``.
    padlen : int, optional
        Default: scipy's (:func:`default_padlen`).

    Returns
    -------
    ndarray, shape (T,)

    Raises
    ------
    ValueError
        ``x`` not longer than ``padlen`` (as scipy).
    """
    x = np.asarray(x, dtype=np.float64)
    edge = default_padlen(sos) if padlen is None else int(padlen)
    if x.shape[0] <= edge:
        raise ValueError(f"The length of the input vector x must be greater than padlen, which is {edge}.")
    if edge > 0:  # scipy's odd_ext
        left, right = x[:1], x[-1:]
        ext = np.concatenate((2 * left - x[edge:0:-1], x, 2 * right - x[-2:-(edge + 2):-1]))
    else:
        ext = x.copy()
    y = ext.copy()
    _sosfilt(sos, y, zi * ext[0])
    y = y[::-1].copy()
    _sosfilt(sos, y, zi * y[0])
    y = y[::-1]
    return np.ascontiguousarray(y[edge:-edge] if edge > 0 else y)


def _sosfilt_py(sos, x, zi):  # pragma: no cover - compiled below where numba is present
    """scipy's ``_sosfilt`` loop (Cython) on one signal: ``x`` and ``zi`` modified in place."""
    n_sections = sos.shape[0]
    for n in range(x.shape[0]):
        x_cur = 1.0 * x[n]
        for s in range(n_sections):
            x_new = sos[s, 0] * x_cur + zi[s, 0]
            zi[s, 0] = sos[s, 1] * x_cur - sos[s, 4] * x_new + zi[s, 1]
            zi[s, 1] = sos[s, 2] * x_cur - sos[s, 5] * x_new
            x_cur = x_new
        x[n] = x_cur


def _compiled():
    from animepipe.dtw import njit

    return njit(cache=True, nogil=True)(_sosfilt_py)


_sosfilt = _compiled()
