"""Motion decomposition (paper section 4.1): per-group PCA keeping 95% of the variance, then FastICA.

The model is fitted on cleaned training tracks (markers in head coordinates, ``Track.head``
the rigid head transforms). For each of the groups ``lips`` and ``upper`` the flattened
marker coordinates x (3 n_g values per frame, mm) are compressed by PCA and then unmixed by
FastICA into independent components s, one row per frame::

    p = U (x - mean)              PCA coefficients, U = components_ (k, 3 n_g)
    s = W (p - ica_mean)          ICA coefficients, W = unmixing_ (k, k)
    x = mean + U^T (A s + ica_mean)   back to markers, A = mixing_ (k, k)

The ``head`` group is the rigid head motion as six pose parameters per frame (rotation vector
in radians, translation in mm; :func:`head_to_params`), optionally also decomposed by
PCA + ICA (``head_ica=True``).

Independent components are ordered by decreasing motion energy (the norm of their column
of ``U^T A``) and their sign is fixed so that the largest marker loading is positive, so the
same data give the same components in the same order.

API (stable)
------------
``MotionModel(*, variance=0.95, seed=0, max_ica_iter=1000, ica_tol=1e-4, max_ica_frames=200_000,
head_ica=False)``
    ``fit(tracks)``, ``transform(track) -> {"lips": (T, k), "upper": (T, k), "head": (T, 6|k)}``,
    ``inverse_transform(coeffs, *, template) -> Track``, ``reconstruct_group(g, coeffs) -> (T, n_g, 3)``,
    ``transform_group(g, x)`` / ``inverse_group(g, s)`` on flat arrays, ``save(path)`` (npz, no
    pickle), ``MotionModel.load(path)``, ``to_arrays()`` / ``from_arrays(d)`` (the same arrays,
    for embedding in HDF5).
    Learned: ``groups_[g]`` (a :class:`GroupModel`: ``names_``, ``mean_``, ``components_``,
    ``explained_variance_ratio_``, ``n_components_``, ``ica_mean_``, ``unmixing_``, ``mixing_``,
    ``n_iter_``), ``names_`` and ``rest_mean_`` (n_markers, 3) mean head-coordinate position of
    every marker (fills markers outside lips/upper on the way back), ``rate_``, ``n_frames_``.
``head_to_params(head (T, 4, 4)) -> (T, 6)``, ``params_to_head(params (T, 6)) -> (T, 4, 4)``.

The file layout is described in ``data_schemas/pca_ica.md``.
"""

from __future__ import annotations

import json
import logging
import os
import warnings
from dataclasses import dataclass, field

import numpy as np

from animepipe.atomic import atomic_path
from animepipe.checks import require_finite
from animepipe.errors import InputError
from animepipe.track import Track, interp_gaps

log = logging.getLogger(__name__)

FORMAT = "animepipe.pca_ica/1"

#: Groups decomposed from markers, and the pose group.
MARKER_GROUPS = ("lips", "upper")
HEAD = "head"
HEAD_PARAMS = ("rx", "ry", "rz", "tx", "ty", "tz")


# --------------------------------------------------------------------------- head pose
def head_to_params(head: np.ndarray) -> np.ndarray:
    """Rigid transforms to pose parameters.

    Parameters
    ----------
    head : ndarray, shape (T, 4, 4)
        Head-to-world transforms.

    Returns
    -------
    ndarray, shape (T, 6)
        Rotation vector (radians, axis times angle) then translation (same units as the
        transform, mm).
    """
    from scipy.spatial.transform import Rotation

    head = np.asarray(head, dtype=np.float64)
    if head.ndim != 3 or head.shape[1:] != (4, 4):
        raise ValueError(f"head must be (T, 4, 4), got {head.shape}")
    if len(head) == 0:
        return np.zeros((0, 6))
    rv = Rotation.from_matrix(head[:, :3, :3]).as_rotvec()
    return np.concatenate([rv, head[:, :3, 3]], axis=1)


