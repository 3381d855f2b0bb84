"""Gap filling: cubic smoothing splines for short gaps, low-rank reconstruction for long ones.

Facial markers move together, so a marker's trajectory during a gap is predicted from the
markers that move with it and stay visible (in the style of PCA-based gap filling, Gløersen &
Federolf 2016, with local marker sets as in Tits et al. 2018): :func:`local_fill` picks the
markers that best explain the gap's marker over the rest of the take and maps them onto it by
principal-component regression, its rank chosen by generalised cross-validation. When a take
cannot train that (too few frames), a probabilistic-PCA model of the whole marker set, fitted
by a few EM-like rounds, gives each frame's missing coordinates as their posterior mean
(:func:`lowrank_fill`), optionally tied to the data at both ends by an offset ramp. Gaps never
get a flat hold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from animepipe.track import interp_gaps


@dataclass(frozen=True)
class Gap:
    """One run of missing frames of one marker: frames ``start`` to ``end`` inclusive."""

    marker: int
    start: int
    end: int

    @property
    def length(self) -> int:
        return self.end - self.start + 1


def find_gaps(visible: np.ndarray) -> list[Gap]:
    """Runs of missing frames per marker.

    Parameters
    ----------
    visible : ndarray of bool, shape (n_frames, n_markers)

    Returns
    -------
    list of Gap, ordered by marker then start.
    """
    miss = ~visible
    pad = np.zeros((1, miss.shape[1]), dtype=bool)
    d = np.diff(np.concatenate([pad, miss, pad]).astype(np.int8), axis=0)
    sm, sf = np.nonzero(d.T == 1)
    em, ef = np.nonzero(d.T == -1)
    return [Gap(int(m), int(s), int(e) - 1) for m, s, e in zip(sm, sf, ef)]


def _interp_init(x: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Linear interpolation in time per column (edges held): the starting point of the EM rounds."""
    return interp_gaps(x, ~obs)


