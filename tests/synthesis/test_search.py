"""Graph search: the exact DP equals brute force, never costs more than the paper's windowed search."""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest
from synthetic import synth_corpus

from animepipe.database.decompose import MotionModel
from animepipe.database.graph import build_graph, phone_curves
from animepipe.synthesis.search import brute_force, path_cost, prepare, search, search_table


def _graph(n_utts: int, seed: int):
    tracks, phones, prosody, sheet = synth_corpus(n_utts, seed=seed)
    model = MotionModel(seed=0).fit(list(tracks.values()))
    g = build_graph(tracks=tracks, phones=phones, prosody=prosody, sheet=sheet, model=model,
                    prosody_rate=100.0, min_candidates=2)
    return g, phones, prosody


@pytest.fixture(scope="module")
def small():
    return _graph(4, seed=5)


@pytest.fixture(scope="module")
def medium():
    return _graph(40, seed=6)


def _inputs(graph, n_phones: int, seed: int):
    """A novel input: random phones the graph has, prosody curves of random length."""
    rng = np.random.default_rng(seed)
    present = [p for p in graph.phones_present if p != "sil"]
    phones = ["sil", *rng.choice(present, size=n_phones - 2), "sil"]
    prosody = [rng.normal(size=(int(rng.integers(2, 10)), 9)) for _ in phones]
    return list(phones), prosody


def test_cost_is_equation_2(small):
    g = small[0]
    phones, prosody = _inputs(g, 5, seed=0)
    r = search(g, phones=phones, prosody=prosody, emotion=None)
    w1, w2, w3 = r.weights
    assert r.weights == (100.0, 1.0, 0.01)
    assert np.isclose(r.cost, w1 * r.n_jumps + w2 * r.jump_cost + w3 * r.audio_cost)
    st = r.steps
    assert len(st) == len(phones) and not st["jump"][0] and st["jump_cost"][0] == 0
    for i in range(1, len(phones)):
        a, b = r.path[i - 1], r.path[i]
        assert st["jump"][i] == (g.successor(a) != b)
        d = g.motion(a)[-1] - g.motion(b)[0]
        assert np.isclose(st["jump_cost"][i], np.sqrt(np.mean(d ** 2)) if st["jump"][i] else 0.0)
    from animepipe.dtw import dtw
    for i in range(len(phones)):
        assert np.isclose(st["audio_cost"][i], dtw(prosody[i], g.prosody(r.path[i]))[0])
        assert st["node_phone"][i] == phones[i]


@pytest.mark.parametrize("seed", range(6))
def test_exact_equals_brute_force(small, seed):
    g = small[0]
    phones, prosody = _inputs(g, 5, seed=seed)
    problem = prepare(g, phones=phones, prosody=prosody, emotion=None)
    ref = brute_force(problem)
    r = search(g, phones=phones, prosody=prosody, emotion=None, method="exact")
    assert np.isclose(r.cost, ref.cost, rtol=1e-12, atol=1e-9)
    assert np.array_equal(r.path, ref.path)


@pytest.mark.parametrize("weights", [(100.0, 1.0, 0.01), (0.0, 1.0, 1.0), (1.0, 0.0, 0.0), (0.5, 2.0, 0.3)])
def test_exact_equals_brute_force_any_weights(small, weights):
    g = small[0]
    phones, prosody = _inputs(g, 4, seed=11)
    problem = prepare(g, phones=phones, prosody=prosody, emotion="happy", weights=weights)
    ref = brute_force(problem)
    r = search(g, phones=phones, prosody=prosody, emotion="happy", weights=weights)
    assert np.isclose(r.cost, ref.cost, rtol=1e-12, atol=1e-9)


def test_training_utterance_finds_itself(medium):
    g, phones, prosody = medium
    utt = "u007"
    curves = phone_curves(phones[utt], prosody[utt], rate=g.rate, features_rate=100.0,
                          n_frames=int(g.nodes.loc[g.nodes["utterance"] == utt, "end_frame"].max()))
    r = search(g, phones=list(phones[utt]["phone"]), prosody=curves, emotion=None)
    own = g.nodes.index[g.nodes["utterance"] == utt].to_numpy()
    assert r.n_jumps == 0 and np.isclose(r.cost, 0.0, atol=1e-9)
    assert np.array_equal(r.path, own)


