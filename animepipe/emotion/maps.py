"""Emotion mapping between emotion spaces (paper section 5; Cao et al. 2003 for the split).

The face motion (upper + lips markers, head coordinates, mm) is decomposed with ICA into
independent components. Following Cao et al. (2003) the components split into *speech*
(content) components, which stay alike when one sentence is spoken in different emotions, and
*emotion* (style) components, whose distribution changes with the emotion. For every ordered
pair of emotions (i, j) the emotion components of the training pairs are time-aligned by DTW
on the speech components and an RBF map ``e_j = F_ij(e_i)`` is learned from the aligned
samples (paper eq. 7-8: identity plus Gaussian RBFs of width d, the distance between the two
closest samples, coefficients by LU, samples reduced to 250 K-means centres).

Applying a map replaces a motion's emotion components by their mapped values and keeps its
speech components unchanged (and, with ``keep_residual``, whatever the ICA basis leaves out).

Beyond the paper (each switchable in the config's ``emotion_map`` section): a least-squares
offset under the RBFs (``linear``), the change evaluated at inputs clipped to the training
range (``clip``), a wider, regularised kernel (``width_scale``, ``ridge``), the face rebuilt
from the components alone (``keep_residual: false``), the wanted emotion per time span
blended over ``blend_s`` seconds, and an intensity in [0, 1].

Why the paper's width leaves the RBFs idle: d, the distance between the two closest of 250
centres, is small against the typical spacing (on the cleaned demo tracks a centre's nearest
neighbour lies 1.6 d away, where the kernel is 0.08; a held-out frame's strongest kernel is
about 0.12), so on a new sentence the map is the identity plus the offset, i.e. a mean
shift. Aligned frames are noisy (take-to-take variation, alignment errors, sensor noise):
exact interpolation of 250 noisy centre targets does not generalise either. A width some
ten times larger with a ridge of the order of the kernel's diagonal turns the map into a
kernel ridge regression of the change on the source's emotion components, which does carry
over to new sentences (``animepipe bench emotion-map`` scores both against a mean shift;
the config's settings were chosen by cross-validation over training sentences,
:func:`animepipe.evaluation.emotion_map.cross_validate`).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable, Mapping, Sequence
from itertools import product

import h5py
import numpy as np

from animepipe.atomic import atomic_path
from animepipe.errors import InputError
from animepipe.progress import progress
from animepipe.track import Track, interp_gaps
from animepipe.vocab import EMOTIONS

log = logging.getLogger(__name__)

FORMAT = "animepipe.emotion.maps/1"

#: Motion groups the maps act on; the head group's rigid motion is left alone.
FACE_GROUPS = ("upper", "lips")

#: A time span of wanted emotion: (start s, end s, emotion, intensity in [0, 1]).
Span = tuple[float, float, str, float]


# ----------------------------------------------------------------------------- helpers
def face_names(track: Track) -> list[str]:
    """Labels of the face markers (upper then lips groups) of a track, in track order."""
    missing = [g for g in FACE_GROUPS if g not in track.groups]
    if missing:
        raise InputError(track.meta.get("utterance"), f"track has no motion group(s) {missing}")
    wanted = {n for g in FACE_GROUPS for n in track.groups[g]}
    return [n for n in track.names if n in wanted]


def fill_gaps(x: np.ndarray, *, source: str | None = None) -> np.ndarray:
    """Linear interpolation of NaN gaps along time, ends held; shape (n_frames, n_features).

    Only used to project a motion onto the components; the gaps themselves are kept in outputs.
    """
    bad = np.isnan(x)
    empty = np.flatnonzero(bad.all(axis=0))
    if len(empty):
        raise InputError(source, f"feature column {empty[0]} has no valid frame")
    return interp_gaps(x, bad)


def face_matrix(track: Track, names: Sequence[str]) -> np.ndarray:
    """Face markers of ``track`` as (n_frames, 3 * n_face) mm, NaN gaps filled for projection."""
    try:
        idx = track.index(list(names))
    except KeyError as exc:
        raise InputError(track.meta.get("utterance"), f"track lacks face marker: {exc.args[0]}") from None
    return fill_gaps(track.markers[:, idx].reshape(track.n_frames, -1), source=track.meta.get("utterance"))


def default_dtw() -> Callable[[np.ndarray, np.ndarray], tuple[float, np.ndarray]]:
    """The project's DTW, ``animepipe.dtw.dtw(x, y) -> (cost, path)``."""
    from animepipe.dtw import dtw

    return dtw


def as_path(path) -> np.ndarray:
    """A DTW warping path as an int array of shape (L, 2): rows (index in x, index in y)."""
    p = np.asarray(path, dtype=np.int64)
    if p.ndim != 2:
        raise ValueError(f"DTW path must be (L, 2) or (2, L), got shape {p.shape}")
    if p.shape[1] != 2 and p.shape[0] == 2:
        p = p.T
    return p


