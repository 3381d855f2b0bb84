"""Graph search (paper section 4.2): the anime node sequence that best matches an input phone sequence.

Each input phone i becomes a search node ``sv_i = <P, C, E>`` (phone, prosody curve, emotion);
its candidates are the graph's nodes of the same phone (``AnimeGraph.candidates``: the wanted
emotion preferred, viseme-class fallback with a warning). A path picks one candidate per input
phone and costs (paper equation 2)::

    cost = w1 * sum_i jump_i + w2 * sum_i jumpcost_i + w3 * sum_i audio_i

``jump_i`` is 1 when node i+1 is not the graph successor of node i (a jump match), else 0;
``jumpcost_i`` is 0 on a perfect match and otherwise the RMS distance (root of the mean
squared difference over the k ICA coefficients of ``group``) between the last frame of node i
and the first frame of node i+1 (equation 4); ``audio_i`` is the DTW cost
(:func:`animepipe.dtw.dtw`: summed Euclidean frame distances along the warp) between the
input prosody curve of phone i and the node's (equation 5). Default weights are the paper's
(100, 1, 0.01).

Extensions (beyond the paper; all off by default, so the default objective is equation 2)
------------------------------------------------------------------------------------------
``jump_metric="marker"``
    The jump cost is the RMS lip-marker distance in mm (the ICA frames mapped through the
    group's mixing matrix, ``graph.model``) instead of the RMS over unit-variance ICA
    coefficients, which weighs a component by its statistics rather than by how far it moves
    the markers.
``duration_weight`` (w_d)
    Adds ``w_d * |log(n_node / n_input)|`` per phone: prefer nodes whose length is close to
    the input phone's, so time-warping stretches them less.
``silence_weight`` (w_s)
    Adds ``w_s`` when a silence node's position does not match the input silence's: an
    utterance-initial silence should come from an utterance-initial silence node (rest pose
    before speech), a final one from a final node, an inner pause from an inner one.

``context_weight`` (w_c), ``context_width``, ``context_viseme_cost``
    A coarticulation context term: adds ``w_c * sum_d miss_d / |d|`` over the offsets
    d = ±1..±width, where ``miss_d`` compares the phone d steps from the candidate in its
    source sentence (``sil`` past its ends) with the input's phone d steps away: 0 when equal,
    ``context_viseme_cost`` when only their viseme class is equal, else 1. (In a
    leave-one-sentence-out test on the demo's training utterances it made the lips worse at
    every weight tried, with w1 = 100 and with smaller jump weights, so the config leaves it off.)

These terms are per (phone, candidate), so they join the audio term and both methods stay
exact over the extended cost (``SearchResult.extra_cost`` holds their sum).

``n_best`` (with ``min_marginals``)
    ``search(..., n_best=K)`` also returns, per input phone, the K candidates of lowest
    min-marginal cost (the cost of the best complete path forced through that candidate,
    from a forward and a backward Viterbi pass), the chosen node first:
    ``SearchResult.alternatives`` (n, K) and ``alternative_costs``. The synthesis averages
    these sequences (``synthesis.average_n``, :mod:`animepipe.synthesis.synthesize`).

Methods
-------
``exact``
    Dynamic programming (Viterbi) over the chain of candidate sets: the global optimum. Per
    step each target's cheapest jump comes from a branch and bound over a k-d tree of the
    states' end frames (:func:`jump_values`: subtrees and leaf rows whose lower bound exceeds
    the best value found are skipped; the values and winners are the plain scan's bit for
    bit, ties included); graph edges are then checked for every target. The forward pass is
    shared by the path and the min-marginals. Audio costs: only those that can matter are
    computed (:func:`prune`): the min-marginals with every audio cost at 0 bound each
    candidate's from below; the true costs of paths through every step's ``n_best`` lowest
    candidates bound the ``n_best``-th min-marginal of every step from above; a candidate
    whose bound exceeds that is on no path that decides the result and is dropped before its
    DTW is computed (:func:`animepipe.dtw.dtw_costs_flat`, one parallel numba call for the
    rest). The result is the exhaustive search's, bit for bit (``tests/synthesis/test_search.py``);
    with ``max_candidates``, another ``rank`` or ranking terms every DTW is computed.
``windowed``
    The paper's search: a priority-queue branch and bound (best-first, with an admissible
    bound from the cheapest remaining audio costs) over ``lookahead`` phones at a time,
    starting from the node committed last; the window's best sequence is committed and the
    next window starts after it. A local optimum; equal to ``exact`` when
    ``lookahead >= len(phones)``.

API (stable)
------------
``search(graph, *, phones, prosody, emotion, method="exact", weights=(100, 1, 0.01), lookahead=4,
max_candidates=None, group="lips") -> SearchResult``
    ``phones``: list of labels; ``prosody``: list of (n_i, 9) curves sampled at ``graph.rate``
    (see ``animepipe.database.graph.phone_curves``). ``max_candidates`` keeps, per phone, only that many
    candidates with the lowest audio cost (faster, approximate).
``search_table(graph, phones_df, features, *, features_rate, emotion, **kw)``: the same from an
    alignment's phone table and the utterance's prosody features.
``min_marginals(problem) -> list of (K_i,) arrays`` (best path cost through each candidate);
``jump_values(best, states, targets, w1, w2) -> (values, winners)`` (the cheapest jump into each
target); ``prune(problem, n_best=1) -> (reduced, full)`` (see ``exact`` above);
``prepare(graph, ..., audio="exact") -> SearchProblem`` (candidates, audio costs, transition matrices) and
``path_cost(problem, path) -> SearchResult`` (cost of any node path), ``brute_force(problem)``
(reference, small problems only).

``SearchResult``: ``path`` (n,) node ids; ``alternatives`` / ``alternative_costs`` (n, n_best)
or None; totals ``cost``, ``n_jumps``, ``jump_cost``,
``audio_cost``, ``extra_cost`` (the extensions' sum, 0 without them); ``steps`` DataFrame,
one row per input phone: ``step, phone, node, node_phone, utterance, emotion, n_candidates,
fallback, jump`` (True when reaching this node from the previous one was a jump match; False
for step 0), ``jump_cost`` (of that step; 0 for step 0), ``audio_cost``; plus ``method``,
``weights``, ``seconds``.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import logging
import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from animepipe.database.graph import PROSODY, AnimeGraph, phone_curves
from animepipe.dtw import dtw_costs_flat, njit, prange
from animepipe.synthesis.params import SearchParams
from animepipe.vocab import SILENCE, normalize_phone, viseme_of

log = logging.getLogger(__name__)

METHODS = ("exact", "windowed")
JUMP_METRICS = ("ica", "marker")
RANKS = ("marginal", "unary", "disjoint")
_FULL_MATRIX = 1_000_000  # windowed search: precompute a step's transitions up to this many pairs
DEFAULT_WEIGHTS = SearchParams.weights
_D = SearchParams  # the defaults of search() and prepare()


@dataclass
class SearchResult:
    """The chosen node path and its cost breakdown (see the module docstring)."""

    path: np.ndarray
    cost: float
    n_jumps: int
    jump_cost: float
    audio_cost: float
    steps: pd.DataFrame
    method: str = ""
    weights: tuple[float, float, float] = DEFAULT_WEIGHTS
    seconds: float = 0.0
    extra_cost: float = 0.0
    alternatives: np.ndarray | None = None
    alternative_costs: np.ndarray | None = None


@dataclass
class SearchProblem:
    """Candidates and costs of one search, shared by the methods.

    Attributes
    ----------
    graph : AnimeGraph
    phones : list of str (n,)
    candidates : list of int64 arrays; ``candidates[i]`` are node ids for phone i
    audio : list of float arrays; ``audio[i][c]`` = DTW cost of phone i against candidate c
    fallback : bool array (n,): phone i is absent from the graph (viseme fallback used)
    weights : (w1, w2, w3)
    group : motion group of the jump costs
    last, first : float arrays (N, k); every node's last / first frame in the jump metric's
        space (the ICA coefficients, or for ``jump_metric="marker"`` scaled so that their RMS
        distance is the RMS lip-marker distance in mm)
    extra : list of float arrays; ``extra[i][c]`` = the extension terms of phone i and
        candidate c (zeros when all extension weights are 0)
    """

    graph: AnimeGraph
    phones: list[str]
    candidates: list[np.ndarray]
    audio: list[np.ndarray]
    fallback: np.ndarray
    weights: tuple[float, float, float]
    group: str
    last: np.ndarray | None = None
    first: np.ndarray | None = None
    extra: list[np.ndarray] | None = None
    _trans: dict = field(default_factory=dict, repr=False)
    _trees: dict = field(default_factory=dict, repr=False, init=False)
    _fwd: tuple | None = field(default=None, repr=False, init=False)
    _deferred: tuple | None = field(default=None, repr=False, init=False)

    def __post_init__(self) -> None:
        if self.last is None:
            self.last = self.graph.last_frames(self.group)
        if self.first is None:
            self.first = self.graph.first_frames(self.group)
        if self.extra is None:
            self.extra = [np.zeros(len(c)) for c in self.candidates]

    def unary(self, i: int) -> np.ndarray:
        """Per-candidate cost of phone i: ``w3 * audio + extension terms``."""
        return self.weights[2] * self.audio[i] + self.extra[i]

    @property
    def n(self) -> int:
        return len(self.phones)

    def transition(self, i: int, rows: np.ndarray | None = None) -> np.ndarray:
        """Cost of stepping from candidates of phone i to each candidate of phone i+1.

        ``w1 + w2 * RMS(last frame, first frame)`` for a jump, 0 for a graph edge. Shape
        (K_i, K_{i+1}), or (len(rows), K_{i+1}) for the candidate indices ``rows`` (not cached).
        """
        if rows is not None:
            return _transition(self, self.candidates[i][rows], self.candidates[i + 1])
        if i not in self._trans:
            self._trans[i] = _transition(self, self.candidates[i], self.candidates[i + 1])
        return self._trans[i]


def _rms(problem: SearchProblem, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) RMS distance between the last frame of each a and the first of each b."""
    last = problem.last[a]
    first = problem.first[b]
    k = last.shape[1]
    sq = (np.einsum("ij,ij->i", last, last)[:, None] + np.einsum("ij,ij->i", first, first)[None, :]
          - 2.0 * (last @ first.T))
    np.maximum(sq, 0.0, out=sq)
    sq /= k
    return np.sqrt(sq, out=sq)


