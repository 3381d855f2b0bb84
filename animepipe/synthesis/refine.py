"""Learned refinement of the synthesized lip motion (an extension beyond the paper).

The graph search picks recorded motion of *other* sentences; what it gets wrong is partly
systematic: a phoneme taken from another context keeps that context's coarticulation, the
average of several takes undershoots some visemes and overshoots others, an emotion's nodes
moved to another emotion keep a trace of their own. :class:`LipRefiner` learns that error from
the database itself. Every training utterance is synthesized from its audio and phonemes with
a graph that lacks its sentence (leave one sentence out, exactly the situation of new speech,
:func:`animepipe.synthesis.refine_fit.loso_samples`), and a ridge regression maps the
synthesized lip components, in a window of frames, together with the phone and viseme labels
around each frame and the emotion, to the recorded components.
:func:`animepipe.synthesis.synthesize.synthesize` applies it to the smoothed lip curves
(``synthesis.refine``) and smooths the result again with the learned cut-offs.

Features of frame t (rate-independent, the offsets are given in seconds):

- the synthesized lip components at ``t + j * synth_step_s`` for ``|j * synth_step_s| <=
  synth_context_s``;
- the viseme class one-hot at ``t + j * viseme_step_s`` within ``viseme_context_s``;
- the phone one-hot at ``t + j * phone_step_s`` within ``phone_context_s``;
- the emotion one-hot and its product with the viseme at t;
- optionally audio features at ``t + j * audio_step_s`` within ``audio_context_s``: real speech
  carries how wide the mouth opens, which phone labels alone do not. ``audio_context_s`` is a
  list of candidates (``None``: no audio features), chosen by the same cross-validation as the
  penalty. The audio features (:func:`audio_features`) are the graph search's RASTA-PLP
  prosody features, with ``audio_features: rasta_mfcc`` also 13 MFCCs, and with ``audio_norm:
  utterance`` every column standardised over the clip: on real speech of speakers the
  database has never heard (``bench lipsync``) that raised the mouth-opening r at lag 0 by
  about 0.06 over RASTA-PLP as it is.

Columns are standardised (a column that never varies keeps scale 1); the ridge penalty is
chosen from ``alphas`` by k-fold cross-validation with whole sentences per fold, scored as lip
marker RMSE (the components' data-space basis turns a coefficient error into millimetres). When
no penalty beats the synthesized curves themselves in that cross-validation (a database too
small or too varied to learn from), the refinement is the identity (``identity_``).
Saved as npz (arrays + a JSON string), never pickled.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from animepipe.atomic import atomic_path
from animepipe.errors import InputError
from animepipe.synthesis.params import RefineParams, SynthesisParams
from animepipe.vocab import EMOTIONS, PHONE_TO_VISEME, PHONES, VISEMES, normalize_phone

log = logging.getLogger(__name__)

_VISEMES = tuple(VISEMES)
_D = RefineParams  # the defaults
AUDIO_FEATURES = ("rasta", "rasta_mfcc")
AUDIO_NORMS = ("none", "utterance")
#: what a model file saved before ``audio_features`` / ``audio_norm`` existed was fitted with
_LEGACY_AUDIO = {"audio_features": "rasta", "audio_norm": "none"}
N_MFCC = 13


def mfcc_features(audio, *, rate: float, n_frames: int) -> np.ndarray:
    """13 MFCCs of the audio at the motion frame rate (25-40 ms Hann frames at 16 kHz, 128 mel bands).

    Parameters
    ----------
    audio : Audio
        Speech (any rate; mono-mixed and resampled to 16 kHz).
    rate : float
        Output frame rate, Hz.
    n_frames : int

    Returns
    -------
    ndarray, shape (n_frames, 13), float64
        Row ``i`` is linearly interpolated at ``i / rate`` seconds.
    """
    from animepipe.emotion.spectra import log_mel, mfcc, power_spectrogram

    a = audio.mono().resample(16000)
    x = np.asarray(a.samples, dtype=np.float64).reshape(-1)
    hop = max(1, int(round(a.rate / float(rate))))
    spec = power_spectrogram(x, n_fft=512, hop=hop)
    m = mfcc(log_mel(spec, rate=a.rate, n_mels=128, fmax=a.rate / 2), n_mfcc=N_MFCC).T
    t_in = np.arange(len(m)) * hop / a.rate
    t_out = np.arange(int(n_frames)) / float(rate)
    return np.stack([np.interp(t_out, t_in, m[:, j]) for j in range(N_MFCC)], axis=1)


def audio_features(prosody: np.ndarray, *, audio=None, rate: float, features: str = _D.audio_features,
                   norm: str = _D.audio_norm) -> np.ndarray:
    """The refinement's audio inputs of one clip.

    Parameters
    ----------
    prosody : ndarray, shape (n_frames, n_coeffs)
        The clip's RASTA-PLP prosody features at the motion rate
        (:func:`animepipe.speech.prosody.prosody_features`).
    audio : Audio, optional
        The clip's audio (needed for ``rasta_mfcc``).
    rate : float
        Motion frame rate, Hz.
    features : {"rasta", "rasta_mfcc"}
    norm : {"none", "utterance"}
        ``utterance``: every column standardised over the clip (a constant column stays 0).

    Returns
    -------
    ndarray, shape (n_frames, n_coeffs [+ 13]), float64
    """
    if features not in AUDIO_FEATURES:
        raise InputError(None, f"unknown refine.audio_features {features!r}; "
                               f"known: {', '.join(AUDIO_FEATURES)}")
    if norm not in AUDIO_NORMS:
        raise InputError(None, f"unknown refine.audio_norm {norm!r}; known: {', '.join(AUDIO_NORMS)}")
    x = np.asarray(prosody, dtype=np.float64)
    if features == "rasta_mfcc":
        if audio is None:
            raise ValueError("rasta_mfcc audio features need the audio")
        x = np.hstack([x, mfcc_features(audio, rate=rate, n_frames=len(x))])
    if norm == "utterance" and len(x) > 1:
        sd = x.std(axis=0)
        x = (x - x.mean(axis=0)) / np.where(sd > 1e-9, sd, 1.0)
    return x


def frame_labels(table: pd.DataFrame, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Phone and viseme index of every frame, from a tiled phoneme table.

    Parameters
    ----------
    table : DataFrame
        Columns phone, start_frame, end_frame (half-open), as :func:`animepipe.synthesis.synthesize.segment`
        makes them.
    n_frames : int

    Returns
    -------
    phone : ndarray of int, shape (n_frames,)
        Index into :data:`animepipe.vocab.PHONES` (``len(PHONES)`` for an unknown label).
    viseme : ndarray of int, shape (n_frames,)
        Index into :data:`animepipe.vocab.VISEMES` (``silence`` for unknown labels).
    """
    phone = np.full(n_frames, PHONES.index("sil"), dtype=np.int64)
    viseme = np.full(n_frames, _VISEMES.index("silence"), dtype=np.int64)
    for p, s, e in zip(table["phone"], table["start_frame"], table["end_frame"]):
        p = normalize_phone(str(p))
        s, e = max(int(s), 0), min(int(e), n_frames)
        phone[s:e] = PHONES.index(p) if p in PHONES else len(PHONES)
        viseme[s:e] = _VISEMES.index(PHONE_TO_VISEME.get(p, "silence"))
    return phone, viseme


