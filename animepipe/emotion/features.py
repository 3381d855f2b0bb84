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

and, in :func:`voice_features`, eGeMAPS-style functionals (Eyben et al. 2016) that a new
speaker or microphone moves less than absolute spectra (42):

- formants: F1 and F2 median and interquartile range, F3 median, F1 bandwidth (kHz), from an
  order-16 LPC of the voiced frames (6);
- harmonics-to-noise ratio from the autocorrelation peak, mean and std (dB; 2); H1-H2 and
  H1-A3, mean and std, and the median frame-to-frame change of H1 (a shimmer, dB; 5);
- spectral balance of the voiced frames (mean, std) and of the unvoiced ones (mean): alpha
  ratio, Hammarberg index, spectral slope 0-500 Hz and 500-1500 Hz, spectral flux of the
  normalised spectrum (15);
- loudness (sum of mel band power ** 0.3) re its utterance mean: std, 20/50/80th percentiles
  and their range, mean rising and falling slope (7);
- pitch movement: mean rising and falling slope (semitones/s), share of rising frames, the
  linear trend over the utterance (semitones/s), the last third's median minus the first's (5);
- rhythm: std of the voiced segment lengths (s), voiced share of the speech region (2).

:func:`real_features` concatenates the ``best`` statistics (410), the relative measures (97)
and the voice functionals (42).
"""

from __future__ import annotations

import numpy as np

from animepipe.emotion.classify import (
    _HOP,
    _VOICED,
    RATE,
    SpeechAnalysis,
    _frames,
    best_descriptors,
    speech_analysis,
)

#: Columns of :func:`real_features`: the ``best`` statistics, :func:`relative_features`,
#: :func:`voice_features`.
N_BEST, N_RELATIVE, N_VOICE = 410, 97, 42
#: Column of :func:`real_features` holding the median pitch of the voiced frames (semitones re 100 Hz).
PITCH_MEDIAN = 384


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


_LPC_ORDER = 16
_LPC_FRAME = 400  # 25 ms


def _lpc(frames: np.ndarray, order: int) -> np.ndarray:
    """LPC polynomials of windowed frames (autocorrelation method, Levinson-Durbin), shape (n, order + 1)."""
    import scipy.fft as sfft

    n = sfft.next_fast_len(2 * frames.shape[1], real=True)
    r = sfft.irfft(np.abs(sfft.rfft(frames, n, axis=1)) ** 2, n, axis=1)[:, :order + 1]
    r[:, 0] = r[:, 0] * (1 + 1e-6) + 1e-12  # white-noise correction: well conditioned for silence
    a = np.zeros((frames.shape[0], order + 1))
    a[:, 0] = 1.0
    err = r[:, 0].copy()
    for i in range(1, order + 1):
        k = -(r[:, i] + np.einsum("nj,nj->n", a[:, 1:i], r[:, i - 1:0:-1])) / err
        a[:, 1:i] = a[:, 1:i] + k[:, None] * a[:, i - 1:0:-1]
        a[:, i] = k
        err = err * (1 - k * k)
    return a


def formants(x: np.ndarray, frames: np.ndarray, *, rate: int = RATE,
             n: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """First ``n`` formant frequencies and bandwidths (Hz) of the 10 ms frames ``frames``.

    LPC of order 16 on 25 ms pre-emphasised Hamming frames centred like the spectrogram's; a
    formant is a pole pair above 90 Hz with a bandwidth under 500 Hz, in rising frequency.

    Returns
    -------
    freq, bw : ndarray, shape (len(frames), n)
        NaN where a frame has fewer than ``n`` such poles.
    """
    pre = np.append(x[0], x[1:] - 0.97 * x[:-1])
    fr = _frames(pre, _LPC_FRAME, _HOP)
    fr = fr[np.clip(frames, 0, fr.shape[0] - 1)] * np.hamming(_LPC_FRAME)
    freq = np.full((fr.shape[0], n), np.nan)
    bw = np.full((fr.shape[0], n), np.nan)
    if fr.shape[0] == 0:
        return freq, bw
    a = _lpc(fr, _LPC_ORDER)
    comp = np.zeros((fr.shape[0], _LPC_ORDER, _LPC_ORDER))
    comp[:, 0, :] = -a[:, 1:]
    comp[:, np.arange(1, _LPC_ORDER), np.arange(_LPC_ORDER - 1)] = 1.0
    roots = np.linalg.eigvals(comp)
    f = np.angle(roots) * rate / (2 * np.pi)
    b = -np.log(np.maximum(np.abs(roots), 1e-12)) * rate / np.pi
    ok = (roots.imag > 0) & (f > 90.0) & (b < 500.0)
    f = np.where(ok, f, np.inf)
    order = np.argsort(f, axis=1)[:, :n]
    fs = np.take_along_axis(f, order, 1)
    bs = np.take_along_axis(b, order, 1)
    good = np.isfinite(fs)
    freq[good], bw[good] = fs[good], bs[good]
    return freq, bw


def _nanstats(v: np.ndarray) -> list[float]:
    """Median and interquartile range of the finite values (0, 0 when none)."""
    v = v[np.isfinite(v)]
    if v.size == 0:
        return [0.0, 0.0]
    q = np.percentile(v, [25, 50, 75])
    return [float(q[1]), float(q[2] - q[0])]


def _band_slope(ldb: np.ndarray, freqs: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Least-squares slope (dB/kHz) of the spectrum in dB between ``lo`` and ``hi`` Hz, per frame."""
    m = (freqs >= lo) & (freqs <= hi)
    f = freqs[m] / 1000.0
    f = f - f.mean()
    return (f[:, None] * (ldb[m] - ldb[m].mean(0))).sum(0) / (f * f).sum()


