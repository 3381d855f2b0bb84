"""Held-out regression metrics, the results table and its plot."""

from __future__ import annotations

import numpy as np
import pytest

from animepipe.evaluation.heldout import (
    METRICS,
    heldout_table,
    mouth_opening,
    mouth_pair,
    plot_heldout,
    summary_metrics,
    utterance_metrics,
)
from animepipe.track import Track

RATE = 120.0
LIPS = ["LIP_U", "LIP_D", "LIP_L", "LIP_R"]
UPPER = ["BROW_L", "BROW_R"]
GROUPS = {"lips": LIPS, "upper": UPPER}


def _track(n=240, seed=0, open_scale=1.0, brow_scale=1.0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    opening = 5 + 4 * np.sin(2 * np.pi * 2 * t) * open_scale
    m = np.zeros((n, 6, 3))
    m[:, 0] = np.stack([0 * t, opening / 2, 80 + 0 * t], 1)
    m[:, 1] = np.stack([0 * t, -opening / 2, 80 + 0 * t], 1)
    m[:, 2] = np.stack([25 + 0.5 * np.cos(t), 0 * t, 75 + 0 * t], 1)
    m[:, 3] = np.stack([-25 - 0.5 * np.cos(t), 0 * t, 75 + 0 * t], 1)
    m[:, 4] = np.stack([30 + 0 * t, 45 + brow_scale * np.sin(2 * np.pi * t), 75 + 0 * t], 1)
    m[:, 5] = np.stack([-30 + 0 * t, 45 + brow_scale * np.sin(2 * np.pi * t), 75 + 0 * t], 1)
    m += rng.normal(scale=1e-6, size=m.shape)
    return Track(m, RATE, LIPS + UPPER, GROUPS)


def test_metrics_of_known_errors():
    rec = _track()
    same = utterance_metrics(rec, rec, lips=LIPS, upper=UPPER, mouth=("LIP_U", "LIP_D"))
    assert same["lip_rmse_mm"] == 0 and same["lve_mm"] == 0
    assert same["mouth_open_corr"] == pytest.approx(1.0) and same["upper_dyn_dev"] == 0
    # every lip marker 1 mm off along x: RMSE = LVE = 1 mm, opening unchanged
    shifted = rec.with_markers(rec.markers + np.array([1.0, 0, 0]) * np.isin(rec.names, LIPS)[None, :, None])
    m = utterance_metrics(rec, shifted, lips=LIPS, upper=UPPER, mouth=("LIP_U", "LIP_D"))
    assert m["lip_rmse_mm"] == pytest.approx(1.0) and m["lve_mm"] == pytest.approx(1.0)
    assert m["mouth_open_corr"] == pytest.approx(1.0)
    # one marker 2 mm off: LVE = 2 mm (the largest per frame), RMSE = sqrt(4 / 4) = 1 mm
    one = rec.markers.copy()
    one[:, 2, 1] += 2.0
    m = utterance_metrics(rec, rec.with_markers(one), lips=LIPS, upper=UPPER, mouth=("LIP_U", "LIP_D"))
    assert m["lve_mm"] == pytest.approx(2.0) and m["lip_rmse_mm"] == pytest.approx(1.0)
    # a mouth that opens in anti-phase: correlation -1
    anti = _track(open_scale=-1.0)
    assert utterance_metrics(rec, anti, lips=LIPS, upper=UPPER, mouth=("LIP_U", "LIP_D"))[
        "mouth_open_corr"
    ] == pytest.approx(-1.0, abs=1e-3)
    # brows moving half as much: dynamics deviation 0.5; frozen brows: 1
    half = _track(brow_scale=0.5)
    assert utterance_metrics(rec, half, lips=LIPS, upper=UPPER, mouth=("LIP_U", "LIP_D"))[
        "upper_dyn_dev"
    ] == pytest.approx(0.5, abs=0.01)
    frozen = _track(brow_scale=0.0)
    assert utterance_metrics(rec, frozen, lips=LIPS, upper=UPPER, mouth=("LIP_U", "LIP_D"))[
        "upper_dyn_dev"
    ] == pytest.approx(1.0, abs=0.01)


def test_metrics_cut_to_the_shorter_track_and_skip_gaps():
    rec = _track(n=240)
    pred = _track(n=238)
    gap = rec.markers.copy()
    gap[10:20, 0] = np.nan
    m = utterance_metrics(rec.with_markers(gap), pred, lips=LIPS, upper=UPPER, mouth=("LIP_L", "LIP_R"))
    assert m["n_frames"] == 238 and np.isfinite(m["lip_rmse_mm"]) and m["lip_rmse_mm"] < 0.01


def test_mouth_pair_is_the_most_varying_lip_distance():
    assert set(mouth_pair([_track()], names=LIPS)) == {"LIP_U", "LIP_D"}
    d = mouth_opening(_track(), ("LIP_U", "LIP_D"))
    assert (
        d.shape == (240,)
        and d.min() == pytest.approx(1.0, abs=0.01)
        and d.max() == pytest.approx(9.0, abs=0.01)
    )


def test_table_pools_overall_and_plots(tmp_path):
    rec = {"u1": _track(seed=1), "u2": _track(n=120, seed=2)}
    off = {u: t.with_markers(t.markers + np.array([0, 0, 2.0])) for u, t in rec.items()}
    half_off = {"u1": rec["u1"], "u2": off["u2"]}
    table = heldout_table(rec, {"anime": half_off, "mean_pose": off}, lips=LIPS, upper=UPPER)
    assert list(table.columns) == ["utterance", "method", "n_frames", *METRICS]
    assert len(table) == 6 and list(table["utterance"][-2:]) == ["overall", "overall"]
    ov = table[table["utterance"] == "overall"].set_index("method")
    # pooled over frames: u1 (240 frames) perfect, u2 (120 frames) 2 mm off
    assert ov.loc["anime", "lip_rmse_mm"] == pytest.approx(np.sqrt(4 * 120 / 360), rel=1e-3)
    assert ov.loc["anime", "lve_mm"] == pytest.approx(2 * 120 / 360, rel=1e-3)
    assert ov.loc["mean_pose", "lip_rmse_mm"] == pytest.approx(2.0, rel=1e-3)
    assert ov.loc["anime", "n_frames"] == 360
    s = summary_metrics(table, baselines={"mean_pose": "baseline_mean_pose_"})
    assert s["lip_rmse_mm"] == ov.loc["anime", "lip_rmse_mm"]
    assert s["baseline_mean_pose_lip_rmse_mm"] == pytest.approx(2.0, rel=1e-3)
    with pytest.raises(KeyError):
        heldout_table(rec, {"anime": {"u1": rec["u1"]}}, lips=LIPS, upper=UPPER)
    out = tmp_path / "plot.png"
    plot_heldout(table, out, traces={"recorded": mouth_opening(rec["u1"], ("LIP_U", "LIP_D"))})
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 5000