def _offsets(context_s: float, step_s: float, rate: float) -> list[int]:
    """Frame offsets 0, +-step, +-2 step ... within +-context (seconds) at ``rate`` Hz."""
    step = max(1, int(round(float(step_s) * rate)))
    reach = int(round(float(context_s) * rate))
    return [0] + [s * k for k in range(step, reach + 1, step) for s in (-1, 1)]


def _lagged(x: np.ndarray, offsets: Sequence[int]) -> np.ndarray:
    """Columns of ``x`` (T, d) at frame t + o for each offset (edge frames repeated), (T, d n_offsets)."""
    n = len(x)
    idx = np.clip(np.arange(n)[:, None] + np.asarray(offsets)[None, :], 0, n - 1)
    return x[idx].reshape(n, -1)


@dataclass
class Sample:
    """One training utterance for :meth:`LipRefiner.fit`.

    Attributes
    ----------
    synthesized : ndarray (T, k)
        Lip components synthesized without the utterance's sentence.
    recorded : ndarray (T, k)
        The recording's lip components (NaN rows where it has gaps).
    phone, viseme : ndarray of int (T,)
        :func:`frame_labels` of the phoneme table the synthesis used.
    emotion : str or None
    group : str
        Cross-validation group (the sentence).
    prosody : ndarray (T, d), optional
        The audio features at the motion rate (:func:`audio_features` with the refiner's
        settings; needed when an audio window is tried).
    """

    synthesized: np.ndarray
    recorded: np.ndarray
    phone: np.ndarray
    viseme: np.ndarray
    emotion: str | None
    group: str
    prosody: np.ndarray | None = None