def voice_features(x: np.ndarray, *, analysis: SpeechAnalysis | None = None) -> np.ndarray:
    """eGeMAPS-style prosody and voice-quality functionals of one clip, level-free (see the module notes).

    Parameters
    ----------
    x : ndarray, shape (n_samples,)
        Mono samples at 16 kHz.
    analysis : SpeechAnalysis, optional

    Returns
    -------
    ndarray, shape (N_VOICE,)
    """
    an = speech_analysis(x) if analysis is None else analysis
    spec, active = an.spec, an.active
    n = min(an.f0.shape[0], spec.shape[1])
    where = np.flatnonzero(active[:n])
    reg = np.zeros(n, bool)
    if where.size:
        reg[where[0]:where[-1] + 1] = True
    f0, per, act = an.f0[:n], an.periodicity[:n], active[:n]
    voiced = act & (per > _VOICED)
    unvoiced = act & ~voiced
    sec = _HOP / RATE
    freqs = np.linspace(0, RATE / 2, spec.shape[0])
    ldb = 10 * np.log10(spec[:, :n] + 1e-12)

    # formants of the voiced frames (kHz), F1 bandwidth
    vi = np.flatnonzero(voiced)
    ff, fb = formants(x, vi)
    formant = [*(_nanstats(ff[:, 0] / 1000)), *(_nanstats(ff[:, 1] / 1000)), _nanstats(ff[:, 2] / 1000)[0],
               _nanstats(fb[:, 0] / 1000)[0]]

    # harmonics-to-noise ratio from the autocorrelation peak, dB
    r = np.clip(per[voiced], 0.05, 0.995)
    hnr = 10 * np.log10(r / (1 - r))
    hnr_s = [float(hnr.mean()), float(hnr.std())] if hnr.size else [0.0, 0.0]

    # H1-H2 and H1-A3 (A3: the strongest bin within 150 Hz of F3, or 2.2-3.2 kHz without one), dB
    df = freqs[1]
    if vi.size:
        fv = f0[vi]

        def harmonic(h):
            bins = np.round(np.outer(fv * h, np.linspace(0.85, 1.15, 7)) / df).astype(int)
            bins = np.clip(bins, 0, spec.shape[0] - 1)
            return ldb[bins, vi[:, None]].max(1)

        h1, h2 = harmonic(1), harmonic(2)
        f3 = np.where(np.isfinite(ff[:, 2]), ff[:, 2], 2700.0)
        lo = np.clip(np.round((np.minimum(f3, 3200.0) - 150) / df), 0, spec.shape[0] - 1).astype(int)
        a3 = np.stack([ldb[np.minimum(lo + k, spec.shape[0] - 1), vi] for k in range(20)]).max(0)
        h12, h13 = h1 - h2, h1 - a3
        harm = [float(h12.mean()), float(h12.std()), float(h13.mean()), float(h13.std()),
                float(np.median(np.abs(np.diff(h1)))) if h1.size > 1 else 0.0]
    else:
        harm = [0.0] * 5

    # spectral balance of voiced and unvoiced frames apart
    s = spec[:, :n]
    lo_b, mid_b = (freqs >= 50) & (freqs < 1000), (freqs >= 1000) & (freqs < 5000)
    alpha = 10 * np.log10((s[mid_b].sum(0) + 1e-12) / (s[lo_b].sum(0) + 1e-12))
    hammarberg = ldb[freqs < 2000].max(0) - ldb[(freqs >= 2000) & (freqs < 5000)].max(0)
    slope_lo = _band_slope(ldb, freqs, 0, 500)
    slope_hi = _band_slope(ldb, freqs, 500, 1500)
    norm = np.sqrt(s / (s.sum(0, keepdims=True) + 1e-12))
    flux = np.concatenate([[0.0], np.sqrt(((norm[:, 1:] - norm[:, :-1]) ** 2).sum(0))])
    balance = []
    for m, with_std in ((voiced, True), (unvoiced, False)):
        for v in (alpha, hammarberg, slope_lo, slope_hi, flux):
            vals = v[m]
            balance += [float(vals.mean()) if vals.size else 0.0]
            if with_std:
                balance += [float(vals.std()) if vals.size else 0.0]

    # loudness (sum of mel band power ** 0.3) re its utterance mean
    loud = ((10 ** (an.logmel[:, :n] / 10)) ** 0.3).sum(0)[reg] if reg.any() else np.ones(1)
    loud = loud / max(loud.mean(), 1e-12)
    d = np.diff(loud) / sec
    lq = np.percentile(loud, [20, 50, 80])
    loudness = [float(loud.std()), *lq.tolist(), float(lq[2] - lq[0]),
                float(d[d > 0].mean()) if (d > 0).any() else 0.0,
                float(-d[d < 0].mean()) if (d < 0).any() else 0.0]

    # pitch movement in semitones: rising / falling slopes, the trend over the utterance
    semi = 12 * np.log2(np.maximum(f0, 1.0) / 100.0)
    both = voiced[1:] & voiced[:-1]
    ds = np.diff(semi)[both] / sec
    ds = ds[np.abs(ds) < 200]  # octave jumps are tracking errors, not movements
    if vi.size >= 3:
        t = vi * sec
        trend = float(np.polyfit(t - t.mean(), semi[vi], 1)[0])
        thirds = np.array_split(semi[vi], 3)
        last_first = float(np.median(thirds[2]) - np.median(thirds[0]))
    else:
        trend = last_first = 0.0
    pitch = [float(ds[ds > 0].mean()) if (ds > 0).any() else 0.0,
             float(-ds[ds < 0].mean()) if (ds < 0).any() else 0.0,
             float((ds > 0).mean()) if ds.size else 0.5, trend, last_first]

    # rhythm: spread of voiced segment lengths, voiced share of the speech region
    vr = np.array(_runs(voiced[reg])) * sec
    rhythm = [float(vr.std()) if vr.size else 0.0, float(voiced[reg].mean()) if reg.any() else 0.0]
    out = np.array(formant + hnr_s + harm + balance + loudness + pitch + rhythm, dtype=np.float64)
    return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)


def real_features(x: np.ndarray, *, analysis: SpeechAnalysis | None = None) -> np.ndarray:
    """The ``best`` statistics, :func:`relative_features`, :func:`voice_features` of one clip, shape (549,).

    One :func:`~animepipe.emotion.classify.speech_analysis` serves all three (``analysis``: the
    caller's, when it has it).
    """
    an = speech_analysis(x) if analysis is None else analysis
    stats, _ = best_descriptors(x, analysis=an)
    return np.concatenate([stats, relative_features(x, analysis=an), voice_features(x, analysis=an)])