def params_to_head(params: np.ndarray) -> np.ndarray:
    """Pose parameters (T, 6) (rotation vector, translation) to rigid transforms (T, 4, 4)."""
    from scipy.spatial.transform import Rotation

    params = np.asarray(params, dtype=np.float64)
    if params.ndim != 2 or params.shape[1] != 6:
        raise ValueError(f"params must be (T, 6), got {params.shape}")
    out = np.zeros((len(params), 4, 4))
    out[:, 3, 3] = 1.0
    if len(params):
        out[:, :3, :3] = Rotation.from_rotvec(params[:, :3]).as_matrix()
    out[:, :3, 3] = params[:, 3:]
    return out


def _flat(track: Track, names: list[str]) -> np.ndarray:
    """(T, 3 n) coordinates of the named markers, one C-ordered copy (``Track.flat`` makes two)."""
    idx = track.index(names)
    return np.take(track.markers, idx, axis=1).reshape(track.n_frames, 3 * len(idx))


def _finite_params(head: np.ndarray) -> np.ndarray:
    """Pose parameters with frames whose transform has NaN filled in by interpolation."""
    bad = ~np.isfinite(head).all(axis=(1, 2))
    if bad.any():
        head = head.copy()
        head[bad] = np.eye(4)
    params = head_to_params(head)
    if bad.any():
        params[bad] = np.nan
        params = interp_gaps(params)
    return params


def _head_params_many(tracks: list[Track]) -> list[np.ndarray]:
    """Pose parameters of several tracks with one batched rotation conversion."""
    heads, missing = [], []
    for t in tracks:
        if t.head is None:
            missing.append(t.meta.get("utterance", "?"))
            heads.append(np.broadcast_to(np.eye(4), (t.n_frames, 4, 4)))
        else:
            heads.append(t.head)
    if missing:
        log.warning("%d tracks have no head transforms (e.g. %s); head pose taken as identity",
                    len(missing), missing[0])
    params = _finite_params(np.concatenate(heads))
    return np.split(params, np.cumsum([t.n_frames for t in tracks])[:-1])


# --------------------------------------------------------------------------- one group
@dataclass
class GroupModel:
    """PCA + ICA of one motion group (learned attributes end in ``_``).

    Attributes
    ----------
    names_ : list of str
        Marker labels of the group (empty for the head pose group).
    mean_ : ndarray (D,)
        Mean of the flat data (D = 3 n_g, or 6 for the head).
    components_ : ndarray (k, D)
        Orthonormal PCA axes, rows by decreasing variance.
    explained_variance_ratio_ : ndarray (k,)
        Fraction of the total variance along each kept axis.
    n_components_ : int
        k, the fewest axes that keep ``variance`` of the total.
    ica_mean_ : ndarray (k,)
        Mean of the PCA coefficients seen by FastICA.
    unmixing_ : ndarray (k, k)
        PCA coefficients (centred) to independent components.
    mixing_ : ndarray (k, k)
        Independent components to centred PCA coefficients (the inverse of ``unmixing_``).
    n_iter_ : int
        FastICA iterations used (0 when the group is not decomposed).
    """

    names_: list[str] = field(default_factory=list)
    mean_: np.ndarray = field(default_factory=lambda: np.zeros(0))
    components_: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    explained_variance_ratio_: np.ndarray = field(default_factory=lambda: np.zeros(0))
    n_components_: int = 0
    ica_mean_: np.ndarray = field(default_factory=lambda: np.zeros(0))
    unmixing_: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    mixing_: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    n_iter_: int = 0

    def transform(self, x: np.ndarray) -> np.ndarray:
        """Flat data (T, D) to independent components (T, k)."""
        p = (x - self.mean_) @ self.components_.T
        return (p - self.ica_mean_) @ self.unmixing_.T

    def pca(self, x: np.ndarray) -> np.ndarray:
        """Flat data (T, D) to PCA coefficients (T, k)."""
        return (x - self.mean_) @ self.components_.T

    def inverse(self, s: np.ndarray) -> np.ndarray:
        """Independent components (T, k) to flat data (T, D)."""
        s = np.asarray(s, dtype=np.float64)
        if s.ndim != 2 or s.shape[1] != self.n_components_:
            raise ValueError(f"coefficients must be (T, {self.n_components_}), got {s.shape}")
        p = s @ self.mixing_.T + self.ica_mean_
        return p @ self.components_ + self.mean_

    @property
    def motion_basis_(self) -> np.ndarray:
        """(D, k): the data-space direction of each independent component (U^T A)."""
        return self.components_.T @ self.mixing_