# ------------------------------------------------------------------ style/content split
class StyleContentSplit:
    """ICA of face motion with its components split into speech and emotion components.

    The motion is reduced by PCA to the components that keep ``variance`` of it, then
    unmixed with FastICA (fixed seed). Each component gets a criterion (Cao et al. 2003:
    emotion components are those whose distribution changes with the emotion of one
    sentence): for every sentence spoken in several emotions, the variance across emotions
    of the component's per-emotion mean relative to its mean within-emotion variance,
    averaged over sentences (``mean_term``). Components whose criterion reaches
    ``threshold`` (or the ``n_emotion`` largest, when given) are emotion components.
    The change of spread (``var_term``: variance across emotions of the log within-emotion
    variance) is reported too; with ``use_variance`` it is added to the criterion. It is off
    by default: an emotion that changes articulation gain or blink rate raises it on
    components whose level does not move, and a map of aligned frames cannot reproduce
    random events such as blinks, so such components are better kept as speech.

    Parameters
    ----------
    variance : float
        Fraction of variance the PCA reduction keeps before ICA.
    max_components : int
        Upper bound on the number of components.
    threshold : float
        Criterion from which a component is an emotion component.
    n_emotion : int, optional
        Number of emotion components (the largest criteria); overrides ``threshold``.
    use_variance : bool
        Add the change of spread (``var_term``) to the criterion.
    seed : int
        FastICA seed.

    Attributes
    ----------
    mean_ : ndarray, shape (n_features,)
        Mean face vector, mm.
    unmixing_ : ndarray, shape (n_components, n_features)
        ``u = (x - mean_) @ unmixing_.T`` (whitening included; components have unit variance).
    mixing_ : ndarray, shape (n_features, n_components)
        ``x ~ mean_ + u @ mixing_.T``, mm per unit of component.
    criterion_, mean_term_, var_term_ : ndarray, shape (n_components,)
        The split criterion and its two terms; components are ordered by decreasing criterion.
    is_emotion_ : ndarray of bool, shape (n_components,)
        True for emotion (style) components, False for speech (content) components.
    """

    def __init__(self, *, variance: float = 0.999, max_components: int = 20, threshold: float = 0.05,
                 n_emotion: int | None = None, use_variance: bool = False, seed: int = 2005):
        self.variance = variance
        self.max_components = max_components
        self.threshold = threshold
        self.n_emotion = n_emotion
        self.use_variance = use_variance
        self.seed = seed

    # ------------------------------------------------------------------ fitting
    def fit(self, motions: Sequence[np.ndarray], *, sentences: Sequence[str],
            emotions: Sequence[str]) -> StyleContentSplit:
        """Fit the ICA and the split.

        Parameters
        ----------
        motions : list of ndarray, each (n_frames_k, n_features)
            Face motions (mm, no NaN), one per take.
        sentences, emotions : list of str, same length as ``motions``
            Sentence id and emotion of each take.
        """
        from sklearn.decomposition import PCA, FastICA

        if not (len(motions) == len(sentences) == len(emotions)) or not motions:
            raise ValueError("motions, sentences and emotions must be non-empty and of equal length")
        x = np.concatenate([np.asarray(m, dtype=np.float64) for m in motions])
        pca = PCA(svd_solver="full").fit(x)
        keep = int(np.searchsorted(np.cumsum(pca.explained_variance_ratio_), self.variance) + 1)
        n = max(2, min(keep, self.max_components, x.shape[1], x.shape[0] - 1))
        ica = FastICA(n_components=n, whiten="unit-variance", random_state=self.seed, max_iter=2000,
                      tol=1e-4)
        ica.fit(x)
        unmixing, mixing = ica.components_.copy(), ica.mixing_.copy()
        # Sign convention: each component's largest marker loading is positive.
        sign = np.sign(mixing[np.argmax(np.abs(mixing), axis=0), np.arange(n)])
        sign[sign == 0] = 1.0
        self.mean_ = ica.mean_.copy()
        unmixing *= sign[:, None]
        mixing *= sign[None, :]
        u = [(np.asarray(m, dtype=np.float64) - self.mean_) @ unmixing.T for m in motions]
        mean_term, var_term = split_criterion(u, sentences=sentences, emotions=emotions)
        crit = mean_term + var_term if self.use_variance else mean_term.copy()
        order = np.argsort(-crit, kind="stable")
        self.unmixing_ = unmixing[order]
        self.mixing_ = mixing[:, order]
        self.mean_term_, self.var_term_, self.criterion_ = mean_term[order], var_term[order], crit[order]
        if self.n_emotion is not None:
            k = int(self.n_emotion)
        else:
            k = int(np.sum(self.criterion_ >= self.threshold))
        k = min(max(k, 1), n - 1)  # at least one component of each role
        self.is_emotion_ = np.arange(n) < k
        self.explained_variance_ = float(np.sum(pca.explained_variance_ratio_[:n]))
        return self

    # ----------------------------------------------------------------- transforms
    @property
    def n_components_(self) -> int:
        return self.unmixing_.shape[0]

    @property
    def emotion_index_(self) -> np.ndarray:
        return np.flatnonzero(self.is_emotion_)

    @property
    def speech_index_(self) -> np.ndarray:
        return np.flatnonzero(~self.is_emotion_)

    def transform(self, x: np.ndarray) -> np.ndarray:
        """Independent components of face motion: (n_frames, n_features) mm -> (n_frames, n_components)."""
        return (np.asarray(x, dtype=np.float64) - self.mean_) @ self.unmixing_.T

    def inverse_transform(self, u: np.ndarray) -> np.ndarray:
        """Face motion from components: (n_frames, n_components) -> (n_frames, n_features) mm."""
        return self.mean_ + np.asarray(u, dtype=np.float64) @ self.mixing_.T

    def speech(self, x: np.ndarray) -> np.ndarray:
        """Speech (content) components, shape (n_frames, n_speech)."""
        return self.transform(x)[:, self.speech_index_]

    def speech_features(self, x: np.ndarray) -> np.ndarray:
        """Speech components scaled by their marker loadings (mm), for DTW, shape (n_frames, n_speech).

        Unit-variance components would let a component that moves the markers little (noise)
        weigh as much in the alignment as the jaw; the loading's norm restores marker units.
        """
        si = self.speech_index_
        return self.transform(x)[:, si] * np.linalg.norm(self.mixing_[:, si], axis=0)

    def emotion(self, x: np.ndarray) -> np.ndarray:
        """Emotion (style) components, shape (n_frames, n_emotion)."""
        return self.transform(x)[:, self.emotion_index_]

    def table(self) -> list[dict]:
        """Per component: index, role, criterion and its terms, variance share in mm^2."""
        power = np.sum(self.mixing_ ** 2, axis=0)
        return [{"component": i, "role": "emotion" if self.is_emotion_[i] else "speech",
                 "criterion": float(self.criterion_[i]), "mean_term": float(self.mean_term_[i]),
                 "var_term": float(self.var_term_[i]), "power_mm2": float(power[i])}
                for i in range(self.n_components_)]

    # ------------------------------------------------------------------------ I/O
    def _write(self, g: h5py.Group) -> None:
        g.attrs["params"] = json.dumps({"variance": self.variance, "max_components": self.max_components,
                                        "threshold": self.threshold, "n_emotion": self.n_emotion,
                                        "use_variance": self.use_variance, "seed": self.seed}, sort_keys=True)
        g.attrs["explained_variance"] = self.explained_variance_
        for name in ("mean_", "unmixing_", "mixing_", "criterion_", "mean_term_", "var_term_"):
            g.create_dataset(name.rstrip("_"), data=getattr(self, name))
        g.create_dataset("is_emotion", data=self.is_emotion_.astype(np.uint8))

    @classmethod
    def _read(cls, g: h5py.Group) -> StyleContentSplit:
        self = cls(**json.loads(g.attrs["params"]))
        for name in ("mean_", "unmixing_", "mixing_", "criterion_", "mean_term_", "var_term_"):
            setattr(self, name, g[name.rstrip("_")][()])
        self.is_emotion_ = g["is_emotion"][()].astype(bool)
        self.explained_variance_ = float(g.attrs["explained_variance"])
        return self


