"""Dynamic time warping (DTW) of multivariate curves, compiled with numba.

Used by the graph search (audio cost, paper equation 5), by time-warping in post-processing
(section 4.3) and by emotion mapping. All functions take curves as float arrays of shape
(n_frames, n_dims); the local distance is the Euclidean distance between frames, steps are
(1, 0), (0, 1) and (1, 1), and the path runs from (0, 0) to (n - 1, m - 1).

API (stable)
------------
``dtw(x, y) -> (cost, path)``
    Cost (sum of local distances along the optimal path, same units as the curves) and the
    path, an int64 array (k, 2) of (i, j) index pairs, monotone in both columns.
``dtw_cost(x, y) -> float``
    The cost only (O(m) memory).
``dtw_costs(x, ys, offsets=None, *, index=None) -> ndarray (K,)``
    One query against many curves: ``ys`` is a list of (m_k, d) arrays, or one stacked
    (total, d) array with ``offsets`` (K + 1,) so curve k is ``ys[offsets[k]:offsets[k + 1]]``;
    ``index`` picks a subset of those curves (the result then has ``len(index)`` entries).
``dtw_pairs(xs, ys) -> ndarray (K,)``
    Cost of each pair ``(xs[k], ys[k])``.
``dtw_costs_flat(xflat, xstarts, xends, yflat, ystarts, yends) -> ndarray (K,)``
    Many pairs as row spans of two stacked arrays, in parallel (numba threads): what the graph
    search uses to score every (input phone, candidate node) pair in one call.
``warp_map(path, n) -> ndarray (n,)``
    For each index i of x, the mean matched index of y (float): the time-warp function that
    post-processing applies to motion curves.

Compilation results are cached on disk (numba ``cache=True``), so only the first run in a
fresh checkout pays for compiling (about a second).
"""

from __future__ import annotations

import numpy as np

try:  # numba comes with librosa; the pure-Python fallback is correct but slow.
    from numba import njit, prange
except ImportError:  # pragma: no cover
    def njit(*args, **kwargs):
        if args and callable(args[0]):
            return args[0]
        return lambda f: f

    prange = range


__all__ = ["dtw", "dtw_cost", "dtw_costs", "dtw_costs_flat", "dtw_pairs", "warp_map"]


@njit(cache=True, nogil=True)
def _accumulated(x, y):
    """Accumulated cost matrix D (n, m): D[i, j] = d(i, j) + min of the three predecessors."""
    n, m, d = x.shape[0], y.shape[0], x.shape[1]
    acc = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(d):
                t = x[i, k] - y[j, k]
                s += t * t
            c = np.sqrt(s)
            if i == 0 and j == 0:
                acc[i, j] = c
            elif i == 0:
                acc[i, j] = c + acc[i, j - 1]
            elif j == 0:
                acc[i, j] = c + acc[i - 1, j]
            else:
                b = acc[i - 1, j - 1]
                if acc[i - 1, j] < b:
                    b = acc[i - 1, j]
                if acc[i, j - 1] < b:
                    b = acc[i, j - 1]
                acc[i, j] = c + b
    return acc


@njit(cache=True, nogil=True)
def _backtrack(acc):
    n, m = acc.shape
    path = np.empty((n + m - 1, 2), dtype=np.int64)
    i, j, k = n - 1, m - 1, 0
    path[0, 0], path[0, 1] = i, j
    while i > 0 or j > 0:
        if i == 0:
            j -= 1
        elif j == 0:
            i -= 1
        else:
            # Prefer the diagonal on ties: the shortest path among the optimal ones.
            diag, up, left = acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1]
            if diag <= up and diag <= left:
                i -= 1
                j -= 1
            elif up <= left:
                i -= 1
            else:
                j -= 1
        k += 1
        path[k, 0], path[k, 1] = i, j
    return path[: k + 1][::-1].copy()


