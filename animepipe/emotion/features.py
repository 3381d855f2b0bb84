"""Utterance features for real speech from unseen speakers, microphones and languages.

The ``best`` statistics of :func:`animepipe.emotion.classify.best_descriptors` describe a clip in
absolute terms (band levels in dB, MFCC means, pitch in semitones re 100 Hz), which a new
microphone or a new voice shifts as a whole. This module adds measures that are relative
within the utterance, so that one file alone carries its own reference:

- spectral shape: log-mel band means minus the utterance's mean level (40), spectral
  centroid, spread, flatness, roll-off, slope, alpha ratio and Hammarberg index over the
  speech frames (mean, std, 10/50/90th percentiles: 7 x 5);
- prosody re the speaker's own median: pitch percentiles minus the median pitch (5/10/25/75/
  90/95th, semitones), frame energy percentiles minus its 95th percentile (5/10/25/50/75/90, dB);
- rhythm: voiced segments, energy peaks (syllable nuclei) and pauses per second, mean voiced
  segment and pause length (s), pause fraction (6);
- voice quality: frame-to-frame pitch jitter (semitones) and energy shimmer (dB) of
  consecutive voiced frames, median and 90th percentile (4).

:func:`real_features` concatenates the ``best`` statistics (410) and these (97).
"""

from __future__ import annotations

import numpy as np

from animepipe.emotion.classify import (
    _HOP,
    _VOICED,
    RATE,
    SpeechAnalysis,
    best_descriptors,
    speech_analysis,
)

#: Columns of :func:`real_features`: the ``best`` statistics, then :func:`relative_features`.
N_BEST, N_RELATIVE = 410, 97


def _stats5(v: np.ndarray) -> list[float]:
    if v.size == 0:
        return [0.0] * 5
    return [float(v.mean()), float(v.std()), *np.percentile(v, [10, 50, 90]).tolist()]


def _runs(mask: np.ndarray) -> list[int]:
    """Lengths of the runs of True in a boolean sequence."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return (np.flatnonzero(d == -1) - np.flatnonzero(d == 1)).tolist()


def relative_features(x: np.ndarray, *, analysis: SpeechAnalysis | None = None) -> np.ndarray:
    """Within-utterance relative features of one clip (see the module notes).

    Parameters
    ----------
    x : ndarray, shape (n_samples,)
        Mono samples at 16 kHz.
    analysis : SpeechAnalysis, optional
        :func:`~animepipe.emotion.classify.speech_analysis` of ``x`` when the caller has it.

    Returns
    -------
    ndarray, shape (97,)
    """
    an = speech_analysis(x) if analysis is None else analysis
    spec, edb, active = an.spec, an.edb, an.active
    where = np.flatnonzero(active)
    region = np.zeros_like(active)
    region[where[0]:where[-1] + 1] = True
    logmel = an.logmel[:, active]
    shape = logmel.mean(1) - logmel.mean()

    freqs = np.linspace(0, RATE / 2, spec.shape[0])
    s = spec[:, active]
    tot = s.sum(0) + 1e-12
    centroid = (freqs[:, None] * s).sum(0) / tot
    spread = np.sqrt(((freqs[:, None] - centroid[None]) ** 2 * s).sum(0) / tot)
    flat = np.exp(np.mean(np.log(s + 1e-12), 0)) / (s.mean(0) + 1e-12)
    cum = np.cumsum(s, 0) / tot
    rolloff = freqs[np.argmax(cum >= 0.85, axis=0)]
    ldb = 10 * np.log10(s + 1e-12)
    fa = freqs[:, None]
    slope = (((fa - fa.mean()) * (ldb - ldb.mean(0))).sum(0) / ((fa - fa.mean()) ** 2).sum()) * 1000.0
    lo, mid, hi = freqs < 1000, (freqs >= 1000) & (freqs < 5000), (freqs >= 2000) & (freqs < 5000)
    alpha = 10 * np.log10((s[mid].sum(0) + 1e-12) / (s[lo].sum(0) + 1e-12))
    hammarberg = ldb[freqs < 2000].max(0) - ldb[hi].max(0)
    spectral = sum((_stats5(v) for v in (centroid / 1000, spread / 1000, flat, rolloff / 1000, slope, alpha,
                                         hammarberg)), [])

    f0, per = an.f0, an.periodicity
    n = min(f0.shape[0], spec.shape[1])
    f0, per, act, reg = f0[:n], per[:n], active[:n], region[:n]
    voiced = act & (per > _VOICED)
    semi = 12 * np.log2(f0 / 100.0)
    if voiced.sum() >= 3:
        v = semi[voiced]
        pitch_rel = (np.percentile(v, [5, 10, 25, 75, 90, 95]) - np.median(v)).tolist()
    else:
        pitch_rel = [0.0] * 6
    e = edb[:n][reg]
    energy_rel = (np.percentile(e, [5, 10, 25, 50, 75, 90]) - np.percentile(e, 95)).tolist()

    dur = max(reg.sum() * _HOP / RATE, 1e-3)
    vr = _runs(voiced[reg])
    pauses = _runs(~act[:n][reg])
    # syllable nuclei: local maxima of the smoothed energy, 3 dB above their 100 ms surroundings
    es = np.convolve(e, np.ones(5) / 5, mode="same")
    pk = np.flatnonzero((es[1:-1] > es[:-2]) & (es[1:-1] >= es[2:])) + 1
    floor = np.array([es[max(0, i - 10):i + 11].min() for i in pk]) if pk.size else np.zeros(0)
    peaks = int(np.sum((es[pk] - floor > 3.0) & (es[pk] > es.max() - 25.0))) if pk.size else 0
    rhythm = [len(vr) / dur, peaks / dur, len(pauses) / dur, np.mean(vr) * _HOP / RATE if vr else 0.0,
              np.mean(pauses) * _HOP / RATE if pauses else 0.0, (~act[:n][reg]).mean()]

    both = voiced[1:] & voiced[:-1]
    jit = np.abs(np.diff(semi))[both]
    shim = np.abs(np.diff(edb[:n]))[both]
    quality = [*(np.percentile(jit, [50, 90]).tolist() if jit.size else [0.0, 0.0]),
               *(np.percentile(shim, [50, 90]).tolist() if shim.size else [0.0, 0.0])]
    out = np.concatenate([shape, spectral, pitch_rel, energy_rel, rhythm, quality])
    return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)


def real_features(x: np.ndarray) -> np.ndarray:
    """The ``best`` statistics and :func:`relative_features` of one clip, shape (507,).

    One :func:`~animepipe.emotion.classify.speech_analysis` serves both.
    """
    an = speech_analysis(x)
    stats, _ = best_descriptors(x, analysis=an)
    return np.concatenate([stats, relative_features(x, analysis=an)])