def split_criterion(components: Sequence[np.ndarray], *, sentences: Sequence[str],
                    emotions: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """How strongly each component's distribution differs between emotions of one sentence.

    Parameters
    ----------
    components : list of ndarray, each (n_frames_k, n_components)
        Component time series of each take.
    sentences, emotions : list of str
        Sentence and emotion of each take; takes of one (sentence, emotion) are pooled.

    Returns
    -------
    mean_term : ndarray, shape (n_components,)
        Mean over sentences of var_emotions(mean) / mean_emotions(variance): a shift of the
        component's level with the emotion, relative to its motion within one emotion.
    var_term : ndarray, shape (n_components,)
        Mean over sentences of var_emotions(log variance): a change of its amplitude.
    """
    n = components[0].shape[1]
    groups: dict[str, dict[str, list[np.ndarray]]] = {}
    for u, s, e in zip(components, sentences, emotions):
        groups.setdefault(s, {}).setdefault(e, []).append(np.asarray(u))
    mean_terms, var_terms = [], []
    for by_emotion in groups.values():
        if len(by_emotion) < 2:
            continue
        pooled = [np.concatenate(v) for _, v in sorted(by_emotion.items())]
        m = np.array([p.mean(axis=0) for p in pooled])
        v = np.array([p.var(axis=0) for p in pooled]) + 1e-12
        mean_terms.append(m.var(axis=0) / v.mean(axis=0))
        var_terms.append(np.log(v).var(axis=0))
    if not mean_terms:
        raise ValueError("no sentence is spoken in two or more emotions: cannot split style from content")
    out_m, out_v = np.mean(mean_terms, axis=0), np.mean(var_terms, axis=0)
    assert out_m.shape == (n,)
    return out_m, out_v


# ----------------------------------------------------------------------------- RBF map
class RBFMap:
    """RBF approximation ``y = x + sum_r c_r exp(-|x - x_r|^2 / d^2)`` (paper eq. 7-8).

    The training samples are reduced to ``n_centres`` K-means centres (clusters of the
    source samples; each centre's target is the mean target of its cluster); d is the
    distance between the two closest centres (times ``width_scale``); the coefficients
    solve ``(Phi + ridge I) c = targets`` by LU decomposition: with a tiny ridge the map
    interpolates the centres (the paper), with a ridge near 1 (and a wider kernel) it is a
    regularised regression that smooths the centres' noise.

    Beyond the paper, two safeguards for motions unlike the training ones:

    * ``linear``: a term fitted by least squares to all samples is added to the identity
      before the RBFs, which then interpolate what it leaves. With the closest-pair width the
      kernels are very local, so between centres the paper's map is nearly the identity; the
      linear term carries the systematic change there. ``"offset"``: a constant shift b;
      ``"diagonal"``: a gain and shift per dimension; ``"full"``: x A + b; ``"none"``: eq. 7.
      Gains fitted to DTW-aligned samples shrink towards zero (alignment noise dilutes the
      regression), which damps the motion; the offset keeps the source's own dynamics.
    * ``clip``: the change ``F(x) - x`` is evaluated at x clipped to the range of the
      training samples, so a value never seen in training (a blink in a component that
      barely moved) gets the change of the nearest seen value instead of an extrapolation.

    Parameters
    ----------
    n_centres : int
        Number of K-means centres (the paper's 250).
    width_scale : float
        Factor on d (1 = the paper's width).
    ridge : float
        Added to the kernel matrix's diagonal (whose entries are 1): tiny keeps LU stable when
        centres nearly coincide; of order 1 it regularises the fit.
    linear : {"none", "offset", "diagonal", "full"}
        Linear term under the RBFs.
    clip : bool
        Evaluate the change at inputs clipped to the training range.
    seed : int
        K-means seed.

    Attributes
    ----------
    centres_ : ndarray, shape (n_centres, dim)
    coef_ : ndarray, shape (n_centres, dim)
    linear_ : ndarray, shape (dim + 1, dim)
        Linear term ``[x, 1] @ linear_`` (zeros with ``linear="none"``).
    low_, high_ : ndarray, shape (dim,)
        Range of the training inputs.
    width_ : float
        Kernel width d, in input units.
    """

    LINEAR = ("none", "offset", "diagonal", "full")

    def __init__(self, *, n_centres: int = 250, width_scale: float = 1.0, ridge: float = 1e-9,
                 linear: str = "offset", clip: bool = True, seed: int = 2005):
        if linear not in self.LINEAR:
            raise ValueError(f"linear must be one of {self.LINEAR}, got {linear!r}")
        self.n_centres = n_centres
        self.width_scale = width_scale
        self.ridge = ridge
        self.linear = linear
        self.clip = clip
        self.seed = seed

    def fit(self, x: np.ndarray, y: np.ndarray) -> RBFMap:
        """Learn the map from corresponding samples x (T, dim) -> y (T, dim)."""
        from scipy.linalg import lu_factor, lu_solve
        from scipy.spatial.distance import pdist
        from sklearn.cluster import KMeans

        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        if x.shape != y.shape or x.ndim != 2 or len(x) < 2:
            raise ValueError(f"need matching (T, dim) samples with T >= 2, got {x.shape} and {y.shape}")
        self.low_, self.high_ = x.min(axis=0), x.max(axis=0)
        uniq = np.unique(x, axis=0)
        k = min(self.n_centres, len(uniq))
        km = KMeans(n_clusters=k, n_init=1, random_state=self.seed).fit(x)
        labels = km.labels_
        counts = np.bincount(labels, minlength=k)
        used = counts > 0
        centres = np.zeros((k, x.shape[1]))
        targets = np.zeros((k, x.shape[1]))
        np.add.at(centres, labels, x)
        np.add.at(targets, labels, y)
        centres, targets = centres[used] / counts[used, None], targets[used] / counts[used, None]
        dist = pdist(centres)
        d = float(dist.min()) if dist.size else 1.0
        self.width_ = max(d, 1e-9) * self.width_scale
        self.linear_ = _fit_linear(x, y - x, self.linear)
        phi = self._kernel(centres, centres)
        phi[np.diag_indices_from(phi)] += self.ridge
        self.centres_ = centres
        self.coef_ = lu_solve(lu_factor(phi), targets - centres - self._linear(centres))
        return self

    def _linear(self, x: np.ndarray) -> np.ndarray:
        return x @ self.linear_[:-1] + self.linear_[-1]

    def _kernel(self, x: np.ndarray, c: np.ndarray) -> np.ndarray:
        d2 = np.sum(x ** 2, axis=1)[:, None] + np.sum(c ** 2, axis=1)[None, :] - 2.0 * x @ c.T
        return np.exp(-np.maximum(d2, 0.0) / self.width_ ** 2)

    def parts(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The two terms of ``F(x) - x``: (linear term, RBF term), each of shape (n, dim)."""
        x = np.asarray(x, dtype=np.float64)
        if self.clip:
            x = np.clip(x, self.low_, self.high_)
        return self._linear(x), self._kernel(x, self.centres_) @ self.coef_

    def change(self, x: np.ndarray) -> np.ndarray:
        """``F(x) - x``, shape (n, dim) (at clipped x with ``clip``)."""
        lin, rbf = self.parts(x)
        return lin + rbf

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Mapped samples, (n, dim) -> (n, dim)."""
        x = np.asarray(x, dtype=np.float64)
        return x + self.change(x)

    def _write(self, g: h5py.Group) -> None:
        g.attrs["params"] = json.dumps({"n_centres": self.n_centres, "width_scale": self.width_scale,
                                        "ridge": self.ridge, "linear": self.linear, "clip": self.clip,
                                        "seed": self.seed}, sort_keys=True)
        g.attrs["width"] = self.width_
        for name in ("centres_", "coef_", "linear_", "low_", "high_"):
            g.create_dataset(name.rstrip("_"), data=getattr(self, name))

    @classmethod
    def _read(cls, g: h5py.Group) -> RBFMap:
        self = cls(**json.loads(g.attrs["params"]))
        self.width_ = float(g.attrs["width"])
        for name in ("centres_", "coef_", "linear_", "low_", "high_"):
            setattr(self, name, g[name.rstrip("_")][()])
        return self


def _fit_linear(x: np.ndarray, r: np.ndarray, kind: str) -> np.ndarray:
    """Least-squares linear term ``[x, 1] @ W ~ r``; W has shape (dim + 1, dim)."""
    dim = x.shape[1]
    w = np.zeros((dim + 1, dim))
    if kind == "offset":
        w[-1] = r.mean(axis=0)
    elif kind == "diagonal":
        xc, rc = x - x.mean(axis=0), r - r.mean(axis=0)
        gain = np.sum(xc * rc, axis=0) / np.maximum(np.sum(xc * xc, axis=0), 1e-12)
        w[np.arange(dim), np.arange(dim)] = gain
        w[-1] = r.mean(axis=0) - gain * x.mean(axis=0)
    elif kind == "full":
        a = np.hstack([x, np.ones((len(x), 1))])
        reg = 1e-9 * np.trace(a.T @ a) / (dim + 1)  # keeps the normal equations regular
        w = np.linalg.solve(a.T @ a + reg * np.eye(dim + 1), a.T @ r)
    return w


# -------------------------------------------------------------------------- the mapper
class EmotionMapper:
    """The style/content split plus one RBF map for every ordered pair of emotions.

    Parameters
    ----------
    emotions : sequence of str
        The emotion spaces (default: the paper's five).
    variance, max_components, threshold, n_emotion, use_variance :
        Passed to :class:`StyleContentSplit`.
    n_centres, width_scale, ridge, linear, clip :
        Passed to :class:`RBFMap`.
    keep_residual : bool
        When applying a map, keep the part of the face motion outside the ICA basis (True) or
        rebuild the face from the components alone (False, the paper's "back to markers"):
        on recorded motion that part is mostly sensor and cleaning noise.
    blend_s : float
        Length in seconds of the blend at each change of wanted emotion (``apply`` spans).
    seed : int
        Seed of ICA and K-means.
    dtw : callable, optional
        ``dtw(x, y) -> (cost, path)``; default :func:`animepipe.dtw.dtw`.

    Attributes
    ----------
    names_ : list of str
        Face marker labels the model acts on (upper + lips).
    split_ : StyleContentSplit
    maps_ : dict of (str, str) to RBFMap
        One map per ordered pair (source, target) of distinct emotions.
    rate_ : float
        Frame rate of the training tracks, Hz.
    sentences_ : list of str
        Training sentences.
    n_samples_ : dict of (str, str) to int
        Aligned samples each map was learned from (before K-means).
    """

    def __init__(self, *, emotions: Sequence[str] = EMOTIONS, variance: float = 0.999,
                 max_components: int = 20, threshold: float = 0.05, n_emotion: int | None = None,
                 use_variance: bool = False,
                 n_centres: int = 250, width_scale: float = 1.0, ridge: float = 1e-9,
                 linear: str = "offset", clip: bool = True, keep_residual: bool = True, blend_s: float = 0.3,
                 seed: int = 2005, dtw: Callable | None = None):
        self.emotions = tuple(emotions)
        self.variance = variance
        self.max_components = max_components
        self.threshold = threshold
        self.n_emotion = n_emotion
        self.use_variance = use_variance
        self.n_centres = n_centres
        self.width_scale = width_scale
        self.ridge = ridge
        self.linear = linear
        self.clip = clip
        self.keep_residual = keep_residual
        self.blend_s = blend_s
        self.seed = seed
        self.dtw = dtw

    def _params(self) -> dict:
        return {"emotions": list(self.emotions), "variance": self.variance,
                "max_components": self.max_components, "threshold": self.threshold,
                "n_emotion": self.n_emotion, "use_variance": self.use_variance, "n_centres": self.n_centres,
                "width_scale": self.width_scale, "ridge": self.ridge, "linear": self.linear,
                "clip": self.clip, "keep_residual": self.keep_residual, "blend_s": self.blend_s,
                "seed": self.seed}

    # ------------------------------------------------------------------ fitting
    def fit(self, tracks_by_sentence: Mapping[str, Mapping[str, Sequence[Track]]]) -> EmotionMapper:
        """Learn the split and the 20 maps.

        Parameters
        ----------
        tracks_by_sentence : dict sentence -> dict emotion -> list of Track
            Cleaned tracks (head coordinates, mm). A map (i, j) learns from every sentence
            spoken in both i and j (all pairs of their takes); every ordered pair needs one.
        """
        dtw = self.dtw or default_dtw()
        takes: list[tuple[str, str, Track]] = [
            (s, e, t) for s in sorted(tracks_by_sentence) for e in sorted(tracks_by_sentence[s])
            for t in tracks_by_sentence[s][e] if e in self.emotions]
        if not takes:
            raise ValueError("no training tracks in the known emotions")
        first = takes[0][2]
        self.names_ = face_names(first)
        self.rate_ = float(first.rate)
        for _, _, t in takes:
            if abs(t.rate - self.rate_) > 1e-6:
                raise InputError(t.meta.get("utterance"), f"frame rate {t.rate} differs from {self.rate_}")
        x = [face_matrix(t, self.names_) for _, _, t in takes]
        self.split_ = StyleContentSplit(variance=self.variance, max_components=self.max_components,
                                        threshold=self.threshold, n_emotion=self.n_emotion,
                                        use_variance=self.use_variance, seed=self.seed)
        self.split_.fit(x, sentences=[s for s, _, _ in takes], emotions=[e for _, e, _ in takes])
        ei = self.split_.emotion_index_
        by_key: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]] = {}
        for (s, e, _), xk in zip(takes, x):
            by_key.setdefault((s, e), []).append((self.split_.speech_features(xk), self.split_.emotion(xk)))
        self.sentences_ = sorted({s for s, _, _ in takes})
        self.maps_, self.n_samples_ = {}, {}
        paths: dict[tuple, np.ndarray] = {}  # (i, j) and (j, i) share one alignment
        pairs = [(a, b) for a, b in product(self.emotions, repeat=2) if a != b]
        for a, b in progress(pairs, desc="emotion maps", unit="maps"):
            src, dst = [], []
            for s in self.sentences_:
                for (ka, (sa, ea)), (kb, (sb, eb)) in product(enumerate(by_key.get((s, a), [])),
                                                              enumerate(by_key.get((s, b), []))):
                    if (s, b, kb, a, ka) in paths:
                        p = paths[(s, b, kb, a, ka)][:, ::-1]
                    else:
                        # Align on the speech components: the emotion components differ by design.
                        p = paths[(s, a, ka, b, kb)] = as_path(dtw(sa, sb)[1])
                    src.append(ea[p[:, 0]])
                    dst.append(eb[p[:, 1]])
            if not src:
                raise ValueError(f"no sentence is spoken in both {a} and {b}")
            xs, ys = np.concatenate(src), np.concatenate(dst)
            self.maps_[(a, b)] = RBFMap(n_centres=self.n_centres, width_scale=self.width_scale,
                                        ridge=self.ridge, linear=self.linear, clip=self.clip,
                                        seed=self.seed).fit(xs, ys)
            self.n_samples_[(a, b)] = len(xs)
        log.info("emotion maps: %d components (%d emotion), %d maps from %d sentences",
                 self.split_.n_components_, len(ei), len(self.maps_), len(self.sentences_))
        return self

    # ----------------------------------------------------------------- applying
    def emotion_weights(self, n_frames: int, rate: float, *, source: str, target: str | None,
                        spans: Sequence[Span] | None, intensity: float) -> np.ndarray:
        """Per-frame weight of each emotion's mapped components, shape (n_frames, n_emotions).

        Rows sum to one. Without spans the whole motion goes to ``target``; with spans each
        span's frames go to its emotion (later spans win where they overlap; frames outside
        every span keep ``source``). The weights are smoothed over ``blend_s`` seconds so that
        the emotion changes gradually; ``intensity`` (and a span's own) scales the change.
        """
        if not 0.0 <= intensity <= 1.0:
            raise ValueError(f"intensity must lie in [0, 1], got {intensity}")
        known = {e: k for k, e in enumerate(self.emotions)}
        for e in [source] + ([target] if target is not None else []):
            if e not in known:
                raise ValueError(f"unknown emotion {e!r}; known: {', '.join(self.emotions)}")
        w = np.zeros((n_frames, len(self.emotions)))
        w[:, known[source]] = 1.0
        if spans is None:
            if target is None:
                raise ValueError("give a target emotion or spans")
            spans = [(0.0, n_frames / rate, target, 1.0)]
            smooth = False
        else:
            if target is not None:
                raise ValueError("give either a target emotion or spans, not both")
            smooth = True
        t = np.arange(n_frames) / rate
        for start, end, emo, level in spans:
            if emo not in known:
                raise ValueError(f"unknown emotion {emo!r} in span ({start}, {end})")
            if not 0.0 <= level <= 1.0:
                raise ValueError(f"span intensity must lie in [0, 1], got {level}")
            if not end > start:
                raise ValueError(f"span ({start}, {end}) is empty")
            inside = (t >= start) & (t < end)
            row = np.zeros(len(self.emotions))
            row[known[source]] = 1.0 - level * intensity
            row[known[emo]] += level * intensity
            w[inside] = row
        if smooth:
            w = _smooth_columns(w, max(1, round(self.blend_s * rate)))
        return w

    def apply(self, track: Track, *, source: str, target: str | None = None,
              spans: Sequence[Span] | None = None, intensity: float = 1.0) -> Track:
        """Change the emotion of a motion.

        Parameters
        ----------
        track : Track
            Motion in head coordinates, mm, with the model's face markers (other markers
            pass through unchanged, NaN gaps stay gaps).
        source : str
            The motion's emotion.
        target : str, optional
            The wanted emotion for the whole motion.
        spans : list of (start s, end s, emotion, intensity), optional
            The wanted emotion per time span instead of ``target``; blended over ``blend_s``
            seconds at each change; outside every span the motion keeps ``source``.
        intensity : float
            In [0, 1]: 0 leaves the motion as it is, 1 applies the full mapped change.

        Returns
        -------
        Track
            A copy with new face markers; ``meta["emotion_map"]`` records what was done.
        """
        w = self.emotion_weights(track.n_frames, track.rate, source=source, target=target, spans=spans,
                                 intensity=intensity)
        x = face_matrix(track, self.names_)
        u = self.split_.transform(x)
        ei = self.split_.emotion_index_
        e = u[:, ei]
        e_new = np.zeros_like(e)
        for k, emo in enumerate(self.emotions):
            wk = w[:, k]
            if not np.any(wk > 0):
                continue
            mapped = e if emo == source else self.maps_[(source, emo)].predict(e)
            e_new += wk[:, None] * mapped
        # Recombine: keep the speech components exactly (and, with keep_residual, the part
        # outside the ICA basis); gaps stay gaps.
        delta = (e_new - e) @ self.split_.mixing_[:, ei].T
        if not self.keep_residual:  # faded in with the change, so intensity 0 stays the identity
            changed = 1.0 - w[:, self.emotions.index(source)]
            delta += changed[:, None] * (self.split_.inverse_transform(u) - x)
        idx = track.index(self.names_)
        markers = track.markers.copy()
        markers[:, idx] += delta.reshape(track.n_frames, len(idx), 3)
        meta = dict(track.meta)
        meta["emotion_map"] = {"source": source, "target": target,
                               "spans": None if spans is None else [list(s) for s in spans],
                               "intensity": float(intensity)}
        if target is not None and intensity == 1.0:
            meta["emotion"] = target
        return track.with_markers(markers, meta=meta)

    # ------------------------------------------------------------------------ I/O
    def save(self, path: str | os.PathLike) -> None:
        """Write the model to HDF5 atomically (no pickles)."""
        with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["params"] = json.dumps(self._params(), sort_keys=True)
            f.attrs["rate"] = self.rate_
            f.create_dataset("names", data=np.array(self.names_, dtype=h5py.string_dtype()))
            f.create_dataset("sentences", data=np.array(self.sentences_, dtype=h5py.string_dtype()))
            self.split_._write(f.create_group("split"))
            g = f.create_group("maps")
            for (a, b), m in sorted(self.maps_.items()):
                mg = g.create_group(f"{a}__{b}")
                mg.attrs["source"], mg.attrs["target"] = a, b
                mg.attrs["n_samples"] = self.n_samples_[(a, b)]
                m._write(mg)

    @classmethod
    def load(cls, path: str | os.PathLike) -> EmotionMapper:
        """Read a model written by :meth:`save`."""
        try:
            with h5py.File(path, "r") as f:
                if f.attrs.get("format") != FORMAT:
                    raise InputError(path, f"not an animepipe emotion map (format {f.attrs.get('format')!r})")
                self = cls(**json.loads(f.attrs["params"]))
                self.rate_ = float(f.attrs["rate"])
                self.names_ = [_str(s) for s in f["names"][()]]
                self.sentences_ = [_str(s) for s in f["sentences"][()]]
                self.split_ = StyleContentSplit._read(f["split"])
                self.maps_, self.n_samples_ = {}, {}
                for mg in f["maps"].values():
                    key = (_str(mg.attrs["source"]), _str(mg.attrs["target"]))
                    self.maps_[key] = RBFMap._read(mg)
                    self.n_samples_[key] = int(mg.attrs["n_samples"])
        except OSError as exc:
            raise InputError(path, f"cannot read HDF5 emotion map: {exc}") from None
        except KeyError as exc:
            raise InputError(path, f"emotion map lacks {exc}") from None
        except (ValueError, TypeError) as exc:
            raise InputError(path, f"damaged emotion map: {exc}") from None
        from animepipe.checks import learned_arrays, require_finite

        for (src, dst), m in self.maps_.items():
            require_finite(path, f"emotion map {src} -> {dst}", learned_arrays(m))
        return self