@njit(cache=True, nogil=True, fastmath=True)
def _cost_rows(x, y, y0, y1, row, dist):
    """DTW cost of x against y[y0:y1] with one rolling row (and a distance buffer) of length y1 - y0.

    Distances of a whole row first (vectorisable), then the recurrence along it.
    """
    n, m, d = x.shape[0], y1 - y0, x.shape[1]
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(d):
                t = x[i, k] - y[y0 + j, k]
                s += t * t
            dist[j] = s
        for j in range(m):
            dist[j] = np.sqrt(dist[j])
        if i == 0:
            acc = 0.0
            for j in range(m):
                acc += dist[j]
                row[j] = acc
        else:
            diag = row[0]
            row[0] = row[0] + dist[0]
            for j in range(1, m):
                up = row[j]
                b = diag if diag < up else up
                if row[j - 1] < b:
                    b = row[j - 1]
                diag = up
                row[j] = dist[j] + b
    return row[m - 1]


@njit(cache=True, nogil=True)
def _costs_indexed(x, flat, starts, ends):
    k = starts.shape[0]
    out = np.empty(k)
    longest = 1
    for q in range(k):
        if ends[q] - starts[q] > longest:
            longest = ends[q] - starts[q]
    row, dist = np.empty(longest), np.empty(longest)
    for q in range(k):
        out[q] = _cost_rows(x, flat, starts[q], ends[q], row, dist)
    return out


@njit(cache=True, nogil=True, parallel=True)
def _costs_pairs(xflat, xstarts, xends, yflat, ystarts, yends):
    """Cost of each pair (xflat[xs:xe], yflat[ys:ye]); pairs spread over the numba threads."""
    k = xstarts.shape[0]
    out = np.empty(k)
    n_chunks = min(k, 64)
    for c in prange(n_chunks):
        lo, hi = c * k // n_chunks, (c + 1) * k // n_chunks
        longest = 1
        for q in range(lo, hi):
            if yends[q] - ystarts[q] > longest:
                longest = yends[q] - ystarts[q]
        row, dist = np.empty(longest), np.empty(longest)
        for q in range(lo, hi):
            out[q] = _cost_rows(xflat[xstarts[q]:xends[q]], yflat, ystarts[q], yends[q], row, dist)
    return out


def dtw_costs_flat(xflat, xstarts, xends, yflat, ystarts, yends) -> np.ndarray:
    """Cost-only DTW of many (query, curve) pairs given as row spans of two stacked arrays.

    Parameters
    ----------
    xflat : ndarray (total_x, d), yflat : ndarray (total_y, d)
        Stacked curves (float64, C order).
    xstarts, xends, ystarts, yends : int arrays (K,)
        Pair q compares ``xflat[xstarts[q]:xends[q]]`` with ``yflat[ystarts[q]:yends[q]]``;
        every span non-empty.

    Returns
    -------
    ndarray (K,)
        Computed in parallel over numba's threads (``NUMBA_NUM_THREADS``).
    """
    xflat = np.ascontiguousarray(xflat, dtype=np.float64)
    yflat = np.ascontiguousarray(yflat, dtype=np.float64)
    spans = [np.ascontiguousarray(a, dtype=np.int64) for a in (xstarts, xends, ystarts, yends)]
    if len(spans[0]) == 0:
        return np.zeros(0)
    if np.any(spans[1] <= spans[0]) or np.any(spans[3] <= spans[2]):
        raise ValueError("every curve needs at least one frame")
    if xflat.shape[1] != yflat.shape[1]:
        raise ValueError(f"curves have {xflat.shape[1]} and {yflat.shape[1]} dims")
    return _costs_pairs(xflat, *spans[:2], yflat, *spans[2:])


def _curve(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError(f"{name} must be (n_frames, n_dims), got shape {a.shape}")
    if a.shape[0] == 0:
        raise ValueError(f"{name} has no frames")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} holds NaN or inf")
    return np.ascontiguousarray(a)


def dtw(x, y) -> tuple[float, np.ndarray]:
    """DTW cost and optimal warping path between two curves.

    Parameters
    ----------
    x : array_like, shape (n, d)
    y : array_like, shape (m, d)
        Curves sampled at frames; a 1-D array is one dimension.

    Returns
    -------
    cost : float
        Sum of Euclidean frame distances along the path.
    path : ndarray of int64, shape (k, 2)
        Matched (i, j) pairs from (0, 0) to (n - 1, m - 1), max(n, m) <= k <= n + m - 1.
    """
    x, y = _curve(x, "x"), _curve(y, "y")
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x has {x.shape[1]} dims, y has {y.shape[1]}")
    acc = _accumulated(x, y)
    return float(acc[-1, -1]), _backtrack(acc)


