"""The two baselines of the held-out regression (issue 6).

(i) :class:`MeanPoseBaseline`: the mean pose of each phoneme over the training tracks, placed
    at the phoneme centres of the input and linearly interpolated between them (a viseme
    key-frame animation without co-articulation).
(ii) :class:`RidgeBaseline`: ridge regression from the audio features (the nine RASTA-PLP
    trajectories, with a window of context frames) to the PCA/ICA coefficients of the lips and
    upper face, trained on the training utterances; the ridge strength is chosen by
    leave-utterances-out cross-validation among a few values.

Both are estimators with ``fit`` / ``predict``; :func:`save_baselines` / :func:`load_baselines`
keep them in one ``.npz`` file (plain arrays, ``allow_pickle=False``).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence

import numpy as np
import pandas as pd

from animepipe.atomic import atomic_path
from animepipe.errors import InputError
from animepipe.synthesis.params import RidgeBaselineParams
from animepipe.track import Track
from animepipe.vocab import SILENCE, normalize_phone, viseme_of

log = logging.getLogger(__name__)

FORMAT = "animepipe.evaluation.baselines/1"


# ------------------------------------------------------------------- (i) mean pose
class MeanPoseBaseline:
    """Mean marker pose per phoneme, interpolated between phoneme centres.

    Attributes
    ----------
    phones_ : list of str
        Phonemes seen in training.
    poses_ : ndarray, shape (n_phones, n_markers, 3)
        Mean head-coordinate position of every marker over the frames of each phoneme, mm.
    counts_ : ndarray of int, shape (n_phones,)
        Training frames per phoneme.
    global_ : ndarray, shape (n_markers, 3)
        Mean over all training frames (for phonemes and visemes never seen).
    names_ : list of str
        Marker labels.
    groups_ : dict of str to list of str
        Motion groups, copied from the training tracks.
    """

    def fit(self, tracks: Sequence[Track], phones: Sequence[pd.DataFrame]) -> MeanPoseBaseline:
        """Fit on cleaned training tracks (head coordinates) and their phoneme tables."""
        if len(tracks) != len(phones) or not tracks:
            raise ValueError(f"need one phoneme table per track, got {len(tracks)} and {len(phones)}")
        self.names_ = list(tracks[0].names)
        self.groups_ = {g: list(v) for g, v in tracks[0].groups.items()}
        n_m = len(self.names_)
        sums: dict[str, np.ndarray] = {}
        cnts: dict[str, np.ndarray] = {}
        all_sum, all_cnt = np.zeros((n_m, 3)), np.zeros((n_m, 1))
        for track, table in zip(tracks, phones):
            m = track.markers[:, track.index(self.names_)]
            ok = np.isfinite(m).all(axis=2)
            mz = np.where(ok[..., None], m, 0.0)
            for _, row in table.iterrows():
                s, e = _frame_span(float(row["start"]), float(row["end"]), track.rate, track.n_frames)
                if e <= s:
                    continue
                p = normalize_phone(str(row["phone"]))
                sums.setdefault(p, np.zeros((n_m, 3)))
                cnts.setdefault(p, np.zeros((n_m, 1)))
                sums[p] += mz[s:e].sum(axis=0)
                cnts[p] += ok[s:e].sum(axis=0)[:, None]
            all_sum += mz.sum(axis=0)
            all_cnt += ok.sum(axis=0)[:, None]
        if not sums:
            raise InputError(None, "no phoneme of the training tables falls inside its track")
        self.global_ = all_sum / np.maximum(all_cnt, 1)
        self.phones_ = sorted(sums)
        self.poses_ = np.stack(
            [np.where(cnts[p] > 0, sums[p] / np.maximum(cnts[p], 1), self.global_) for p in self.phones_]
        )
        self.counts_ = np.array([int(cnts[p].max()) for p in self.phones_], dtype=np.int64)
        return self

    def pose(self, phone: str) -> np.ndarray:
        """Mean pose (n_markers, 3) of a phoneme; unseen ones use their viseme class, then all frames."""
        p = normalize_phone(phone)
        pos = {q: i for i, q in enumerate(self.phones_)}
        if p in pos:
            return self.poses_[pos[p]]
        same = [pos[q] for q in self.phones_ if viseme_of(q) == viseme_of(p)]
        if same:
            w = self.counts_[same].astype(np.float64)
            return np.tensordot(w / w.sum(), self.poses_[same], axes=1)
        return self.global_

    def predict(self, phones: pd.DataFrame, *, n_frames: int, rate: float) -> Track:
        """Motion for a phoneme table: key poses at the phoneme centres, linear in between.

        Parameters
        ----------
        phones : DataFrame
            Columns phone, start, end (seconds).
        n_frames : int
            Output length.
        rate : float
            Frame rate in Hz.

        Returns
        -------
        Track
            Markers (n_frames, n_markers, 3) in head coordinates, mm; no head transforms.
        """
        if not hasattr(self, "poses_"):
            raise RuntimeError("MeanPoseBaseline is not fitted")
        if len(phones) == 0:
            keys_t, keys = np.array([0.0]), self.pose(SILENCE)[None]
        else:
            keys_t = (phones["start"].to_numpy(float) + phones["end"].to_numpy(float)) / 2.0
            keys = np.stack([self.pose(str(p)) for p in phones["phone"]])
        t = np.arange(int(n_frames)) / float(rate)
        flat = keys.reshape(len(keys), -1)
        out = np.empty((len(t), flat.shape[1]))
        for j in range(flat.shape[1]):
            out[:, j] = np.interp(t, keys_t, flat[:, j])
        return Track(
            out.reshape(len(t), len(self.names_), 3),
            float(rate),
            list(self.names_),
            {g: list(v) for g, v in self.groups_.items()},
            meta={"method": "mean_pose"},
        )

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "names": np.array(self.names_, dtype=str),
            "groups": np.array(json.dumps(self.groups_)),
            "phones": np.array(self.phones_, dtype=str),
            "poses": self.poses_,
            "counts": self.counts_,
            "global": self.global_,
        }

    @classmethod
    def from_arrays(cls, d: dict) -> MeanPoseBaseline:
        m = cls()
        m.names_ = [str(s) for s in d["names"].tolist()]
        m.groups_ = json.loads(str(d["groups"].item()))
        m.phones_ = [str(s) for s in d["phones"].tolist()]
        m.poses_ = np.asarray(d["poses"], dtype=np.float64)
        m.counts_ = np.asarray(d["counts"], dtype=np.int64)
        m.global_ = np.asarray(d["global"], dtype=np.float64)
        return m


def _frame_span(start: float, end: float, rate: float, n_frames: int) -> tuple[int, int]:
    s = int(np.clip(round(start * rate), 0, n_frames))
    e = int(np.clip(round(end * rate), 0, n_frames))
    return s, e


# ----------------------------------------------------------------------- (ii) ridge
def context_features(x: np.ndarray, *, context: int, stride: int) -> np.ndarray:
    """Stack each frame with its neighbours at offsets -context..context (step ``stride``).

    Parameters
    ----------
    x : ndarray, shape (T, d)
        Audio features per motion frame.
    context, stride : int
        Frames of context on each side, and the step between the stacked frames.

    Returns
    -------
    ndarray, shape (T, d * n_offsets)
        Edges are padded by repeating the first / last frame.
    """
    x = np.asarray(x, dtype=np.float64)
    offsets = np.arange(-context, context + 1, max(1, stride))
    idx = np.clip(np.arange(len(x))[:, None] + offsets[None, :], 0, len(x) - 1)
    return x[idx].reshape(len(x), -1)


class RidgeBaseline:
    """Ridge regression from audio features with context to motion coefficients.

    Parameters
    ----------
    context : int
        Frames of context on each side of the current frame (at the motion rate).
    stride : int
        Step between context frames.
    alphas : sequence of float
        Ridge strengths tried; the one with the lowest leave-utterances-out error is kept.
    n_folds : int
        Folds (by utterance) of that cross-validation.

    Attributes
    ----------
    alpha_ : float
        The chosen ridge strength.
    x_mean_, x_scale_ : ndarray, shape (F,)
        Standardisation of the stacked features.
    coef_ : ndarray, shape (F, K)
        Weights; K = the summed component counts of ``groups_``.
    intercept_ : ndarray, shape (K,)
    groups_ : list of str
        The groups predicted, in column order.
    sizes_ : list of int
        Components per group.
    cv_errors_ : ndarray, shape (n_alphas,)
        Cross-validated mean squared error per alpha (coefficient units).
    """

    def __init__(
        self,
        *,
        context: int = RidgeBaselineParams.context,
        stride: int = RidgeBaselineParams.stride,
        alphas: Sequence[float] = RidgeBaselineParams.alphas,
        n_folds: int = RidgeBaselineParams.n_folds,
    ):
        self.context = int(context)
        self.stride = int(stride)
        self.alphas = tuple(float(a) for a in alphas)
        self.n_folds = int(n_folds)

    def _features(self, x: np.ndarray) -> np.ndarray:
        return context_features(x, context=self.context, stride=self.stride)

    def fit(
        self,
        features: Sequence[np.ndarray],
        coeffs: Sequence[dict[str, np.ndarray]],
        *,
        groups: Sequence[str] = ("lips", "upper"),
    ) -> RidgeBaseline:
        """Fit on training utterances.

        Parameters
        ----------
        features : sequence of ndarray, each (T_u, d)
            Audio features per utterance at the motion frame rate.
        coeffs : sequence of dict
            ``MotionModel.transform`` of each utterance's track (group -> (T_u, k)).
        groups : sequence of str
            Groups to predict.
        """
        if len(features) != len(coeffs) or not features:
            raise ValueError(
                f"need one coefficient set per feature curve, got {len(features)} and {len(coeffs)}"
            )
        self.groups_ = list(groups)
        self.sizes_ = [int(np.asarray(coeffs[0][g]).shape[1]) for g in self.groups_]
        xs, ys, fold = [], [], []
        for u, (f, c) in enumerate(zip(features, coeffs)):
            y = np.concatenate([np.asarray(c[g], dtype=np.float64) for g in self.groups_], axis=1)
            n = min(len(f), len(y))
            x = self._features(np.asarray(f, dtype=np.float64)[:n])
            y = y[:n]
            ok = np.isfinite(y).all(axis=1) & np.isfinite(x).all(axis=1)
            xs.append(x[ok])
            ys.append(y[ok])
            fold.append(np.full(int(ok.sum()), u % max(self.n_folds, 1)))
        x, y, fold = np.concatenate(xs), np.concatenate(ys), np.concatenate(fold)
        self.x_mean_ = x.mean(axis=0)
        self.x_scale_ = x.std(axis=0)
        self.x_scale_[self.x_scale_ < 1e-12] = 1.0
        z = (x - self.x_mean_) / self.x_scale_
        folds = np.unique(fold)
        errs = np.zeros(len(self.alphas))
        if len(folds) > 1 and len(self.alphas) > 1:
            for f in folds:
                tr, te = fold != f, fold == f
                stats = _ridge_stats(z[tr], y[tr])
                for a, alpha in enumerate(self.alphas):
                    w, b = _ridge_solve(*stats, alpha)
                    errs[a] += float(((z[te] @ w + b - y[te]) ** 2).sum())
            errs /= len(y)
        self.cv_errors_ = errs
        self.alpha_ = self.alphas[int(np.argmin(errs))]
        self.coef_, self.intercept_ = _ridge_solve(*_ridge_stats(z, y), self.alpha_)
        log.info(
            "ridge baseline: alpha %g (cv errors %s), %d features, %d frames",
            self.alpha_,
            np.round(errs, 4).tolist(),
            z.shape[1],
            len(y),
        )
        return self

    def predict(self, features: np.ndarray) -> dict[str, np.ndarray]:
        """Coefficients per group from features (T, d): group -> (T, k)."""
        if not hasattr(self, "coef_"):
            raise RuntimeError("RidgeBaseline is not fitted")
        z = (self._features(features) - self.x_mean_) / self.x_scale_
        y = z @ self.coef_ + self.intercept_
        out, at = {}, 0
        for g, k in zip(self.groups_, self.sizes_):
            out[g] = y[:, at : at + k]
            at += k
        return out

    def to_arrays(self) -> dict[str, np.ndarray]:
        params = {
            "context": self.context,
            "stride": self.stride,
            "alphas": list(self.alphas),
            "n_folds": self.n_folds,
        }
        return {
            "params": np.array(json.dumps(params)),
            "groups": np.array(self.groups_, dtype=str),
            "sizes": np.array(self.sizes_, dtype=np.int64),
            "alpha": np.array(self.alpha_),
            "x_mean": self.x_mean_,
            "x_scale": self.x_scale_,
            "coef": self.coef_,
            "intercept": self.intercept_,
            "cv_errors": self.cv_errors_,
        }

    @classmethod
    def from_arrays(cls, d: dict) -> RidgeBaseline:
        m = cls(**json.loads(str(d["params"].item())))
        m.groups_ = [str(s) for s in d["groups"].tolist()]
        m.sizes_ = [int(v) for v in d["sizes"].tolist()]
        m.alpha_ = float(d["alpha"])
        for key in ("x_mean", "x_scale", "coef", "intercept", "cv_errors"):
            setattr(m, key + "_", np.asarray(d[key], dtype=np.float64))
        return m


def _ridge_stats(z: np.ndarray, y: np.ndarray):
    zm, ym = z.mean(axis=0), y.mean(axis=0)
    zc = z - zm
    return zc.T @ zc, zc.T @ (y - ym), zm, ym


def _ridge_solve(gram, cross, zm, ym, alpha):
    w = np.linalg.solve(gram + alpha * np.eye(len(gram)), cross)
    return w, ym - zm @ w


# ------------------------------------------------------------------------------ I/O
def save_baselines(path: str | os.PathLike, *, mean_pose: MeanPoseBaseline, ridge: RidgeBaseline) -> None:
    """Both baselines in one ``.npz`` file, written atomically."""
    arrays = {"format": np.array(FORMAT)}
    arrays.update({f"mean_pose/{k}": v for k, v in mean_pose.to_arrays().items()})
    arrays.update({f"ridge/{k}": v for k, v in ridge.to_arrays().items()})
    with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def load_baselines(path: str | os.PathLike) -> tuple[MeanPoseBaseline, RidgeBaseline]:
    """Read :func:`save_baselines` output: ``(mean_pose, ridge)``."""
    from animepipe.checks import reading

    with reading(path, "baselines file"), np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    if "format" not in d or str(d["format"].item()) != FORMAT:
        raise InputError(path, "not an animepipe baselines file")
    try:
        mp = MeanPoseBaseline.from_arrays({k[10:]: v for k, v in d.items() if k.startswith("mean_pose/")})
        rr = RidgeBaseline.from_arrays({k[6:]: v for k, v in d.items() if k.startswith("ridge/")})
    except (KeyError, ValueError, TypeError) as exc:
        raise InputError(path, f"bad baselines file: {exc}") from None
    return mp, rr