@dataclass
class LowRankModel:
    """PPCA model of one take's flattened marker frames.

    Attributes
    ----------
    mean_ : ndarray, shape (n_coords,)
    basis_ : ndarray, shape (n_coords, rank)
        Orthonormal principal directions.
    var_ : ndarray, shape (rank,)
        Variance along each direction, mm^2.
    noise_ : float
        Isotropic residual variance per coordinate, mm^2.
    """

    mean_: np.ndarray
    basis_: np.ndarray
    var_: np.ndarray
    noise_: float

    @classmethod
    def fit(
        cls,
        x: np.ndarray,
        *,
        energy: float,
        max_rank: int,
        noise_var: float | None = None,
        noise_factor: float = 1.0,
        extra: np.ndarray | None = None,
    ) -> LowRankModel:
        """Fit to a gap-free matrix ``x`` (n_frames, n_coords).

        The rank is the number of components above the noise: eigenvalues over ``noise_factor``
        times the Marchenko-Pastur edge of white noise of variance ``noise_var`` (when given),
        at most enough for ``energy`` of the variance and at most ``max_rank``. ``extra``
        directions (n_coords, k) are added to the basis (made orthogonal to it), each with the
        variance the data show along it: known modes too weak to pass the noise test.
        """
        mu = x.mean(axis=0)
        xc = x - mu
        n, d = xc.shape
        if n >= d:
            evals, evecs = np.linalg.eigh(xc.T @ xc / n)
            evals, evecs = evals[::-1], evecs[:, ::-1]
        else:
            g_vals, g_vecs = np.linalg.eigh(xc @ xc.T / n)
            g_vals, g_vecs = g_vals[::-1], g_vecs[:, ::-1]
            keep = g_vals > g_vals[0] * 1e-12
            evals = g_vals[keep]
            evecs = xc.T @ g_vecs[:, keep] / np.sqrt(n * evals)
        evals = np.maximum(evals, 0.0)
        total = evals.sum()
        if total <= 0:
            return cls(mu, np.zeros((d, 0)), np.zeros(0), 1e-6)
        cum = np.cumsum(evals) / total
        rank = int(min(np.searchsorted(cum, energy) + 1, max_rank, len(evals) - 1 if len(evals) > 1 else 1))
        if noise_var is not None:
            edge = noise_factor * noise_var * (1.0 + np.sqrt(d / n)) ** 2
            rank = min(rank, int((evals > edge).sum()))
        rank = max(rank, 1)
        rest = evals[rank:]
        noise = max(float(rest.sum() / max(d - rank, 1)) if len(rest) else 1e-6, 1e-6)
        basis, var = evecs[:, :rank], evals[:rank]
        if extra is not None and extra.shape[1]:
            e = extra - basis @ (basis.T @ extra)
            q, r = np.linalg.qr(e)
            q = q[:, np.abs(np.diag(r)) > 1e-6 * max(np.abs(np.diag(r)).max(), 1e-12)]
            v_extra = np.maximum(((xc @ q) ** 2).mean(axis=0) - noise, 0.01 * noise)
            basis, var = np.hstack([basis, q]), np.concatenate([var, v_extra])
        return cls(mu, basis.copy(), var.copy(), noise)

    def complete(self, x: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Posterior mean of the unobserved entries of each row given its observed ones.

        Parameters
        ----------
        x : ndarray, shape (n_frames, n_coords)
            Values; unobserved entries are ignored.
        obs : ndarray of bool, shape (n_frames, n_coords)

        Returns
        -------
        ndarray, shape (n_frames, n_coords)
            ``x`` with unobserved entries replaced by their reconstruction.
        """
        out = x.copy()
        v, mu = self.basis_, self.mean_
        if v.shape[1] == 0:
            out[~obs] = np.broadcast_to(mu, x.shape)[~obs]
            return out
        rows = np.flatnonzero(~obs.all(axis=1))
        if len(rows) == 0:
            return out
        prior = self.noise_ / self.var_
        gram = v.T @ v  # identity, kept general
        patterns, inverse = np.unique(obs[rows], axis=0, return_inverse=True)
        xc = np.where(obs, x - mu, 0.0)
        for p, pat in enumerate(patterns):
            r = rows[inverse.ravel() == p]
            miss = ~pat
            vm = v[miss]
            a = gram - vm.T @ vm
            a[np.diag_indices_from(a)] += prior
            coef = np.linalg.solve(a, v.T @ xc[r].T)  # (rank, n_rows); unobserved entries are 0 in xc
            out[np.ix_(r, np.flatnonzero(miss))] = (mu[miss][:, None] + vm @ coef).T
        return out


def noise_variance(x: np.ndarray, obs: np.ndarray) -> float:
    """White-noise variance per coordinate from second differences in time, mm^2.

    Smooth motion has almost no energy in the second difference at the frame rate, white noise
    of variance s^2 gives 6 s^2 there; the median over coordinates resists fast-moving ones.
    """
    d2 = x[2:] - 2 * x[1:-1] + x[:-2]
    ok = obs[2:] & obs[1:-1] & obs[:-2]
    v = [np.median(d2[ok[:, j], j] ** 2) / 6.0 for j in range(x.shape[1]) if ok[:, j].sum() > 10]
    return float(np.median(v)) / 0.455 if v else 0.0  # median of chi2(1) is 0.455 of its mean


def rigid_directions(mean: np.ndarray) -> np.ndarray:
    """The six infinitesimal rigid motions of a marker set, as (3 * n_markers, 6) directions.

    Parameters
    ----------
    mean : ndarray, shape (n_markers, 3)
        Positions the motions act on (translations x, y, z, then rotations about x, y, z
        through the centroid).
    """
    m = mean.shape[0]
    c = mean - mean.mean(axis=0)
    out = np.zeros((m, 3, 6))
    for k in range(3):
        out[:, k, k] = 1.0
        axis = np.zeros(3)
        axis[k] = 1.0
        out[:, :, 3 + k] = np.cross(axis, c)
    return out.reshape(3 * m, 6)


def lowrank_fill(
    x: np.ndarray,
    obs: np.ndarray,
    *,
    energy: float,
    max_rank: int,
    n_iter: int,
    noise_factor: float | None = None,
    rigid_modes: bool = False,
) -> tuple[np.ndarray, LowRankModel]:
    """Complete a matrix by alternating PPCA fits and posterior-mean refills.

    Parameters
    ----------
    x : ndarray, shape (n_frames, n_coords)
    obs : ndarray of bool, shape (n_frames, n_coords)
    energy, max_rank :
        Rank choice of each fit (share of variance kept, cap).
    n_iter : int
        Rounds of fit and refill.

    Returns
    -------
    filled : ndarray, shape (n_frames, n_coords)
    model : LowRankModel
        The last fit.
    """
    filled = _interp_init(np.where(obs, x, 0.0), obs)
    noise = noise_variance(filled, obs) if noise_factor else None
    model = None
    for _ in range(max(n_iter, 1)):
        extra = rigid_directions(filled.mean(axis=0).reshape(-1, 3)) if rigid_modes else None
        model = LowRankModel.fit(
            filled,
            energy=energy,
            max_rank=max_rank,
            noise_var=noise,
            noise_factor=noise_factor or 1.0,
            extra=extra,
        )
        filled = model.complete(filled, obs)
    return filled, model


def _boundary_offsets(
    h: np.ndarray, visible: np.ndarray, model: LowRankModel, filled: np.ndarray, gap: Gap, k: int
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Mean (observed - reconstructed) offset of the gap's marker over up to ``k`` frames each side.

    The reconstruction at the boundary frames hides the gap's marker, as inside the gap.
    """
    f, m, _ = h.shape
    out = []
    for lo, hi in ((gap.start - k, gap.start), (gap.end + 1, gap.end + 1 + k)):
        fr = np.arange(max(lo, 0), min(hi, f))
        fr = fr[visible[fr, gap.marker]]
        if len(fr) == 0:
            out.append(None)
            continue
        obs = np.repeat(visible[fr], 3, axis=1)
        obs[:, 3 * gap.marker : 3 * gap.marker + 3] = False
        pred = model.complete(filled[fr], obs)[:, 3 * gap.marker : 3 * gap.marker + 3]
        out.append((h[fr, gap.marker] - pred).mean(axis=0))
    return out[0], out[1]


def spline_fill(
    y: np.ndarray, visible: np.ndarray, gap: Gap, *, context: int, smoothing: float | None = None
) -> np.ndarray:
    """Cubic-spline values for the frames of one gap from ``context`` visible frames each side.

    Parameters
    ----------
    y : ndarray, shape (n_frames, 3)
        One marker's trajectory, mm.
    visible : ndarray of bool, shape (n_frames,)
    gap : Gap
    context : int
    smoothing : float, optional
        Penalty of a cubic smoothing spline on the curvature (frames^4 units: about
        ``(1 / (2 pi f))^4`` passes frequencies below ``f`` cycles per frame). The knots carry
        0.2-0.5 mm of noise, which an interpolating spline (None) would amplify across the gap.

    Returns
    -------
    ndarray, shape (gap.length, 3)
    """
    from scipy.interpolate import CubicSpline, make_smoothing_spline

    t = np.arange(len(y))
    before = t[: gap.start][visible[: gap.start]][-context:]
    after = t[gap.end + 1 :][visible[gap.end + 1 :]][:context]
    knots = np.concatenate([before, after])
    inside = np.arange(gap.start, gap.end + 1)
    if len(before) == 0 or len(after) == 0 or len(knots) < 5:
        return np.array([np.interp(inside, knots, y[knots, d]) for d in range(3)]).T
    if smoothing is not None:
        return make_smoothing_spline(knots.astype(float), y[knots], lam=smoothing, axis=0)(inside)
    return CubicSpline(knots, y[knots], axis=0)(inside)


def local_fill(
    h: np.ndarray, visible: np.ndarray, gap: Gap, *, n_predictors: int, min_train: int = 24
) -> np.ndarray | None:
    """Reconstruct one gap from the markers that move with the gap's marker.

    The predictors are the ``n_predictors`` markers, seen throughout the gap, whose positions
    best explain the gap's marker (R^2 of a 3x3 linear fit over the frames both are seen). The
    marker is regressed on the leading principal components of the predictors over the take's
    frames where all are seen (a low-rank reconstruction; the rank minimises the generalised
    cross-validation error), and predicted in the gap.

    Parameters
    ----------
    h : ndarray, shape (n_frames, n_markers, 3)
        Positions (head coordinates), mm, NaN in gaps.
    visible : ndarray of bool, shape (n_frames, n_markers)
    gap : Gap
    n_predictors : int
    min_train : int
        Fewest training frames; with fewer, None.

    Returns
    -------
    ndarray, shape (gap.length, 3), or None when the take cannot train it.
    """
    k = gap.marker
    inside = slice(gap.start, gap.end + 1)
    cand = np.flatnonzero(visible[inside].all(axis=0))
    cand = cand[cand != k]
    train = visible[:, k].copy()
    train[inside] = False
    if train.sum() < min_train or len(cand) < 1:
        return None
    y = h[train, k]  # (n, 3)
    w = visible[train][:, cand].astype(np.float64)  # (n, C)
    xc = np.where(w[..., None] > 0, h[train][:, cand], 0.0)  # (n, C, 3)
    n_c = np.maximum(w.sum(axis=0), 1.0)
    mx = xc.sum(axis=0) / n_c[:, None]  # (C, 3)
    my = (w.T @ y) / n_c[:, None]  # (C, 3), the target's mean over each candidate's frames
    sxx = np.einsum("nci,ncj->cij", xc, xc) - n_c[:, None, None] * mx[:, :, None] * mx[:, None, :]
    sxy = np.einsum("nci,nj->cij", xc, y) - n_c[:, None, None] * mx[:, :, None] * my[:, None, :]
    syy = w.T @ np.einsum("ni,ni->n", y, y) - n_c * np.einsum("ci,ci->c", my, my)
    sxx[:, np.arange(3), np.arange(3)] += 1e-6
    r2 = np.einsum("cij,cij->c", sxy, np.linalg.solve(sxx, sxy)) / np.maximum(syy, 1e-12)
    r2[n_c < min_train] = -np.inf
    pred = cand[np.argsort(-r2)[:n_predictors]]
    rows = train & visible[:, pred].all(axis=1)
    if rows.sum() < min_train:
        return None
    x = h[:, pred].reshape(h.shape[0], -1)
    xm, ym = x[rows].mean(axis=0), h[rows, k].mean(axis=0)
    xt, yc = x[rows] - xm, h[rows, k] - ym
    u, sv, vt = np.linalg.svd(xt, full_matrices=False)
    uty = u.T @ yc
    n = len(yc)
    q = (uty**2).sum(axis=1)  # (p,), energy of the target along each principal direction
    rss = float((yc**2).sum()) - np.cumsum(q)  # keeping the first r directions, r = 1..p
    ranks = np.arange(1, len(sv) + 1)
    gcv = n * rss / np.maximum(n - ranks, 1.0) ** 2
    r = int(ranks[int(np.argmin(gcv))])
    b = vt[:r].T @ (uty[:r] / sv[:r, None])
    return ym + (x[inside] - xm) @ b


@dataclass
class FillReport:
    """What :func:`fill_gaps` did."""

    gaps: int = 0
    spline: int = 0
    lowrank: int = 0
    local: int = 0
    over_max: int = 0
    frames_filled: int = 0
    longest_frames: int = 0
    rank: int = 0


def fill_gaps(
    h: np.ndarray,
    visible: np.ndarray,
    *,
    spline_max_frames: int,
    max_gap_frames: int,
    energy: float,
    max_rank: int,
    n_iter: int,
    ramp_frames: int,
    spline_context: int,
    noise_factor: float | None = 4.0,
    rigid_modes: bool = True,
    local_predictors: int = 0,
    spline_smoothing: float | None = None,
) -> tuple[np.ndarray, FillReport]:
    """Fill every gap of a take.

    Parameters
    ----------
    h : ndarray, shape (n_frames, n_markers, 3)
        Positions (head coordinates), mm, NaN in gaps.
    visible : ndarray of bool, shape (n_frames, n_markers)
    spline_max_frames : int
        Gaps up to this length are spline-interpolated; longer ones are reconstructed.
    max_gap_frames : int
        Longer gaps are still reconstructed, but counted in ``over_max``.
    energy, max_rank, n_iter :
        Low-rank model (see :func:`lowrank_fill`).
    ramp_frames : int
        Frames each side of a gap used to tie the reconstruction to the data.
    spline_context : int
        Visible frames each side the spline goes through.

    Returns
    -------
    filled : ndarray, shape (n_frames, n_markers, 3)
        No NaN left.
    report : FillReport
    """
    f, m, _ = h.shape
    gaps = find_gaps(visible)
    rep = FillReport(gaps=len(gaps), frames_filled=int((~visible).sum()))
    out = h.copy()
    if not gaps:
        return out, rep
    rep.longest_frames = max(g.length for g in gaps)
    rep.over_max = sum(g.length > max_gap_frames for g in gaps)
    model, filled = None, None
    for g in gaps:
        if g.length <= spline_max_frames and 0 < g.start and g.end < f - 1:
            out[g.start : g.end + 1, g.marker] = spline_fill(
                h[:, g.marker], visible[:, g.marker], g, context=spline_context, smoothing=spline_smoothing
            )
            rep.spline += 1
            continue
        rep.lowrank += 1
        if local_predictors:
            loc = local_fill(h, visible, g, n_predictors=local_predictors)
            if loc is not None:
                out[g.start : g.end + 1, g.marker] = loc
                rep.local += 1
                continue
        if model is None:  # the whole-take model, fitted once, only when a gap needs it
            obs = np.repeat(visible, 3, axis=1)
            filled, model = lowrank_fill(
                h.reshape(f, 3 * m),
                obs,
                energy=energy,
                max_rank=max_rank,
                n_iter=n_iter,
                noise_factor=noise_factor,
                rigid_modes=rigid_modes,
            )
            rep.rank = int(model.basis_.shape[1])
        d0, d1 = _boundary_offsets(h, visible, model, filled, g, ramp_frames)
        if d0 is None and d1 is None:
            d0 = d1 = np.zeros(3)
        elif d0 is None:
            d0 = d1
        elif d1 is None:
            d1 = d0
        s = (np.arange(1, g.length + 1) / (g.length + 1))[:, None]
        recon = filled.reshape(f, m, 3)
        out[g.start : g.end + 1, g.marker] = recon[g.start : g.end + 1, g.marker] + d0 * (1 - s) + d1 * s
    return out, rep
