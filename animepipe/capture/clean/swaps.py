"""Label-swap detection and repair.

Two neighbouring markers that exchange labels for some frames show two signs: the vector
between them reverses (faces do not fold, so neighbours never trade places for real), and it
reverses suddenly, within one frame, where the swap starts and ends (trajectory continuity: a
genuine crossing would be gradual). Frames are flagged by the first sign (direction and
distance to the neighbour, in head coordinates), runs of flagged frames are bridged across
frames where one of the pair is unseen, runs whose ends are not sudden are dropped, and run
ends inside an unseen stretch are moved to the biggest jump of the visible marker. Pairs are
repaired greedily, strongest evidence first, and the test is re-run, because one swap also
upsets the pair of a swapped marker and a third marker nearby.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from animepipe.capture.clean.filter import nanmedian, norm3


@dataclass(frozen=True)
class Swap:
    """Markers ``a`` and ``b`` carried each other's labels in frames ``start`` to ``end`` inclusive."""

    a: int
    b: int
    start: int
    end: int


def neighbour_pairs(markers: np.ndarray, *, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Each marker with its ``k`` nearest markers, by median position over frames.

    Parameters
    ----------
    markers : ndarray, shape (n_frames, n_markers, 3)
        Positions in head coordinates (so that the median shape is the face's), NaN in gaps.
    k : int

    Returns
    -------
    pairs : ndarray of int, shape (n_pairs, 2)
        Unordered pairs (a < b).
    dist : ndarray, shape (n_pairs,)
        Distance of their median positions, mm.
    """
    m = markers.shape[1]
    med = nanmedian(markers, axis=0)  # (M, 3)
    d = norm3(med[:, None] - med[None])
    d[np.isnan(d)] = np.inf
    np.fill_diagonal(d, np.inf)
    kk = min(k, m - 1)
    nn = np.argsort(d, axis=1)[:, :kk]
    a = np.repeat(np.arange(m), kk)
    pairs = np.unique(np.sort(np.stack([a, nn.ravel()], axis=1), axis=1), axis=0)
    dist = d[pairs[:, 0], pairs[:, 1]]
    keep = np.isfinite(dist)
    return pairs[keep], dist[keep]


def apply_swaps(arr: np.ndarray, found: list[Swap]) -> np.ndarray:
    """Exchange the columns of each swap over its frames, in order: ``arr`` (n_frames, n_markers, ...)."""
    out = arr.copy()
    for sw in found:
        sl = slice(sw.start, sw.end + 1)
        out[sl, [sw.a, sw.b]] = out[sl, [sw.b, sw.a]]
    return out


def _runs(flag: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) inclusive of True runs of a 1-D boolean array."""
    d = np.diff(np.concatenate([[0], flag.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


def _pair_vectors(markers: np.ndarray, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each pair's vector per frame and its signed projection on the pair's median direction.

    Returns
    -------
    rel : ndarray, shape (n_frames, n_pairs, 3)
        ``x_b - x_a``, mm (NaN where either is unseen).
    proj : ndarray, shape (n_frames, n_pairs)
        Projection on the median direction, mm: positive the usual way round, negative swapped.
    norm : ndarray, shape (n_pairs,)
        Length of the median vector, mm.
    """
    rel = markers[:, pairs[:, 1]] - markers[:, pairs[:, 0]]  # (F, P, 3)
    ref = nanmedian(rel, axis=0)  # (P, 3)
    norm = norm3(ref)
    unit = ref / np.maximum(norm, 1e-9)[:, None]
    return rel, np.einsum("fpd,pd->fp", rel, unit), norm


def detect_swaps(
    markers: np.ndarray,
    visible: np.ndarray,
    *,
    k: int = 4,
    min_flip_mm: float = 2.0,
    min_frames: int = 1,
    min_jump_ratio: float = 0.6,
    max_iter: int = 4,
) -> tuple[np.ndarray, list[Swap]]:
    """Find and undo label swaps between neighbouring markers.

    A swap is a run of frames where the pair's vector points backwards (seeded by frames more
    than ``min_flip_mm`` backwards, grown while it stays backwards), whose ends, where both
    markers are seen, are sudden: the vector reverses within one frame. A genuine crossing of
    two markers would change the vector gradually and is left alone.

    Parameters
    ----------
    markers : ndarray, shape (n_frames, n_markers, 3)
        Positions, mm, NaN in gaps: head coordinates (world ones do, when the head turns little).
    visible : ndarray of bool, shape (n_frames, n_markers)
    k : int
        Neighbours per marker that it may swap with.
    min_flip_mm : float
        A frame seeds a swap when the pair's vector points backwards by more than this (or by a
        quarter of the pair's spacing, if that is more).
    min_frames : int
        Fewest seeding frames a swap needs.
    min_jump_ratio : float
        At a swap's end, ``|v(t) - v(t-1)| / (|v(t)| + |v(t-1)|)`` (1 for a clean reversal,
        near 0 for gradual motion) must reach this.
    max_iter : int
        Rounds of detect-and-repair.

    Returns
    -------
    repaired : ndarray, shape (n_frames, n_markers, 3)
        Copy with the swapped frames exchanged back.
    swaps : list of Swap
    """
    x = markers.copy()
    vis = visible.copy()
    pairs, _ = neighbour_pairs(x, k=k)
    found: list[Swap] = []
    if len(pairs) == 0:
        return x, found
    for _ in range(max_iter):
        rel, proj, norm = _pair_vectors(x, pairs)
        thresh = -np.maximum(min_flip_mm, 0.25 * norm)
        with np.errstate(invalid="ignore"):
            strong = proj < thresh[None, :]
            weak = proj < 0.0
        known = ~np.isnan(proj)
        candidates = []
        for p in np.flatnonzero(strong.sum(axis=0) >= min_frames):
            a, b = (int(v) for v in pairs[p])
            for s, e in _runs(_bridge(weak[:, p], known[:, p])):
                n_strong = int(strong[s : e + 1, p].sum())
                if n_strong < min_frames:
                    continue
                if not (
                    _sudden(rel[:, p], known[:, p], s - 1, s, min_jump_ratio)
                    and _sudden(rel[:, p], known[:, p], e, e + 1, min_jump_ratio)
                ):
                    continue
                s, e = _refine(x, vis, a, b, s, e, known[:, p])
                strength = float(-np.sum(proj[s : e + 1, p][strong[s : e + 1, p]]))
                candidates.append((strength, Swap(a, b, s, e)))
        if not candidates:
            break
        candidates.sort(key=lambda c: -c[0])
        taken: list[Swap] = []
        for _, sw in candidates:
            clash = any({sw.a, sw.b} & {t.a, t.b} and sw.start <= t.end and t.start <= sw.end for t in taken)
            if not clash:
                taken.append(sw)
        x = apply_swaps(x, taken)
        vis = apply_swaps(vis, taken)
        found.extend(taken)
    return x, _merge(found)


def _sudden(rel: np.ndarray, known: np.ndarray, i: int, j: int, min_ratio: float) -> bool:
    """Whether the pair vector reverses suddenly between frames i and j (True when unknown there)."""
    if i < 0 or j >= len(rel) or not (known[i] and known[j]):
        return True
    jump = norm3(rel[j] - rel[i])
    return bool(jump >= min_ratio * (norm3(rel[i]) + norm3(rel[j])))


def _bridge(flag: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Flagged runs joined across frames with no evidence (one of the pair unseen)."""
    out = flag.copy()
    idx = np.flatnonzero(known)
    if len(idx) < 2:
        return out
    kf = flag[idx]
    # consecutive known frames both flagged: everything between them is swapped too
    both = kf[:-1] & kf[1:]
    for i in np.flatnonzero(both & (np.diff(idx) > 1)):
        out[idx[i] : idx[i + 1] + 1] = True
    return out


def _refine(
    x: np.ndarray, vis: np.ndarray, a: int, b: int, s: int, e: int, known: np.ndarray
) -> tuple[int, int]:
    """Extend run ends into neighbouring frames without pair evidence, up to the visible marker's jump."""
    f = x.shape[0]
    lo = s
    while lo > 0 and not known[lo - 1]:
        lo -= 1
    hi = e
    while hi < f - 1 and not known[hi + 1]:
        hi += 1
    if lo < s:
        s = _jump(x, vis, (a, b), lo, s)
    if hi > e:
        e = _jump(x, vis, (a, b), e + 1, hi + 1) - 1
    return s, e


def _jump(x: np.ndarray, vis: np.ndarray, pair: tuple[int, int], lo: int, hi: int) -> int:
    """The frame t in [lo, hi] where a visible member of the pair moves most from t-1 to t.

    ``hi`` when no member is seen at two consecutive frames there.
    """
    best, where = -1.0, hi
    for t in range(max(lo, 1), min(hi, x.shape[0] - 1) + 1):
        for m in pair:
            if vis[t, m] and vis[t - 1, m]:
                j = float(norm3(x[t, m] - x[t - 1, m]))
                if j > best:
                    best, where = j, t
    return where


def _merge(swaps: list[Swap]) -> list[Swap]:
    """Adjacent or overlapping repairs of the same pair reported as one swap, order kept.

    The list is in the order the repairs were applied; two repairs of one pair merge only when
    no repair in between touches either marker, so applying the result gives the same data.
    """
    out: list[Swap] = []
    for sw in swaps:
        for i in range(len(out) - 1, -1, -1):
            prev = out[i]
            if (prev.a, prev.b) == (sw.a, sw.b) and sw.start <= prev.end + 1 and prev.start <= sw.end + 1:
                out[i] = Swap(sw.a, sw.b, min(prev.start, sw.start), max(prev.end, sw.end))
                break
            if {prev.a, prev.b} & {sw.a, sw.b}:
                out.append(sw)
                break
        else:
            out.append(sw)
    return out
