"""The spectral analysis of the emotion features in numpy and ``scipy.fft``, without librosa.

The emotion features (:func:`animepipe.emotion.classify.best_descriptors`,
:func:`animepipe.emotion.features.relative_features`) were defined with librosa 0.11's
``stft`` (Hann window, centred frames, zero padding), ``feature.melspectrogram`` (Slaney mel
scale and area normalisation, float32 filters), ``power_to_db``, ``feature.mfcc`` (DCT-II,
orthonormal) and ``feature.delta`` (Savitzky-Golay, ``mode="nearest"``). This module computes
the same quantities with the same arithmetic: the power spectrogram is bit-identical to
librosa's, the mel filters are identical, the MFCCs and deltas agree to rounding (about 1e-12
relative). Importing librosa costs a process more than a second (scipy.signal, scipy.stats,
numba and its compiled functions) for what is here a few array operations; the synthesis of
one clip pays it no more. ``tests/emotion/test_spectra.py`` checks every function against
librosa and the features of real clips against the librosa implementation.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


def hann(length: int) -> np.ndarray:
    """Periodic Hann window, float64, computed as ``scipy.signal.get_window("hann", length)``."""
    fac = np.linspace(-np.pi, np.pi, length + 1)
    w = np.zeros(length + 1)
    for k in range(2):
        w += 0.5 * np.cos(k * fac)
    return w[:-1]


def power_spectrogram(x: np.ndarray, *, n_fft: int, hop: int) -> np.ndarray:
    """|STFT|^2 of centred, zero-padded Hann frames, as ``np.abs(librosa.stft(...)) ** 2``.

    Parameters
    ----------
    x : ndarray, shape (n_samples,)
        Samples; computed as librosa does on float32 samples (the window product in float64,
        the spectrum rounded to complex64, its magnitude in float32).
    n_fft, hop : int
        Frame length and hop, samples.

    Returns
    -------
    ndarray, shape (1 + n_fft // 2, 1 + n_samples // hop), float64
        Column t is the frame centred on sample ``t * hop`` (Fortran order, as librosa's).
    """
    import scipy.fft as sfft

    xp = np.pad(np.asarray(x, dtype=np.float32), (n_fft // 2, n_fft // 2))
    n = 1 + (xp.shape[0] - n_fft) // hop
    frames = np.lib.stride_tricks.sliding_window_view(xp, n_fft)[::hop][:n]
    out = np.empty((n, 1 + n_fft // 2), dtype=np.float64)
    win = hann(n_fft)
    block = max(1, (1 << 18) // n_fft)  # frames per FFT call: a few MB of work space
    for s in range(0, n, block):
        spec = sfft.rfft(frames[s:s + block] * win, axis=-1).astype(np.complex64)
        out[s:s + block] = np.abs(spec)
    return (out ** 2).T


def _hz_to_mel(f: np.ndarray | float) -> np.ndarray | float:
    """Slaney's mel scale (librosa ``hz_to_mel``, ``htk=False``)."""
    f = np.asanyarray(f, dtype=np.float64)
    f_sp, min_log_hz = 200.0 / 3, 1000.0
    min_log_mel, logstep = min_log_hz / f_sp, np.log(6.4) / 27.0
    mels = f / f_sp
    if f.ndim:
        log_t = f >= min_log_hz
        mels[log_t] = min_log_mel + np.log(f[log_t] / min_log_hz) / logstep
    elif f >= min_log_hz:
        mels = min_log_mel + np.log(f / min_log_hz) / logstep
    return mels


def _mel_to_hz(m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`_hz_to_mel` (librosa ``mel_to_hz``, ``htk=False``)."""
    f_sp, min_log_hz = 200.0 / 3, 1000.0
    min_log_mel, logstep = min_log_hz / f_sp, np.log(6.4) / 27.0
    freqs = f_sp * m
    log_t = m >= min_log_mel
    freqs[log_t] = min_log_hz * np.exp(logstep * (m[log_t] - min_log_mel))
    return freqs


@lru_cache(maxsize=8)
def mel_filters(*, rate: int, n_fft: int, n_mels: int, fmax: float) -> np.ndarray:
    """Slaney-normalised triangular mel filters from 0 Hz, as ``librosa.filters.mel`` (float32).

    Returns
    -------
    ndarray, shape (n_mels, 1 + n_fft // 2), float32, read-only
    """
    weights = np.zeros((n_mels, 1 + n_fft // 2), dtype=np.float32)
    fftfreqs = np.fft.rfftfreq(n=n_fft, d=1.0 / rate)
    mel_f = _mel_to_hz(np.linspace(_hz_to_mel(0.0), _hz_to_mel(float(fmax)), n_mels + 2))
    fdiff = np.diff(mel_f)
    ramps = np.subtract.outer(mel_f, fftfreqs)
    for i in range(n_mels):
        weights[i] = np.maximum(0, np.minimum(-ramps[i] / fdiff[i], ramps[i + 2] / fdiff[i + 1]))
    weights *= (2.0 / (mel_f[2:n_mels + 2] - mel_f[:n_mels]))[:, np.newaxis]
    weights.flags.writeable = False
    return weights


def log_mel(spec: np.ndarray, *, rate: int, n_mels: int, fmax: float) -> np.ndarray:
    """Mel band power in dB (``power_to_db(melspectrogram(S=spec), ref=1, amin=1e-10, top_db=None)``).

    Parameters
    ----------
    spec : ndarray, shape (n_bins, n_frames)
        Power spectrogram (:func:`power_spectrogram`).

    Returns
    -------
    ndarray, shape (n_mels, n_frames), float64
    """
    basis = mel_filters(rate=rate, n_fft=2 * (spec.shape[0] - 1), n_mels=n_mels, fmax=float(fmax))
    mel = basis.astype(np.float64) @ spec
    return 10.0 * np.log10(np.maximum(1e-10, mel))


def mfcc(logmel: np.ndarray, *, n_mfcc: int) -> np.ndarray:
    """The first ``n_mfcc`` orthonormal DCT-II coefficients of each frame (``librosa.feature.mfcc(S=...)``).

    Parameters
    ----------
    logmel : ndarray, shape (n_mels, n_frames)

    Returns
    -------
    ndarray, shape (n_mfcc, n_frames)
    """
    import scipy.fft as sfft

    return sfft.dct(logmel, axis=-2, type=2, norm="ortho")[:n_mfcc]


@lru_cache(maxsize=16)
def _savgol(width: int, order: int) -> np.ndarray:
    """Correlation weights of the ``order``-th derivative of a degree-``order`` least-squares
    polynomial over ``width`` frames: ``scipy.signal.savgol_coeffs(width, order, deriv=order)``
    (convolution order, solved as scipy solves it), reversed."""
    half = width // 2
    pos = np.arange(-half, width - half, dtype=np.float64)[::-1]
    a = pos ** np.arange(order + 1, dtype=np.float64).reshape(-1, 1)
    y = np.zeros(order + 1)
    y[order] = float(np.prod(np.arange(1, order + 1)))
    rcond = np.finfo(np.float64).eps * max(a.shape)
    coeffs = np.linalg.lstsq(a, y, rcond=rcond)[0][::-1].copy()
    coeffs.flags.writeable = False
    return coeffs


def delta(data: np.ndarray, *, width: int, order: int = 1) -> np.ndarray:
    """Savitzky-Golay derivative along the frames, edges repeated (``librosa.feature.delta(...,
    mode="nearest")``, i.e. ``scipy.signal.savgol_filter``).

    The sums run in the order of ``scipy.ndimage.correlate1d`` (the centre tap, then the
    pairs of taps from the outside in, added or subtracted for a symmetric or antisymmetric
    filter), so that the result is librosa's to the last bit where the weights are.

    Parameters
    ----------
    data : ndarray, shape (n_rows, n_frames)
    width : int
        Odd window length in frames, >= 3.
    order : int
        Derivative order (and polynomial degree).

    Returns
    -------
    ndarray, shape like ``data``, float64
    """
    if width < 3 or width % 2 != 1:
        raise ValueError(f"width must be an odd integer >= 3, not {width}")
    w = _savgol(int(width), int(order))
    h = width // 2
    n = data.shape[-1]
    xp = np.pad(np.asarray(data, dtype=np.float64), [(0, 0)] * (data.ndim - 1) + [(h, h)], mode="edge")

    def tap(j: int) -> np.ndarray:  # the input shifted by j frames
        return xp[..., h + j:h + j + n]

    eps = np.finfo(np.float64).eps
    sym = 1 if np.all(np.abs(w[h + 1:] - w[:h][::-1]) <= eps) else (
        -1 if np.all(np.abs(w[h + 1:] + w[:h][::-1]) <= eps) else 0)
    if sym == 0:
        out = tap(h) * w[2 * h]
        for j in range(-h, h):
            out = out + tap(j) * w[h + j]
        return out
    out = tap(0) * w[h]
    for j in range(-h, 0):
        out = out + ((tap(j) + tap(-j)) if sym > 0 else (tap(j) - tap(-j))) * w[h + j]
    return out
