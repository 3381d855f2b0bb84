"""Perturbed copies of training clips: other voices and other microphones, for the real-speech model.

A corpus of a dozen actors in one studio teaches a classifier the studio and the actors. Each
copy of a clip here is the same utterance as another speaker and another recording chain might
give it:

- speed perturbation by ``speed`` (resampling, as Kaldi's 0.9 / 1.1 copies; the two alternate
  clip by clip): pitch, formants and tempo move together, like a shorter or longer vocal tract
  speaking faster or slower;
- a first-order spectral tilt ``y[n] = x[n] + a x[n-1]`` with ``a`` uniform in [-0.6, 0.6]
  (about +-4 dB between low and high frequencies: another microphone or room);
- pink-ish noise (white noise through a one-pole low-pass) at an SNR uniform in 15-35 dB re the
  clip's mean power (a noisier room).

Everything is drawn from ``numpy.random.default_rng((seed, index, copy))``, so a refit makes
the same copies.
"""

from __future__ import annotations

import numpy as np

#: The speed factor of each copy.
SPEEDS = (0.9, 1.1)


def perturb(x: np.ndarray, *, speed: float, seed: int, index: int, copy: int) -> np.ndarray:
    """One perturbed copy of mono 16 kHz samples ``x`` (see the module notes).

    Parameters
    ----------
    x : ndarray, shape (n_samples,)
    speed : float
        Tempo factor (> 1 faster and higher).
    seed, index, copy : int
        The random stream: the corpus seed, the clip's index, the copy's number.

    Returns
    -------
    ndarray, shape (about n_samples / speed,), float64
    """
    from fractions import Fraction

    from scipy.signal import lfilter, resample_poly

    rng = np.random.default_rng((int(seed), int(index), int(copy)))
    fr = Fraction(1 / speed).limit_denominator(20)
    y = resample_poly(np.asarray(x, dtype=np.float64), fr.numerator, fr.denominator)
    a = rng.uniform(-0.6, 0.6)
    y = np.concatenate([y[:1], y[1:] + a * y[:-1]]) / (1 + abs(a))
    noise = lfilter([1.0], [1.0, -0.9], rng.standard_normal(y.shape[0]))
    snr = rng.uniform(15.0, 35.0)
    power = np.mean(y * y)
    noise *= np.sqrt(power / (np.mean(noise * noise) + 1e-20) / 10 ** (snr / 10))
    return y + noise


def perturbed_copies(x: np.ndarray, *, seed: int, index: int, copies: int = 1) -> list[np.ndarray]:
    """``copies`` perturbed copies of clip ``index``: copy ``c`` at speed ``SPEEDS[(index + c) % 2]``."""
    return [perturb(x, speed=SPEEDS[(index + c) % len(SPEEDS)], seed=seed, index=index, copy=c)
            for c in range(copies)]
