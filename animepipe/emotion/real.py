"""Emotion of real speech from speakers never heard: the classifier the synthesis uses on user audio.

Features (the model's ``features``): ``"compare"``, the openSMILE ComParE 2016 functionals of
the speech region (:func:`animepipe.emotion.smile.compare_features`, 6373 values, the default),
or ``"hand"``, :func:`animepipe.emotion.features.real_features` (utterance statistics,
within-utterance relative measures, eGeMAPS-style voice functionals; 549 values, the model of
the previous round). Two heads, each a multinomial logistic regression (``model="mlp"``: one
hidden layer of 64 ReLU units) on z-scored features with its own temperature:

``one_file``
    z-scores with the statistics of the clip's pitch group (the training speakers split in two
    by their median pitch; a new clip's group predicted from its features): works on one clip
    alone.
``speaker``
    z-scores with the speaker's own statistics (training: per training speaker; prediction:
    over the clips of that speaker in the batch), the unsupervised speaker adaptation. Used
    for a speaker with at least ``min_speaker_clips`` clips in the batch; it assumes the
    batch mixes emotions (a batch all in one emotion looks "neutral" to it).

The penalty ``C`` and the temperature of each head are chosen on out-of-fold logits (folds by
training speaker), so the choice never sees a test speaker and the probabilities are
calibrated for unseen speakers; the synthesis blends emotions by them. Training clips can be
joined by perturbed copies (:mod:`animepipe.emotion.augment`: other speeds, microphones, noise).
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
#: Bump when the features change (:func:`describe_real`): 3 added openSMILE ComParE on the speech region.
FEATURE_VERSION = 3
#: The feature sets of :func:`describe_real`; "compare+hand" is the two side by side.
FEATURE_SETS = ("compare", "hand", "compare+hand")
#: The emotions of the shipped model: the paper's that RAVDESS has.
REAL_CLASSES = ("neutral", "happy", "sad", "angry")
_HEADS = ("one_file", "speaker")
_SHIPPED = "real_speech.npz"


def _feature_function(features: str):
    if features == "compare+hand":  # one speech analysis for both
        from animepipe.emotion.classify import speech_analysis
        from animepipe.emotion.features import real_features
        from animepipe.emotion.smile import compare_features

        def both(x):
            an = speech_analysis(x)
            return np.concatenate([compare_features(x, analysis=an), real_features(x, analysis=an)])

        return both
    if features == "compare":
        from animepipe.emotion.smile import compare_features

        return compare_features
    if features == "hand":
        from animepipe.emotion.features import real_features

        return real_features
    raise ValueError(f"features must be one of {FEATURE_SETS}, not {features!r}")


def feature_columns(features: str, part: str | None) -> slice:
    """The columns of the feature set ``part`` within the set ``features`` (None: all of them)."""
    from animepipe.emotion.features import N_BEST, N_RELATIVE, N_VOICE
    from animepipe.emotion.smile import N_COMPARE

    width = {"compare": N_COMPARE, "hand": N_BEST + N_RELATIVE + N_VOICE}
    if part is None or part == features:
        return slice(None)
    parts = features.split("+")
    if part not in parts:
        raise ValueError(f"a head cannot read {part!r} features from the feature set {features!r}")
    start = sum(width[f] for f in parts[:parts.index(part)])
    return slice(start, start + width[part])


def pitch_column(features: str) -> int:
    """The column of the feature set ``features`` that holds the speaker's pitch (pitch groups)."""
    if features == "compare":
        from animepipe.emotion.smile import COMPARE_PITCH

        return COMPARE_PITCH
    if features == "hand":
        from animepipe.emotion.features import PITCH_MEDIAN

        return PITCH_MEDIAN
    raise ValueError(f"features must be one of {FEATURE_SETS}, not {features!r}")