def _str(s) -> str:
    return s.decode() if isinstance(s, bytes) else str(s)


def _smooth_columns(w: np.ndarray, width: int) -> np.ndarray:
    """Moving average of each column over ``width`` frames, ends held (rows keep summing to one)."""
    if width <= 1 or len(w) < 2:
        return w
    kernel = np.ones(width) / width
    pad = width // 2
    padded = np.pad(w, ((pad, width - 1 - pad), (0, 0)), mode="edge")
    return np.stack([np.convolve(padded[:, k], kernel, mode="valid") for k in range(w.shape[1])], axis=1)


# ------------------------------------------------------------------------ training data
def training_sets(tracks: Sequence[Track], *, emotions: Sequence[str] = EMOTIONS,
                  require_all: bool = True) -> dict[str, dict[str, list[Track]]]:
    """Group tracks by ``meta["sentence"]`` and ``meta["emotion"]``.

    With ``require_all`` only sentences spoken in every emotion are kept (the paper's m
    sentences).
    """
    out: dict[str, dict[str, list[Track]]] = {}
    for t in tracks:
        s, e = t.meta.get("sentence"), t.meta.get("emotion")
        if s is None or e is None:
            raise InputError(t.meta.get("utterance"), "track meta lacks sentence or emotion")
        if e in emotions:
            out.setdefault(str(s), {}).setdefault(str(e), []).append(t)
    if require_all:
        out = {s: d for s, d in out.items() if all(e in d for e in emotions)}
    return {s: {e: out[s][e] for e in sorted(out[s])} for s in sorted(out)}