@pytest.mark.parametrize("seed", range(5))
def test_exact_never_costs_more_than_windowed(medium, seed):
    g = medium[0]
    phones, prosody = _inputs(g, 14, seed=100 + seed)
    ex = search(g, phones=phones, prosody=prosody, emotion="sad", method="exact")
    for look in (1, 3, 6):
        win = search(g, phones=phones, prosody=prosody, emotion="sad", method="windowed", lookahead=look)
        assert ex.cost <= win.cost + 1e-9
        assert len(win.path) == len(phones)
    full = search(g, phones=phones, prosody=prosody, emotion="sad", method="windowed", lookahead=len(phones))
    assert np.isclose(full.cost, ex.cost, rtol=1e-12, atol=1e-9)
    assert np.array_equal(full.path, ex.path)


def test_windowed_is_a_local_optimum_per_window(medium):
    """Each committed window is the best continuation of what came before it."""
    g = medium[0]
    phones, prosody = _inputs(g, 9, seed=7)
    look = 3
    win = search(g, phones=phones, prosody=prosody, emotion=None, method="windowed", lookahead=look)
    problem = prepare(g, phones=phones, prosody=prosody, emotion=None)
    # The first window equals the exact optimum of the first `look` phones alone.
    head = search(g, phones=phones[:look], prosody=prosody[:look], emotion=None)
    assert np.array_equal(win.path[:look], head.path)
    assert np.isclose(path_cost(problem, win.path).cost, win.cost)


def test_max_candidates_and_fallback(medium, caplog):
    g = medium[0]
    phones, prosody = _inputs(g, 8, seed=3)
    r = search(g, phones=phones, prosody=prosody, emotion=None, max_candidates=3)
    assert (r.steps["n_candidates"] <= 3).all()
    full = search(g, phones=phones, prosody=prosody, emotion=None)
    assert full.cost <= r.cost + 1e-9
    phones[2] = "P"  # not in the graph: bilabial stand-ins
    with caplog.at_level(logging.WARNING, logger="animepipe.database.graph"):
        r = search(g, phones=phones, prosody=prosody, emotion=None)
    assert r.steps["fallback"][2] and r.steps["node_phone"][2] in ("B", "M")
    assert "not in the graph" in caplog.text


def test_bad_arguments(small):
    g = small[0]
    phones, prosody = _inputs(g, 4, seed=0)
    with pytest.raises(ValueError, match="method"):
        search(g, phones=phones, prosody=prosody, emotion=None, method="greedy")
    with pytest.raises(ValueError, match="prosody curves"):
        search(g, phones=phones, prosody=prosody[:-1], emotion=None)
    with pytest.raises(ValueError, match="prosody of phone"):
        search(g, phones=phones, prosody=[p[:0] for p in prosody], emotion=None)
    r = search(g, phones=[], prosody=[], emotion=None)
    assert len(r.path) == 0 and r.cost == 0


def test_search_table(medium):
    g, phones, prosody = medium
    r = search_table(g, phones["u003"], prosody["u003"], features_rate=100.0, emotion=None, method="windowed")
    assert len(r.path) == len(phones["u003"]) and r.method == "windowed"


def test_exact_search_speed(medium):
    """A 100-phone input on this graph: the DP is vectorised (loose bound for a shared machine)."""
    g = medium[0]
    phones, prosody = _inputs(g, 100, seed=9)
    search(g, phones=phones[:3], prosody=prosody[:3], emotion=None)  # compile / warm up
    t0 = time.perf_counter()
    r = search(g, phones=phones, prosody=prosody, emotion=None)
    assert len(r.path) == 100
    assert time.perf_counter() - t0 < 2.0


EXT = {"jump_metric": "marker", "duration_weight": 7.0, "silence_weight": 30.0}


