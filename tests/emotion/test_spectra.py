"""The emotion features without librosa equal the librosa definition (issue 17).

``reference_*`` below are the librosa implementations the features were defined (and the
shipped real-speech model fitted) with, kept here verbatim as the reference.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from animepipe.audio import Audio, read_audio
from animepipe.emotion import spectra
from animepipe.emotion.classify import (
    _ACTIVE_DB,
    _HOP,
    _N_FFT,
    _N_MELS,
    _N_MFCC,
    _VOICED,
    RATE,
    _pct,
    _prepare,
    best_descriptors,
    pitch_track,
)
from animepipe.emotion.features import _runs, _stats5, real_features, relative_features, voice_features

librosa = pytest.importorskip("librosa")

#: RAVDESS clips: two actors (male, female), neutral / angry / sad, both statements
CLIPS = ("Actor_01/03-01-01-01-01-01-01.flac", "Actor_02/03-01-05-02-02-01-02.flac",
         "Actor_07/03-01-04-01-01-02-07.flac")


def reference_best_descriptors(x):
    xf = np.asarray(x, dtype=np.float32)
    spec = np.abs(librosa.stft(xf, n_fft=_N_FFT, hop_length=_HOP)).astype(np.float64) ** 2
    edb = 10 * np.log10(spec.sum(axis=0) + 1e-10)
    active = edb > edb.max() - _ACTIVE_DB
    where = np.flatnonzero(active)
    region = slice(where[0], where[-1] + 1)
    mel = librosa.feature.melspectrogram(S=spec, sr=RATE, n_mels=_N_MELS, fmax=RATE / 2)
    logmel = librosa.power_to_db(mel, ref=1.0, amin=1e-10, top_db=None)
    mfcc = librosa.feature.mfcc(S=logmel, n_mfcc=_N_MFCC)
    width = 9 if spec.shape[1] >= 9 else (spec.shape[1] // 2) * 2 + 1
    d_mfcc = librosa.feature.delta(mfcc, width=max(width, 3), mode="nearest")
    dd_mfcc = librosa.feature.delta(mfcc, order=2, width=max(width, 3), mode="nearest")
    d_mel = librosa.feature.delta(logmel, width=5 if spec.shape[1] >= 5 else 3, mode="nearest")

    lm, mf = logmel[:, region], mfcc[:, region]
    thirds = np.array_split(np.arange(mf.shape[1]), 3)
    parts = [
        lm.mean(1), lm.std(1), _pct(lm, [10, 50, 90]), d_mel[:, region].std(1),
        mf.mean(1), mf.std(1), d_mfcc[:, region].std(1), dd_mfcc[:, region].std(1),
        np.concatenate([mf[:, p].mean(1) if p.size else mf.mean(1) for p in thirds]),
    ]
    f0, per = pitch_track(x)
    n = min(f0.shape[0], spec.shape[1])
    f0, per = f0[:n], per[:n]
    in_region = np.zeros(n, bool)
    in_region[region.start:min(region.stop, n)] = True
    voiced = in_region & active[:n] & (per > _VOICED)
    semi = 12 * np.log2(f0 / 100.0)
    if voiced.sum() >= 3:
        v = semi[voiced]
        both = voiced[1:] & voiced[:-1]
        slope = np.diff(semi)[both] if both.any() else np.zeros(1)
        pitch_stats = [v.mean(), v.std(), *np.percentile(v, [5, 25, 50, 75, 95]), np.ptp(v),
                       np.abs(slope).mean(), slope.std()]
        v_mean = v.mean()
    else:
        pitch_stats = [0.0] * 10
        v_mean = 0.0
    idx = np.arange(region.start, min(region.stop, n))
    quarters = np.array_split(idx, 4)
    f0_quarters = [semi[q][voiced[q]].mean() if voiced[q].any() else v_mean for q in quarters]
    e = edb[region]
    e_quarters = [edb[q].mean() if q.size else e.mean() for q in np.array_split(np.arange(region.start,
                                                                                           region.stop), 4)]
    parts += [
        np.array(pitch_stats),
        np.array([voiced[in_region].mean(), per[in_region].mean(),
                  per[voiced].mean() if voiced.any() else 0.0, (region.stop - region.start) * _HOP / RATE]),
        np.array(f0_quarters), np.array(e_quarters),
        np.array([e.mean(), e.std(), *np.percentile(e, [10, 25, 50, 75, 90]),
                  np.abs(np.diff(e)).mean() if e.size > 1 else 0.0]),
    ]
    stats = np.nan_to_num(np.concatenate(parts), nan=0.0, posinf=0.0, neginf=0.0)
    frames = np.vstack([mfcc, d_mfcc])[:, active].T.astype(np.float32)
    return stats, frames


def reference_relative_features(x):
    xf = np.asarray(x, dtype=np.float32)
    spec = np.abs(librosa.stft(xf, n_fft=_N_FFT, hop_length=_HOP)).astype(np.float64) ** 2
    edb = 10 * np.log10(spec.sum(axis=0) + 1e-10)
    active = edb > edb.max() - _ACTIVE_DB
    where = np.flatnonzero(active)
    region = np.zeros_like(active)
    region[where[0]:where[-1] + 1] = True
    mel = librosa.feature.melspectrogram(S=spec, sr=RATE, n_mels=_N_MELS, fmax=RATE / 2)
    logmel = librosa.power_to_db(mel, ref=1.0, amin=1e-10, top_db=None)[:, active]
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

    f0, per = pitch_track(x)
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


def reference_real_features(x):
    # the voice functionals were defined on this module's analysis (no librosa version of them)
    return np.concatenate([reference_best_descriptors(x)[0], reference_relative_features(x),
                           voice_features(x)])


def _voice(seconds: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * RATE)) / RATE
    ph = 2 * np.pi * np.cumsum(150 * (1 + 0.1 * np.sin(2 * np.pi * 0.8 * t))) / RATE
    x = sum(np.sin(h * ph) / h for h in range(1, 25))
    env = np.clip(np.sin(2 * np.pi * 3.5 * t), 0, None) ** 0.5
    return 0.3 * env * x / np.abs(x).max() + 1e-3 * rng.standard_normal(t.size)


def _real_clips(shared_data) -> list[np.ndarray]:
    root = shared_data / "real" / "ravdess16k"
    paths = [root / c for c in CLIPS]
    if not all(p.exists() for p in paths):
        pytest.skip(f"RAVDESS clips not found under {root}")
    return [_prepare(read_audio(p), i) for i, p in enumerate(paths)]


@pytest.mark.parametrize("seconds", [0.13, 0.3, 1.7])
def test_each_spectral_step_equals_librosa(seconds):
    """Spectrogram, mel filters, dB, MFCC and deltas of librosa, to rounding, also on clips so
    short that the delta windows shrink (0.13 s: 14 frames; the bins of the Hann window)."""
    x = _voice(seconds, seed=3)
    ref = np.abs(librosa.stft(x.astype(np.float32), n_fft=_N_FFT, hop_length=_HOP)).astype(np.float64) ** 2
    spec = spectra.power_spectrogram(x, n_fft=_N_FFT, hop=_HOP)
    assert spec.shape == ref.shape
    np.testing.assert_allclose(spec, ref, rtol=1e-6, atol=1e-12 * ref.max())
    basis = librosa.filters.mel(sr=RATE, n_fft=_N_FFT, n_mels=_N_MELS, fmax=RATE / 2)
    mine = spectra.mel_filters(rate=RATE, n_fft=_N_FFT, n_mels=_N_MELS, fmax=RATE / 2)
    assert mine.dtype == basis.dtype == np.float32
    np.testing.assert_allclose(mine, basis, rtol=1e-6, atol=1e-9)
    mel_ref = librosa.feature.melspectrogram(S=ref, sr=RATE, n_mels=_N_MELS, fmax=RATE / 2)
    lm_ref = librosa.power_to_db(mel_ref, ref=1.0, amin=1e-10, top_db=None)
    np.testing.assert_allclose(spectra.log_mel(ref, rate=RATE, n_mels=_N_MELS, fmax=RATE / 2), lm_ref,
                               rtol=1e-9, atol=1e-9)
    mf = librosa.feature.mfcc(S=lm_ref, n_mfcc=_N_MFCC)
    np.testing.assert_allclose(spectra.mfcc(lm_ref, n_mfcc=_N_MFCC), mf, rtol=1e-9, atol=1e-9)
    for width in (3, 5, 9, 11):
        for order in (1, 2):
            np.testing.assert_allclose(spectra.delta(mf, width=width, order=order),
                                       librosa.feature.delta(mf, width=width, order=order, mode="nearest"),
                                       rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="odd"):
        spectra.delta(mf, width=4)


def test_features_equal_the_librosa_definition_on_synthetic_speech():
    for seconds in (0.13, 1.2):
        x = _voice(seconds, seed=1)
        np.testing.assert_allclose(real_features(x), reference_real_features(x), rtol=1e-9, atol=1e-9)


def test_features_and_predictions_equal_the_librosa_definition_on_real_clips(shared_data):
    from animepipe.emotion.real import load_real_speech_classifier

    clips = _real_clips(shared_data)
    fast = np.stack([real_features(x) for x in clips])
    ref = np.stack([reference_real_features(x) for x in clips])
    np.testing.assert_allclose(fast, ref, rtol=1e-9, atol=1e-9)
    # the parts on their own, and the Fisher-vector frames of the ``best`` set
    for x in clips[:1]:
        stats, frames = best_descriptors(x)
        rstats, rframes = reference_best_descriptors(x)
        np.testing.assert_allclose(stats, rstats, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(frames, rframes, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(relative_features(x), reference_relative_features(x), rtol=1e-9, atol=1e-9)
    # the shipped model reads openSMILE's features now: its answer on the clips is that of its
    # own features, whatever route the audio takes
    from animepipe.emotion.real import describe_real

    model = load_real_speech_classifier()
    audios = [Audio(x.astype(np.float32), RATE) for x in clips]
    p = model.predict_proba(audios)
    assert np.allclose(p, model.predict_proba_features(describe_real(audios, features=model.features)),
                       atol=1e-9)
    assert np.allclose(p.sum(1), 1.0)


def test_emotion_of_a_clip_imports_no_librosa(tmp_path):
    src = ("import sys, numpy as np\n"
           "from animepipe.audio import Audio\n"
           "from animepipe.emotion.real import load_real_speech_classifier\n"
           "t = np.arange(16000) / 16000\n"
           "x = (0.3 * np.sin(2 * np.pi * 140 * t) * (1 + np.sin(2 * np.pi * 3 * t))).astype(np.float32)\n"
           "load_real_speech_classifier().predict_proba([Audio(x, 16000)])\n"
           "bad = sorted(m for m in ('librosa', 'numba', 'sklearn', 'scipy.signal') if m in sys.modules)\n"
           "assert not bad, bad\n")
    p = subprocess.run([sys.executable, "-c", src], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-2000:]