def annotate(tracks: Sequence[Track], sheet, *, sources: Sequence[str] | None = None,
             split: str | None = "train") -> list[Track]:
    """Give each track its sheet row's sentence, emotion, take and split; keep one split.

    Parameters
    ----------
    tracks : list of Track
        Tracks whose ``meta["utterance"]`` names a sheet row.
    sheet : pandas.DataFrame
        The session sheet (:func:`animepipe.capture.sheet.read_sheet`).
    sources : list of str, optional
        File of each track, for error messages.
    split : str, optional
        Keep only rows of this split (None keeps all).
    """
    rows = {r["utterance"]: r for r in sheet.to_dict("records")}
    out = []
    for k, t in enumerate(tracks):
        where = sources[k] if sources is not None else t.meta.get("utterance")
        utt = t.meta.get("utterance")
        if utt not in rows:
            raise InputError(where, f"utterance {utt!r} is not in the session sheet")
        r = rows[utt]
        if split is not None and r["split"] != split:
            continue
        meta = dict(t.meta, sentence=r["sentence"], emotion=r["emotion"], take=int(r["take"]),
                    split=r["split"])
        out.append(t.with_markers(t.markers, meta=meta))
    return out


def mapper_from_config(cfg: Mapping) -> EmotionMapper:
    """An unfitted :class:`EmotionMapper` with the config's ``emotion_map`` section and seed."""
    sec = dict(cfg.get("emotion_map", {}))
    keys = ("variance", "max_components", "threshold", "n_emotion", "use_variance", "n_centres",
            "width_scale", "ridge", "linear", "clip", "keep_residual", "blend_s")
    return EmotionMapper(seed=int(cfg.get("seed", 2005)), **{k: sec[k] for k in keys if k in sec})


def split_report(split: StyleContentSplit) -> str:
    """The split as a TSV table: per component its criterion (and terms) and its role."""
    cols = ["component", "role", "criterion", "mean_term", "var_term", "power_mm2"]
    lines = ["\t".join(cols)]
    for row in split.table():
        lines.append("\t".join(f"{row[c]:.6g}" if isinstance(row[c], float) else str(row[c]) for c in cols))
    return "\n".join(lines) + "\n"