def dtw_cost(x, y) -> float:
    """DTW cost only (same number as ``dtw(x, y)[0]``, O(m) memory)."""
    x, y = _curve(x, "x"), _curve(y, "y")
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x has {x.shape[1]} dims, y has {y.shape[1]}")
    return float(_cost_rows(x, y, 0, y.shape[0], np.empty(y.shape[0]), np.empty(y.shape[0])))


def _stack(curves) -> tuple[np.ndarray, np.ndarray]:
    curves = [_curve(c, f"curve {k}") for k, c in enumerate(curves)]
    if not curves:
        return np.zeros((0, 1)), np.zeros(1, dtype=np.int64)
    lengths = np.array([len(c) for c in curves], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    return np.ascontiguousarray(np.concatenate(curves, axis=0)), offsets


def dtw_costs(x, ys, offsets=None, *, index=None) -> np.ndarray:
    """DTW cost of one query curve against many curves (cost only, compiled loop).

    Parameters
    ----------
    x : array_like, shape (n, d)
        The query curve.
    ys : list of array_like (m_k, d), or ndarray (total, d)
        The curves: a list, or stacked rows with ``offsets``.
    offsets : array_like of int, shape (K + 1,), optional
        With stacked ``ys``: curve k is ``ys[offsets[k]:offsets[k + 1]]`` (each non-empty).
    index : array_like of int, optional
        Only these curves (indices into 0..K-1), in this order.

    Returns
    -------
    ndarray, shape (K,) or (len(index),)
    """
    x = _curve(x, "x")
    if offsets is None:
        flat, offsets = _stack(ys)
    else:
        flat = np.ascontiguousarray(np.asarray(ys, dtype=np.float64))
        if flat.ndim == 1:
            flat = flat[:, None]
        offsets = np.asarray(offsets, dtype=np.int64)
    if flat.shape[0] and flat.shape[1] != x.shape[1]:
        raise ValueError(f"x has {x.shape[1]} dims, curves have {flat.shape[1]}")
    starts, ends = offsets[:-1], offsets[1:]
    if index is not None:
        index = np.asarray(index, dtype=np.int64)
        starts, ends = starts[index], ends[index]
    if np.any(ends <= starts):
        raise ValueError("every curve needs at least one frame")
    return _costs_indexed(x, flat, np.ascontiguousarray(starts), np.ascontiguousarray(ends))


def dtw_pairs(xs, ys) -> np.ndarray:
    """DTW cost of each pair ``(xs[k], ys[k])``; returns ndarray (K,)."""
    if len(xs) != len(ys):
        raise ValueError(f"{len(xs)} query curves but {len(ys)} curves")
    xflat, xo = _stack(xs)
    yflat, yo = _stack(ys)
    if len(xs) == 0:
        return np.zeros(0)
    if xflat.shape[1] != yflat.shape[1]:
        raise ValueError(f"curves have {xflat.shape[1]} and {yflat.shape[1]} dims")
    return _costs_pairs(xflat, xo[:-1], xo[1:], yflat, yo[:-1], yo[1:])


def warp_map(path, n: int) -> np.ndarray:
    """Time-warp function from a DTW path: for each x index 0..n-1 the mean matched y index.

    Parameters
    ----------
    path : ndarray of int, shape (k, 2)
        A path from :func:`dtw`.
    n : int
        Length of x.

    Returns
    -------
    ndarray of float64, shape (n,)
        Fractional y positions, non-decreasing; sample y there (e.g. by linear
        interpolation) to warp y onto x's timing.
    """
    path = np.asarray(path)
    sums = np.bincount(path[:, 0], weights=path[:, 1], minlength=n)[:n]
    counts = np.bincount(path[:, 0], minlength=n)[:n]
    if np.any(counts == 0):
        raise ValueError("path does not cover every x index")
    return sums / counts