def _transition(problem: SearchProblem, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    graph = problem.graph
    w1, w2, _ = problem.weights
    cost = _rms(problem, a, b)
    cost *= w2
    cost += w1
    # Perfect matches: b holds a's graph successor.
    nxt = graph.next_[a]
    pos = np.searchsorted(b, nxt)
    pos = np.minimum(pos, len(b) - 1)
    hit = (nxt >= 0) & (b[pos] == nxt)
    cost[np.flatnonzero(hit), pos[hit]] = 0.0
    return cost


def _marker_frames(graph: AnimeGraph, group: str) -> tuple[np.ndarray, np.ndarray]:
    """Node end frames scaled so that their RMS distance is the RMS marker distance (mm).

    Markers are ``mean + U^T (A s + m)`` with orthonormal PCA rows U, so a difference d of ICA
    frames moves the flat marker vector by ``|A d|``; the RMS over the group's n markers of the
    3-D distance is ``|A d| / sqrt(n)``. Frames mapped by ``sqrt(k / n) A`` have exactly that
    RMS distance over their k values.
    """
    model = graph.model
    if model is None or group not in getattr(model, "groups_", {}):
        raise ValueError(f"jump_metric='marker' needs the graph's motion model with group {group!r}")
    gm = model.groups_[group]
    a = np.asarray(gm.mixing_, dtype=np.float64)
    scale = a * np.sqrt(a.shape[1] / len(gm.names_))
    return (np.ascontiguousarray(graph.last_frames(group) @ scale.T),
            np.ascontiguousarray(graph.first_frames(group) @ scale.T))


_VISEME_CODES: dict = {}


def _viseme_codes(graph: AnimeGraph) -> np.ndarray:
    """(N,) viseme label of every node's phone (cached per graph)."""
    key = id(graph)
    hit = _VISEME_CODES.get(key)
    if hit is None or hit[0] is not graph:
        labels = {p: viseme_of(p) for p in graph.phones_present}
        hit = (graph, np.array([labels[p] for p in graph.phone_], dtype=object))
        _VISEME_CODES.clear()  # one graph at a time: no graph kept alive by the cache for long
        _VISEME_CODES[key] = hit
    return hit[1]


def _context_costs(graph: AnimeGraph, phones: list[str], cands: list[np.ndarray], *, weight: float,
                   width: int, viseme_cost: float) -> list[np.ndarray]:
    """Coarticulation context term per (phone, candidate) (see the module docstring).

    For each offset d in ±1..±width, the phone d steps away from the candidate in its source
    utterance (``sil`` past its ends) is compared with the input's phone d steps away: 0 when
    equal, ``viseme_cost`` when only the viseme class is equal, else 1; offset d counts 1/|d|.
    """
    n = len(phones)
    node_vis = _viseme_codes(graph)
    out = []
    for i, c in enumerate(cands):
        x = np.zeros(len(c))
        for d in [*range(-width, 0), *range(1, width + 1)]:
            want = phones[i + d] if 0 <= i + d < n else SILENCE
            link = graph.next_ if d > 0 else graph.prev_
            cur = np.asarray(c, dtype=np.int64)
            for _ in range(abs(d)):
                cur = np.where(cur >= 0, link[np.maximum(cur, 0)], -1)
            inside = cur >= 0
            safe = np.maximum(cur, 0)
            same = np.where(inside, graph.phone_[safe] == want, want == SILENCE)
            vis = viseme_of(want)
            same_vis = np.where(inside, node_vis[safe] == vis, vis == viseme_of(SILENCE))
            x += weight * np.where(same, 0.0, np.where(same_vis, viseme_cost, 1.0)) / abs(d)
        out.append(x)
    return out


def _extension_costs(graph: AnimeGraph, phones: list[str], lengths: list[int], cands: list[np.ndarray], *,
                     duration_weight: float, silence_weight: float) -> list[np.ndarray]:
    """Duration and silence-position terms per (phone, candidate) (see the module docstring)."""
    out = []
    n_frames = graph.end_frame_ - graph.start_frame_
    n = len(phones)
    for i, (p, m, c) in enumerate(zip(phones, lengths, cands)):
        x = np.zeros(len(c))
        if duration_weight:
            x += duration_weight * np.abs(np.log(np.maximum(n_frames[c], 1) / max(m, 1)))
        if silence_weight and p == SILENCE:
            first, last = graph.prev_[c] < 0, graph.next_[c] < 0
            if i == 0 and n > 1:
                bad = ~first
            elif i == n - 1 and n > 1:
                bad = ~last
            else:
                bad = (first | last) if n > 1 else np.zeros(len(c), dtype=bool)
            x += silence_weight * bad
        out.append(x)
    return out


def prepare(graph: AnimeGraph, *, phones: list[str], prosody: list[np.ndarray], emotion: str | None,
            weights=DEFAULT_WEIGHTS, max_candidates: int | None = _D.max_candidates, group: str = _D.group,
            jump_metric: str = _D.jump_metric, duration_weight: float = _D.duration_weight,
            silence_weight: float = _D.silence_weight, context_weight: float = _D.context_weight,
            context_width: int = _D.context_width, context_viseme_cost: float = _D.context_viseme_cost,
            emotion_weight: float = _D.emotion_weight, audio: str = "exact") -> SearchProblem:
    """Candidates and audio costs for each input phone (see :func:`search` for the parameters).

    ``audio="deferred"`` leaves every audio cost at 0 (a lower bound) and keeps what the DTW
    needs, for :func:`prune` (the exact search computes only the costs that can matter).
    """
    mode = audio
    if mode not in ("exact", "deferred"):
        raise ValueError(f"audio must be 'exact' or 'deferred', got {mode!r}")
    if mode == "deferred" and max_candidates is not None:
        raise ValueError("max_candidates needs every audio cost: audio='exact'")
    if jump_metric not in JUMP_METRICS:
        raise ValueError(f"jump_metric must be one of {JUMP_METRICS}, got {jump_metric!r}")
    if min(duration_weight, silence_weight, context_weight, emotion_weight) < 0:
        raise ValueError("the weights of the extensions must be non-negative")
    if int(context_width) < 1 or not 0.0 <= context_viseme_cost <= 1.0:
        raise ValueError("context_width must be >= 1 and context_viseme_cost in [0, 1]")
    if len(phones) != len(prosody):
        raise ValueError(f"{len(phones)} phones but {len(prosody)} prosody curves")
    weights = tuple(float(w) for w in weights)
    if len(weights) != 3 or min(weights) < 0:
        raise ValueError(f"weights must be three non-negative numbers, got {weights}")
    if group not in graph.groups:
        raise ValueError(f"unknown motion group {group!r}; graph has {graph.groups}")
    phones = [normalize_phone(p) for p in phones]
    present = set(graph.phones_present)
    flat, offsets = graph.curve(PROSODY), graph.offsets
    cands, curves = [], []
    for i, (p, c) in enumerate(zip(phones, prosody)):
        c = np.asarray(c, dtype=np.float64)
        if c.ndim != 2 or c.shape[1] != flat.shape[1] or len(c) == 0:
            raise ValueError(f"prosody of phone {i} ({p}) must be (n >= 1, {flat.shape[1]}), got {c.shape}")
        cands.append(graph.candidates(p, emotion))
        curves.append(c)
    deferred = (np.concatenate(curves) if phones else np.zeros((0, flat.shape[1])),
                np.concatenate([[0], np.cumsum([len(c) for c in curves])]).astype(np.int64), flat, offsets)
    if mode == "deferred":
        costs = [np.zeros(len(c)) for c in cands]
    else:
        # Every (input phone, candidate) DTW in one parallel call.
        costs = _audio_costs(deferred, [np.arange(len(c)) for c in cands], cands)
    audio = costs
    if max_candidates is not None:
        for i, (ids, cost) in enumerate(zip(cands, audio)):
            if len(ids) > max_candidates:
                keep = np.sort(np.argsort(cost, kind="stable")[:max_candidates])
                cands[i], audio[i] = ids[keep], cost[keep]
    extra = _extension_costs(graph, phones, [len(c) for c in curves], cands,
                             duration_weight=float(duration_weight), silence_weight=float(silence_weight))
    if emotion_weight and emotion is not None:
        extra = [x + float(emotion_weight) * (graph.emotion_[c] != emotion) for x, c in zip(extra, cands)]
    if context_weight:
        ctx = _context_costs(graph, phones, cands, weight=float(context_weight), width=int(context_width),
                             viseme_cost=float(context_viseme_cost))
        extra = [x + y for x, y in zip(extra, ctx)]
    last, first = _marker_frames(graph, group) if jump_metric == "marker" else (None, None)
    problem = SearchProblem(graph=graph, phones=phones, candidates=cands, audio=audio,
                            fallback=np.array([p not in present for p in phones], dtype=bool),
                            weights=weights, group=group, last=last, first=first, extra=extra)
    problem._deferred = deferred if mode == "deferred" else None
    return problem


def _audio_costs(deferred: tuple, which: list[np.ndarray], cands: list[np.ndarray]) -> list[np.ndarray]:
    """DTW costs of the candidates ``cands[i][which[i]]`` of every phone i, in one parallel call."""
    xflat, xo, flat, offsets = deferred
    sizes = np.array([len(w) for w in which], dtype=np.int64)
    if sizes.sum() == 0:
        return [np.zeros(0) for _ in which]
    step = np.repeat(np.arange(len(which)), sizes)
    ids = np.concatenate([c[w] for c, w in zip(cands, which)])
    costs = dtw_costs_flat(xflat, xo[step], xo[step + 1], flat, offsets[ids], offsets[ids + 1])
    return np.split(costs, np.cumsum(sizes)[:-1])


def path_cost(problem: SearchProblem, path, *, method: str = "", seconds: float = 0.0) -> SearchResult:
    """The cost breakdown of a node path (one node id per input phone, each a candidate)."""
    g, (w1, w2, w3) = problem.graph, problem.weights
    path = np.asarray(path, dtype=np.int64)
    if len(path) != problem.n:
        raise ValueError(f"path has {len(path)} nodes for {problem.n} phones")
    audio = np.empty(problem.n)
    extra = np.empty(problem.n)
    for i, node in enumerate(path):
        j = np.searchsorted(problem.candidates[i], node)
        if j >= len(problem.candidates[i]) or problem.candidates[i][j] != node:
            raise ValueError(f"node {node} is not a candidate of phone {i} ({problem.phones[i]})")
        audio[i] = problem.audio[i][j]
        extra[i] = problem.extra[i][j]
    jump = np.zeros(problem.n, dtype=bool)
    jc = np.zeros(problem.n)
    if problem.n > 1:
        jump[1:] = g.next_[path[:-1]] != path[1:]
        d = problem.last[path[:-1]] - problem.first[path[1:]]
        jc[1:] = np.where(jump[1:], np.sqrt(np.mean(d * d, axis=1)), 0.0)
    nodes = g.nodes
    steps = pd.DataFrame({
        "step": np.arange(problem.n), "phone": problem.phones, "node": path,
        "node_phone": nodes["phone"].to_numpy()[path] if problem.n else [],
        "utterance": nodes["utterance"].to_numpy()[path] if problem.n else [],
        "emotion": nodes["emotion"].to_numpy()[path] if problem.n else [],
        "n_candidates": [len(c) for c in problem.candidates], "fallback": problem.fallback,
        "jump": jump, "jump_cost": jc, "audio_cost": audio,
    })
    n_jumps, jsum, asum, esum = int(jump.sum()), float(jc.sum()), float(audio.sum()), float(extra.sum())
    return SearchResult(path=path, cost=w1 * n_jumps + w2 * jsum + w3 * asum + esum, n_jumps=n_jumps,
                        jump_cost=jsum, audio_cost=asum, steps=steps, method=method,
                        weights=problem.weights, seconds=seconds, extra_cost=esum)


# --------------------------------------------------------------------------- methods
@njit(cache=True, nogil=True)
def _jump_step(best_sorted, order, last, first, w1, w2):
    """Best jump into each target by a plain scan (the reference of :func:`_jump_step_tree`).

    min over states a of best[a] + w1 + w2 * RMS(last[a], first[b]). States come sorted by cost
    (``best_sorted``, ``order`` = their candidate indices, ``last`` in that order), so the scan
    for a target stops at the first state that cannot win even with a zero jump cost. Returns
    (value (K_b,), winning candidate index (K_b,)); of equal values the first state in that
    order wins.
    """
    n_a, k = last.shape
    n_b = first.shape[0]
    val = np.empty(n_b)
    arg = np.empty(n_b, dtype=np.int64)
    inv_k = 1.0 / k
    for b in range(n_b):
        bv = np.inf
        ba = -1
        for q in range(n_a):
            base = best_sorted[q] + w1
            if base >= bv:
                break
            s = 0.0
            for d in range(k):
                t = last[q, d] - first[b, d]
                s += t * t
            v = base + w2 * np.sqrt(s * inv_k)
            if v < bv:
                bv = v
                ba = order[q]
        val[b] = bv
        arg[b] = ba
    return val, arg


#: rows per leaf of the jump step's k-d tree
_LEAF = 64


@njit(cache=True, nogil=True)
def _kd_tree(pts, leaf_size):
    """k-d tree over the rows of ``pts`` (n, k): median splits of the widest side.

    Returns ``perm`` (n,) (node ``j`` holds rows ``perm[start[j]:end[j]]``), per node its
    bounding box ``lo``, ``hi`` (m, k), ``start``, ``end``, children ``left``, ``right`` (-1 for
    a leaf), and per leaf its centre ``cen`` (m, k, the mean row) and per slot q the distance
    ``rho[q]`` of row ``perm[q]`` from its leaf's centre.
    """
    n, k = pts.shape
    cap = 2 * (n // max(leaf_size // 2, 1) + 1) + 1
    perm = np.arange(n)
    lo = np.empty((cap, k))
    hi = np.empty((cap, k))
    start = np.empty(cap, np.int64)
    end = np.empty(cap, np.int64)
    left = np.full(cap, -1, np.int64)
    right = np.full(cap, -1, np.int64)
    m = 1
    start[0], end[0] = 0, n
    stack = np.empty(cap, np.int64)
    stack[0] = 0
    top = 1
    while top > 0:
        top -= 1
        node = stack[top]
        s, e = start[node], end[node]
        for d in range(k):
            a = pts[perm[s], d]
            b = a
            for q in range(s + 1, e):
                v = pts[perm[q], d]
                a = min(a, v)
                b = max(b, v)
            lo[node, d] = a
            hi[node, d] = b
        if e - s <= leaf_size:
            continue
        wd = 0
        for d in range(1, k):
            if hi[node, d] - lo[node, d] > hi[node, wd] - lo[node, wd]:
                wd = d
        if hi[node, wd] <= lo[node, wd]:
            continue  # all rows equal: one leaf
        sub = perm[s:e].copy()
        o = np.argsort(pts[sub, wd], kind="mergesort")
        perm[s:e] = sub[o]
        mid = (s + e) // 2
        left[node], right[node] = m, m + 1
        start[m], end[m], start[m + 1], end[m + 1] = s, mid, mid, e
        stack[top], stack[top + 1] = m, m + 1
        top += 2
        m += 2
    cen = np.zeros((m, k))
    rho = np.zeros(n)
    for node in range(m):
        if left[node] >= 0:
            continue
        s, e = start[node], end[node]
        for q in range(s, e):
            for d in range(k):
                cen[node, d] += pts[perm[q], d]
        for d in range(k):
            cen[node, d] /= e - s
        for q in range(s, e):
            t2 = 0.0
            for d in range(k):
                t = pts[perm[q], d] - cen[node, d]
                t2 += t * t
            rho[q] = np.sqrt(t2)
    return perm, lo[:m], hi[:m], start[:m], end[:m], left[:m], right[:m], cen[:m], rho


@njit(cache=True, nogil=True, inline="always")
def _box_bound(base, lo, hi, node, y, b, w2, inv_k):
    """``base + w2 * RMS distance`` from target row ``y[b]`` to the node's box: a lower bound,
    in floating point too (each rounded step is monotone), of the value of every row in it."""
    s = 0.0
    for d in range(y.shape[1]):
        if y[b, d] < lo[node, d]:
            t = lo[node, d] - y[b, d]
            s += t * t
        elif y[b, d] > hi[node, d]:
            t = y[b, d] - hi[node, d]
            s += t * t
    return base + w2 * np.sqrt(s * inv_k)


@njit(cache=True, nogil=True, parallel=True)
def _jump_step_tree(best, pts, targets, w1, w2, perm, lo, hi, start, end, left, right, cen, rho):
    """:func:`_jump_step`'s values and winners (bit for bit, ties included) by branch and bound.

    Per target, a depth-first walk of the states' k-d tree (:func:`_kd_tree` of ``pts``, the
    states' rows in candidate order; ``best`` their costs) skips a subtree whose bound (least
    cost in it + the jump cost to its box) exceeds the best value found; in a leaf, its rows
    are taken in order of ``best - c * rho`` (c = w2 / sqrt(k)): by the triangle inequality
    ``best[a] + w1 + c * (|y - centre| - rho[a])`` bounds row a's value from below, so the scan
    stops at the first row whose bound exceeds the best value by more than rounding could
    (a relative 1e-9). A row is taken over an equal value only when it comes earlier in the
    order of ``best`` (stable), as in the plain scan. Targets run in parallel.
    """
    n_a, k = pts.shape
    n_b = targets.shape[0]
    m = lo.shape[0]
    order = np.argsort(best, kind="mergesort")
    rank = np.empty(n_a, np.int64)
    for q in range(n_a):
        rank[order[q]] = q
    inv_k = 1.0 / k
    cc = w2 * np.sqrt(inv_k)
    lperm = perm.copy()
    key = np.empty(n_a)
    minb = np.empty(m)
    for node in range(m - 1, -1, -1):  # children come after their parent
        if left[node] < 0:
            s, e = start[node], end[node]
            kk = np.empty(e - s)
            mb = np.inf
            for q in range(e - s):
                kk[q] = best[perm[s + q]] - cc * rho[s + q]
                mb = min(mb, best[perm[s + q]])
            o = np.argsort(kk, kind="mergesort")
            for q in range(e - s):
                lperm[s + q] = perm[s + o[q]]
                key[s + q] = kk[o[q]]
            minb[node] = mb
        else:
            minb[node] = min(minb[left[node]], minb[right[node]])
    val = np.empty(n_b)
    arg = np.empty(n_b, dtype=np.int64)
    n_chunks = min(n_b, 64)
    for c in prange(n_chunks):
        stack = np.empty(m, np.int64)
        for b in range(c * n_b // n_chunks, (c + 1) * n_b // n_chunks):
            bv = np.inf
            ba = -1
            br = n_a
            margin = 0.0
            stack[0] = 0
            top = 1
            while top > 0:
                top -= 1
                node = stack[top]
                if _box_bound(minb[node] + w1, lo, hi, node, targets, b, w2, inv_k) > bv:
                    continue
                if left[node] < 0:
                    t2 = 0.0
                    for d in range(k):
                        t = cen[node, d] - targets[b, d]
                        t2 += t * t
                    dc = w1 + cc * np.sqrt(t2)
                    for q in range(start[node], end[node]):
                        if key[q] + dc > bv + margin:
                            break
                        a = lperm[q]
                        base = best[a] + w1
                        if base > bv:
                            continue
                        s = 0.0
                        for d in range(k):
                            t = pts[a, d] - targets[b, d]
                            s += t * t
                        v = base + w2 * np.sqrt(s * inv_k)
                        if v < bv or (v == bv and rank[a] < br):
                            bv = v
                            ba = a
                            br = rank[a]
                            margin = 1e-9 * (1.0 + abs(bv))
                    continue
                lc, rc = left[node], right[node]
                fl = _box_bound(minb[lc] + w1, lo, hi, lc, targets, b, w2, inv_k)
                fr = _box_bound(minb[rc] + w1, lo, hi, rc, targets, b, w2, inv_k)
                first, second, f1, f2 = (lc, rc, fl, fr) if fl <= fr else (rc, lc, fr, fl)
                if f2 <= bv:  # the farther child is popped last
                    stack[top] = second
                    top += 1
                if f1 <= bv:
                    stack[top] = first
                    top += 1
            val[b] = bv
            arg[b] = ba
    return val, arg


def jump_values(best: np.ndarray, states: np.ndarray, targets: np.ndarray, w1: float, w2: float, *,
                tree: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The cheapest jump into each target: ``min_a best[a] + w1 + w2 * RMS(states[a], targets[b])``.

    Parameters
    ----------
    best : ndarray, shape (K_a,)
        Cost of each state.
    states : ndarray, shape (K_a, k)
        Each state's end frame (C order, float64).
    targets : ndarray, shape (K_b, k)
        Each target's start frame.
    tree : tuple, optional
        :func:`_kd_tree` of ``states`` (reused where the same states recur).

    Returns
    -------
    value : ndarray, shape (K_b,)
    winner : ndarray of int64, shape (K_b,)
        The state reaching each target at that value; of equal values, the first state in
        the stable order of ``best``. Bit for bit what the plain scan (:func:`_jump_step`)
        gives, by a pruned search (branch and bound on a k-d tree, exact).
    """
    states = np.ascontiguousarray(states, dtype=np.float64)
    if tree is None:
        tree = _kd_tree(states, _LEAF)
    return _jump_step_tree(np.ascontiguousarray(best, dtype=np.float64), states,
                           np.ascontiguousarray(targets, dtype=np.float64), float(w1), float(w2), *tree)


def _tree(problem: SearchProblem, i: int, which: str) -> tuple:
    """The k-d tree of the end frames (``which="last"``) or start frames (``"first"``) of the
    candidates of phone i, shared by the steps whose candidates are the same nodes."""
    c = problem.candidates[i]
    key = (which, c.tobytes())
    hit = problem._trees.get(key)
    if hit is None:
        rows = problem.last if which == "last" else problem.first
        hit = problem._trees[key] = _kd_tree(np.ascontiguousarray(rows[c], dtype=np.float64), _LEAF)
    return hit


def _forward(problem: SearchProblem) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The forward Viterbi pass: per step the least cost of reaching each candidate (its own
    cost included) and the candidate of the previous step it is reached from (``back``,
    n - 1 arrays). Computed once per problem (the path and the min-marginals share it).

    Per step, jumps come from :func:`jump_values` (exact branch and bound) and graph edges
    (cost 0) are then checked for every target, so no candidate x candidate matrix is built;
    an edge wins over a jump of equal cost.
    """
    if problem._fwd is not None:
        return problem._fwd
    g, (w1, w2, _) = problem.graph, problem.weights
    best = problem.unary(0)
    fwd, back = [best], []
    for i in range(problem.n - 1):
        a, b = problem.candidates[i], problem.candidates[i + 1]
        val, arg = jump_values(best, problem.last[a], problem.first[b], w1, w2,
                               tree=_tree(problem, i, "last"))
        # Graph edges: b's predecessor among this step's candidates reaches b for free.
        hb, ha = _edge_into(g, a, b)
        better = best[ha] <= val[hb]
        val[hb[better]] = best[ha[better]]
        arg[hb[better]] = ha[better]
        best = val + problem.unary(i + 1)
        fwd.append(best)
        back.append(arg)
    problem._fwd = (fwd, back)
    return problem._fwd


def _exact(problem: SearchProblem) -> np.ndarray:
    """Viterbi over the candidate chain (:func:`_forward`); returns the candidate index per step."""
    n = problem.n
    fwd, back = _forward(problem)
    idx = np.empty(n, dtype=np.int64)
    idx[-1] = int(np.argmin(fwd[-1]))
    for i in range(n - 2, -1, -1):
        idx[i] = back[i][idx[i + 1]]
    return idx


def _edge_into(graph: AnimeGraph, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Graph edges from candidates a to candidates b: (indices into b, indices into a)."""
    pred = graph.prev_[b]
    pos = np.minimum(np.searchsorted(a, pred), len(a) - 1)
    hit = np.flatnonzero((pred >= 0) & (a[pos] == pred))
    return hit, pos[hit]


def _backward(problem: SearchProblem) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The backward Viterbi pass: per step the least cost from each candidate to the end (its
    own cost excluded) and the candidate of the next step it continues to (n - 1 arrays)."""
    g, (w1, w2, _) = problem.graph, problem.weights
    bwd, nxt = [np.zeros(len(problem.candidates[-1]))], []
    for i in range(problem.n - 2, -1, -1):
        a, b = problem.candidates[i], problem.candidates[i + 1]
        h = bwd[0] + problem.unary(i + 1)  # cost from step i+1 on, entering candidate b
        # RMS(last[a], first[b]) is symmetric, so the same search runs backwards.
        val, arg = jump_values(h, problem.first[b], problem.last[a], w1, w2,
                               tree=_tree(problem, i + 1, "first"))
        hb, ha = _edge_into(g, a, b)  # a node has one successor: ha holds no repeats
        edge = h[hb] <= val[ha]
        val[ha[edge]] = h[hb[edge]]
        arg[ha[edge]] = hb[edge]
        bwd.insert(0, val)
        nxt.insert(0, arg)
    return bwd, nxt


def min_marginals(problem: SearchProblem) -> list[np.ndarray]:
    """Per step, each candidate's min-marginal: the cost of the best path forced through it.

    A forward (:func:`_forward`, shared with :func:`_exact`) and a backward Viterbi pass
    (:func:`_backward`, the same exact search); ``out[i][c]`` is the least total cost of any
    path whose node at step i is candidate c, so the minimum of every ``out[i]`` is the optimum.
    """
    fwd, _ = _forward(problem)
    bwd, _ = _backward(problem)
    return [f + b for f, b in zip(fwd, bwd)]


#: relative and absolute slack of the pruning bound (far above the rounding of a path's cost)
_PRUNE_SLACK = 1e-9


def prune(problem: SearchProblem, *, n_best: int = 1) -> tuple[SearchProblem, SearchProblem]:
    """The audio costs that can matter, computed; the candidates that cannot, dropped (exact).

    ``problem`` comes from :func:`prepare` with ``audio="deferred"`` (every audio cost 0, a
    lower bound of a DTW cost). The min-marginals under those bounds, ``mm_lb``, bound every
    candidate's true min-marginal from below. Through each of the ``n_best`` candidates of
    lowest ``mm_lb`` at every step runs a path (the bounds' best one through it) whose true
    cost is computed; the largest, ``T``, is at least the ``n_best``-th smallest true
    min-marginal of every step. A candidate with ``mm_lb > T`` (plus a relative 1e-9) is
    therefore on no path of cost <= T: not on the optimum, not among any step's ``n_best``
    alternatives, and on no path that decides either, so dropping it changes neither the
    chosen path nor the alternatives nor their costs (bit for bit: the values that decide
    them are the same sums). Only the kept candidates' DTW costs are computed.

    Returns
    -------
    reduced : SearchProblem
        The kept candidates with their exact audio costs, for :func:`_exact` and
        :func:`min_marginals`.
    full : SearchProblem
        Every candidate; audio costs exact where kept, 0 (the bound) where dropped; for
        :func:`path_cost` (which reads the path's own, kept, nodes) and the candidate counts.
    """
    if problem._deferred is None:
        raise ValueError("prune needs a problem prepared with audio='deferred'")
    g, (w1, w2, w3) = problem.graph, problem.weights
    n, k = problem.n, max(1, int(n_best))
    fwd, back = _forward(problem)
    bwd, nxt = _backward(problem)
    mm = [f + b for f, b in zip(fwd, bwd)]
    # Paths through the k candidates of lowest bound at every step: (P, n) candidate indices.
    starts = [(i, c) for i in range(n) for c in np.argsort(mm[i], kind="stable")[:k]]
    idx = np.empty((len(starts), n), dtype=np.int64)
    idx[np.arange(len(starts)), [i for i, _ in starts]] = [c for _, c in starts]
    at = np.array([i for i, _ in starts])
    for j in range(n - 2, -1, -1):  # backwards from each start through the forward pointers
        rows = at > j
        idx[rows, j] = back[j][idx[rows, j + 1]]
    for j in range(1, n):  # forwards from each start through the backward pointers
        rows = at < j
        idx[rows, j] = nxt[j - 1][idx[rows, j - 1]]
    # Their true costs: the DTW of the nodes they use, then equation 2 per path.
    used = [np.unique(idx[:, j]) for j in range(n)]
    exact = _audio_costs(problem._deferred, used, problem.candidates)
    audio = [np.zeros(len(c)) for c in problem.candidates]
    known = [np.zeros(len(c), dtype=bool) for c in problem.candidates]
    for j in range(n):
        audio[j][used[j]] = exact[j]
        known[j][used[j]] = True
    nodes = np.stack([problem.candidates[j][idx[:, j]] for j in range(n)], axis=1)
    cost = sum(w3 * audio[j][idx[:, j]] + problem.extra[j][idx[:, j]] for j in range(n))
    if n > 1:
        jump = g.next_[nodes[:, :-1]] != nodes[:, 1:]
        d = problem.last[nodes[:, :-1]] - problem.first[nodes[:, 1:]]
        rms = np.sqrt(np.mean(d * d, axis=2))
        cost = cost + np.sum(np.where(jump, w1 + w2 * rms, 0.0), axis=1)
    bound = float(np.max(cost))
    bound += _PRUNE_SLACK * (1.0 + abs(bound))
    keep = [m <= bound for m in mm]
    for j in range(n):
        keep[j] |= known[j]
    todo = [np.flatnonzero(kp & ~kn) for kp, kn in zip(keep, known)]
    for j, cst in enumerate(_audio_costs(problem._deferred, todo, problem.candidates)):
        audio[j][todo[j]] = cst
    full = dataclasses.replace(problem, audio=audio, _trans={})
    kept = [np.flatnonzero(kp) for kp in keep]
    reduced = dataclasses.replace(problem, candidates=[c[w] for c, w in zip(problem.candidates, kept)],
                                  audio=[a[w] for a, w in zip(audio, kept)],
                                  extra=[x[w] for x, w in zip(problem.extra, kept)], _trans={})
    log.debug("search pruning: bound %.6g, %d of %d candidates kept", bound, sum(len(w) for w in kept),
              sum(len(c) for c in problem.candidates))
    return reduced, full


def _window(problem: SearchProblem, s: int, e: int, start: np.ndarray | None) -> np.ndarray:
    """Best-first branch and bound over phones s..e-1; ``start`` = cost of entering phone s."""
    audio = [problem.unary(q) for q in range(s, e)]
    m = e - s
    # Transition rows: from a matrix per step when it is small, else computed per expansion.
    mats = {}
    for j in range(m - 1):
        if len(problem.candidates[s + j]) * len(problem.candidates[s + j + 1]) <= _FULL_MATRIX:
            mats[j] = problem.transition(s + j, np.arange(len(problem.candidates[s + j])))

    def trow(j: int, c: int) -> np.ndarray:
        return mats[j][c] if j in mats else problem.transition(s + j, np.array([c]))[0]

    # Admissible bound: the cheapest audio cost of every remaining phone (transitions >= 0).
    mins = np.array([a.min() for a in audio])
    h = np.concatenate([np.cumsum(mins[::-1])[::-1][1:], [0.0]])
    best = [np.full(len(a), np.inf) for a in audio]
    parent = [np.full(len(a), -1, dtype=np.int64) for a in audio]
    closed = [np.zeros(len(a), dtype=bool) for a in audio]
    best[0] = audio[0] + (0.0 if start is None else start)
    # Incumbent from a greedy descent: branches that cannot beat it are never pushed.
    c = int(np.argmin(best[0]))
    bound = float(best[0][c])
    for j in range(m - 1):
        row = trow(j, c) + audio[j + 1]
        c = int(np.argmin(row))
        bound += float(row[c])
    bound *= 1.0 + 1e-12  # keep the greedy path itself reachable despite rounding
    heap = [(float(best[0][c] + h[0]), 0, int(c)) for c in range(len(audio[0]))
            if best[0][c] + h[0] <= bound]
    heapq.heapify(heap)
    goal = -1
    while heap:
        f, j, c = heapq.heappop(heap)
        if closed[j][c] or f > best[j][c] + h[j]:
            continue  # stale entry
        closed[j][c] = True
        if j == m - 1:
            goal = c
            break
        g_next = best[j][c] + trow(j, c) + audio[j + 1]
        better = np.flatnonzero((g_next < best[j + 1]) & ~closed[j + 1] & (g_next + h[j + 1] <= bound))
        if len(better):
            best[j + 1][better] = g_next[better]
            parent[j + 1][better] = c
            fb = g_next[better] + h[j + 1]
            for q, fq in zip(better.tolist(), fb.tolist()):
                heapq.heappush(heap, (fq, j + 1, q))
    idx = np.empty(m, dtype=np.int64)
    idx[-1] = goal
    for j in range(m - 1, 0, -1):
        idx[j - 1] = parent[j][idx[j]]
    return idx


def _windowed(problem: SearchProblem, lookahead: int) -> np.ndarray:
    n = problem.n
    idx = np.empty(n, dtype=np.int64)
    for s in range(0, n, lookahead):
        e = min(s + lookahead, n)
        start = None if s == 0 else problem.transition(s - 1, idx[s - 1:s])[0]
        idx[s:e] = _window(problem, s, e, start)
    return idx


def _alternatives(problem: SearchProblem, path: np.ndarray, k: int, *,
                  rank: str = "marginal") -> tuple[np.ndarray, np.ndarray]:
    """(n, k) node ids per step: the path's node, then the other candidates by rank cost.

    ``rank="marginal"``: the min-marginal cost (best complete path through the candidate);
    ``"unary"``: the candidate's own per-phone cost (``w3 * audio`` + extension terms), jumps
    ignored. Steps with fewer than k candidates repeat their last alternative; the path's own
    column holds its rank cost.
    """
    if rank not in RANKS:
        raise ValueError(f"rank must be one of {RANKS}, got {rank!r}")
    if rank == "disjoint":
        return _disjoint_paths(problem, path, k)
    marg = min_marginals(problem) if rank == "marginal" else [problem.unary(i) for i in range(problem.n)]
    ids = np.empty((problem.n, k), dtype=np.int64)
    costs = np.empty((problem.n, k))
    for i, (cand, m) in enumerate(zip(problem.candidates, marg)):
        j0 = int(np.searchsorted(cand, path[i]))
        m = m.copy()
        own = m[j0]
        m[j0] = -np.inf  # the chosen node first, whatever the method
        top = np.argsort(m, kind="stable")[:k]
        top = np.concatenate([top, np.repeat(top[-1:], k - len(top))])
        ids[i], costs[i] = cand[top], m[top]
        costs[i, 0] = own
    return ids, costs


_REUSE = 1e9  # disjoint paths: cost of reusing a node at a step (only where a step runs out)


def _disjoint_paths(problem: SearchProblem, path: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The path, then the optimum that avoids every node used at the same step by the earlier
    ones, and so on (each a whole exact path, so its runs stay graph edges); costs per step are
    each path's total cost under the unpenalised objective."""
    ids = np.empty((problem.n, k), dtype=np.int64)
    costs = np.empty((problem.n, k))
    ids[:, 0] = path
    costs[:, 0] = path_cost(problem, path).cost
    used = [np.zeros(len(c), dtype=bool) for c in problem.candidates]
    for j in range(1, k):
        for i in range(problem.n):
            used[i][np.searchsorted(problem.candidates[i], ids[i, j - 1])] = True
        pen = dataclasses.replace(problem, extra=[e + _REUSE * u for e, u in zip(problem.extra, used)],
                                  _trans={})
        idx = _exact(pen)
        ids[:, j] = [problem.candidates[i][q] for i, q in enumerate(idx)]
        costs[:, j] = path_cost(problem, ids[:, j]).cost
    return ids, costs


def brute_force(problem: SearchProblem, *, limit: int = 200_000) -> SearchResult:
    """Try every path (reference for tests); refuses more than ``limit`` paths."""
    total = int(np.prod([len(c) for c in problem.candidates], dtype=np.float64))
    if total > limit:
        raise ValueError(f"{total} paths: too many for brute force")
    g, (w1, w2, w3) = problem.graph, problem.weights
    last, first = problem.last, problem.first
    audio = [dict(zip(c.tolist(), a.tolist())) for c, a in zip(problem.candidates, problem.audio)]
    extra = [dict(zip(c.tolist(), x.tolist())) for c, x in zip(problem.candidates, problem.extra)]
    best, best_path = np.inf, None
    for path in itertools.product(*(c.tolist() for c in problem.candidates)):
        # Equation 2 straight from the graph, independent of the transition matrices.
        cost = sum(w3 * audio[i][node] + extra[i][node] for i, node in enumerate(path))
        for a, b in zip(path[:-1], path[1:]):
            if g.next_[a] != b:
                cost += w1 + w2 * float(np.sqrt(np.mean((last[a] - first[b]) ** 2)))
        if cost < best:
            best, best_path = cost, path
    return path_cost(problem, np.array(best_path, dtype=np.int64), method="brute_force")


def search(graph: AnimeGraph, *, phones: list[str], prosody: list[np.ndarray], emotion: str | None,
           method: str = _D.method, weights=DEFAULT_WEIGHTS, lookahead: int = _D.lookahead,
           max_candidates: int | None = _D.max_candidates, group: str = _D.group,
           jump_metric: str = _D.jump_metric, duration_weight: float = _D.duration_weight,
           silence_weight: float = _D.silence_weight, context_weight: float = _D.context_weight,
           context_width: int = _D.context_width, context_viseme_cost: float = _D.context_viseme_cost,
           n_best: int = 1, rank: str = _D.rank, rank_context_weight: float = _D.rank_context_weight,
           rank_duration_weight: float = _D.rank_duration_weight,
           emotion_weight: float = _D.emotion_weight) -> SearchResult:
    """The anime node path for an input phone sequence.

    Parameters
    ----------
    graph : AnimeGraph
    phones : list of str (n,)
        Input phone labels (ARPAbet, ``sil`` for silence).
    prosody : list of ndarray (n_i, 9)
        The input's prosody curve over each phone, sampled at ``graph.rate``.
    emotion : str or None
        Wanted emotion (candidates of that emotion preferred), or None for any.
    method : "exact" or "windowed"
    weights : (w1, w2, w3)
        Weights of jump count, jump cost and audio cost (paper: 100, 1, 0.01).
    lookahead : int
        Window length of the windowed method (the paper uses 3 to 6).
    n_best : int
        With n_best > 1, ``SearchResult.alternatives`` (n, n_best) holds per step the chosen
        node and then the other candidates in order of min-marginal cost (the cheapest path
        through each; ``alternative_costs``), for the averaging extension of the synthesis.
    max_candidates : int, optional
        Keep only this many candidates per phone (lowest audio cost first).
    group : str
        Motion group whose ICA coefficients define the jump cost.
    jump_metric : "ica" or "marker"
        Jump cost as RMS over ICA coefficients (the paper) or RMS marker distance in mm
        (needs ``graph.model``).
    duration_weight, silence_weight : float
        Weights of the duration and silence-position extensions (0: the paper's cost).
    context_weight, context_width, context_viseme_cost : float, int, float
        The coarticulation context extension (module docstring; weight 0: off).

    Returns
    -------
    SearchResult
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if lookahead < 1:
        raise ValueError(f"lookahead must be >= 1, got {lookahead}")
    t0 = time.perf_counter()
    # The exact search computes only the audio costs that can matter (:func:`prune`), where
    # nothing else needs every candidate's: no max_candidates, a ranking by min-marginals of
    # the search's own objective.
    deferred = method == "exact" and max_candidates is None and (
        n_best <= 1 or (rank == "marginal" and not rank_context_weight and not rank_duration_weight))
    problem = prepare(graph, phones=phones, prosody=prosody, emotion=emotion, weights=weights,
                      max_candidates=max_candidates, group=group, jump_metric=jump_metric,
                      duration_weight=duration_weight, silence_weight=silence_weight,
                      context_weight=context_weight, context_width=context_width,
                      context_viseme_cost=context_viseme_cost, emotion_weight=emotion_weight,
                      audio="deferred" if deferred else "exact")
    if problem.n == 0:
        return path_cost(problem, [], method=method)
    full = problem
    if deferred:
        problem, full = prune(problem, n_best=n_best)
    idx = _exact(problem) if method == "exact" else _windowed(problem, int(lookahead))
    path = np.array([problem.candidates[i][j] for i, j in enumerate(idx)], dtype=np.int64)
    result = path_cost(full, path, method=method)
    if n_best > 1:
        ranked = problem
        if rank_context_weight or rank_duration_weight:
            # The ranking's own terms join the search's per-candidate terms; the path stays.
            cands = problem.candidates
            more = _context_costs(graph, problem.phones, cands, weight=float(rank_context_weight),
                                  width=int(context_width), viseme_cost=float(context_viseme_cost))
            dur = _extension_costs(graph, problem.phones, [len(c) for c in prosody], cands,
                                   duration_weight=float(rank_duration_weight), silence_weight=0.0)
            extra = [e + x + y for e, x, y in zip(problem.extra, more, dur)]
            ranked = dataclasses.replace(problem, extra=extra, _trans={})
        result.alternatives, result.alternative_costs = _alternatives(ranked, path, int(n_best), rank=rank)
    result.seconds = time.perf_counter() - t0
    log.debug("search %s: %d phones, %d jumps, cost %.3f, %.3f s", method, problem.n, result.n_jumps,
              result.cost, result.seconds)
    return result


def search_table(graph: AnimeGraph, phones: pd.DataFrame, features: np.ndarray, *, features_rate: float,
                 emotion: str | None, **kwargs) -> SearchResult:
    """:func:`search` from a phone table (``phone, start, end``) and the utterance's prosody features."""
    curves = phone_curves(phones, features, rate=graph.rate, features_rate=features_rate)
    return search(graph, phones=list(phones["phone"]), prosody=curves, emotion=emotion, **kwargs)
