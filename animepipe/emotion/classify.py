"""Emotion classification from speech: the paper's SVM (section 6, Table I) and a stronger variant.

Two feature sets, both computed on 16 kHz mono audio:

``paper``
    Mean, variance and RMS of the signal and the first ``n_cepstrum`` coefficients of the
    real cepstrum of the whole utterance (``irfft(log |rfft(x)|)``; coefficient k is the
    quefrency k / 16000 s).
``best``
    For real, multi-speaker speech: utterance statistics of log-mel bands, MFCCs and their
    deltas, pitch (semitones) and energy contours, plus a Fisher vector of the MFCC + delta
    frames under a diagonal GMM learned on the training frames. Frames and utterance vectors
    are normalised per speaker (mean / standard deviation over that speaker's clips); after
    scaling, the Fisher-vector columns are weighted down (``fisher_weight``) so that its 1280
    dimensions do not drown the 410 statistics in the kernel distance.

Either set is scaled to [-1, 1] (MinMax, kept with the model) and classified by libsvm's
C-SVC (``sklearn.svm.SVC``) with a linear or RBF kernel. Per-class probabilities come from
``CalibratedClassifierCV(SVC(...), ensemble=False)`` fitted on cross-validated one-vs-rest
decision values (``SVC(probability=True)`` is deprecated in scikit-learn 1.9). The default
calibration is temperature scaling, a single inverse temperature: it is monotone, so the most
probable emotion is always the SVM's own decision, and one parameter stays sound with a
handful of clips per emotion; ``calibration="sigmoid"`` gives per-class Platt sigmoids, whose
argmax can disagree with the SVM on small corpora. After fitting, the model is reduced to
arrays (support vectors, dual coefficients, intercepts, calibration parameters, scaler,
normalisation statistics, GMM) and every prediction
is computed from those arrays in numpy, so a model reloaded from HDF5 gives the very same
numbers; ``fit`` checks that the arrays reproduce scikit-learn's probabilities.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from animepipe.atomic import atomic_path
from animepipe.audio import Audio
from animepipe.errors import InputError
from animepipe.params import Params, section
from animepipe.progress import progress
from animepipe.vocab import EMOTIONS


# --------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class SvmParams(Params):
    """One classifier configuration (:class:`EmotionClassifier`'s parameters but the seed)."""

    kernel: str = "linear"
    features: str = "paper"
    n_cepstrum: int = 500
    C: float = 1.0
    gamma: str | float = "scale"
    speaker_norm: bool | None = None
    C_grid: tuple[float, ...] | None = None
    gamma_grid: tuple[float, ...] | None = None
    n_components: int = 16
    fisher_weight: float = 0.25
    calibration: str = "temperature"
    calibration_folds: int = 5


@dataclass(frozen=True)
class BestSvmParams(SvmParams):
    """The configuration for real multi-speaker speech (``classify.best``)."""

    kernel: str = "rbf"
    features: str = "best"
    speaker_norm: bool | None = True
    C_grid: tuple[float, ...] | None = (1.0, 10.0, 100.0)
    gamma_grid: tuple[float, ...] | None = (0.5, 1.0, 2.0)


@dataclass(frozen=True)
class Table1Params(Params):
    """The Table I harness: cepstrum sizes and kernels tried."""

    n_cepstrum: tuple[int, ...] = (50, 100, 500, 1000)
    kernels: tuple[str, ...] = ("linear", "rbf")


@section("classify")
@dataclass(frozen=True)
class ClassifyParams(SvmParams):
    """Config section ``classify``: the paper's configuration, the Table I harness and ``best``."""

    table1: Table1Params = field(default_factory=Table1Params)
    best: BestSvmParams = field(default_factory=BestSvmParams)


_D = SvmParams  # EmotionClassifier's defaults

#: Sampling rate of every feature (Hz); other rates are resampled first.
RATE = 16000
#: Bump when the ``best`` descriptors change: saved models then refuse to load.
FEATURE_VERSION = 2
FORMAT = "animepipe.emotion_svm"

# ``best`` descriptor settings (STFT 64 ms / 10 ms hop at 16 kHz).
_N_FFT = 1024
_HOP = 160
_N_MELS = 40
_N_MFCC = 20
_ACTIVE_DB = 40.0  # frames within 40 dB of the loudest one count as speech
_F0_MIN, _F0_MAX = 60.0, 500.0
_PITCH_FRAME = 640  # 40 ms: two periods at 60 Hz
_VOICED = 0.6  # normalised autocorrelation peak above which a frame is voiced
_MIN_SAMPLES = 2 * _N_FFT


# --------------------------------------------------------------------------------------------
# descriptors: what is computed once per clip (cacheable), independent of any fitted model


@dataclass
class Descriptors:
    """Per-clip descriptors of a list of clips.

    Parameters
    ----------
    kind : {"paper", "best"}
        Which feature set.
    stats : ndarray, shape (n_clips, n_stats)
        ``paper``: mean, variance, RMS, then cepstral coefficients 0..n_cepstrum-1.
        ``best``: utterance statistics (see :func:`best_descriptors`).
    frames : list of ndarray, each shape (n_frames_i, 2 * 20), or None
        ``best`` only: MFCC and delta-MFCC of the speech frames of each clip.
    """

    kind: str
    stats: np.ndarray
    frames: list[np.ndarray] | None = None

    def __len__(self) -> int:
        return self.stats.shape[0]

    def subset(self, idx) -> Descriptors:
        """The descriptors of clips ``idx`` (integer indices or a boolean mask)."""
        idx = np.arange(len(self))[np.asarray(idx)]
        frames = None if self.frames is None else [self.frames[i] for i in idx]
        return Descriptors(self.kind, self.stats[idx], frames)

    def save(self, path: str | os.PathLike) -> None:
        """Write to an ``.npz`` file atomically (no pickle)."""
        arrays = {"kind": np.array(self.kind), "stats": self.stats}
        if self.frames is not None:
            arrays["frames"] = np.concatenate(self.frames) if self.frames else np.zeros((0, 2 * _N_MFCC))
            arrays["offsets"] = np.cumsum([0] + [len(f) for f in self.frames])
        arrays["version"] = np.array(FEATURE_VERSION)
        with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Descriptors:
        with np.load(path, allow_pickle=False) as z:
            if int(z["version"]) != FEATURE_VERSION:
                raise InputError(path, "descriptors from another feature version")
            frames = None
            if "frames" in z:
                # ``z["frames"]`` reads the whole array on every access: read it once, and each
                # clip's frames are a view of it (one copy in memory, not one per clip).
                allf, off = z["frames"], z["offsets"]
                frames = [allf[a:b] for a, b in zip(off[:-1], off[1:])]
            return cls(str(z["kind"]), z["stats"], frames)


def _prepare(audio: Audio, i: int) -> np.ndarray:
    """Mono 16 kHz float64 samples; InputError for clips too short to describe."""
    a = audio.mono().resample(RATE)
    x = np.asarray(a.samples, dtype=np.float64)
    if x.shape[0] < _MIN_SAMPLES:
        raise InputError(None, f"audio clip {i} is too short ({x.shape[0]} samples at {RATE} Hz, "
                               f"need {_MIN_SAMPLES})")
    if not np.all(np.isfinite(x)):
        raise InputError(None, f"audio clip {i} has non-finite samples")
    return x


def paper_features(x: np.ndarray, *, n_cepstrum: int = 500) -> np.ndarray:
    """The paper's feature vector of one utterance.

    Parameters
    ----------
    x : ndarray, shape (n_samples,)
        Mono samples at 16 kHz.
    n_cepstrum : int
        Number of real-cepstrum coefficients kept.

    Returns
    -------
    ndarray, shape (3 + n_cepstrum,)
        Mean, variance, RMS of ``x``, then real-cepstrum coefficients 0..n_cepstrum-1.
    """
    import scipy.fft as sfft

    x = np.asarray(x, dtype=np.float64)
    n = sfft.next_fast_len(max(x.shape[0], 2 * n_cepstrum), real=True)
    mag = np.abs(sfft.rfft(x, n))
    # The floor keeps silent bins finite; 1e-10 is ~ -200 dB below full scale.
    cep = sfft.irfft(np.log(mag + 1e-10), n)[:n_cepstrum]
    return np.concatenate([[x.mean(), x.var(), np.sqrt(np.mean(x * x))], cep])


def _frames(x: np.ndarray, length: int, hop: int) -> np.ndarray:
    """Centred frames, shape (1 + len(x) // hop, length), as the STFT with center=True."""
    xp = np.pad(x, (length // 2, length // 2))
    n = 1 + (xp.shape[0] - length) // hop
    return np.lib.stride_tricks.sliding_window_view(xp, length)[::hop][:n]


def pitch_track(x: np.ndarray, *, rate: int = RATE) -> tuple[np.ndarray, np.ndarray]:
    """Fundamental frequency and periodicity every 10 ms (normalised autocorrelation).

    Parameters
    ----------
    x : ndarray, shape (n_samples,)
        Mono samples.

    Returns
    -------
    f0 : ndarray, shape (n_frames,)
        Hz, the autocorrelation peak in [60, 500] Hz refined by parabolic interpolation
        (meaningful where ``periodicity`` is high).
    periodicity : ndarray, shape (n_frames,)
        Height of that peak in [-1, 1], corrected for the window's own autocorrelation;
        voiced frames are above ~0.6.
    """
    import scipy.fft as sfft

    length = _PITCH_FRAME * rate // RATE
    hop = _HOP * rate // RATE
    win = np.hanning(length)
    fr = _frames(np.asarray(x, dtype=np.float64), length, hop)
    fr = (fr - fr.mean(axis=1, keepdims=True)) * win
    n = sfft.next_fast_len(2 * length, real=True)
    ac = sfft.irfft(np.abs(sfft.rfft(fr, n, axis=1)) ** 2, n, axis=1)[:, :length]
    wac = sfft.irfft(np.abs(sfft.rfft(win, n)) ** 2, n)[:length]
    ac = ac / np.maximum(ac[:, :1], 1e-12) / np.maximum(wac / wac[0], 1e-3)
    lo, hi = int(rate / _F0_MAX), int(rate / _F0_MIN)
    seg = ac[:, lo:hi + 1]
    # A periodic frame peaks at every multiple of its period: take the shortest-lag local
    # maximum within 10% of the highest one (avoids octave-down errors).
    peak = np.zeros_like(seg, dtype=bool)
    peak[:, 1:-1] = (seg[:, 1:-1] >= seg[:, :-2]) & (seg[:, 1:-1] >= seg[:, 2:])
    good = peak & (seg >= 0.9 * seg.max(axis=1, keepdims=True))
    k = np.where(good.any(axis=1), good.argmax(axis=1), seg.argmax(axis=1))
    k = np.clip(k, 1, seg.shape[1] - 2)
    rows = np.arange(seg.shape[0])
    a, b, c = seg[rows, k - 1], seg[rows, k], seg[rows, k + 1]
    den = a - 2 * b + c
    off = np.divide(0.5 * (a - c), den, out=np.zeros_like(den), where=np.abs(den) > 1e-12)
    lag = lo + k + np.clip(off, -1.0, 1.0)
    return rate / lag, b


def _pct(m: np.ndarray, q, axis=1) -> np.ndarray:
    return np.percentile(m, q, axis=axis).ravel()


@dataclass(frozen=True)
class SpeechAnalysis:
    """The frame analysis that the ``best`` and the real-speech features share (every 10 ms).

    Attributes
    ----------
    spec : ndarray, shape (513, n_frames)
        Power spectrogram (1024-sample Hann frames, :func:`animepipe.emotion.spectra.power_spectrogram`).
    edb : ndarray, shape (n_frames,)
        Frame energy, dB.
    active : ndarray of bool, shape (n_frames,)
        Frames within 40 dB of the loudest.
    logmel : ndarray, shape (40, n_frames)
        Log-mel band power, dB.
    f0, periodicity : ndarray, shape (n_pitch_frames,)
        :func:`pitch_track`.
    """

    spec: np.ndarray
    edb: np.ndarray
    active: np.ndarray
    logmel: np.ndarray
    f0: np.ndarray
    periodicity: np.ndarray


def speech_analysis(x: np.ndarray) -> SpeechAnalysis:
    """:class:`SpeechAnalysis` of mono 16 kHz samples ``x``, shape (n_samples,)."""
    from animepipe.emotion import spectra

    spec = spectra.power_spectrogram(x, n_fft=_N_FFT, hop=_HOP)
    edb = 10 * np.log10(spec.sum(axis=0) + 1e-10)
    active = edb > edb.max() - _ACTIVE_DB
    logmel = spectra.log_mel(spec, rate=RATE, n_mels=_N_MELS, fmax=RATE / 2)
    f0, per = pitch_track(x)
    return SpeechAnalysis(spec=spec, edb=edb, active=active, logmel=logmel, f0=f0, periodicity=per)


def best_descriptors(x: np.ndarray, *,
                     analysis: SpeechAnalysis | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Utterance statistics and speech frames for the ``best`` feature set.

    Parameters
    ----------
    x : ndarray, shape (n_samples,)
        Mono samples at 16 kHz.
    analysis : SpeechAnalysis, optional
        :func:`speech_analysis` of ``x`` when the caller has it already.

    Returns
    -------
    stats : ndarray, shape (410,)
        Over the speech region (first to last frame within 40 dB of the loudest):
        40 log-mel bands (dB): mean, std, 10/50/90th percentiles, std of their deltas (240);
        20 MFCCs: mean, std, std of deltas and of delta-deltas (80), means over thirds of the
        region (60); pitch of voiced frames in semitones re 100 Hz: mean, std, 5/25/50/75/95th
        percentiles, range, mean |slope|, std of slope (10); voiced fraction, mean periodicity
        over the region and over voiced frames, region duration in s (4); pitch means over
        quarters (4); frame energy (dB) means over quarters (4); energy mean, std,
        10/25/50/75/90th percentiles, mean |slope| (8).
    frames : ndarray, shape (n_speech_frames, 40)
        MFCC and delta-MFCC of the speech frames, for the Fisher vector.
    """
    from animepipe.emotion import spectra

    an = speech_analysis(x) if analysis is None else analysis
    spec, edb, active, logmel = an.spec, an.edb, an.active, an.logmel
    where = np.flatnonzero(active)
    region = slice(where[0], where[-1] + 1)
    mfcc = spectra.mfcc(logmel, n_mfcc=_N_MFCC)
    width = 9 if spec.shape[1] >= 9 else (spec.shape[1] // 2) * 2 + 1
    d_mfcc = spectra.delta(mfcc, width=max(width, 3))
    dd_mfcc = spectra.delta(mfcc, order=2, width=max(width, 3))
    d_mel = spectra.delta(logmel, width=5 if spec.shape[1] >= 5 else 3)

    lm, mf = logmel[:, region], mfcc[:, region]
    thirds = np.array_split(np.arange(mf.shape[1]), 3)
    parts = [
        lm.mean(1), lm.std(1), _pct(lm, [10, 50, 90]), d_mel[:, region].std(1),
        mf.mean(1), mf.std(1), d_mfcc[:, region].std(1), dd_mfcc[:, region].std(1),
        np.concatenate([mf[:, p].mean(1) if p.size else mf.mean(1) for p in thirds]),
    ]

    f0, per = an.f0, an.periodicity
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
    else:  # unvoiced (whisper, noise): neutral values, speaker normalisation centres them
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


def describe(audios: Sequence[Audio], *, features: str = "paper", n_cepstrum: int = 500) -> Descriptors:
    """Descriptors of a list of clips (any rate, resampled to 16 kHz; channels averaged).

    Parameters
    ----------
    audios : sequence of Audio
    features : {"paper", "best"}
    n_cepstrum : int
        ``paper`` only: cepstral coefficients kept (a model with fewer uses the first ones).
    """
    if features not in ("paper", "best"):
        raise ValueError(f"features must be 'paper' or 'best', not {features!r}")
    if len(audios) == 0:
        raise InputError(None, "no audio clips given")
    if features == "paper":
        stats = np.stack([paper_features(_prepare(a, i), n_cepstrum=n_cepstrum)
                          for i, a in progress(list(enumerate(audios)), desc="features", unit="clips")])
        return Descriptors("paper", stats)
    out = [best_descriptors(_prepare(a, i))
           for i, a in progress(list(enumerate(audios)), desc="features", unit="clips")]
    return Descriptors("best", np.stack([s for s, _ in out]), [f for _, f in out])


# --------------------------------------------------------------------------------------------
# numpy pieces of the fitted model


def _group_stats(x: np.ndarray, groups: np.ndarray) -> dict:
    """Per-group mean and std (std floored) of the rows of ``x``."""
    out = {}
    for g in np.unique(groups):
        rows = x[groups == g]
        out[g] = (rows.mean(axis=0), np.maximum(rows.std(axis=0), 1e-8), rows.shape[0])
    return out


def _gmm_log_resp(x: np.ndarray, w: np.ndarray, mu: np.ndarray, var: np.ndarray) -> np.ndarray:
    """Log posteriors of diagonal-GMM components, shape (n_frames, n_components)."""
    from scipy.special import logsumexp

    prec = 1.0 / var
    ll = (-0.5 * (x.shape[1] * np.log(2 * np.pi) + np.log(var).sum(1))[None, :]
          - 0.5 * ((x * x) @ prec.T - 2 * x @ (mu * prec).T + (mu * mu * prec).sum(1)[None, :])
          + np.log(w)[None, :])
    return ll - logsumexp(ll, axis=1, keepdims=True)


def fisher_vector(x: np.ndarray, w: np.ndarray, mu: np.ndarray, var: np.ndarray) -> np.ndarray:
    """Improved Fisher vector of frames under a diagonal GMM (power- and L2-normalised).

    Parameters
    ----------
    x : ndarray, shape (n_frames, d)
    w, mu, var : ndarray, shapes (k,), (k, d), (k, d)
        Component weights, means and variances.

    Returns
    -------
    ndarray, shape (2 * k * d,)
        Gradients with respect to the means, then the variances.
    """
    if x.shape[0] == 0:
        return np.zeros(2 * mu.size)
    g = np.exp(_gmm_log_resp(x, w, mu, var))
    z = (x[:, None, :] - mu[None]) / np.sqrt(var)[None]
    n = x.shape[0]
    d_mu = np.einsum("tk,tkd->kd", g, z) / (n * np.sqrt(w)[:, None])
    d_var = np.einsum("tk,tkd->kd", g, z * z - 1) / (n * np.sqrt(2 * w)[:, None])
    v = np.concatenate([d_mu.ravel(), d_var.ravel()])
    v = np.sign(v) * np.sqrt(np.abs(v))
    norm = np.linalg.norm(v)
    return v / norm if norm > 0 else v


def _kernel(x: np.ndarray, sv: np.ndarray, kernel: str, gamma: float) -> np.ndarray:
    if kernel == "linear":
        return x @ sv.T
    d2 = (x * x).sum(1)[:, None] + (sv * sv).sum(1)[None, :] - 2 * x @ sv.T
    return np.exp(-gamma * np.maximum(d2, 0.0))


def svc_decision(x: np.ndarray, *, support_vectors: np.ndarray, dual_coef: np.ndarray, intercept: np.ndarray,
                 n_support: np.ndarray, kernel: str, gamma: float) -> np.ndarray:
    """SVC decision values as scikit-learn's ``decision_function`` (``ovr`` shape).

    Parameters
    ----------
    x : ndarray, shape (n, d)
    support_vectors : (n_sv, d); dual_coef : (k - 1, n_sv); intercept : (k (k - 1) / 2,);
    n_support : (k,) support vectors per class, in class order.

    Returns
    -------
    ndarray, shape (n,) for two classes (positive: the second class), else (n, k): votes of
    the one-vs-one machines plus a tie-breaking confidence in (-1/3, 1/3).
    """
    kmat = _kernel(x, support_vectors, kernel, gamma)
    k = n_support.shape[0]
    if k == 2:
        return kmat @ dual_coef[0] + intercept[0]
    start = np.concatenate([[0], np.cumsum(n_support)])
    votes = np.zeros((x.shape[0], k))
    conf = np.zeros((x.shape[0], k))
    p = 0
    for i in range(k):
        si = slice(start[i], start[i + 1])
        for j in range(i + 1, k):
            sj = slice(start[j], start[j + 1])
            dec = kmat[:, si] @ dual_coef[j - 1, si] + kmat[:, sj] @ dual_coef[i, sj] + intercept[p]
            conf[:, i] += dec
            conf[:, j] -= dec
            votes[:, i] += dec >= 0
            votes[:, j] += dec < 0
            p += 1
    return votes + conf / (3 * (np.abs(conf) + 1))


def calibrated_proba(dec: np.ndarray, params: dict) -> np.ndarray:
    """Probabilities from SVC decision values, as CalibratedClassifierCV.

    Parameters
    ----------
    dec : ndarray, shape (n,) for two classes or (n, k)
    params : dict
        ``{"beta": (1,)}``: temperature scaling, softmax(beta * logits) with logits the
        decision values ((-f, f) for two classes); or ``{"a": (m,), "b": (m,)}``: Platt
        sigmoids per class (m = 1 for two classes), p = 1 / (1 + exp(a f + b)), normalised.

    Returns
    -------
    ndarray, shape (n, k)
        Rows sum to 1.
    """
    from scipy.special import expit

    if "beta" in params:
        logits = np.stack([-dec, dec], axis=1) if dec.ndim == 1 else dec
        z = params["beta"][0] * logits
        z = np.exp(z - z.max(axis=1, keepdims=True))
        proba = z / z.sum(axis=1, keepdims=True)
        proba[(proba > 1.0) & (proba <= 1.0 + 1e-5)] = 1.0
        return proba
    a, b = params["a"], params["b"]
    if dec.ndim == 1:
        p1 = expit(-(a[0] * dec + b[0]))
        proba = np.stack([1.0 - p1, p1], axis=1)
    else:
        proba = expit(-(a[None, :] * dec + b[None, :]))
        den = proba.sum(axis=1, keepdims=True)
        proba = np.divide(proba, den, out=np.full_like(proba, 1.0 / proba.shape[1]), where=den != 0)
    proba[(proba > 1.0) & (proba <= 1.0 + 1e-5)] = 1.0
    return proba


# --------------------------------------------------------------------------------------------
# the estimator

_ARRAYS = ("scale_", "min_", "support_vectors_", "dual_coef_", "intercept_", "n_support_", "calib_a_",
           "calib_b_", "calib_beta_", "norm_mean_", "norm_std_", "frame_mean_", "frame_std_", "gmm_weights_",
           "gmm_means_", "gmm_vars_")


class EmotionClassifier:
    """SVM emotion classifier on utterance audio (paper section 6).

    Parameters
    ----------
    kernel : {"linear", "rbf"}
    n_cepstrum : int
        ``paper`` features: real-cepstrum coefficients (the paper uses 500).
    C : float
        SVM penalty (libsvm's default 1).
    gamma : "scale" or float
        RBF width; ``"scale"`` is 1 / (n_features * var(X)) of the scaled training features.
    features : {"paper", "best"}
    seed : int
        Seeds the calibration folds, the grid-search folds and the GMM.
    speaker_norm : bool or None
        Normalise frames and utterance vectors per speaker; None: on for ``best`` only.
    C_grid : sequence of float, optional
        Grid search over C (cross-validated accuracy; folds by speaker when fit gets speakers).
    gamma_grid : sequence of float, optional
        RBF grid, as multiples of the ``"scale"`` value.
    n_components : int
        ``best``: GMM components of the Fisher vector.
    fisher_weight : float
        ``best``: factor on the scaled Fisher-vector columns (0.25: about a fifth of the
        kernel distance; 1: every column counts alike).
    calibration : {"temperature", "sigmoid"}
        CalibratedClassifierCV method (see the module notes).
    calibration_folds : int
        Cross-validation folds of the probability calibration (fewer when a class is small).

    Attributes
    ----------
    classes_ : list of str
        Class names; probability columns follow this order (``EMOTIONS`` order when every
        label is one of the paper's emotions).
    gamma_ : float
        The RBF gamma used (0 for the linear kernel).
    best_params_ : dict
        C and gamma chosen (the given ones without a grid).
    """

    def __init__(self, *, kernel: str = _D.kernel, n_cepstrum: int = _D.n_cepstrum, C: float = _D.C,
                 gamma: str | float = _D.gamma, features: str = _D.features, seed: int = 0,
                 speaker_norm: bool | None = _D.speaker_norm, C_grid: Sequence[float] | None = _D.C_grid,
                 gamma_grid: Sequence[float] | None = _D.gamma_grid, n_components: int = _D.n_components,
                 fisher_weight: float = _D.fisher_weight, calibration: str = _D.calibration,
                 calibration_folds: int = _D.calibration_folds):
        if kernel not in ("linear", "rbf"):
            raise ValueError(f"kernel must be 'linear' or 'rbf', not {kernel!r}")
        if features not in ("paper", "best"):
            raise ValueError(f"features must be 'paper' or 'best', not {features!r}")
        if calibration not in ("temperature", "sigmoid"):
            raise ValueError(f"calibration must be 'temperature' or 'sigmoid', not {calibration!r}")
        if not (isinstance(gamma, int | float) and gamma > 0) and gamma != "scale":
            raise ValueError(f"gamma must be 'scale' or a positive number, not {gamma!r}")
        self.kernel = kernel
        self.n_cepstrum = int(n_cepstrum)
        self.C = float(C)
        self.gamma = gamma if gamma == "scale" else float(gamma)
        self.features = features
        self.seed = int(seed)
        self.speaker_norm = (features == "best") if speaker_norm is None else bool(speaker_norm)
        self.C_grid = None if C_grid is None else [float(c) for c in C_grid]
        self.gamma_grid = None if gamma_grid is None else [float(g) for g in gamma_grid]
        self.n_components = int(n_components)
        self.fisher_weight = float(fisher_weight)
        self.calibration = calibration
        self.calibration_folds = int(calibration_folds)

    # ---- configuration

    def get_params(self) -> dict:
        return {"kernel": self.kernel, "n_cepstrum": self.n_cepstrum, "C": self.C, "gamma": self.gamma,
                "features": self.features, "seed": self.seed, "speaker_norm": self.speaker_norm,
                "C_grid": self.C_grid, "gamma_grid": self.gamma_grid, "n_components": self.n_components,
                "fisher_weight": self.fisher_weight, "calibration": self.calibration,
                "calibration_folds": self.calibration_folds}

    @classmethod
    def from_config(cls, section: dict, *, seed: int, preset: str | None = None) -> EmotionClassifier:
        """From the config's ``classify`` section; ``preset="best"`` uses its ``best`` block."""
        keys = ("kernel", "n_cepstrum", "C", "gamma", "features", "speaker_norm", "C_grid", "gamma_grid",
                "n_components", "fisher_weight", "calibration", "calibration_folds")
        src = dict(section.get(preset, {})) if preset else section
        return cls(seed=seed, **{k: src[k] for k in keys if k in src})

    # ---- features

    def describe(self, audios: Sequence[Audio]) -> Descriptors:
        """Descriptors of the clips for this model's feature set."""
        return describe(audios, features=self.features, n_cepstrum=self.n_cepstrum)

    def _check_desc(self, desc: Descriptors) -> None:
        if desc.kind != self.features:
            raise ValueError(f"descriptors are {desc.kind!r}, the model uses {self.features!r}")
        if self.features == "paper" and desc.stats.shape[1] < 3 + self.n_cepstrum:
            raise ValueError(f"descriptors have {desc.stats.shape[1] - 3} cepstral coefficients, "
                             f"the model needs {self.n_cepstrum}")

    def _normalise(self, x: np.ndarray, speakers, mean, std, stats: dict | None) -> np.ndarray:
        """Per-speaker z-scores; clips without a (large enough) speaker group use mean / std."""
        if not self.speaker_norm:
            return x
        out = (x - mean) / std
        if speakers is not None and stats:
            for g, (m, s, n) in stats.items():
                if n >= _MIN_SPEAKER_CLIPS:
                    rows = speakers == g
                    out[rows] = (x[rows] - m) / s
        return out

    def _vectors(self, desc: Descriptors, speakers: np.ndarray | None, *,
                 fitting: bool = False) -> np.ndarray:
        """Feature vectors before MinMax scaling, shape (n_clips, n_features)."""
        if self.features == "paper":
            x = desc.stats[:, : 3 + self.n_cepstrum].astype(np.float64)
            if fitting:
                self.norm_mean_, self.norm_std_ = x.mean(0), np.maximum(x.std(0), 1e-8)
            return self._normalise(x, speakers, self.norm_mean_, self.norm_std_,
                                   _group_stats(x, speakers) if speakers is not None else None)
        frames = [f.astype(np.float64) for f in desc.frames]
        frame_spk = None
        if speakers is not None:
            frame_spk = np.concatenate([np.full(len(f), s, dtype=object) for f, s in zip(frames, speakers)])
        allf = np.concatenate(frames)
        if fitting:
            self.frame_mean_, self.frame_std_ = allf.mean(0), np.maximum(allf.std(0), 1e-8)
        fstats = None
        if self.speaker_norm and frame_spk is not None:
            # The clip count, not the frame count, decides whether a speaker has its own statistics.
            clips = {g: int(np.sum(speakers == g)) for g in np.unique(speakers)}
            fstats = {g: (m, s, clips[g]) for g, (m, s, _) in _group_stats(allf, frame_spk).items()}
        allf = self._normalise(allf, frame_spk, self.frame_mean_, self.frame_std_, fstats)
        if fitting:
            self._fit_gmm(allf)
        off = np.cumsum([0] + [len(f) for f in frames])
        fv = np.stack([fisher_vector(allf[a:b], self.gmm_weights_, self.gmm_means_, self.gmm_vars_)
                       for a, b in zip(off[:-1], off[1:])])
        x = np.hstack([desc.stats.astype(np.float64), fv])
        if fitting:
            self.norm_mean_, self.norm_std_ = x.mean(0), np.maximum(x.std(0), 1e-8)
        return self._normalise(x, speakers, self.norm_mean_, self.norm_std_,
                               _group_stats(x, speakers) if speakers is not None else None)

    def _fit_gmm(self, frames: np.ndarray) -> None:
        from sklearn.mixture import GaussianMixture

        rng = np.random.default_rng(self.seed)
        take = frames if frames.shape[0] <= _GMM_FRAMES else frames[rng.choice(frames.shape[0], _GMM_FRAMES,
                                                                                 replace=False)]
        gmm = GaussianMixture(self.n_components, covariance_type="diag", max_iter=100,
                              random_state=self.seed).fit(take)
        self.gmm_weights_, self.gmm_means_, self.gmm_vars_ = gmm.weights_, gmm.means_, gmm.covariances_

    def _scaled(self, x: np.ndarray) -> np.ndarray:
        # MinMaxScaler.transform's arithmetic: X * scale_ + min_ (no clipping, as libsvm's svm-scale)
        out = x.copy()
        out *= self.scale_
        out += self.min_
        if self.features == "best" and self.fisher_weight != 1.0:
            # the Fisher vector's share of the kernel distance (its columns stay inside [-1, 1])
            out[:, desc_stats_width(self):] *= self.fisher_weight
        return out

    # ---- fit

    def fit(self, audios: Sequence[Audio], labels: Sequence[str], *, speakers: Sequence | None = None,
            classes: Sequence[str] | None = None) -> EmotionClassifier:
        """Fit on clips and their emotion labels.

        Parameters
        ----------
        audios : sequence of Audio, length n
        labels : sequence of str, length n
        speakers : sequence, length n, optional
            Speaker of each clip (speaker normalisation, grid-search folds); None: one speaker.
        classes : sequence of str, optional
            Class order; default ``EMOTIONS`` order when every label is one, else sorted.
        """
        return self.fit_descriptors(self.describe(audios), labels, speakers=speakers, classes=classes)

    def fit_descriptors(self, desc: Descriptors, labels: Sequence[str], *, speakers: Sequence | None = None,
                        classes: Sequence[str] | None = None) -> EmotionClassifier:
        """:meth:`fit` on precomputed descriptors (see :func:`describe`)."""
        from sklearn.calibration import CalibratedClassifierCV
        from sklearn.preprocessing import MinMaxScaler
        from sklearn.svm import SVC

        self._check_desc(desc)
        labels = [str(lab) for lab in labels]
        if len(labels) != len(desc):
            raise ValueError(f"{len(labels)} labels for {len(desc)} clips")
        if classes is None:
            present = set(labels)
            classes = [e for e in EMOTIONS if e in present] if present <= set(EMOTIONS) else sorted(present)
        self.classes_ = [str(c) for c in classes]
        unknown = sorted(set(labels) - set(self.classes_))
        if unknown:
            raise ValueError(f"labels {unknown} are not among classes {self.classes_}")
        y = np.array([self.classes_.index(lab) for lab in labels])
        counts = np.bincount(y, minlength=len(self.classes_))
        if len(self.classes_) < 2 or counts.min() < 2:
            raise InputError(None, f"need at least two clips of each of at least two emotions, got "
                                   f"{dict(zip(self.classes_, counts.tolist()))}")
        spk = None if speakers is None else np.asarray([str(s) for s in speakers], dtype=object)
        if spk is not None and spk.shape[0] != len(desc):
            raise ValueError(f"{spk.shape[0]} speakers for {len(desc)} clips")

        x = self._vectors(desc, spk, fitting=True)
        scaler = MinMaxScaler(feature_range=(-1, 1)).fit(x)
        self.scale_, self.min_ = scaler.scale_, scaler.min_
        xs = self._scaled(x)
        scale_gamma = 1.0 / (xs.shape[1] * xs.var()) if xs.var() > 0 else 1.0
        C, gamma = self.C, (scale_gamma if self.gamma == "scale" else self.gamma)
        self.cv_results_ = None
        if self.C_grid or self.gamma_grid:
            C, gamma = self._grid_search(xs, y, spk, C, gamma, scale_gamma)
        self.best_params_ = {"C": C, "gamma": float(gamma) if self.kernel == "rbf" else None}

        k = int(min(self.calibration_folds, counts.min()))
        cv = _stratified(k, self.seed)
        svc = SVC(kernel=self.kernel, C=C, gamma=gamma)
        cal = CalibratedClassifierCV(svc, method=self.calibration, cv=cv, ensemble=False).fit(xs, y)
        (part,) = cal.calibrated_classifiers_
        est = part.estimator
        self.support_vectors_ = np.asarray(est.support_vectors_, dtype=np.float64)
        self.dual_coef_ = np.asarray(est.dual_coef_, dtype=np.float64)
        self.intercept_ = np.asarray(est.intercept_, dtype=np.float64)
        self.n_support_ = np.asarray(est.n_support_, dtype=np.int64)
        self.gamma_ = float(est._gamma) if self.kernel == "rbf" else 0.0
        for name in ("calib_a_", "calib_b_", "calib_beta_"):
            self.__dict__.pop(name, None)
        if self.calibration == "temperature":
            self.calib_beta_ = np.array([float(part.calibrators[0].beta_)], dtype=np.float64)
        else:
            self.calib_a_ = np.array([c.a_ for c in part.calibrators], dtype=np.float64)
            self.calib_b_ = np.array([c.b_ for c in part.calibrators], dtype=np.float64)
        # The arrays must reproduce scikit-learn, or saved models would not mean the same thing.
        ref = cal.predict_proba(xs)
        mine = self._proba_scaled(xs)
        if not np.allclose(mine, ref, rtol=0, atol=1e-8):
            raise RuntimeError(f"numpy SVM disagrees with scikit-learn by {np.abs(mine - ref).max():.3g}")
        return self

    def _grid_search(self, xs, y, spk, C, gamma, scale_gamma):
        from sklearn.model_selection import GridSearchCV, GroupKFold
        from sklearn.svm import SVC

        grid = {"C": self.C_grid or [C]}
        if self.kernel == "rbf":
            grid["gamma"] = [scale_gamma * f for f in self.gamma_grid] if self.gamma_grid else [gamma]
        n_spk = 0 if spk is None else len(np.unique(spk))
        if n_spk >= 3:
            cv, groups = GroupKFold(n_splits=min(4, n_spk)), spk
        else:
            cv, groups = _stratified(int(min(4, np.bincount(y).min())), self.seed), None
        gs = GridSearchCV(SVC(kernel=self.kernel, gamma=gamma), grid, cv=cv, scoring="accuracy", n_jobs=1,
                          refit=False).fit(xs, y, groups=groups)
        res = gs.cv_results_
        self.cv_results_ = {"C": np.array([p["C"] for p in res["params"]], dtype=np.float64),
                            "gamma": np.array([p.get("gamma", 0.0) for p in res["params"]], dtype=np.float64),
                            "accuracy": np.asarray(res["mean_test_score"], dtype=np.float64)}
        best = gs.best_params_
        return float(best["C"]), float(best.get("gamma", gamma))

    # ---- predict

    def _proba_scaled(self, xs: np.ndarray) -> np.ndarray:
        dec = svc_decision(xs, support_vectors=self.support_vectors_, dual_coef=self.dual_coef_,
                           intercept=self.intercept_, n_support=self.n_support_, kernel=self.kernel,
                           gamma=self.gamma_)
        params = ({"beta": self.calib_beta_} if self.calibration == "temperature"
                  else {"a": self.calib_a_, "b": self.calib_b_})
        return calibrated_proba(dec, params)

    def predict_proba_descriptors(self, desc: Descriptors, *, speakers: Sequence | None = None) -> np.ndarray:
        """:meth:`predict_proba` on precomputed descriptors."""
        if not hasattr(self, "classes_"):
            raise RuntimeError("EmotionClassifier is not fitted")
        self._check_desc(desc)
        spk = None if speakers is None else np.asarray([str(s) for s in speakers], dtype=object)
        return self._proba_scaled(self._scaled(self._vectors(desc, spk)))

    def predict_proba(self, audios: Sequence[Audio], *, speakers: Sequence | None = None) -> np.ndarray:
        """Per-class probabilities.

        Parameters
        ----------
        audios : sequence of Audio, length n
        speakers : sequence, length n, optional
            With speaker normalisation, a speaker with at least 8 clips here is normalised by
            their own statistics; other clips by the training statistics.

        Returns
        -------
        ndarray, shape (n, n_classes)
            Columns follow ``classes_``; rows sum to 1.
        """
        return self.predict_proba_descriptors(self.describe(audios), speakers=speakers)

    def predict_descriptors(self, desc: Descriptors, *, speakers: Sequence | None = None) -> list[str]:
        p = self.predict_proba_descriptors(desc, speakers=speakers)
        return [self.classes_[i] for i in p.argmax(axis=1)]

    def predict(self, audios: Sequence[Audio], *, speakers: Sequence | None = None) -> list[str]:
        """The most probable emotion of each clip (argmax of :meth:`predict_proba`)."""
        return self.predict_descriptors(self.describe(audios), speakers=speakers)

    # ---- persistence

    def save(self, path: str | os.PathLike) -> None:
        """Write the fitted model to HDF5 atomically (arrays and attributes only, no pickle)."""
        import json

        import h5py

        if not hasattr(self, "classes_"):
            raise RuntimeError("EmotionClassifier is not fitted")
        with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["feature_version"] = FEATURE_VERSION
            f.attrs["params"] = json.dumps(self.get_params())
            f.attrs["classes"] = json.dumps(self.classes_)
            f.attrs["gamma_"] = self.gamma_
            f.attrs["best_params"] = json.dumps(self.best_params_)
            for name in _ARRAYS:
                if hasattr(self, name):
                    f.create_dataset(name.rstrip("_"), data=getattr(self, name))
            if self.cv_results_ is not None:
                g = f.create_group("cv_results")
                for k, v in self.cv_results_.items():
                    g.create_dataset(k, data=v)

    @classmethod
    def load(cls, path: str | os.PathLike) -> EmotionClassifier:
        """Read a model written by :meth:`save`; InputError for other files."""
        import json

        import h5py

        try:
            f = h5py.File(path, "r")
        except OSError as exc:
            raise InputError(path, f"cannot read model: {exc}") from None
        from animepipe.checks import learned_arrays, reading, require_finite

        with reading(path, "emotion classifier"), f:
            if f.attrs.get("format") != FORMAT:
                raise InputError(path, "not an animepipe emotion classifier")
            if int(f.attrs["feature_version"]) != FEATURE_VERSION:
                raise InputError(path, f"model has feature version {int(f.attrs['feature_version'])}, "
                                       f"this code {FEATURE_VERSION}: refit it")
            model = cls(**json.loads(f.attrs["params"]))
            model.classes_ = json.loads(f.attrs["classes"])
            model.gamma_ = float(f.attrs["gamma_"])
            model.best_params_ = json.loads(f.attrs["best_params"])
            for name in _ARRAYS:
                if name.rstrip("_") in f:
                    setattr(model, name, f[name.rstrip("_")][()])
            cvr = f.get("cv_results")
            model.cv_results_ = None if cvr is None else {k: v[()] for k, v in cvr.items()}
        require_finite(path, "emotion classifier", {k: v for k, v in learned_arrays(model).items()
                                                   if k != "cv_results_"})
        return model


#: A speaker needs this many clips in a batch to be normalised by their own statistics.
_MIN_SPEAKER_CLIPS = 8
#: Frames drawn (at most) to fit the GMM.
_GMM_FRAMES = 40000


def desc_stats_width(model: EmotionClassifier) -> int:
    """Columns of the utterance statistics in a ``best`` feature vector (the Fisher vector follows)."""
    return model.scale_.shape[0] - 2 * model.gmm_means_.size


def _stratified(k: int, seed: int):
    from sklearn.model_selection import StratifiedKFold

    return StratifiedKFold(n_splits=max(2, k), shuffle=True, random_state=seed)