def test_extensions_cost_breakdown(small):
    """Marker-space jump costs are the RMS lip-marker distance (mm); extra terms are as documented."""
    g = small[0]
    phones, prosody = _inputs(g, 6, seed=4)
    r = search(g, phones=phones, prosody=prosody, emotion=None, **EXT)
    st = r.steps
    assert r.n_jumps > 0 and (st["phone"] == "sil").sum() >= 2
    for i in range(1, len(phones)):
        a, b = r.path[i - 1], r.path[i]
        if st["jump"][i]:
            ma = g.model.reconstruct_group("lips", g.motion(a, "lips")[-1:])[0]
            mb = g.model.reconstruct_group("lips", g.motion(b, "lips")[:1])[0]
            want = np.sqrt(np.mean(np.sum((ma - mb) ** 2, axis=-1)))
            assert np.isclose(st["jump_cost"][i], want, rtol=1e-9)
    n_node = (g.nodes["end_frame"] - g.nodes["start_frame"]).to_numpy()[r.path]
    extra = EXT["duration_weight"] * np.abs(np.log(n_node / np.array([len(p) for p in prosody])))
    first, last = g.prev_[r.path] < 0, g.next_[r.path] < 0
    for i, p in enumerate(phones):
        if p == "sil":
            bad = ~first[i] if i == 0 else (~last[i] if i == len(phones) - 1 else first[i] | last[i])
            extra[i] += EXT["silence_weight"] * bad
    assert np.isclose(r.extra_cost, extra.sum())
    w1, w2, w3 = r.weights
    assert np.isclose(r.cost, w1 * r.n_jumps + w2 * r.jump_cost + w3 * r.audio_cost + r.extra_cost)
    plain = search(g, phones=phones, prosody=prosody, emotion=None)
    assert plain.extra_cost == 0.0


@pytest.mark.parametrize("seed", range(4))
def test_extensions_exact_equals_brute_force(small, seed):
    g = small[0]
    phones, prosody = _inputs(g, 5, seed=20 + seed)
    problem = prepare(g, phones=phones, prosody=prosody, emotion=None, **EXT)
    ref = brute_force(problem)
    r = search(g, phones=phones, prosody=prosody, emotion=None, method="exact", **EXT)
    assert np.isclose(r.cost, ref.cost, rtol=1e-12, atol=1e-9)
    assert np.array_equal(r.path, ref.path)


def test_extensions_exact_never_costs_more_than_windowed(medium):
    g = medium[0]
    phones, prosody = _inputs(g, 14, seed=42)
    ex = search(g, phones=phones, prosody=prosody, emotion="sad", method="exact", **EXT)
    for look in (1, 3, 6):
        win = search(g, phones=phones, prosody=prosody, emotion="sad", method="windowed", lookahead=look,
                     **EXT)
        assert ex.cost <= win.cost + 1e-9
    full = search(g, phones=phones, prosody=prosody, emotion="sad", method="windowed",
                  lookahead=len(phones), **EXT)
    assert np.isclose(full.cost, ex.cost, rtol=1e-12, atol=1e-9)


def test_silence_position_prefers_matching_silences(medium):
    """With a large silence weight, initial/final input silences use utterance-initial/final nodes."""
    g = medium[0]
    phones, prosody = _inputs(g, 10, seed=8)
    r = search(g, phones=phones, prosody=prosody, emotion=None, silence_weight=1e4)
    assert g.prev_[r.path[0]] < 0 and g.next_[r.path[-1]] < 0
    with pytest.raises(ValueError, match="jump_metric"):
        search(g, phones=phones, prosody=prosody, emotion=None, jump_metric="pca")


def test_min_marginals_equal_brute_force(small):
    """The forward-backward min-marginal of every candidate is the best path through it."""
    import itertools

    from animepipe.synthesis.search import min_marginals

    g = small[0]
    phones, prosody = _inputs(g, 4, seed=3)
    problem = prepare(g, phones=phones, prosody=prosody, emotion=None, context_weight=2.0)
    marg = min_marginals(problem)
    want = [np.full(len(c), np.inf) for c in problem.candidates]
    for idx in itertools.product(*(range(len(c)) for c in problem.candidates)):
        path = [problem.candidates[i][j] for i, j in enumerate(idx)]
        cost = path_cost(problem, path).cost
        for i, j in enumerate(idx):
            want[i][j] = min(want[i][j], cost)
    for m, w in zip(marg, want):
        np.testing.assert_allclose(m, w, rtol=1e-10, atol=1e-9)
    r = search(g, phones=phones, prosody=prosody, emotion=None, context_weight=2.0, n_best=3)
    assert r.alternatives.shape == (len(phones), 3) and r.alternative_costs.shape == (len(phones), 3)
    np.testing.assert_array_equal(r.alternatives[:, 0], r.path)
    np.testing.assert_allclose(r.alternative_costs[:, 0], r.cost, rtol=1e-10)  # the optimum passes all
    assert np.all(np.diff(r.alternative_costs[:, 1:], axis=1) >= 0)
    for i, row in enumerate(r.alternatives):
        assert set(row) <= set(problem.candidates[i].tolist())
        k = min(3, len(problem.candidates[i]))
        assert len(set(row.tolist())) == k  # distinct while the step has candidates enough
    assert search(g, phones=phones, prosody=prosody, emotion=None).alternatives is None