def _moments(blocks, *, sample: list[np.ndarray] | None = None):
    """One pass over data blocks: mean (D,), covariance (D, D), row count, and a row sample.

    ``blocks`` yields (T_b, D) arrays of finite rows (any iterable: tracks are flattened one
    at a time, never all at once). Sums are taken about the first block's mean (shifted data)
    for accuracy. ``sample``: per block, the row indices to keep for FastICA.
    """
    shift = s1 = s2 = None
    n = 0
    kept = []
    for b, x in enumerate(blocks):
        if shift is None:
            shift = x.mean(axis=0) if len(x) else np.zeros(x.shape[1])
            s1, s2 = np.zeros(x.shape[1]), np.zeros((x.shape[1], x.shape[1]))
        y = x - shift
        s1 += y.sum(axis=0)
        s2 += y.T @ y
        n += len(x)
        if sample is not None:
            kept.append(x[sample[b]])
    if not n:
        raise InputError(None, "no finite training frames")
    mean = shift + s1 / n
    cov = (s2 - np.outer(s1, s1) / n) / max(n - 1, 1)
    return mean, (cov + cov.T) / 2, n, kept


def _sample_rows(lengths: list[int], max_frames: int) -> list[np.ndarray]:
    """Per block, the rows of an even stride of at most ``max_frames`` over all rows."""
    total = int(sum(lengths))
    if total <= max_frames:
        return [np.arange(n) for n in lengths]
    pick = np.unique(np.linspace(0, total - 1, max_frames).round().astype(np.int64))
    cuts = np.concatenate([[0], np.cumsum(lengths)])
    return [pick[(pick >= a) & (pick < b)] - a for a, b in zip(cuts[:-1], cuts[1:])]


def _fit_group(blocks, lengths: list[int], names: list[str], *, variance: float, seed: int,
               max_iter: int, tol: float, max_frames: int, label: str) -> GroupModel:
    """PCA + FastICA of one group; ``blocks`` yields the finite rows of each track (lengths given)."""
    from sklearn.decomposition import FastICA

    mean, cov, n, kept = _moments(blocks, sample=_sample_rows(lengths, max_frames))
    evals, evecs = np.linalg.eigh(cov)
    order = np.argsort(evals)[::-1]
    evals, evecs = np.clip(evals[order], 0.0, None), evecs[:, order]
    total = evals.sum()
    if not total > 0:
        raise InputError(None, f"group {label!r}: the training motion has no variance")
    ratio = evals / total
    k = int(np.searchsorted(np.cumsum(ratio), variance - 1e-12) + 1)
    k = min(max(k, 1), len(evals))
    comps = evecs[:, :k].T.copy()
    # Deterministic sign: the largest loading of each axis is positive.
    big = np.argmax(np.abs(comps), axis=1)
    comps *= np.sign(comps[np.arange(k), big])[:, None]

    # FastICA on the PCA coefficients of an even-stride sample (deterministic, spread in time).
    p_fit = (np.concatenate(kept, axis=0) - mean) @ comps.T
    ica = FastICA(n_components=k, whiten="unit-variance", random_state=seed, max_iter=max_iter,
                  tol=tol, whiten_solver="svd")  # "eigh" degenerates on decorrelated (PCA) input
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ica.fit(p_fit)
    for w in caught:
        log.warning("group %s: FastICA: %s", label, w.message)
    unmix, mix, imean = ica.components_.copy(), ica.mixing_.copy(), ica.mean_.copy()
    if not np.isfinite(unmix).all() or np.linalg.cond(unmix) > 1e8:
        raise InputError(None, f"group {label!r}: FastICA gave a singular unmixing matrix")

    # Order components by motion energy, fix their sign by the largest data-space loading.
    basis = comps.T @ mix
    energy = np.linalg.norm(basis, axis=0)
    order = np.argsort(-energy, kind="stable")
    unmix, mix, basis = unmix[order], mix[:, order], basis[:, order]
    big = np.argmax(np.abs(basis), axis=0)
    sign = np.sign(basis[big, np.arange(k)])
    sign[sign == 0] = 1.0
    unmix *= sign[:, None]
    mix *= sign[None, :]
    return GroupModel(names_=list(names), mean_=mean, components_=comps,
                      explained_variance_ratio_=ratio[:k].copy(), n_components_=k, ica_mean_=imean,
                      unmixing_=unmix, mixing_=mix, n_iter_=int(ica.n_iter_))


