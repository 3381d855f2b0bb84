"""Rigid head motion: a per-frame rigid transform fitted to the head markers, robust to one bad marker.

The head markers (a rigid headband or bony landmarks) carry the head's pose. Each frame is fitted
by weighted Kabsch (Umeyama without scale) against a reference shape of the head markers; a
leave-one-out pass picks, per frame, the fit that a single bad (swapped, spiked, mislabelled)
marker cannot drag, and a few IRLS steps with Cauchy weights refine it. The reference shape is
placed in a canonical frame fixed by the head markers themselves (centroid at the origin, axes
the principal axes of the shape nearest to the world axes), so every take of one session gets
the same head coordinates.
"""

from __future__ import annotations

from itertools import permutations, product

import numpy as np

from animepipe.capture.clean.filter import nanmedian, norm3
from animepipe.track import proper_rotation


def kabsch(ref: np.ndarray, obs: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted rigid fit ``obs ~ R @ ref + t`` for every frame at once.

    Parameters
    ----------
    ref : ndarray, shape (n_points, 3) or (n_frames, n_points, 3)
        Reference points (head coordinates), one set or one per frame, mm.
    obs : ndarray, shape (n_frames, n_points, 3)
        Observed points (world), mm; entries with zero weight may be NaN.
    weights : ndarray, shape (n_frames, n_points)
        Non-negative weights; a frame needs three non-collinear weighted points.

    Returns
    -------
    rot : ndarray, shape (n_frames, 3, 3)
        Proper rotations (det +1).
    trans : ndarray, shape (n_frames, 3)
        Translations, mm.
    """
    w = np.asarray(weights, dtype=np.float64)
    obs = np.where(w[..., None] > 0, obs, 0.0)
    wsum = np.maximum(w.sum(axis=1, keepdims=True), 1e-12)  # (F, 1)
    wn = w / wsum
    per_frame = ref.ndim == 3
    mu_r = np.einsum("fk,fkd->fd" if per_frame else "fk,kd->fd", wn, ref)  # (F, 3)
    mu_o = np.einsum("fk,fkd->fd", wn, obs)
    rc = (ref if per_frame else ref[None]) - mu_r[:, None]  # (F, K, 3)
    oc = obs - mu_o[:, None]
    cov = np.matmul((oc * wn[..., None]).transpose(0, 2, 1), rc)  # sum_k w o r^T, (F, 3, 3)
    rot, _, _ = proper_rotation(cov)
    trans = mu_o - np.einsum("fij,fj->fi", rot, mu_r)
    return rot, trans


def refine_fit(
    ref: np.ndarray, obs: np.ndarray, visible: np.ndarray, *, scale_mm: float, n_irls: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """Rigid fit of per-frame reference positions to observations with Cauchy IRLS.

    Parameters
    ----------
    ref : ndarray, shape (n_frames, n_points, 3)
        Where each point sits in head coordinates at each frame (no NaN), mm.
    obs : ndarray, shape (n_frames, n_points, 3)
        World positions, NaN where unseen.
    visible : ndarray of bool, shape (n_frames, n_points)
    scale_mm : float
        Cauchy scale; points that move off their reference (fast deformation) lose weight.

    Returns
    -------
    rot : ndarray, shape (n_frames, 3, 3)
    trans : ndarray, shape (n_frames, 3)
    """
    obs0 = np.where(visible[..., None], obs, 0.0)
    w = visible.astype(np.float64)
    rot, trans = kabsch(ref, obs0, w)
    for _ in range(n_irls):
        r = norm3(obs0 - apply(rot, trans, ref))
        rot, trans = kabsch(ref, obs0, w / (1.0 + (r / scale_mm) ** 2))
    return rot, trans


def apply(rot: np.ndarray, trans: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``R @ p + t`` per frame: pts (n_points, 3) or (n_frames, n_points, 3) -> (n_frames, n_points, 3)."""
    return np.matmul(pts, rot.transpose(0, 2, 1)) + trans[:, None]


def apply_inverse(rot: np.ndarray, trans: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``R^T @ (p - t)`` per frame: world (n_frames, n_points, 3) to head coordinates."""
    return np.matmul(pts - trans[:, None], rot)


def _residuals(ref, obs, rot, trans) -> np.ndarray:
    """Distance of each observed point from its fitted reference point, (n_frames, n_points), mm."""
    return norm3(obs - apply(rot, trans, ref))


def robust_fit(
    ref: np.ndarray,
    obs: np.ndarray,
    visible: np.ndarray,
    *,
    scale_mm: float = 1.0,
    n_irls: int = 3,
    leave_one_out: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame rigid fit that one bad marker cannot spoil.

    Every frame is fitted with all visible markers; frames where a marker then lies more than
    three Cauchy scales off are also fitted with each marker left out in turn, and the candidate
    with the lowest Cauchy loss over all visible markers wins. ``n_irls`` iteratively
    reweighted steps refine every frame.

    Parameters
    ----------
    ref : ndarray, shape (n_points, 3)
    obs : ndarray, shape (n_frames, n_points, 3)
        World positions, NaN where not seen.
    visible : ndarray of bool, shape (n_frames, n_points)
    scale_mm : float
        Cauchy scale: residuals well above it get little weight.
    n_irls : int
    leave_one_out : bool
        Try the fits without each marker (skipped in cheap preliminary rounds).

    Returns
    -------
    rot : ndarray, shape (n_frames, 3, 3)
    trans : ndarray, shape (n_frames, 3)
    residual : ndarray, shape (n_frames, n_points)
        Distance of each marker from the fit, mm (NaN where not seen).
    ok : ndarray of bool, shape (n_frames,)
        Frames with at least three visible head markers (others are not fitted).
    """
    vis = visible.astype(np.float64)
    n_vis = visible.sum(axis=1)
    ok = n_vis >= 3
    obs0 = np.where(visible[..., None], obs, 0.0)

    def loss(rot, trans):
        r = _residuals(ref, obs0, rot, trans)
        return (np.log1p((r / scale_mm) ** 2) * vis).sum(axis=1)

    best_r, best_t = kabsch(ref, obs0, vis)
    k = ref.shape[0]
    suspect = np.flatnonzero(
        np.nanmax(np.where(visible, _residuals(ref, obs0, best_r, best_t), 0.0), axis=1) > 3 * scale_mm
    )
    if k >= 4 and leave_one_out and len(suspect):
        o_s, v_s = obs0[suspect], vis[suspect]
        r_s, t_s = best_r[suspect], best_t[suspect]

        def loss(rot, trans):
            r = _residuals(ref, o_s, rot, trans)
            return (np.log1p((r / scale_mm) ** 2) * v_s).sum(axis=1)

        l_s = loss(r_s, t_s)
        for j in range(k):
            w = v_s.copy()
            w[:, j] = 0.0
            usable = w.sum(axis=1) >= 3
            if not usable.any():
                continue
            r_j, t_j = kabsch(ref, o_s, np.where(usable[:, None], w, v_s))
            l_j = loss(r_j, t_j)
            better = usable & (l_j < l_s)
            r_s[better], t_s[better], l_s[better] = r_j[better], t_j[better], l_j[better]
        best_r[suspect], best_t[suspect] = r_s, t_s
    for _ in range(n_irls):
        r = _residuals(ref, obs0, best_r, best_t)
        w = vis / (1.0 + (r / scale_mm) ** 2)
        best_r, best_t = kabsch(ref, obs0, w)
    res = _residuals(ref, obs0, best_r, best_t)
    res[~visible] = np.nan
    return best_r, best_t, res, ok


def canonical_frame(shape: np.ndarray) -> np.ndarray:
    """Express a reference shape in its own canonical frame.

    The origin is the centroid; the axes are the shape's principal axes, ordered and signed so
    that the rotation to them is the one nearest to the identity (heads face the cameras
    roughly the same way in every take, so this choice is the same in every take).

    Parameters
    ----------
    shape : ndarray, shape (n_points, 3)

    Returns
    -------
    ndarray, shape (n_points, 3)
        The same points, centred and rotated.
    """
    c = shape - shape.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    axes = vt  # rows: principal directions (world)
    best, best_tr = None, -np.inf
    for perm in permutations(range(3)):
        for signs in product((1.0, -1.0), repeat=3):
            b = axes[list(perm)] * np.array(signs)[:, None]
            if np.linalg.det(b) < 0:
                continue
            tr = np.trace(b)  # nearest to identity
            if tr > best_tr:
                best, best_tr = b, tr
    return c @ best.T


def reference_shape(
    obs: np.ndarray, visible: np.ndarray, *, scale_mm: float = 1.0, n_iter: int = 2
) -> np.ndarray:
    """Mean shape of rigid markers by generalised Procrustes, in the canonical frame.

    Parameters
    ----------
    obs : ndarray, shape (n_frames, n_points, 3)
        World positions, NaN where not seen.
    visible : ndarray of bool, shape (n_frames, n_points)

    Returns
    -------
    ndarray, shape (n_points, 3)
        Reference positions, mm.
    """
    counts = visible.sum(axis=1)
    full = np.flatnonzero(counts == counts.max())
    if counts.max() < 3:
        raise ValueError("no frame shows three head markers")
    seed = obs[full[len(full) // 2]]
    ref = seed - np.nanmean(seed, axis=0)
    if np.isnan(ref).any():  # markers missing in every best frame: start from their first sighting
        first = visible.argmax(axis=0)
        miss = np.isnan(ref).any(axis=1)
        ref[miss] = obs[first[miss], np.flatnonzero(miss)] - np.nanmean(seed, axis=0)
    for it in range(n_iter):  # leave-one-out only in the last round: the median resists the rest
        rot, trans, _, ok = robust_fit(
            ref, obs, visible, scale_mm=scale_mm, n_irls=1, leave_one_out=it == n_iter - 1
        )
        local = apply_inverse(rot, trans, np.where(visible[..., None], obs, np.nan))
        local[~ok] = np.nan
        ref = nanmedian(local, axis=0)
    return canonical_frame(ref)


def to_quaternion(rot: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) to unit quaternions (n, 4) as (w, x, y, z), sign-continuous in n."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(rot).as_quat()[:, [3, 0, 1, 2]]
    flips = np.einsum("ij,ij->i", q[1:], q[:-1]) < 0
    sign = np.concatenate([[1.0], np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)])
    return q * sign[:, None]


def from_quaternion(q: np.ndarray) -> np.ndarray:
    """Quaternions (n, 4) as (w, x, y, z), normalised here, to rotation matrices (n, 3, 3)."""
    from scipy.spatial.transform import Rotation

    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()


def to_homogeneous(rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """(n, 3, 3) and (n, 3) to (n, 4, 4) transforms."""
    out = np.tile(np.eye(4), (rot.shape[0], 1, 1))
    out[:, :3, :3] = rot
    out[:, :3, 3] = trans
    return out
