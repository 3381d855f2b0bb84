"""Emotion of real speech from speakers never heard: the classifier the synthesis uses on user audio.

Features are :func:`animepipe.emotion.features.real_features` (utterance statistics plus
within-utterance relative measures). Two heads, each a multinomial logistic regression
(``model="mlp"``: one hidden layer of 64 ReLU units) on z-scored features with its own
temperature:

``one_file``
    z-scores with the training corpus's mean and standard deviation: works on one clip alone.
``speaker``
    z-scores with the speaker's own statistics (training: per training speaker; prediction:
    over the clips of that speaker in the batch), the unsupervised speaker adaptation. Used
    for a speaker with at least ``min_speaker_clips`` clips in the batch; it assumes the
    batch mixes emotions (a batch all in one emotion looks "neutral" to it).

The temperature of each head is fitted on out-of-fold logits (folds by training speaker), so
the probabilities are calibrated for unseen speakers; the synthesis blends emotions by them.
:meth:`RealSpeechClassifier.predict` answers ``"neutral"`` when no class reaches
``neutral_threshold``. The fitted model is a handful of arrays, saved as ``.npz`` (no pickle);
:func:`load_real_speech_classifier` reads the one shipped in ``animepipe/emotion/data/``,
fitted on RAVDESS actors 01-12 (``animepipe emotion-real-fit`` refits it).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from animepipe.atomic import atomic_path
from animepipe.audio import Audio
from animepipe.errors import InputError
from animepipe.progress import progress

FORMAT = "animepipe.emotion_real"
#: Bump when :func:`animepipe.emotion.features.real_features` changes.
FEATURE_VERSION = 1
#: The emotions of the shipped model: the paper's that RAVDESS has.
REAL_CLASSES = ("neutral", "happy", "sad", "angry")
_HEADS = ("one_file", "speaker")
_SHIPPED = "real_speech.npz"


def describe_real(audios: Sequence[Audio]) -> np.ndarray:
    """:func:`~animepipe.emotion.features.real_features` of each clip, shape (n_clips, n_features)."""
    from animepipe.emotion.classify import _prepare
    from animepipe.emotion.features import real_features

    if len(audios) == 0:
        raise InputError(None, "no audio clips given")
    return np.stack([real_features(_prepare(a, i))
                     for i, a in progress(list(enumerate(audios)), desc="features", unit="clips")])


def _softmax(z: np.ndarray) -> np.ndarray:
    z = np.exp(z - z.max(axis=1, keepdims=True))
    return z / z.sum(axis=1, keepdims=True)


def _fit_temperature(logits: np.ndarray, y: np.ndarray) -> float:
    """Inverse temperature minimising the negative log-likelihood of ``y`` under softmax(beta * logits)."""
    from scipy.optimize import minimize_scalar

    def nll(log_beta):
        z = np.exp(log_beta) * logits
        z = z - z.max(axis=1, keepdims=True)
        return float(np.mean(np.log(np.exp(z).sum(axis=1)) - z[np.arange(len(y)), y]))

    return float(np.exp(minimize_scalar(nll, bounds=(-5.0, 3.0), method="bounded").x))


def speaker_zscores(x: np.ndarray, speakers: np.ndarray, *,
                    min_clips: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Rows z-scored by their speaker's statistics where the speaker has ``min_clips`` or more.

    Returns
    -------
    z : ndarray, shape like ``x``
        NaN rows for the speakers with too few clips.
    adapted : ndarray of bool, shape (n,)
    """
    z = np.full_like(x, np.nan, dtype=np.float64)
    adapted = np.zeros(x.shape[0], bool)
    for s in np.unique(speakers):
        rows = speakers == s
        if rows.sum() >= min_clips:
            z[rows] = (x[rows] - x[rows].mean(0)) / np.maximum(x[rows].std(0), 1e-8)
            adapted |= rows
    return z, adapted


def expected_calibration_error(proba: np.ndarray, y: np.ndarray, *, n_bins: int = 10) -> float:
    """Expected calibration error of the most probable class (equal-width confidence bins).

    Parameters
    ----------
    proba : ndarray, shape (n, k)
    y : ndarray of int, shape (n,)
        True class indices.
    """
    conf, pred = proba.max(1), proba.argmax(1)
    right = pred == y
    bins = np.minimum((conf * n_bins).astype(int), n_bins - 1)
    err = 0.0
    for b in range(n_bins):
        m = bins == b
        if m.any():
            err += m.mean() * abs(right[m].mean() - conf[m].mean())
    return float(err)