# --------------------------------------------------------------------------- the model
class MotionModel:
    """PCA (``variance`` of the variance) + FastICA per motion group.

    Parameters
    ----------
    variance : float
        Fraction of the variance the PCA keeps (0 < variance <= 1), per group.
    seed : int
        FastICA ``random_state``.
    max_ica_iter : int
        FastICA iteration limit.
    ica_tol : float
        FastICA convergence tolerance.
    max_ica_frames : int
        FastICA is fitted on at most this many frames (an even stride over all training
        frames); PCA always uses every frame.
    head_ica : bool
        Also decompose the six head pose parameters by PCA + ICA; otherwise ``transform``
        returns the pose parameters themselves for ``head``.
    """

    def __init__(self, *, variance: float = 0.95, seed: int = 0, max_ica_iter: int = 1000,
                 ica_tol: float = 1e-4, max_ica_frames: int = 200_000, head_ica: bool = False):
        if not 0 < variance <= 1:
            raise ValueError(f"variance must be in (0, 1], got {variance}")
        self.variance = float(variance)
        self.seed = int(seed)
        self.max_ica_iter = int(max_ica_iter)
        self.ica_tol = float(ica_tol)
        self.max_ica_frames = int(max_ica_frames)
        self.head_ica = bool(head_ica)

    # ---------------------------------------------------------------- fitting
    def fit(self, tracks: list[Track]) -> MotionModel:
        """Fit on cleaned training tracks (same markers and groups in every track)."""
        tracks = list(tracks)
        if not tracks:
            raise InputError(None, "no training tracks to fit the motion model on")
        first = tracks[0]
        for g in MARKER_GROUPS:
            if not first.groups.get(g):
                raise InputError(first.meta.get("source"), f"track has no {g!r} markers")
        group_names = {g: list(first.groups[g]) for g in MARKER_GROUPS}
        rate = float(first.rate)
        for t in tracks[1:]:
            for g in MARKER_GROUPS:
                if list(t.groups.get(g, [])) != group_names[g]:
                    raise InputError(t.meta.get("source", t.meta.get("utterance")),
                                     f"group {g!r} holds other markers than the first training track")
            if abs(float(t.rate) - rate) > 1e-6:
                raise InputError(t.meta.get("source", t.meta.get("utterance")),
                                 f"frame rate {t.rate} differs from {rate}")
        self.groups_: dict[str, GroupModel] = {}
        for g in MARKER_GROUPS:
            finite = []
            for t in tracks:
                ok = np.isfinite(t.markers[:, t.index(group_names[g])]).all(axis=(1, 2))
                if not ok.all():
                    log.warning("%s: %d frames with gaps left out of the %s fit",
                                t.meta.get("utterance", "?"), int((~ok).sum()), g)
                finite.append(None if ok.all() else ok)

            def blocks(g=g, finite=finite):
                for t, ok in zip(tracks, finite):
                    x = _flat(t, group_names[g])
                    yield x if ok is None else x[ok]

            lengths = [t.n_frames if ok is None else int(ok.sum()) for t, ok in zip(tracks, finite)]
            self.groups_[g] = _fit_group(blocks(), lengths, group_names[g], variance=self.variance,
                                         seed=self.seed, max_iter=self.max_ica_iter, tol=self.ica_tol,
                                         max_frames=self.max_ica_frames, label=g)
        poses = _head_params_many(tracks)
        if self.head_ica:
            self.groups_[HEAD] = _fit_group(iter(poses), [len(p) for p in poses], [], variance=self.variance,
                                            seed=self.seed, max_iter=self.max_ica_iter, tol=self.ica_tol,
                                            max_frames=self.max_ica_frames, label=HEAD)
        else:
            mean, _, _, _ = _moments(iter(poses))
            eye = np.eye(6)
            self.groups_[HEAD] = GroupModel(names_=[], mean_=np.zeros(6), components_=eye,
                                            explained_variance_ratio_=np.full(6, np.nan), n_components_=6,
                                            ica_mean_=np.zeros(6), unmixing_=eye.copy(), mixing_=eye.copy())
            self.head_mean_ = mean
        # Mean head-coordinate position of every marker: fills markers outside lips/upper.
        self.names_ = list(first.names)
        acc = np.zeros((len(self.names_), 3))
        cnt = np.zeros((len(self.names_), 1))
        for t in tracks:
            m = t.markers if t.names == self.names_ else t.markers[:, t.index(self.names_)]
            if np.isfinite(m).all():
                acc += m.sum(axis=0)
                cnt += len(m)
            else:
                ok = np.isfinite(m).all(axis=2)
                acc += np.where(ok[..., None], m, 0.0).sum(axis=0)
                cnt += ok.sum(axis=0)[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            self.rest_mean_ = np.where(cnt > 0, acc / np.maximum(cnt, 1), np.nan)
        self.rate_ = rate
        self.n_frames_ = int(sum(t.n_frames for t in tracks))
        self.n_tracks_ = len(tracks)
        if not hasattr(self, "head_mean_"):
            self.head_mean_ = self.groups_[HEAD].mean_.copy()
        for g in MARKER_GROUPS:
            gm = self.groups_[g]
            log.info("%s: %d PCA components keep %.1f%% of the variance (FastICA %d iterations)", g,
                     gm.n_components_, 100 * gm.explained_variance_ratio_.sum(), gm.n_iter_)
        return self

    @staticmethod
    def _head_params(track: Track) -> np.ndarray:
        if track.head is None:
            log.warning("%s: track has no head transforms; head pose taken as identity",
                        track.meta.get("utterance", "?"))
            return np.zeros((track.n_frames, 6))
        return _finite_params(track.head)

    def _check(self) -> None:
        if not hasattr(self, "groups_"):
            raise RuntimeError("MotionModel is not fitted")

    @property
    def n_components_(self) -> dict[str, int]:
        """Components per group, e.g. ``{"lips": 12, "upper": 7, "head": 6}``."""
        self._check()
        return {g: m.n_components_ for g, m in self.groups_.items()}

    # -------------------------------------------------------------- transforms
    def transform_group(self, group: str, x: np.ndarray) -> np.ndarray:
        """Flat data (T, D) of one group (markers flattened, or 6 head params) to coefficients."""
        self._check()
        if group == HEAD and not self.head_ica:
            return np.asarray(x, dtype=np.float64).copy()
        return self.groups_[group].transform(np.asarray(x, dtype=np.float64))

    def inverse_group(self, group: str, s: np.ndarray) -> np.ndarray:
        """Coefficients (T, k) of one group back to flat data (T, D)."""
        self._check()
        if group == HEAD and not self.head_ica:
            s = np.asarray(s, dtype=np.float64)
            if s.ndim != 2 or s.shape[1] != 6:
                raise ValueError(f"head coefficients must be (T, 6), got {s.shape}")
            return s.copy()
        return self.groups_[group].inverse(s)

    def transform(self, track: Track, *, head_params: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """ICA coefficients of every frame, per group.

        Returns
        -------
        dict
            ``lips`` (T, k_lips), ``upper`` (T, k_upper), ``head`` (T, 6) pose parameters
            (or (T, k_head) ICA coefficients with ``head_ica``). Frames with gaps give NaN rows.
        head_params : ndarray (T, 6), optional
            The track's pose parameters when already computed (:func:`head_to_params`).
        """
        self._check()
        out = {}
        for g in MARKER_GROUPS:
            try:
                x = _flat(track, self.groups_[g].names_)
            except KeyError as exc:
                raise InputError(track.meta.get("source"), f"track lacks a {g} marker: {exc}") from None
            out[g] = self.groups_[g].transform(x)
        pose = self._head_params(track) if head_params is None else head_params
        out[HEAD] = self.transform_group(HEAD, pose)
        return out

    def reconstruct_group(self, group: str, coeffs: np.ndarray) -> np.ndarray:
        """Coefficients (T, k) of ``lips`` or ``upper`` to markers (T, n_g, 3), head coordinates."""
        if group not in MARKER_GROUPS:
            raise ValueError(f"reconstruct_group works on {MARKER_GROUPS}, not {group!r}")
        x = self.inverse_group(group, coeffs)
        return x.reshape(len(x), -1, 3)

    def inverse_transform(self, coeffs: dict[str, np.ndarray], *, template: Track) -> Track:
        """Coefficients back to a track (markers in head coordinates, ``head`` from the pose).

        Parameters
        ----------
        coeffs : dict
            ``lips`` and ``upper`` (T, k_g); ``head`` (T, 6) or (T, k_head) optional (the
            training mean pose when missing). All the same length T.
        template : Track
            Supplies marker names, groups, units, rate and meta. Markers outside lips/upper
            (e.g. the head group's) get their mean training position; markers the model
            never saw are NaN.
        """
        self._check()
        lengths = {len(np.asarray(v)) for v in coeffs.values()}
        if len(lengths) != 1:
            raise ValueError(f"coefficient arrays differ in length: {sorted(lengths)}")
        n = lengths.pop()
        pos = {nm: i for i, nm in enumerate(self.names_)}
        markers = np.full((n, len(template.names), 3), np.nan)
        for j, nm in enumerate(template.names):
            if nm in pos:
                markers[:, j] = self.rest_mean_[pos[nm]]
        tpos = {nm: j for j, nm in enumerate(template.names)}
        for g in MARKER_GROUPS:
            if g not in coeffs:
                continue
            m = self.reconstruct_group(g, coeffs[g])
            for q, nm in enumerate(self.groups_[g].names_):
                if nm in tpos:
                    markers[:, tpos[nm]] = m[:, q]
        if HEAD in coeffs:
            params = self.inverse_group(HEAD, coeffs[HEAD])
        else:
            params = np.repeat(self.head_mean_[None], n, axis=0)
        return Track(markers=markers, rate=template.rate, names=list(template.names),
                     groups={g: list(v) for g, v in template.groups.items()}, units=template.units,
                     head=params_to_head(params), meta=dict(template.meta))

    # ---------------------------------------------------------------- storage
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Every learned number as plain arrays (strings as unicode arrays; no objects)."""
        self._check()
        params = {"variance": self.variance, "seed": self.seed, "max_ica_iter": self.max_ica_iter,
                  "ica_tol": self.ica_tol, "max_ica_frames": self.max_ica_frames,
                  "head_ica": self.head_ica}
        out = {"format": np.array(FORMAT), "params": np.array(json.dumps(params, sort_keys=True)),
               "names": np.array(self.names_, dtype=str), "rest_mean": self.rest_mean_,
               "head_mean": self.head_mean_, "rate": np.array(self.rate_),
               "n_frames": np.array(self.n_frames_), "n_tracks": np.array(self.n_tracks_),
               "groups": np.array(list(self.groups_), dtype=str)}
        for g, m in self.groups_.items():
            out[f"{g}/names"] = np.array(m.names_, dtype=str) if m.names_ else np.zeros(0, dtype="<U1")
            for key in ("mean", "components", "explained_variance_ratio", "ica_mean", "unmixing", "mixing"):
                out[f"{g}/{key}"] = np.asarray(getattr(m, key + "_"), dtype=np.float64)
            out[f"{g}/n_components"] = np.array(m.n_components_)
            out[f"{g}/n_iter"] = np.array(m.n_iter_)
        return out

    @classmethod
    def from_arrays(cls, d, *, source: str | os.PathLike | None = None) -> MotionModel:
        """Rebuild from :meth:`to_arrays` output (or an open npz / HDF5 group of the same keys)."""
        def get(key):
            try:
                v = d[key]
            except KeyError:
                raise InputError(source, f"motion model lacks {key!r}") from None
            return v[()] if hasattr(v, "shape") and not isinstance(v, np.ndarray) else np.asarray(v)

        def text(v):
            v = np.asarray(v)
            return v.item().decode() if v.dtype.kind == "S" else str(v.item())

        def strings(v):
            return [s.decode() if isinstance(s, bytes) else str(s) for s in np.asarray(v).tolist()]

        fmt = text(get("format"))
        if fmt != FORMAT:
            raise InputError(source, f"not an animepipe motion model (format {fmt!r})")
        m = cls(**json.loads(text(get("params"))))
        m.names_ = strings(get("names"))
        m.rest_mean_ = np.asarray(get("rest_mean"), dtype=np.float64)
        m.head_mean_ = np.asarray(get("head_mean"), dtype=np.float64)
        m.rate_ = float(get("rate"))
        m.n_frames_ = int(get("n_frames"))
        m.n_tracks_ = int(get("n_tracks"))
        m.groups_ = {}
        for g in strings(get("groups")):
            m.groups_[g] = GroupModel(
                names_=strings(get(f"{g}/names")),
                **{key + "_": np.asarray(get(f"{g}/{key}"), dtype=np.float64)
                   for key in ("mean", "components", "explained_variance_ratio", "ica_mean", "unmixing",
                               "mixing")},
                n_components_=int(get(f"{g}/n_components")), n_iter_=int(get(f"{g}/n_iter")))
        # a NaN here would make every synthesized frame NaN (the variance ratios may hold NaN)
        require_finite(source, "motion model", {"rest_mean": m.rest_mean_, "head_mean": m.head_mean_, **{
            f"{g}/{k}": getattr(gm, k + "_") for g, gm in m.groups_.items()
            for k in ("mean", "components", "ica_mean", "unmixing", "mixing")}})
        return m

    def save(self, path: str | os.PathLike) -> None:
        """Write every learned array to an ``.npz`` file atomically (no pickled objects)."""
        arrays = self.to_arrays()
        with atomic_path(path, suffix=".npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> MotionModel:
        """Read a model written by :meth:`save` (``allow_pickle=False``)."""
        from animepipe.checks import reading

        with reading(path, "motion model"), np.load(path, allow_pickle=False) as z:
            return cls.from_arrays({k: z[k] for k in z.files}, source=path)

    def summary(self) -> dict:
        """Component counts and kept variance per group (JSON-serialisable)."""
        self._check()
        return {g: {"n_components": m.n_components_,
                    "variance_kept": (float(np.nansum(m.explained_variance_ratio_))
                                      if np.isfinite(m.explained_variance_ratio_).any() else None),
                    "n_markers": len(m.names_), "ica_iterations": m.n_iter_}
                for g, m in self.groups_.items()}