def describe_real(audios: Sequence[Audio], *, features: str = "compare") -> np.ndarray:
    """The features of each clip, shape (n_clips, n_features).

    Parameters
    ----------
    audios : sequence of Audio
        Any rate (resampled to 16 kHz), channels averaged.
    features : {"compare", "hand", "compare+hand"}
        :func:`~animepipe.emotion.smile.compare_features` (6373 columns),
        :func:`~animepipe.emotion.features.real_features` (549) or both side by side.
    """
    from animepipe.emotion.classify import _prepare

    fn = _feature_function(features)
    if len(audios) == 0:
        raise InputError(None, "no audio clips given")
    return np.stack([fn(_prepare(a, i))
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


def pitch_groups(pitch: np.ndarray) -> np.ndarray:
    """Two groups of speakers by their median pitch: the exact 1-D 2-means split.

    Parameters
    ----------
    pitch : ndarray, shape (n_speakers,)
        Each speaker's median pitch (semitones).

    Returns
    -------
    ndarray of int, shape (n_speakers,)
        0 for the lower group, 1 for the higher; all 0 when fewer than two speakers fall on
        either side of the best split.
    """
    order = np.argsort(pitch, kind="stable")
    v = pitch[order]
    best, cut = np.inf, 0
    for k in range(1, len(v)):
        sse = ((v[:k] - v[:k].mean()) ** 2).sum() + ((v[k:] - v[k:].mean()) ** 2).sum()
        if sse < best:
            best, cut = sse, k
    g = np.zeros(len(v), int)
    if 2 <= cut <= len(v) - 2:
        g[order[cut:]] = 1
    return g


def _row_basis(z: np.ndarray) -> np.ndarray | None:
    """Orthonormal basis (rows) of the span of the rows of ``z``, shape (rank, n_features); None
    when ``z`` has no more columns than rows (the plain fit is as cheap)."""
    if z.shape[1] <= z.shape[0]:
        return None
    _, sv, vt = np.linalg.svd(z, full_matrices=False)
    return vt[sv > sv[0] * 1e-10]


def _logistic_in_row_space(z, y, **kwargs) -> tuple[np.ndarray, np.ndarray]:
    """Binary L2 logistic regression fitted in the row space of ``z`` (see ``_fit_head``): (w, b)."""
    from sklearn.linear_model import LogisticRegression

    basis = _row_basis(z)
    m = LogisticRegression(**kwargs).fit(z if basis is None else z @ basis.T, y)
    w = np.asarray(m.coef_[0], np.float64)
    return (w if basis is None else basis.T @ w), float(m.intercept_[0])


class _Norm:
    """The ``one_file`` head's z-scoring: by the training corpus, or by the clip's pitch group.

    The group of a training clip is its speaker's (:func:`pitch_groups`); a new clip's group is
    predicted by a logistic regression on its corpus-z-scored features, since one emotional clip's
    own pitch says little about its speaker's usual pitch (an angry low voice is high).
    """

    def __init__(self, x, spk, *, groups: bool, seed: int, pitch: int):
        self.mean, self.std = x.mean(0), np.maximum(x.std(0), 1e-8)
        self.gw = self.gb = None
        if not groups:
            return
        if x.shape[1] <= pitch:
            raise ValueError(f"pitch_groups needs the speaker's pitch in column {pitch}, the "
                             f"features have {x.shape[1]} columns: use pitch_groups=False")
        names = sorted(set(spk))
        g_spk = pitch_groups(np.array([np.median(x[spk == s, pitch]) for s in names]))
        if g_spk.min() == g_spk.max():
            return
        g = g_spk[np.searchsorted(names, spk)]
        self.gw, self.gb = _logistic_in_row_space((x - self.mean) / self.std, g, C=0.05, max_iter=5000,
                                                  random_state=seed)
        self.gmean = np.stack([x[g == k].mean(0) for k in (0, 1)])
        self.gstd = np.stack([np.maximum(x[g == k].std(0), 1e-8) for k in (0, 1)])
        self.train_groups = g

    def group(self, x) -> np.ndarray:
        return (((x - self.mean) / self.std) @ self.gw + self.gb > 0).astype(int)

    def __call__(self, x, groups=None) -> np.ndarray:
        if self.gw is None:
            return (x - self.mean) / self.std
        g = self.group(x) if groups is None else groups
        return (x - self.gmean[g]) / self.gstd[g]

    def arrays(self) -> dict:
        out = {"mean": self.mean, "std": self.std}
        if self.gw is not None:
            out.update(group_w=self.gw, group_b=np.array(self.gb), group_mean=self.gmean, group_std=self.gstd)
        return out

    @classmethod
    def from_arrays(cls, z) -> _Norm:
        n = cls.__new__(cls)
        n.mean, n.std = z["mean"], z["std"]
        n.gw = n.gb = None
        if "group_w" in z:
            n.gw, n.gb = z["group_w"], float(z["group_b"])
            n.gmean, n.gstd = z["group_mean"], z["group_std"]
        return n


class RealSpeechClassifier:
    """Speaker-independent emotion classifier on :func:`describe_real` features.

    Parameters
    ----------
    features : {"compare", "hand", "compare+hand"}
        The feature set of :func:`describe_real` the model reads (``predict_proba`` computes it).
    one_file_features, speaker_features : {"compare", "hand"} or None
        The part of ``features`` each head reads (None: all of it). The shipped model reads
        ComParE one file at a time (it crosses corpora) and the hand-written features with a
        speaker's batch (they adapt better: 0.80 against 0.74 on unseen RAVDESS actors).
    model : {"logistic", "mlp"}
        Each head's classifier: a logistic regression (inverse penalty ``C``) or one hidden
        layer of ``hidden`` ReLU units (scikit-learn's MLPClassifier, L2 penalty ``alpha``).
        ``logistic`` is the default: ``mlp`` scored a few points higher one file at a time
        (leave one RAVDESS actor out, plain scikit-learn, no calibration), but each fit takes
        seconds where the logistic regression takes a fraction of one.
    hidden, alpha : int, float
        ``mlp`` only.
    C : float or sequence of float
        ``logistic`` only. Several values: each head takes the one with the best accuracy of
        its out-of-fold predictions (folds by training speaker, the calibration folds), so the
        choice never sees a test speaker.
    class_weight : {"balanced", None} or a list of them
        ``balanced`` weighs each class by the inverse of its share of the training clips
        (RAVDESS has half as many neutral clips as of each other emotion). A list: each head
        chooses, with ``C``, on the same out-of-fold accuracy.
    z_clip : float or None
        Both heads' z-scores are clipped to [-z_clip, z_clip]: a feature nearly constant in the
        training clips (many of the 6373 ComParE functionals are, within a pitch group) gives a
        new clip z-scores in the tens, which swamped the logits and made the out-of-fold
        probabilities useless for the temperature. None: no clipping (the previous model).
    pitch_groups : bool
        ``one_file`` head: z-score a clip by the statistics of its pitch group (the training
        speakers split in two by their median pitch, :func:`pitch_groups`; a new clip's group
        predicted from its features), rather than by the whole corpus: a coarse speaker
        normalisation that one clip alone allows. The pitch is the feature set's
        :func:`pitch_column`.
    neutral_threshold : float
        :meth:`predict` answers "neutral" (when it is a class) below this top probability.
    min_speaker_clips : int
        Clips of one speaker in a batch needed for the ``speaker`` head.
    calibration_folds : int
        Speaker folds of the out-of-fold logits the temperatures (and ``C``) are chosen on.
    seed : int

    Attributes
    ----------
    classes_ : list of str
    norm_ : the ``one_file`` head's z-scoring (``mean_``, ``std_``: the corpus statistics)
    layers_ : dict head -> list of (W, b)
        The network of each head, W shape (n_in, n_out): ReLU between layers, logits last.
    beta_ : dict head -> float
        Inverse temperature of each head's logits.
    C_ : dict head -> float
        The chosen ``C`` of each head (``logistic``).
    class_weight_ : dict head -> {"balanced", None}
        The chosen class weighting of each head.
    """

    def __init__(self, *, features: str = "compare", one_file_features: str | None = None,
                 speaker_features: str | None = None, model: str = "logistic", hidden: int = 64,
                 alpha: float = 10.0,
                 C: float | Sequence[float] = (0.005, 0.01, 0.02, 0.05, 0.1),
                 class_weight: str | None | Sequence[str | None] = ("balanced", None),
                 pitch_groups: bool = True, z_clip: float | None = 5.0, neutral_threshold: float = 0.4,
                 min_speaker_clips: int = 8,
                 calibration_folds: int = 4, seed: int = 0):
        if features not in FEATURE_SETS:
            raise ValueError(f"features must be one of {FEATURE_SETS}, not {features!r}")
        if model not in ("mlp", "logistic"):
            raise ValueError(f"model must be 'mlp' or 'logistic', not {model!r}")
        cws = list(class_weight) if isinstance(class_weight, (list, tuple)) else [class_weight]
        if not cws or any(cw not in ("balanced", None) for cw in cws):
            raise ValueError(f"class_weight must be 'balanced', None or a list of them, not {class_weight!r}")
        self.features = features
        self.one_file_features, self.speaker_features = one_file_features, speaker_features
        self._cols = {"one_file": feature_columns(features, one_file_features),
                      "speaker": feature_columns(features, speaker_features)}
        self.model = model
        self.hidden = int(hidden)
        self.alpha = float(alpha)
        self.C = [float(c) for c in C] if isinstance(C, (list, tuple)) else float(C)
        self.class_weight = cws if isinstance(class_weight, (list, tuple)) else class_weight
        self.pitch_groups = bool(pitch_groups)
        self.z_clip = None if z_clip is None else float(z_clip)
        self.neutral_threshold = float(neutral_threshold)
        self.min_speaker_clips = int(min_speaker_clips)
        self.calibration_folds = int(calibration_folds)
        self.seed = int(seed)

    def get_params(self) -> dict:
        return {"features": self.features, "one_file_features": self.one_file_features,
                "speaker_features": self.speaker_features, "model": self.model, "hidden": self.hidden,
                "alpha": self.alpha, "C": self.C,
                "class_weight": self.class_weight, "pitch_groups": self.pitch_groups, "z_clip": self.z_clip,
                "neutral_threshold": self.neutral_threshold,
                "min_speaker_clips": self.min_speaker_clips, "calibration_folds": self.calibration_folds,
                "seed": self.seed}

    @property
    def mean_(self) -> np.ndarray:
        return self.norm_.mean

    @property
    def std_(self) -> np.ndarray:
        return self.norm_.std

    def _estimator(self, C: float, class_weight: str | None):
        if self.model == "mlp":
            from sklearn.neural_network import MLPClassifier

            return MLPClassifier((self.hidden,), alpha=self.alpha, max_iter=2000, random_state=self.seed)
        from sklearn.linear_model import LogisticRegression

        return LogisticRegression(C=C, max_iter=5000, random_state=self.seed, class_weight=class_weight)

    def fit(self, features: np.ndarray, labels: Sequence[str], speakers: Sequence, *,
            classes: Sequence[str] | None = None,
            augmented: Sequence[np.ndarray] = ()) -> RealSpeechClassifier:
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
        augmented : sequence of ndarray, each shape (n, n_features)
            Features of perturbed copies of the clips (:mod:`animepipe.emotion.augment`), row i
            a copy of clip i: more training clips, each copy a speaker of its own for the
            ``speaker`` head, in its original speaker's calibration fold, and never scored.
        """
        from threadpoolctl import threadpool_limits

        with threadpool_limits(1):  # small problems: BLAS threads cost more than they give
            return self._fit(features, labels, speakers, classes, augmented)

    def _fit(self, features, labels, speakers, classes, augmented):
        from sklearn.model_selection import GroupKFold

        x = np.asarray(features, dtype=np.float64)
        labels = np.asarray([str(v) for v in labels], dtype=object)
        spk = np.asarray([str(s) for s in speakers], dtype=object)
        if not (x.shape[0] == labels.shape[0] == spk.shape[0]):
            raise ValueError(f"{x.shape[0]} clips, {labels.shape[0]} labels, {spk.shape[0]} speakers")
        aug = [np.asarray(a, dtype=np.float64) for a in augmented]
        if any(a.shape != x.shape for a in aug):
            raise ValueError(f"augmented copies must each be shaped like the features {x.shape}")
        self.classes_ = [str(c) for c in (classes if classes is not None else sorted(set(labels)))]
        unknown = sorted(set(labels) - set(self.classes_))
        if unknown:
            raise ValueError(f"labels {unknown} are not among classes {self.classes_}")
        n_spk = len(set(spk))
        if n_spk < 2 or len(set(labels)) < 2:
            raise InputError(None, f"need clips of at least two speakers and two emotions, got {n_spk} "
                                   f"speakers and {len(set(labels))} emotions")
        y = np.array([self.classes_.index(v) for v in labels])
        n = x.shape[0]
        xa = np.vstack([x, *aug])
        ya = np.tile(y, 1 + len(aug))
        spk_a = np.concatenate([spk] + [np.array([f"{s}|copy{c}" for s in spk], dtype=object)
                                        for c in range(len(aug))])
        orig = np.tile(spk, 1 + len(aug))  # the calibration folds: a copy goes with its speaker
        scored = np.arange(xa.shape[0]) < n
        folds = list(GroupKFold(n_splits=min(self.calibration_folds, n_spk)).split(xa, ya, orig))
        cs = self.C if isinstance(self.C, list) else [self.C]
        cws = self.class_weight if isinstance(self.class_weight, list) else [self.class_weight]
        grid = [(c, cw) for cw in cws for c in cs]
        if self.model == "mlp":  # neither C nor class weights
            grid = grid[:1]

        def one_file_inputs(tr, te):
            """Inputs of the clips ``te`` with the z-scoring fitted on ``tr`` alone (groups predicted)."""
            norm = _Norm(xa[tr], orig[tr], groups=self.pitch_groups, seed=self.seed, pitch=pitch)
            return self._clip(norm(xa[tr], getattr(norm, "train_groups", None))), self._clip(norm(xa[te]))

        if "+" in self.features and x.shape[1] != sum(
                feature_columns(self.features, f).stop - feature_columns(self.features, f).start
                for f in self.features.split("+")):
            raise ValueError(f"{x.shape[1]} columns are not the {self.features!r} features")
        self.n_features_ = x.shape[1]
        xs = xa[:, self._cols["speaker"]]
        xa = xa[:, self._cols["one_file"]]
        pitch = pitch_column(self.one_file_features or self.features) if self.pitch_groups else 0
        speaker_z = self._clip(speaker_zscores(xs, spk_a)[0])
        self.norm_ = _Norm(xa, orig, groups=self.pitch_groups, seed=self.seed, pitch=pitch)
        full = {"one_file": self._clip(self.norm_(xa, getattr(self.norm_, "train_groups", None))),
                "speaker": speaker_z}
        self.layers_, self.beta_, self.C_, self.class_weight_ = {}, {}, {}, {}
        for head in _HEADS:
            oof = {g: np.zeros((xa.shape[0], len(self.classes_))) for g in grid}
            for tr, te in folds:
                ztr, zte = one_file_inputs(tr, te) if head == "one_file" else (speaker_z[tr], speaker_z[te])
                basis = _row_basis(ztr) if self.model == "logistic" else None
                for g in grid:
                    oof[g][te] = self._logits(self._fit_head(ztr, ya[tr], *g, basis=basis), zte)
            # the best out-of-fold accuracy on the real clips; ties to the stronger penalty
            acc = [np.mean(oof[g][scored].argmax(1) == ya[scored]) for g in grid]
            g = grid[int(np.argmax(acc))]
            self.C_[head], self.class_weight_[head] = g
            self.layers_[head] = self._fit_head(full[head], ya, *g, basis=_row_basis(full[head]))
            self.beta_[head] = _fit_temperature(oof[g][scored], ya[scored])
        return self

    def _fit_head(self, z, y, C, class_weight, *, basis: np.ndarray | None = None) -> list:
        """The fitted head as layers; logits of a class absent from ``y`` stay at -1000 (never chosen).

        ``logistic`` with more features than clips is fitted in the clips' row space: with an
        L2 penalty the weights lie in the span of the training rows (the gradient does), so the
        regression on the coordinates ``z @ V.T`` (``V`` an orthonormal basis of that span,
        from the SVD of ``z``) has the same optimum, ``w = V.T @ a``, at a fraction of the cost
        (6373 ComParE columns, about 300 clips). ``basis``: :func:`_row_basis` of ``z`` (None:
        the plain fit).
        """
        k = len(self.classes_)
        if self.model != "logistic":
            basis = None
        zin = z if basis is None else z @ basis.T
        m = self._estimator(C, class_weight).fit(zin, y)
        if self.model == "mlp":
            layers = [(np.asarray(w, np.float64), np.asarray(b, np.float64))
                      for w, b in zip(m.coefs_, m.intercepts_)]
        else:
            w = np.asarray(m.coef_, np.float64).T
            layers = [(w if basis is None else basis.T @ w, np.asarray(m.intercept_, np.float64))]
        w, b = layers[-1]
        if w.shape[1] == 1:  # two classes: one logistic output, the logits (0, f)
            w, b = np.hstack([np.zeros_like(w), w]), np.concatenate([[0.0], b])
        wk, bk = np.zeros((w.shape[0], k)), np.full(k, -1e3)
        wk[:, m.classes_], bk[m.classes_] = w, b
        layers[-1] = (wk, bk)
        # the numpy forward pass must be scikit-learn's, or a saved model would mean something else
        ref = m.predict_proba(zin)
        mine = _softmax(self._logits(layers, z))[:, m.classes_]
        if not np.allclose(mine, ref, rtol=0, atol=1e-6):
            raise RuntimeError(f"numpy forward pass disagrees with scikit-learn by "
                               f"{np.abs(mine - ref).max():.3g}")
        return layers

    def _clip(self, z: np.ndarray) -> np.ndarray:
        return z if self.z_clip is None else np.clip(z, -self.z_clip, self.z_clip)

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
        if x.ndim != 2 or x.shape[1] != self.n_features_:
            raise ValueError(f"features must be (n, {self.n_features_}), not {x.shape}")
        z = self._clip(self.norm_(x[:, self._cols["one_file"]]))
        proba = _softmax(self.beta_["one_file"] * self._logits(self.layers_["one_file"], z))
        if speakers is not None:
            spk = np.asarray([str(s) for s in speakers], dtype=object)
            if spk.shape[0] != x.shape[0]:
                raise ValueError(f"{spk.shape[0]} speakers for {x.shape[0]} clips")
            z, adapted = speaker_zscores(x[:, self._cols["speaker"]], spk, min_clips=self.min_speaker_clips)
            if adapted.any():
                proba[adapted] = _softmax(self.beta_["speaker"] * self._logits(self.layers_["speaker"],
                                                                               self._clip(z[adapted])))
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
        return self.predict_proba_features(describe_real(audios, features=self.features), speakers=speakers)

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
                "classes": self.classes_, "beta": self.beta_, "C": self.C_,
                "class_weight": self.class_weight_, "n_features": self.n_features_, "meta": meta or {}}
        arrays = {"info": np.array(json.dumps(info, sort_keys=True)), **self.norm_.arrays()}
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
            model.n_features_ = int(info["n_features"])
            model.beta_ = {h: float(info["beta"][h]) for h in _HEADS}
            model.C_ = {h: float(info["C"][h]) for h in _HEADS}
            model.class_weight_ = {h: info["class_weight"][h] for h in _HEADS}
            model.norm_ = _Norm.from_arrays(z)
            model.layers_ = {h: [(z[f"{h}_w{i}"], z[f"{h}_b{i}"]) for i in range(sum(
                k.startswith(f"{h}_w") for k in z.files))] for h in _HEADS}
            model.meta_ = info.get("meta", {})
        return model


def shipped_params(features: str = "compare") -> dict:
    """The feature parameters of the shipped model (``features="compare"``) or of the previous one ("hand").

    ``compare``: ComParE for one file at a time (it crosses corpora: Urdu UAR 0.47 against 0.38 of
    the hand-written features), the hand-written features for a speaker's batch (0.80 against
    0.74 on unseen RAVDESS actors), both computed for every clip.
    """
    if features == "compare":
        return {"features": "compare+hand", "one_file_features": "compare", "speaker_features": "hand"}
    if features == "hand":
        return {"features": "hand", "z_clip": None}
    raise ValueError(f"features must be 'compare' or 'hand', not {features!r}")


def describe_perturbed(audios: Sequence[Audio], keys: Sequence[str], *, seed: int = 0,
                       copies: int = 1, features: str = "compare") -> list[np.ndarray]:
    """Features of perturbed copies of clips (:func:`animepipe.emotion.augment.perturbed_copies`).

    Parameters
    ----------
    audios : sequence of Audio, length n
    keys : sequence of str, length n
        A stable name of each clip (e.g. its file name): its copies are drawn from
        ``crc32(key)``, so the same clip gets the same copies in any list.
    seed : int
    copies : int
    features : {"compare", "hand"}
        The feature set (:func:`describe_real`).

    Returns
    -------
    list of ``copies`` ndarrays, each shape (n, n_features)
        Row i of array c: copy c of clip i.
    """
    import zlib

    from animepipe.emotion.augment import perturbed_copies
    from animepipe.emotion.classify import _prepare

    fn = _feature_function(features)
    if len(audios) != len(keys):
        raise ValueError(f"{len(audios)} clips, {len(keys)} keys")
    out: list[list[np.ndarray]] = [[] for _ in range(copies)]
    for i, a in progress(list(enumerate(audios)), desc="perturbed copies", unit="clips"):
        ys = perturbed_copies(_prepare(a, i), seed=seed, index=zlib.crc32(str(keys[i]).encode()),
                              copies=copies)
        for c, y in enumerate(ys):
            out[c].append(fn(y))
    return [np.stack(v) for v in out]


def fit_ravdess(root: str | os.PathLike, *, actors: Sequence[int] = tuple(range(1, 13)),
                classes: Sequence[str] = REAL_CLASSES, augment: int = 0, **params) -> RealSpeechClassifier:
    """The real-speech model on RAVDESS clips of ``actors`` and ``classes`` under ``root``.

    ``augment`` perturbed copies of each clip join the training clips (:func:`describe_perturbed`,
    seeded by the model's ``seed``). The model's ``meta_`` lists the training files (names
    relative to ``root``) and ``augment``.
    """
    from animepipe.audio import read_audio
    from animepipe.emotion.table1 import ravdess_table

    tab = ravdess_table(root, actors=actors, emotions=classes)
    audios = [read_audio(p) for p in tab["path"]]
    model = RealSpeechClassifier(**params)
    x = describe_real(audios, features=model.features)
    aug = describe_perturbed(audios, [Path(p).name for p in tab["path"]], seed=model.seed,
                             copies=augment, features=model.features) if augment else []
    model.fit(x, tab["emotion"], [f"actor{a:02d}" for a in tab["actor"]], classes=list(classes),
              augmented=aug)
    model.meta_ = {"corpus": "RAVDESS", "augment": int(augment),
                   "files": [str(Path(p).relative_to(root)) for p in tab["path"]]}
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