def test_context_term_cost_and_exactness(small):
    """Context mismatches cost 1 per differing neighbour phone, viseme_cost for the same viseme."""
    from animepipe.vocab import viseme_of

    g = small[0]
    phones, prosody = _inputs(g, 5, seed=11)
    w, vc = 3.0, 0.25
    r = search(g, phones=phones, prosody=prosody, emotion=None, context_weight=w, context_viseme_cost=vc)
    want = 0.0
    for i, node in enumerate(r.path):
        for d, link in ((-1, g.prev_), (1, g.next_)):
            nb = link[node]
            have = g.phone_[nb] if nb >= 0 else "sil"
            inp = phones[i + d] if 0 <= i + d < len(phones) else "sil"
            want += w * (0.0 if have == inp else vc if viseme_of(have) == viseme_of(inp) else 1.0)
    assert np.isclose(r.extra_cost, want)
    for seed in range(3):
        phones, prosody = _inputs(g, 5, seed=30 + seed)
        kw = {"context_weight": 5.0, "context_width": 2}
        ref = brute_force(prepare(g, phones=phones, prosody=prosody, emotion=None, **kw))
        ex = search(g, phones=phones, prosody=prosody, emotion=None, **kw)
        assert np.isclose(ex.cost, ref.cost, rtol=1e-12, atol=1e-9)
    with pytest.raises(ValueError, match="non-negative"):
        search(g, phones=phones, prosody=prosody, emotion=None, context_weight=-1.0)


def test_emotion_view_moves_every_emotion_to_the_target_statistics(medium):
    """cross_emotion's graph view: per coefficient, each emotion's frames get the target's mean and
    spread; edges, prosody and node table are the graph's; every node is a candidate."""
    from animepipe.synthesis.synthesize import emotion_view

    g = medium[0]
    v = emotion_view(g, "sad")
    rows = np.repeat(g.emotion_, np.diff(g.offsets))
    for grp in g.groups:
        x, y = g.curve(grp), v.curve(grp)
        np.testing.assert_array_equal(y[rows == "sad"], x[rows == "sad"])
        for e in ("neutral", "happy"):
            np.testing.assert_allclose(y[rows == e].mean(0), x[rows == "sad"].mean(0), atol=1e-9)
            sd, st = x[rows == e].std(0), x[rows == "sad"].std(0)
            # the spread's gain is clipped to [1/4, 4]
            want = sd * np.clip(st / np.maximum(sd, 1e-12), 0.25, 4.0)
            np.testing.assert_allclose(y[rows == e].std(0), want, rtol=1e-6, atol=1e-12)
        # context frames (used by the joins) follow the same map: a node's own frames agree
        i = int(np.flatnonzero(g.emotion_ == "happy")[3])
        ctx = v.frames_after(g.predecessor(i), g.motion(i).shape[0], grp) if g.predecessor(i) >= 0 else None
        if ctx is not None and len(ctx) == g.motion(i).shape[0]:
            np.testing.assert_allclose(ctx, v.motion(i, grp), atol=1e-9)
    np.testing.assert_array_equal(v.curve("prosody"), g.curve("prosody"))
    np.testing.assert_array_equal(v.next_, g.next_)
    p = g.phones_present[1]
    assert len(v.candidates(p, "sad")) == len(g.candidates(p, None)) > len(g.candidates(p, "sad"))
    # the emotion term: with a large weight the search keeps to the wanted emotion where it can
    phones, prosody = _inputs(g, 8, seed=2)
    r = search(v, phones=phones, prosody=prosody, emotion="sad", emotion_weight=1e4)
    assert set(r.steps["emotion"]) == {"sad"} and r.extra_cost == 0.0


def _plain_jumps(best, states, targets, w1, w2):
    """The reference: the plain scan over every state in the stable order of ``best``."""
    from animepipe.synthesis.search import _jump_step

    order = np.argsort(best, kind="stable")
    return _jump_step(best[order], order, np.ascontiguousarray(states[order]), np.ascontiguousarray(targets),
                      w1, w2)


