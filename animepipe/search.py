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

These terms are per (phone, candidate), so they join the audio term and both methods stay
exact over the extended cost (``SearchResult.extra_cost`` holds their sum).

Methods
-------
``exact``
    Dynamic programming (Viterbi) over the chain of candidate sets: the global optimum. Per
    step a compiled scan finds each target's cheapest jump, visiting states in order of cost
    and stopping once no state can win even with a zero jump cost; graph edges are then
    checked for every target. Every (input phone, candidate) DTW is computed in one parallel
    numba call beforehand (:func:`animepipe.dtw.dtw_costs_flat`).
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
    (see ``animepipe.graph.phone_curves``). ``max_candidates`` keeps, per phone, only that many
    candidates with the lowest audio cost (faster, approximate).
``search_table(graph, phones_df, features, *, features_rate, emotion, **kw)``: the same from an
    alignment's phone table and the utterance's prosody features.
``prepare(graph, ...) -> SearchProblem`` (candidates, audio costs, transition matrices) and
``path_cost(problem, path) -> SearchResult`` (cost of any node path), ``brute_force(problem)``
(reference, small problems only).

``SearchResult``: ``path`` (n,) node ids; totals ``cost``, ``n_jumps``, ``jump_cost``,
``audio_cost``, ``extra_cost`` (the extensions' sum, 0 without them); ``steps`` DataFrame,
one row per input phone: ``step, phone, node, node_phone, utterance, emotion, n_candidates,
fallback, jump`` (True when reaching this node from the previous one was a jump match; False
for step 0), ``jump_cost`` (of that step; 0 for step 0), ``audio_cost``; plus ``method``,
``weights``, ``seconds``.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .dtw import dtw_costs_flat, njit
from .graph import PROSODY, AnimeGraph, phone_curves
from .vocab import SILENCE, normalize_phone

log = logging.getLogger(__name__)

METHODS = ("exact", "windowed")
JUMP_METRICS = ("ica", "marker")
_FULL_MATRIX = 1_000_000  # windowed search: precompute a step's transitions up to this many pairs
DEFAULT_WEIGHTS = (100.0, 1.0, 0.01)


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
            weights=DEFAULT_WEIGHTS, max_candidates: int | None = None, group: str = "lips",
            jump_metric: str = "ica", duration_weight: float = 0.0,
            silence_weight: float = 0.0) -> SearchProblem:
    """Candidates and audio costs for each input phone (see :func:`search` for the parameters)."""
    if jump_metric not in JUMP_METRICS:
        raise ValueError(f"jump_metric must be one of {JUMP_METRICS}, got {jump_metric!r}")
    if duration_weight < 0 or silence_weight < 0:
        raise ValueError("duration_weight and silence_weight must be non-negative")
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
    audio = []
    if phones:
        # Every (input phone, candidate) DTW in one parallel call.
        xo = np.concatenate([[0], np.cumsum([len(c) for c in curves])])
        sizes = np.array([len(c) for c in cands])
        step = np.repeat(np.arange(len(cands)), sizes)
        ids = np.concatenate(cands)
        costs = dtw_costs_flat(np.concatenate(curves), xo[step], xo[step + 1], flat, offsets[ids],
                               offsets[ids + 1])
        audio = np.split(costs, np.cumsum(sizes)[:-1])
    if max_candidates is not None:
        for i, (ids, cost) in enumerate(zip(cands, audio)):
            if len(ids) > max_candidates:
                keep = np.sort(np.argsort(cost, kind="stable")[:max_candidates])
                cands[i], audio[i] = ids[keep], cost[keep]
    extra = _extension_costs(graph, phones, [len(c) for c in curves], cands,
                             duration_weight=float(duration_weight), silence_weight=float(silence_weight))
    last, first = _marker_frames(graph, group) if jump_metric == "marker" else (None, None)
    return SearchProblem(graph=graph, phones=phones, candidates=cands, audio=audio,
                         fallback=np.array([p not in present for p in phones], dtype=bool),
                         weights=weights, group=group, last=last, first=first, extra=extra)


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
    """Best jump into each target: min over states a of best[a] + w1 + w2 * RMS(last[a], first[b]).

    States come sorted by cost (``best_sorted``, ``order`` = their candidate indices, ``last`` in
    that order), so the scan for a target stops at the first state that cannot win even with a
    zero jump cost. Returns (value (K_b,), winning candidate index (K_b,)).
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


def _exact(problem: SearchProblem) -> np.ndarray:
    """Viterbi over the candidate chain; returns the candidate index per step.

    Per step, jumps come from :func:`_jump_step` (a compiled scan that stops early, exact
    because jump costs are non-negative) and graph edges (cost 0) are then checked for every
    target, so no candidate x candidate matrix is built.
    """
    g, (w1, w2, _) = problem.graph, problem.weights
    n = problem.n
    last_all, first_all = problem.last, problem.first
    best = problem.unary(0)
    back = []
    for i in range(n - 1):
        a, b = problem.candidates[i], problem.candidates[i + 1]
        order = np.argsort(best, kind="stable")
        val, arg = _jump_step(best[order], order, np.ascontiguousarray(last_all[a[order]]),
                              np.ascontiguousarray(first_all[b]), w1, w2)
        # Graph edges: b's predecessor among this step's candidates reaches b for free.
        pred = g.prev_[b]
        pos = np.minimum(np.searchsorted(a, pred), len(a) - 1)
        hit = np.flatnonzero((pred >= 0) & (a[pos] == pred))
        better = hit[best[pos[hit]] <= val[hit]]
        val[better] = best[pos[better]]
        arg[better] = pos[better]
        best = val + problem.unary(i + 1)
        back.append(arg)
    idx = np.empty(n, dtype=np.int64)
    idx[-1] = int(np.argmin(best))
    for i in range(n - 2, -1, -1):
        idx[i] = back[i][idx[i + 1]]
    return idx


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
           method: str = "exact", weights=DEFAULT_WEIGHTS, lookahead: int = 4,
           max_candidates: int | None = None, group: str = "lips", jump_metric: str = "ica",
           duration_weight: float = 0.0, silence_weight: float = 0.0) -> SearchResult:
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
    max_candidates : int, optional
        Keep only this many candidates per phone (lowest audio cost first).
    group : str
        Motion group whose ICA coefficients define the jump cost.
    jump_metric : "ica" or "marker"
        Jump cost as RMS over ICA coefficients (the paper) or RMS marker distance in mm
        (needs ``graph.model``).
    duration_weight, silence_weight : float
        Weights of the duration and silence-position extensions (0: the paper's cost).

    Returns
    -------
    SearchResult
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if lookahead < 1:
        raise ValueError(f"lookahead must be >= 1, got {lookahead}")
    t0 = time.perf_counter()
    problem = prepare(graph, phones=phones, prosody=prosody, emotion=emotion, weights=weights,
                      max_candidates=max_candidates, group=group, jump_metric=jump_metric,
                      duration_weight=duration_weight, silence_weight=silence_weight)
    if problem.n == 0:
        return path_cost(problem, [], method=method)
    idx = _exact(problem) if method == "exact" else _windowed(problem, int(lookahead))
    path = np.array([problem.candidates[i][j] for i, j in enumerate(idx)], dtype=np.int64)
    result = path_cost(problem, path, method=method)
    result.seconds = time.perf_counter() - t0
    log.debug("search %s: %d phones, %d jumps, cost %.3f, %.3f s", method, problem.n, result.n_jumps,
              result.cost, result.seconds)
    return result


def search_table(graph: AnimeGraph, phones: pd.DataFrame, features: np.ndarray, *, features_rate: float,
                 emotion: str | None, **kwargs) -> SearchResult:
    """:func:`search` from a phone table (``phone, start, end``) and the utterance's prosody features."""
    curves = phone_curves(phones, features, rate=graph.rate, features_rate=features_rate)
    return search(graph, phones=list(phones["phone"]), prosody=curves, emotion=emotion, **kwargs)
