"""DTW: against a plain reference implementation, path properties, batched variants."""

from __future__ import annotations

import numpy as np
import pytest

from animepipe.dtw import dtw, dtw_cost, dtw_costs, dtw_pairs, warp_map


def _reference(x, y):
    n, m = len(x), len(y)
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(n):
        for j in range(m):
            acc[i + 1, j + 1] = np.linalg.norm(x[i] - y[j]) + min(acc[i, j], acc[i, j + 1], acc[i + 1, j])
    return acc[n, m]


def test_matches_reference_and_path_is_valid():
    rng = np.random.default_rng(0)
    for _ in range(30):
        x = rng.normal(size=(int(rng.integers(1, 15)), 3))
        y = rng.normal(size=(int(rng.integers(1, 15)), 3))
        cost, path = dtw(x, y)
        ref = _reference(x, y)
        assert np.isclose(cost, ref) and np.isclose(dtw_cost(x, y), ref)
        assert path.dtype == np.int64 and path.shape[1] == 2
        assert tuple(path[0]) == (0, 0) and tuple(path[-1]) == (len(x) - 1, len(y) - 1)
        steps = np.diff(path, axis=0)
        assert np.all((steps >= 0) & (steps <= 1)) and np.all(steps.sum(axis=1) >= 1)
        assert max(len(x), len(y)) <= len(path) <= len(x) + len(y) - 1
        # The cost is the summed frame distance along the path.
        assert np.isclose(np.linalg.norm(x[path[:, 0]] - y[path[:, 1]], axis=1).sum(), cost)


def test_identity_and_time_stretch():
    t = np.linspace(0, 1, 40)
    x = np.stack([np.sin(6 * t), np.cos(3 * t)], axis=1)
    c, p = dtw(x, x)
    assert c == 0.0 and np.array_equal(p, np.stack([np.arange(40)] * 2, axis=1))
    # y repeats every frame of x twice: a zero-cost warp, and warp_map recovers the stretch.
    y = np.repeat(x, 2, axis=0)
    c, p = dtw(y, x)
    assert np.isclose(c, 0.0)
    w = warp_map(p, len(y))
    assert np.allclose(w, np.repeat(np.arange(40), 2))
    assert np.all(np.diff(w) >= 0)


def test_one_dimensional_and_single_frames():
    assert np.isclose(dtw([1.0, 2.0, 3.0], [1.0, 3.0])[0], _reference(np.array([[1.0], [2.0], [3.0]]),
                                                                   np.array([[1.0], [3.0]])))
    c, p = dtw(np.zeros((1, 2)), np.ones((4, 2)))
    assert np.isclose(c, 4 * np.sqrt(2)) and len(p) == 4


def test_batched_costs_agree():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(7, 9))
    ys = [rng.normal(size=(int(rng.integers(1, 20)), 9)) for _ in range(50)]
    ref = np.array([_reference(x, y) for y in ys])
    assert np.allclose(dtw_costs(x, ys), ref)
    flat = np.concatenate(ys)
    offsets = np.concatenate([[0], np.cumsum([len(y) for y in ys])])
    assert np.allclose(dtw_costs(x, flat, offsets), ref)
    idx = np.array([4, 0, 49, 4])
    assert np.allclose(dtw_costs(x, flat, offsets, index=idx), ref[idx])
    xs = [rng.normal(size=(int(rng.integers(1, 12)), 9)) for _ in range(50)]
    assert np.allclose(dtw_pairs(xs, ys), [_reference(a, b) for a, b in zip(xs, ys)])
    assert dtw_pairs([], []).shape == (0,)


def test_bad_input():
    with pytest.raises(ValueError, match="no frames"):
        dtw(np.zeros((0, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="dims"):
        dtw(np.zeros((2, 3)), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="NaN"):
        dtw_cost(np.full((2, 3), np.nan), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="at least one frame"):
        dtw_costs(np.zeros((2, 3)), np.zeros((4, 3)), [0, 2, 2, 4])
