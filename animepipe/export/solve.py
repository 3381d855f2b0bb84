"""Blendshape weights from marker displacements.

Every frame of a motion is solved for shape weights in [0, 1] that best reproduce the marker
displacements from the rest frame: bounded least squares with a small temporal smoothness term
and a small ridge,

    min_W  sum_t |B w_t - d_t|^2 + smooth * sum_t |w_t - w_(t-1)|^2 + ridge * sum_t |w_t|^2,
    0 <= W <= 1,

solved for all frames at once by accelerated projected gradient (FISTA, warm-started from the
unconstrained per-frame solution), which vectorises over frames.
"""

from __future__ import annotations

import os

import numpy as np

from animepipe.atomic import atomic_path
from animepipe.errors import InputError


class BlendshapeSolver:
    """Per-frame shape weights in [0, 1] from marker displacements (estimator: fit, transform).

    Parameters
    ----------
    smoothness : float
        Weight of the squared weight change between frames (mm^2 per unit^2).
    ridge : float
        Weight of the squared weights (keeps shapes the markers do not see at 0).
    max_iter : int
        FISTA iterations at most.
    tol : float
        Stop when no shape moves any marker by more than this (mm) in one iteration: the
        weight change scaled by the shape's largest marker displacement, so shapes the
        markers hardly see (eyeball turns) do not hold the solve up.

    Attributes
    ----------
    basis_ : ndarray, shape (n_markers * 3, n_shapes)
        Marker displacements per unit weight, mm.
    lipschitz_ : float
    residual_mm_ : ndarray, shape (n_frames,)
        After :meth:`transform`: mean marker distance of the solved weights, mm, per frame.
    marker_error_mm_ : ndarray, shape (n_frames, n_markers)
        After :meth:`transform`: distance of each marker from its solved place, mm.
    n_iter_ : int
    """

    def __init__(
        self, *, smoothness: float = 1.0, ridge: float = 1e-3, max_iter: int = 3000, tol: float = 1e-4
    ):
        self.smoothness, self.ridge, self.max_iter, self.tol = smoothness, ridge, max_iter, tol

    def fit(self, basis: np.ndarray) -> BlendshapeSolver:
        """Precompute for a basis of shape (n_markers, 3, n_shapes) (mm per unit weight)."""
        b = np.asarray(basis, dtype=np.float64)
        self.n_markers_ = b.shape[0]
        self.basis_ = b.reshape(-1, b.shape[-1])
        k = self.basis_.shape[1]
        self.gram_ = self.basis_.T @ self.basis_ + self.ridge * np.eye(k)
        # Lipschitz constant of the gradient: data term + ridge + the temporal chain (at most 4 smooth)
        self.lipschitz_ = float(np.linalg.eigvalsh(self.gram_)[-1] + 4.0 * self.smoothness)
        self.reach_ = np.abs(self.basis_).max(axis=0)  # mm per unit weight, per shape
        self._plain = np.linalg.solve(self.gram_ + 1e-9 * np.eye(k), self.basis_.T)
        return self

    def transform(self, disp: np.ndarray) -> np.ndarray:
        """Weights for displacements (n_frames, n_markers, 3), mm; returns (n_frames, n_shapes)."""
        d = np.asarray(disp, dtype=np.float64).reshape(len(disp), -1)
        if not np.isfinite(d).all():
            raise InputError(None, "marker displacements contain NaN (fill gaps first)")
        c = d @ self.basis_  # (T, K): B^T d_t per frame
        g = self.gram_
        lam = self.smoothness
        step = 1.0 / self.lipschitz_
        w = np.clip(d @ self._plain.T, 0.0, 1.0)  # warm start: clipped unconstrained solution
        y, w_old, t = w.copy(), w.copy(), 1.0
        it = 0
        while it < self.max_iter:
            it += 1
            grad = y @ g - c
            if lam > 0 and len(y) > 1:
                lap = np.zeros_like(y)
                lap[1:] += y[1:] - y[:-1]
                lap[:-1] += y[:-1] - y[1:]
                grad += lam * lap
            w = np.clip(y - step * grad, 0.0, 1.0)
            change = (np.abs(w - w_old).max(axis=0) * self.reach_).max()
            t_new = 0.5 * (1 + np.sqrt(1 + 4 * t * t))
            y = w + ((t - 1) / t_new) * (w - w_old)
            # adaptive restart (O'Donoghue & Candes): drop the momentum when it points uphill
            if np.sum(grad * (w - w_old)) > 0:
                y, t_new = w.copy(), 1.0
            w_old, t = w, t_new
            if change < self.tol:
                break
        self.n_iter_ = it
        fit = (w @ self.basis_.T).reshape(len(w), self.n_markers_, 3)
        self.marker_error_mm_ = np.linalg.norm(fit - d.reshape(len(d), self.n_markers_, 3), axis=2)
        self.residual_mm_ = self.marker_error_mm_.mean(axis=1)
        return w

    def save(self, path: str | os.PathLike) -> None:
        with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as f:
            np.savez(
                f, basis=self.basis_, n_markers=self.n_markers_, smoothness=self.smoothness, ridge=self.ridge
            )

    @classmethod
    def load(cls, path: str | os.PathLike) -> BlendshapeSolver:
        with np.load(path, allow_pickle=False) as z:
            s = cls(smoothness=float(z["smoothness"]), ridge=float(z["ridge"]))
            return s.fit(z["basis"].reshape(int(z["n_markers"]), 3, -1))
