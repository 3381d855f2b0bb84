"""The regression baselines: mean phoneme pose (interpolated between centres) and ridge regression."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from animepipe.errors import InputError
from animepipe.evaluation.baselines import (
    MeanPoseBaseline,
    RidgeBaseline,
    context_features,
    load_baselines,
    save_baselines,
)
from animepipe.track import Track

RATE = 100.0
NAMES = ["LIP_A", "LIP_B", "BROW_A"]
GROUPS = {"lips": ["LIP_A", "LIP_B"], "upper": ["BROW_A"]}
POSES = {"AA": 1.0, "M": -1.0, "sil": 0.0, "IY": 3.0}


def _utt(phones, durs):
    """A track that holds each phone's pose (all coordinates = the pose value) over its span."""
    t, rows = 0.0, []
    for p, d in zip(phones, durs):
        rows.append({"phone": p, "start": t, "end": t + d, "word": ""})
        t += d
    n = int(round(t * RATE))
    m = np.zeros((n, len(NAMES), 3))
    for r in rows:
        m[int(round(r["start"] * RATE)) : int(round(r["end"] * RATE))] = (
            POSES[r["phone"]] * np.arange(1, 4)[:, None]
        )
    return Track(m, RATE, NAMES, GROUPS), pd.DataFrame(rows)


def test_mean_pose_learns_each_phone_and_interpolates_between_centres():
    a = _utt(["sil", "AA", "M", "sil"], [0.1, 0.2, 0.1, 0.1])
    b = _utt(["sil", "M", "AA", "sil"], [0.1, 0.1, 0.3, 0.1])
    a[0].markers[3, 0] = np.nan  # a gap is ignored, not propagated
    mp = MeanPoseBaseline().fit([a[0], b[0]], [a[1], b[1]])
    assert mp.phones_ == ["AA", "M", "sil"]
    np.testing.assert_allclose(mp.pose("AA"), POSES["AA"] * np.arange(1, 4)[:, None] * np.ones((1, 3)))
    np.testing.assert_allclose(mp.pose("m"), mp.pose("M"))  # labels are normalised
    # new sequence: AA centred at 0.1 s, M at 0.3 s
    phones = pd.DataFrame({"phone": ["AA", "M"], "start": [0.0, 0.2], "end": [0.2, 0.4]})
    t = mp.predict(phones, n_frames=40, rate=RATE)
    assert t.markers.shape == (40, 3, 3) and t.groups == GROUPS and t.names == NAMES
    x = t.markers[:, 0, 0]
    assert x[5] == pytest.approx(1.0) and x[0] == pytest.approx(1.0)  # held before the first centre
    assert x[30] == pytest.approx(-1.0) and x[39] == pytest.approx(-1.0)
    assert x[20] == pytest.approx(0.0, abs=1e-9)  # half-way between the centres
    assert np.all(np.diff(x[10:30]) < 0)


def test_mean_pose_falls_back_to_viseme_then_everything():
    a = _utt(["sil", "AA", "M", "sil"], [0.1, 0.2, 0.1, 0.1])
    mp = MeanPoseBaseline().fit([a[0]], [a[1]])
    np.testing.assert_allclose(mp.pose("AE"), mp.pose("AA"))  # same viseme class ("open")
    np.testing.assert_allclose(mp.pose("B"), mp.pose("M"))  # bilabial
    np.testing.assert_allclose(mp.pose("IY"), mp.global_)  # "spread" never seen
    with pytest.raises(RuntimeError):
        MeanPoseBaseline().predict(a[1], n_frames=5, rate=RATE)
    with pytest.raises(ValueError):
        MeanPoseBaseline().fit([a[0]], [])


def test_context_features_stack_neighbours_with_edge_padding():
    x = np.arange(5.0)[:, None]
    f = context_features(x, context=2, stride=1)
    assert f.shape == (5, 5)
    np.testing.assert_array_equal(f[0], [0, 0, 0, 1, 2])
    np.testing.assert_array_equal(f[4], [2, 3, 4, 4, 4])
    assert context_features(np.zeros((7, 3)), context=4, stride=2).shape == (7, 15)


def test_ridge_recovers_a_delayed_linear_map_and_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    feats, coeffs = [], []
    for _ in range(6):
        x = rng.normal(size=(300, 4))
        # the motion follows the audio 3 frames later: only context can explain it
        lag = np.vstack([x[:1].repeat(3, 0), x[:-3]])
        coeffs.append({"lips": lag[:, :2] * 2.0 + 0.5, "upper": lag[:, 2:3] - x[:, 3:4]})
        feats.append(x)
    rr = RidgeBaseline(context=4, stride=1, alphas=(0.01, 1.0, 1e4)).fit(feats, coeffs)
    assert rr.alpha_ < 1e4 and rr.cv_errors_.shape == (3,)
    x = rng.normal(size=(200, 4))
    lag = np.vstack([x[:1].repeat(3, 0), x[:-3]])
    pred = rr.predict(x)
    assert pred["lips"].shape == (200, 2) and pred["upper"].shape == (200, 1)
    np.testing.assert_allclose(pred["lips"][5:], lag[5:, :2] * 2.0 + 0.5, atol=0.05)
    # with no context the delay cannot be learned
    flat = RidgeBaseline(context=0, stride=1, alphas=(1.0,)).fit(feats, coeffs)
    assert np.abs(flat.predict(x)["lips"][5:] - (lag[5:, :2] * 2 + 0.5)).mean() > 0.5

    a = _utt(["sil", "AA", "M", "sil"], [0.1, 0.2, 0.1, 0.1])
    mp = MeanPoseBaseline().fit([a[0]], [a[1]])
    save_baselines(tmp_path / "b.npz", mean_pose=mp, ridge=rr)
    mp2, rr2 = load_baselines(tmp_path / "b.npz")
    for g in ("lips", "upper"):
        np.testing.assert_array_equal(rr2.predict(x)[g], pred[g])
    np.testing.assert_array_equal(
        mp2.predict(a[1], n_frames=50, rate=RATE).markers, mp.predict(a[1], n_frames=50, rate=RATE).markers
    )
    assert mp2.groups_ == GROUPS and rr2.alpha_ == rr.alpha_
    assert not list(tmp_path.glob(".*tmp*"))


def test_load_baselines_rejects_other_files(tmp_path):
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(InputError):
        load_baselines(tmp_path / "x.npz")
    (tmp_path / "y.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError):
        load_baselines(tmp_path / "y.npz")
    with pytest.raises(RuntimeError):
        RidgeBaseline().predict(np.zeros((3, 9)))