class RealSpeechClassifier:
    """Speaker-independent emotion classifier on :func:`describe_real` features.

    Parameters
    ----------
    model : {"mlp", "logistic"}
        Each head's classifier: one hidden layer of ``hidden`` ReLU units (scikit-learn's
        MLPClassifier, L2 penalty ``alpha``), or a logistic regression (inverse penalty ``C``).
        ``logistic`` is the default: ``mlp`` scored a few points higher one file at a time
        (leave one RAVDESS actor out, plain scikit-learn, no calibration), but each fit takes
        seconds where the logistic regression takes a fraction of one.
    hidden, alpha : int, float
        ``mlp`` only.
    C : float
        ``logistic`` only.
    neutral_threshold : float
        :meth:`predict` answers "neutral" (when it is a class) below this top probability.
    min_speaker_clips : int
        Clips of one speaker in a batch needed for the ``speaker`` head.
    calibration_folds : int
        Speaker folds of the out-of-fold logits the temperatures are fitted on.
    seed : int

    Attributes
    ----------
    classes_ : list of str
    mean_, std_ : ndarray, shape (n_features,)
        Training statistics of the ``one_file`` head.
    layers_ : dict head -> list of (W, b)
        The network of each head, W shape (n_in, n_out): ReLU between layers, logits last.
    beta_ : dict head -> float
        Inverse temperature of each head's logits.
    """

    def __init__(self, *, model: str = "logistic", hidden: int = 64, alpha: float = 10.0, C: float = 0.05,
                 neutral_threshold: float = 0.4, min_speaker_clips: int = 8, calibration_folds: int = 4,
                 seed: int = 0):
        if model not in ("mlp", "logistic"):
            raise ValueError(f"model must be 'mlp' or 'logistic', not {model!r}")
        self.model = model
        self.hidden = int(hidden)
        self.alpha = float(alpha)
        self.C = float(C)
        self.neutral_threshold = float(neutral_threshold)
        self.min_speaker_clips = int(min_speaker_clips)
        self.calibration_folds = int(calibration_folds)
        self.seed = int(seed)

    def get_params(self) -> dict:
        return {"model": self.model, "hidden": self.hidden, "alpha": self.alpha, "C": self.C,
                "neutral_threshold": self.neutral_threshold,
                "min_speaker_clips": self.min_speaker_clips, "calibration_folds": self.calibration_folds,
                "seed": self.seed}

    def _estimator(self):
        if self.model == "mlp":
            from sklearn.neural_network import MLPClassifier

            return MLPClassifier((self.hidden,), alpha=self.alpha, max_iter=2000, random_state=self.seed)
        from sklearn.linear_model import LogisticRegression

        return LogisticRegression(C=self.C, max_iter=5000, random_state=self.seed)

    def fit(self, features: np.ndarray, labels: Sequence[str], speakers: Sequence, *,
            classes: Sequence[str] | None = None) -> RealSpeechClassifier:
        """Fit both heads.

        Parameters
        ----------
        features : ndarray, shape (n, n_features)
            :func:`describe_real` of the training clips.
        labels : sequence of str, length n
        speakers : sequence, length n
            Training speaker of each clip (per-speaker statistics and calibration folds); at
            least two speakers.
        classes : sequence of str, optional
            Class order; default the sorted labels.
        """
        from sklearn.model_selection import GroupKFold

        x = np.asarray(features, dtype=np.float64)
        labels = np.asarray([str(v) for v in labels], dtype=object)
        spk = np.asarray([str(s) for s in speakers], dtype=object)
        if not (x.shape[0] == labels.shape[0] == spk.shape[0]):
            raise ValueError(f"{x.shape[0]} clips, {labels.shape[0]} labels, {spk.shape[0]} speakers")
        self.classes_ = [str(c) for c in (classes if classes is not None else sorted(set(labels)))]
        unknown = sorted(set(labels) - set(self.classes_))
        if unknown:
            raise ValueError(f"labels {unknown} are not among classes {self.classes_}")
        n_spk = len(set(spk))
        if n_spk < 2 or len(set(labels)) < 2:
            raise InputError(None, f"need clips of at least two speakers and two emotions, got {n_spk} "
                                   f"speakers and {len(set(labels))} emotions")
        y = np.array([self.classes_.index(v) for v in labels])
        self.mean_, self.std_ = x.mean(0), np.maximum(x.std(0), 1e-8)
        inputs = {"one_file": (x - self.mean_) / self.std_, "speaker": speaker_zscores(x, spk)[0]}
        self.layers_, self.beta_ = {}, {}
        folds = list(GroupKFold(n_splits=min(self.calibration_folds, n_spk)).split(x, y, spk))
        for head, z in inputs.items():
            oof = np.zeros((x.shape[0], len(self.classes_)))
            for tr, te in folds:
                oof[te] = self._logits(self._fit_head(z[tr], y[tr]), z[te])
            self.layers_[head] = self._fit_head(z, y)
            self.beta_[head] = _fit_temperature(oof, y)
        return self

    def _fit_head(self, z, y) -> list:
        """The fitted head as layers; logits of a class absent from ``y`` stay at -1000 (never chosen)."""
        k = len(self.classes_)
        m = self._estimator().fit(z, y)
        if self.model == "mlp":
            layers = [(np.asarray(w, np.float64), np.asarray(b, np.float64))
                      for w, b in zip(m.coefs_, m.intercepts_)]
        else:
            layers = [(np.asarray(m.coef_, np.float64).T, np.asarray(m.intercept_, np.float64))]
        w, b = layers[-1]
        if w.shape[1] == 1:  # two classes: one logistic output, the logits (0, f)
            w, b = np.hstack([np.zeros_like(w), w]), np.concatenate([[0.0], b])
        wk, bk = np.zeros((w.shape[0], k)), np.full(k, -1e3)
        wk[:, m.classes_], bk[m.classes_] = w, b
        layers[-1] = (wk, bk)
        # the numpy forward pass must be scikit-learn's, or a saved model would mean something else
        ref = m.predict_proba(z)
        mine = _softmax(self._logits(layers, z))[:, m.classes_]
        if not np.allclose(mine, ref, rtol=0, atol=1e-6):
            raise RuntimeError(f"numpy forward pass disagrees with scikit-learn by "
                               f"{np.abs(mine - ref).max():.3g}")
        return layers

    @staticmethod
    def _logits(layers, z):
        h = z
        for i, (w, b) in enumerate(layers):
            h = h @ w + b
            if i < len(layers) - 1:
                h = np.maximum(h, 0.0)
        return h

    # ---- predict

    def predict_proba_features(self, features: np.ndarray, *, speakers: Sequence | None = None) -> np.ndarray:
        """:meth:`predict_proba` on :func:`describe_real` features."""
        if not hasattr(self, "classes_"):
            raise RuntimeError("RealSpeechClassifier is not fitted")
        x = np.asarray(features, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.mean_.shape[0]:
            raise ValueError(f"features must be (n, {self.mean_.shape[0]}), not {x.shape}")
        proba = _softmax(self.beta_["one_file"] * self._logits(self.layers_["one_file"],
                                                               (x - self.mean_) / self.std_))
        if speakers is not None:
            spk = np.asarray([str(s) for s in speakers], dtype=object)
            if spk.shape[0] != x.shape[0]:
                raise ValueError(f"{spk.shape[0]} speakers for {x.shape[0]} clips")
            z, adapted = speaker_zscores(x, spk, min_clips=self.min_speaker_clips)
            if adapted.any():
                proba[adapted] = _softmax(self.beta_["speaker"] * self._logits(self.layers_["speaker"],
                                                                               z[adapted]))
        return proba

    def predict_proba(self, audios: Sequence[Audio], *, speakers: Sequence | None = None) -> np.ndarray:
        """Calibrated per-class probabilities.

        Parameters
        ----------
        audios : sequence of Audio, length n
            Any rate (resampled to 16 kHz), channels averaged.
        speakers : sequence, length n, optional
            Speaker of each clip: a speaker with ``min_speaker_clips`` or more clips here is
            normalised by their own statistics (``speaker`` head); the others, and every clip
            without ``speakers``, one file at a time.

        Returns
        -------
        ndarray, shape (n, n_classes)
            Columns follow ``classes_``; rows sum to 1.
        """
        return self.predict_proba_features(describe_real(audios), speakers=speakers)

    def decide(self, proba: np.ndarray) -> list[str]:
        """Most probable class, or "neutral" when the top probability is below ``neutral_threshold``."""
        top = proba.argmax(1)
        out = [self.classes_[i] for i in top]
        if "neutral" in self.classes_:
            out = ["neutral" if p < self.neutral_threshold else c for c, p in zip(out, proba.max(1))]
        return out

    def predict_features(self, features: np.ndarray, *, speakers: Sequence | None = None) -> list[str]:
        return self.decide(self.predict_proba_features(features, speakers=speakers))

    def predict(self, audios: Sequence[Audio], *, speakers: Sequence | None = None) -> list[str]:
        """Emotion of each clip (see :meth:`decide`)."""
        return self.decide(self.predict_proba(audios, speakers=speakers))

    # ---- persistence

    def save(self, path: str | os.PathLike, *, meta: dict | None = None) -> None:
        """Write to ``.npz`` atomically: arrays and one JSON string (no pickle).

        ``meta`` (JSON-serialisable) is stored with the model, e.g. the training clips.
        """
        if not hasattr(self, "classes_"):
            raise RuntimeError("RealSpeechClassifier is not fitted")
        info = {"format": FORMAT, "feature_version": FEATURE_VERSION, "params": self.get_params(),
                "classes": self.classes_, "beta": self.beta_, "meta": meta or {}}
        arrays = {"info": np.array(json.dumps(info, sort_keys=True)), "mean": self.mean_, "std": self.std_}
        for h in _HEADS:
            for i, (w, b) in enumerate(self.layers_[h]):
                arrays[f"{h}_w{i}"], arrays[f"{h}_b{i}"] = w, b
        with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> RealSpeechClassifier:
        """Read a model written by :meth:`save`; InputError for other files or feature versions."""
        try:
            z = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(path, f"cannot read model: {exc}") from None
        with z:
            if "info" not in z:
                raise InputError(path, "not an animepipe real-speech emotion model")
            info = json.loads(str(z["info"]))
            if info.get("format") != FORMAT:
                raise InputError(path, "not an animepipe real-speech emotion model")
            if info["feature_version"] != FEATURE_VERSION:
                raise InputError(path, f"model has feature version {info['feature_version']}, this code "
                                       f"{FEATURE_VERSION}: refit it (animepipe emotion-real-fit)")
            model = cls(**info["params"])
            model.classes_ = list(info["classes"])
            model.beta_ = {h: float(info["beta"][h]) for h in _HEADS}
            model.mean_, model.std_ = z["mean"], z["std"]
            model.layers_ = {h: [(z[f"{h}_w{i}"], z[f"{h}_b{i}"]) for i in range(sum(
                k.startswith(f"{h}_w") for k in z.files))] for h in _HEADS}
            model.meta_ = info.get("meta", {})
        return model


def fit_ravdess(root: str | os.PathLike, *, actors: Sequence[int] = tuple(range(1, 13)),
                classes: Sequence[str] = REAL_CLASSES, **params) -> RealSpeechClassifier:
    """The real-speech model on RAVDESS clips of ``actors`` and ``classes`` under ``root``.

    The model's ``meta_`` lists the training files (names relative to ``root``).
    """
    from animepipe.audio import read_audio
    from animepipe.emotion.table1 import ravdess_table

    tab = ravdess_table(root, actors=actors, emotions=classes)
    x = describe_real([read_audio(p) for p in tab["path"]])
    model = RealSpeechClassifier(**params).fit(x, tab["emotion"], [f"actor{a:02d}" for a in tab["actor"]],
                                               classes=list(classes))
    model.meta_ = {"corpus": "RAVDESS", "files": [str(Path(p).relative_to(root)) for p in tab["path"]]}
    return model


def shipped_model_path():
    """The packaged model's resource (an ``importlib.resources`` Traversable)."""
    from importlib.resources import files

    return files("animepipe.emotion") / "data" / _SHIPPED


def load_real_speech_classifier() -> RealSpeechClassifier:
    """The shipped real-speech model (RAVDESS actors 01-12; neutral, happy, sad, angry)."""
    from importlib.resources import as_file

    with as_file(shipped_model_path()) as p:
        return RealSpeechClassifier.load(p)