@pytest.mark.parametrize("case", ["spread", "clusters", "ties"])
def test_pruned_jump_search_equals_the_plain_scan_bit_for_bit(case):
    """The k-d tree branch and bound (:func:`jump_values`) gives the plain scan's values and
    winners exactly, also on near-duplicate clusters (a tiled graph) and on exact ties (equal
    costs, repeated frames), where the first state in the order of ``best`` must win."""
    from animepipe.synthesis.search import _kd_tree, jump_values

    rng = np.random.default_rng({"spread": 0, "clusters": 1, "ties": 2}[case])
    k = 5
    if case == "spread":
        states = rng.normal(size=(3000, k))
        best = rng.exponential(5.0, size=3000)
    elif case == "clusters":
        centres = rng.normal(size=(12, k))
        states = np.repeat(centres, 250, axis=0) + 0.005 * rng.normal(size=(3000, k))
        best = np.repeat(rng.exponential(1.0, size=12), 250) + 0.002 * rng.normal(size=3000)
    else:
        states = np.repeat(rng.normal(size=(40, k)), 50, axis=0)  # 50 copies of every frame
        best = np.repeat(rng.integers(0, 4, size=40).astype(float), 50)  # and of every cost
    targets = np.concatenate([rng.normal(size=(500, k)), states[::7]])
    for w1, w2 in [(100.0, 1.0), (0.0, 1.0), (1.0, 0.0), (0.5, 3.0)]:
        want_v, want_a = _plain_jumps(best, states, targets, w1, w2)
        got_v, got_a = jump_values(best, states, targets, w1, w2)
        np.testing.assert_array_equal(got_v, want_v)
        np.testing.assert_array_equal(got_a, want_a)
    # a tree built once serves any costs over the same states; leaves of any size
    tree = _kd_tree(np.ascontiguousarray(states), 4)
    for s in range(3):
        b2 = rng.permutation(best) + s
        want_v, want_a = _plain_jumps(b2, states, targets, 100.0, 1.0)
        got_v, got_a = jump_values(b2, states, targets, 100.0, 1.0, tree=tree)
        np.testing.assert_array_equal(got_v, want_v)
        np.testing.assert_array_equal(got_a, want_a)


@pytest.mark.parametrize("n_best", [1, 5])
def test_pruned_search_equals_the_exhaustive_one(medium, n_best):
    """The exact search computes only the audio costs that can matter (``prune``); its path,
    costs and alternatives are the exhaustive search's (every DTW computed) bit for bit, on a
    graph and on the same graph tiled five times (near-duplicate candidates, as bench speed's
    10x graph), with the extension terms on; and it does drop candidates."""
    from animepipe.bench.speed import tile_graph
    from animepipe.synthesis.search import prune

    g = medium[0]
    big = tile_graph(g, copies=5, seed=1)
    kw = dict(silence_weight=50.0, emotion_weight=30.0)
    dropped = 0
    for graph, seed in [(g, 0), (g, 1), (big, 2), (big, 3)]:
        phones, prosody = _inputs(graph, 9, seed=seed)
        fast = search(graph, phones=phones, prosody=prosody, emotion="happy", n_best=n_best, **kw)
        full = search(graph, phones=phones, prosody=prosody, emotion="happy", n_best=n_best,
                      max_candidates=10**9, **kw)  # max_candidates: every DTW, nothing dropped
        assert np.array_equal(fast.path, full.path)
        assert fast.cost == full.cost and fast.audio_cost == full.audio_cost
        assert fast.steps.equals(full.steps)
        if n_best > 1:
            np.testing.assert_array_equal(fast.alternatives, full.alternatives)
            np.testing.assert_array_equal(fast.alternative_costs, full.alternative_costs)
        problem = prepare(graph, phones=phones, prosody=prosody, emotion="happy", audio="deferred", **kw)
        reduced, _ = prune(problem, n_best=n_best)
        dropped += sum(len(c) for c in problem.candidates) - sum(len(c) for c in reduced.candidates)
    assert dropped > 0
    with pytest.raises(ValueError, match="deferred"):
        prune(prepare(g, phones=phones[:3], prosody=prosody[:3], emotion=None), n_best=1)