class LipRefiner:
    """Ridge regression from synthesized lip components in context to recorded ones.

    Parameters
    ----------
    rate : float
        Motion frame rate (Hz) the offsets are turned into frames at.
    synth_context_s, synth_step_s, viseme_context_s, viseme_step_s, phone_context_s, phone_step_s : float
        Feature windows (module docstring), seconds.
    audio_context_s : sequence of (float or None)
        Audio feature windows tried (seconds each side; None: no audio features).
    audio_step_s : float
    audio_features, audio_norm : str
        How the audio inputs are made (:func:`audio_features`; :meth:`audio` applies them).
    alphas : sequence of float
        Ridge penalties tried (on standardised columns).
    n_folds : int
        Cross-validation folds (whole sentences per fold).

    Attributes
    ----------
    alpha_ : float
        The penalty chosen by cross-validation.
    audio_context_s_ : float or None
        The audio window chosen with it.
    identity_ : bool
        True when no penalty beat the synthesized curves themselves in the cross-validation:
        :meth:`predict` then returns them unchanged.
    cv_rmse_ : dict str -> float
        Cross-validated lip RMSE (mm, with a basis; else coefficient units) per penalty (keys
        ``"{alpha}"``, or ``"{alpha}/audio {s}"`` with audio features), and ``"unrefined"``:
        the synthesized curves themselves.
    mean_, scale_ : ndarray (n_features,)
        Standardisation of the features.
    coef_ : ndarray (n_features, k)
    intercept_ : ndarray (k,)
    n_components_ : int
    n_frames_ : int
        Training frames used.
    """

    def __init__(self, *, rate: float, synth_context_s: float = _D.synth_context_s,
                 synth_step_s: float = _D.synth_step_s, viseme_context_s: float = _D.viseme_context_s,
                 viseme_step_s: float = _D.viseme_step_s, phone_context_s: float = _D.phone_context_s,
                 phone_step_s: float = _D.phone_step_s,
                 audio_context_s: Sequence[float | None] = _D.audio_context_s,
                 audio_step_s: float = _D.audio_step_s, audio_features: str = _D.audio_features,
                 audio_norm: str = _D.audio_norm, alphas: Sequence[float] = _D.alphas,
                 n_folds: int = _D.n_folds) -> None:
        self.rate = float(rate)
        self.synth_context_s = float(synth_context_s)
        self.synth_step_s = float(synth_step_s)
        self.viseme_context_s = float(viseme_context_s)
        self.viseme_step_s = float(viseme_step_s)
        self.phone_context_s = float(phone_context_s)
        self.phone_step_s = float(phone_step_s)
        if audio_context_s is None or isinstance(audio_context_s, (int, float)):
            audio_context_s = [audio_context_s]
        self.audio_context_s = [None if a is None else float(a) for a in audio_context_s]
        if not self.audio_context_s:
            raise ValueError("audio_context_s needs at least one candidate (None: no audio features)")
        self.audio_step_s = float(audio_step_s)
        if audio_features not in AUDIO_FEATURES or audio_norm not in AUDIO_NORMS:
            raise InputError(None, f"unknown refine audio_features {audio_features!r} "
                                   f"or audio_norm {audio_norm!r}")
        self.audio_features = str(audio_features)
        self.audio_norm = str(audio_norm)
        self.audio_context_s_ = self.audio_context_s[0]
        self.alphas = [float(a) for a in alphas]
        self.n_folds = int(n_folds)

    @classmethod
    def from_config(cls, config: dict | RefineParams | SynthesisParams | None, *, rate: float) -> LipRefiner:
        """A refiner with a config's ``synthesis.refine`` settings (a whole config, the ``synthesis``
        section's :class:`SynthesisParams`, or :class:`RefineParams`)."""
        if not isinstance(config, RefineParams):
            config = SynthesisParams.from_config(config, whole=True).refine
        return cls(rate=rate, **config.model_kwargs())

    def _params(self) -> dict:
        return {k: getattr(self, k) for k in ("rate", "synth_context_s", "synth_step_s", "viseme_context_s",
                                              "viseme_step_s", "phone_context_s", "phone_step_s",
                                              "audio_context_s", "audio_step_s", "audio_features",
                                              "audio_norm", "alphas", "n_folds")}

    def audio(self, prosody: np.ndarray, *, audio=None) -> np.ndarray | None:
        """This refiner's audio inputs of a clip (:func:`audio_features` with its settings);
        None when the fitted model uses no audio window."""
        if self.audio_context_s_ is None:
            return None
        return audio_features(prosody, audio=audio, rate=self.rate, features=self.audio_features,
                              norm=self.audio_norm)

    # ------------------------------------------------------------------ features
    def features(self, synthesized: np.ndarray, phone: np.ndarray, viseme: np.ndarray,
                 emotion: str | None, prosody: np.ndarray | None = None, *,
                 audio_context_s: float | None | str = "fitted") -> np.ndarray:
        """Feature matrix (T, n_features) of one utterance (module docstring).

        ``audio_context_s``: the audio window (default: the fitted ``audio_context_s_``).
        """
        audio = self.audio_context_s_ if audio_context_s == "fitted" else audio_context_s
        s = np.asarray(synthesized, dtype=np.float64)
        n = len(s)
        if len(phone) != n or len(viseme) != n:
            raise ValueError(f"labels of {len(phone)}/{len(viseme)} frames for {n} synthesized frames")
        vis = np.eye(len(_VISEMES))[viseme]
        ph = np.eye(len(PHONES) + 1)[phone]
        emo = np.zeros((n, len(EMOTIONS)))
        if emotion is not None:
            if emotion not in EMOTIONS:
                raise InputError(None, f"unknown emotion {emotion!r}")
            emo[:, EMOTIONS.index(emotion)] = 1.0
        r = self.rate
        parts = [
            _lagged(s, _offsets(self.synth_context_s, self.synth_step_s, r)),
            _lagged(vis, _offsets(self.viseme_context_s, self.viseme_step_s, r)),
            _lagged(ph, _offsets(self.phone_context_s, self.phone_step_s, r)),
            emo,
            (vis[:, :, None] * emo[:, None, :]).reshape(n, -1),
        ]
        if audio is not None:
            if prosody is None or len(prosody) != n:
                raise ValueError(f"audio features need the prosody of all {n} frames")
            pros = np.asarray(prosody, dtype=np.float64)
            parts.append(_lagged(pros, _offsets(audio, self.audio_step_s, r)))
        return np.hstack(parts)

    # ------------------------------------------------------------------ fit / predict
    def fit(self, samples: Sequence[Sample], *, basis: np.ndarray | None = None) -> LipRefiner:
        """Learn the refinement from leave-one-sentence-out syntheses.

        Parameters
        ----------
        samples : sequence of Sample
        basis : ndarray (D, k), optional
            Data-space direction of each component (``GroupModel.motion_basis_``): the
            cross-validation then scores marker RMSE in mm.
        """
        if not samples:
            raise InputError(None, "no training utterances to learn the lip refinement from")
        k = samples[0].synthesized.shape[1]
        keep, ys, gs = [], [], []
        for smp in samples:
            if smp.synthesized.shape[1] != k or smp.recorded.shape != smp.synthesized.shape:
                raise ValueError("synthesized and recorded components must have the same shape")
            ok = np.isfinite(smp.recorded).all(axis=1) & np.isfinite(smp.synthesized).all(axis=1)
            keep.append(ok)
            ys.append(smp.recorded[ok])
            gs.append(np.full(int(ok.sum()), smp.group, dtype=object))
        y, g = np.vstack(ys), np.concatenate(gs)
        s0 = np.vstack([smp.synthesized[ok] for smp, ok in zip(samples, keep)])

        def design(audio):
            return np.vstack([self.features(smp.synthesized, smp.phone, smp.viseme, smp.emotion, smp.prosody,
                                            audio_context_s=audio)[ok] for smp, ok in zip(samples, keep)])

        metric = np.eye(k) if basis is None else basis.T @ basis  # coefficient error -> squared mm

        def score(err: np.ndarray) -> float:
            n_markers = 1 if basis is None else basis.shape[0] // 3
            return float(np.sqrt(np.einsum("ij,jk,ik->", err, metric, err) / (len(err) * n_markers)))

        groups = sorted(set(g))
        n_folds = min(self.n_folds, len(groups))
        cv: dict[str, float] = {"unrefined": round(score(y - s0), 4)}

        def key(a, audio):
            return f"{a:g}" if audio is None else f"{a:g}/audio {audio:g}"

        grid = [(a, audio) for audio in self.audio_context_s for a in self.alphas]
        if n_folds >= 2 and len(grid) > 1:
            fold_of = {grp: i % n_folds for i, grp in enumerate(groups)}
            fold = np.array([fold_of[v] for v in g])
            for audio in self.audio_context_s:
                x = design(audio)
                err = {a: np.zeros_like(y) for a in self.alphas}
                for f in range(n_folds):
                    tr, te = fold != f, fold == f
                    mean, scale, xtx, xty, ym = _normal_equations(x[tr], y[tr])
                    xte = (x[te] - mean) / scale
                    for a in self.alphas:
                        w = np.linalg.solve(xtx + a * np.eye(len(xtx)), xty)
                        err[a][te] = y[te] - (xte @ w + ym)
                for a in self.alphas:
                    cv[key(a, audio)] = round(score(err[a]), 4)
            self.alpha_, self.audio_context_s_ = min(grid, key=lambda c: cv[key(*c)])
            # a database too small or too varied to learn from: the synthesis is kept as it is
            self.identity_ = bool(cv[key(self.alpha_, self.audio_context_s_)] >= cv["unrefined"])
        else:
            self.alpha_, self.audio_context_s_ = grid[len(grid) // 2]
            self.identity_ = False
        x = design(self.audio_context_s_)
        self.mean_, self.scale_, xtx, xty, self.intercept_ = _normal_equations(x, y)
        self.coef_ = np.linalg.solve(xtx + self.alpha_ * np.eye(len(xtx)), xty)
        self.cv_rmse_ = cv
        self.n_components_ = int(k)
        self.n_frames_ = int(len(x))
        log.info("lip refinement: %d frames of %d utterances, %d features; CV RMSE %s; alpha %g, "
                 "audio %s%s",
                 len(x), len(samples), x.shape[1], cv, self.alpha_, self.audio_context_s_,
                 " (no better than the synthesis itself: off)" if self.identity_ else "")
        return self

    def predict(self, synthesized: np.ndarray, phone: np.ndarray, viseme: np.ndarray,
                emotion: str | None, prosody: np.ndarray | None = None) -> np.ndarray:
        """Refined lip components (T, k) of one synthesized utterance (``prosody`` (T, d): the
        clip's audio features at the motion rate, :meth:`audio`; needed when an audio window was
        chosen)."""
        if not hasattr(self, "coef_"):
            raise RuntimeError("LipRefiner is not fitted")
        s = np.asarray(synthesized, dtype=np.float64)
        if s.ndim != 2 or s.shape[1] != self.n_components_:
            raise ValueError(f"synthesized components must be (T, {self.n_components_}), got {s.shape}")
        if self.identity_:
            return s.copy()
        x = (self.features(s, phone, viseme, emotion, prosody) - self.mean_) / self.scale_
        return x @ self.coef_ + self.intercept_

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> None:
        meta = {"params": self._params(), "alpha": self.alpha_, "audio_context_s": self.audio_context_s_,
                "identity": self.identity_,
                "cv_rmse": self.cv_rmse_,
                "n_components": self.n_components_, "n_frames": self.n_frames_,
                "phones": list(PHONES), "visemes": list(_VISEMES), "emotions": list(EMOTIONS)}
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, mean=self.mean_, scale=self.scale_, coef=self.coef_, intercept=self.intercept_,
                         meta=np.array(json.dumps(meta)))

    @classmethod
    def load(cls, path: str | os.PathLike) -> LipRefiner:
        from animepipe.checks import reading, require_finite

        with reading(path, "lip refinement model"), np.load(Path(path), allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: np.asarray(z[k], dtype=np.float64)
                      for k in ("mean", "scale", "coef", "intercept")}
        require_finite(path, "lip refinement model", arrays)
        if not isinstance(meta, dict):
            raise InputError(path, "damaged lip refinement model: its meta is not an object")
        if (meta.get("phones"), meta.get("visemes"), meta.get("emotions")) != (
                list(PHONES), list(_VISEMES), list(EMOTIONS)):
            raise InputError(path, "made with another phone, viseme or emotion set: refit it")
        with reading(path, "lip refinement model"):
            return cls._from(meta, arrays, path)

    @classmethod
    def _from(cls, meta: dict, arrays: dict, path) -> LipRefiner:
        self = cls(**{**_LEGACY_AUDIO, **meta["params"]})
        self.mean_, self.scale_, self.coef_, self.intercept_ = (arrays[k] for k in ("mean", "scale", "coef",
                                                                                   "intercept"))
        self.alpha_, self.cv_rmse_ = float(meta["alpha"]), dict(meta["cv_rmse"])
        self.identity_ = bool(meta.get("identity", False))
        self.audio_context_s_ = meta.get("audio_context_s")
        self.n_components_, self.n_frames_ = int(meta["n_components"]), int(meta["n_frames"])
        if self.coef_.shape != (len(self.mean_), self.n_components_):
            raise InputError(path, f"coefficients of shape {self.coef_.shape} do not match the features")
        return self


def _normal_equations(x: np.ndarray, y: np.ndarray):
    """Standardisation and the normal equations of centred ridge regression."""
    mean = x.mean(axis=0)
    scale = x.std(axis=0)
    scale = np.where(scale > 1e-9, scale, 1.0)  # a column that never varies (an unseen phone) stays 0
    xs = (x - mean) / scale
    ym = y.mean(axis=0)
    return mean, scale, xs.T @ xs, xs.T @ (y - ym), ym
