"""Cleaning accuracy on synthetic takes with known truth: gap filling, swap repair, spikes, head removal.

The synthetic face: markers on a curved sheet (a few pairs only 3-4 mm apart, like inner and
outer lip markers), moved by smooth displacement fields driven by band-limited latent signals,
carried by smooth rigid head motion, observed with 0.2-0.5 mm noise, occlusion gaps, label swaps
between nearest neighbours and 5-20 mm spikes (the defect model of the simulator).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from animepipe.capture.clean import CleanParams, clean_track, rigid, swaps
from animepipe.capture.clean import filter as flt
from animepipe.capture.clean import gaps as gp
from animepipe.track import Track

RATE = 120.0
HEAD = np.array([[0, 86, 58], [30, 82, 52], [-30, 82, 52], [68, 40, 32], [-68, 40, 32], [0, 31, 92]], float)


def face_rest(rng: np.random.Generator, n: int = 48) -> np.ndarray:
    """Face marker rest positions (mm): a jittered grid on a curved sheet, plus close lip pairs."""
    gx, gy = np.meshgrid(np.linspace(-50, 50, 8), np.linspace(-90, 30, n // 8))
    xy = np.stack([gx.ravel(), gy.ravel()], 1)[:n] + rng.uniform(-3, 3, size=(n, 2))
    xy[:6] = [[0, -52], [0, -55], [8, -52], [8, -55.5], [-8, -52], [-8, -55.5]]  # lip pairs 3-3.5 mm apart
    z = 95 - 0.008 * xy[:, 0] ** 2 - 0.002 * (xy[:, 1] + 20) ** 2
    return np.column_stack([xy, z])


def synthetic_take(
    *,
    seed: int = 0,
    n_frames: int = 480,
    n_gaps_short: int = 6,
    n_gaps_long: int = 3,
    n_swaps: int = 2,
    n_spikes: int = 3,
    head_deg: float = 6.0,
    mean_pose_deg: float = 0.0,
):
    """A raw take and its truth.

    Returns
    -------
    raw : Track
        World markers with defects.
    truth : Track
        Clean markers in head coordinates with ``head`` the true transform; ``meta`` records
        gaps [marker, start, end), swaps [a, b, start, end), spikes [marker, frame].
    """
    rng = np.random.default_rng(seed)
    face = face_rest(rng)
    n_face = len(face)
    t = np.arange(n_frames) / RATE
    n_lat = 7
    lat = np.zeros((n_frames, n_lat))
    for j in range(n_lat):
        for _ in range(3):
            lat[:, j] += rng.uniform(0.3, 1.0) * np.sin(
                2 * np.pi * rng.uniform(0.5, 6.0) * t + rng.uniform(0, 6.3)
            )
    centres = face[rng.choice(n_face, n_lat, replace=False)]
    dirs = rng.normal(size=(n_lat, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    amp = rng.uniform(2.0, 5.0, n_lat)
    w = np.exp(-np.sum((face[None] - centres[:, None]) ** 2, -1) / (2 * 35.0**2))
    disp = np.einsum("fl,lm,ld->fmd", lat, w * amp[:, None], dirs)
    disp[:, :6] *= 0.3  # close lip pairs move together (neighbours do not trade places for real)
    local = np.concatenate([np.broadcast_to(HEAD, (n_frames, len(HEAD), 3)), face[None] + disp], axis=1)
    ang = np.full((n_frames, 3), mean_pose_deg)
    trans = np.zeros((n_frames, 3))
    for j in range(3):
        ang[:, j] += head_deg * np.sin(2 * np.pi * rng.uniform(0.2, 1.0) * t + rng.uniform(0, 6.3))
        trans[:, j] = 8 * np.sin(2 * np.pi * rng.uniform(0.2, 0.8) * t + rng.uniform(0, 6.3))
    rot = Rotation.from_euler("xyz", ang, degrees=True).as_matrix()
    trans += [120.0, -350.0, 1620.0]
    world = np.einsum("fij,fmj->fmi", rot, local) + trans[:, None]
    m = world.shape[1]
    names = (
        [f"HEAD_{i}" for i in range(len(HEAD))]
        + [f"LIP_{i}" for i in range(12)]
        + [f"BROW_{i}" for i in range(n_face - 12)]
    )
    sigma = rng.uniform(0.2, 0.5, m)
    raw = world + rng.normal(size=world.shape) * sigma[None, :, None]
    rest = local[0]
    d = np.linalg.norm(rest[:, None] - rest[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    d[:, : len(HEAD)] = np.inf
    swap_rec = []
    for i in range(n_swaps):
        a = i * 2 if i < 3 else int(rng.integers(len(HEAD), m))  # the close lip pairs first
        a += len(HEAD)
        b = int(np.argmin(d[a]))
        ln = int(rng.integers(6, 36))
        s = int(rng.integers(1, n_frames - ln))
        raw[s : s + ln, [a, b]] = raw[s : s + ln, [b, a]]
        swap_rec.append([a, b, s, s + ln])
    spike_rec = []
    for _ in range(n_spikes):
        k, f = int(rng.integers(0, m)), int(rng.integers(0, n_frames))
        v = rng.normal(size=3)
        raw[f, k] += rng.uniform(5, 20) * v / np.linalg.norm(v)
        spike_rec.append([k, f])
    gap_rec = []
    for length in [int(rng.integers(3, 30)) for _ in range(n_gaps_short)] + [
        int(rng.integers(36, 120)) for _ in range(n_gaps_long)
    ]:
        k = int(rng.integers(len(HEAD), m))
        s = int(rng.integers(1, n_frames - length - 1))
        raw[s : s + length, k] = np.nan
        gap_rec.append([k, s, s + length])
    groups = {
        "head": names[: len(HEAD)],
        "upper": names[len(HEAD) + 12 :],
        "lips": names[len(HEAD) : len(HEAD) + 12],
    }
    head = rigid.to_homogeneous(rot, trans)
    truth = Track(
        local, RATE, names, groups, head=head, meta={"gaps": gap_rec, "swaps": swap_rec, "spikes": spike_rec}
    )
    return Track(raw, RATE, names, groups), truth


def _gap_rmse(cleaned: Track, truth: Track, *, short: bool) -> float:
    w, wt = cleaned.world(), truth.world()
    err = [
        np.linalg.norm(w[s:e, k] - wt[s:e, k], axis=-1)
        for k, s, e in truth.meta["gaps"]
        if (e - s <= 0.25 * RATE) == short
    ]
    return float(np.sqrt(np.mean(np.concatenate(err) ** 2)))


@pytest.fixture(scope="module")
def cleaned_takes():
    out = []
    for seed in range(4):
        raw, truth = synthetic_take(seed=seed)
        cleaned, rep = clean_track(raw, params=CleanParams())
        out.append((raw, truth, cleaned, rep))
    return out


# --------------------------------------------------------------------------- gaps
def test_gap_filling_accuracy(cleaned_takes):
    short = np.mean([_gap_rmse(c, t, short=True) for _, t, c, _ in cleaned_takes])
    long = np.mean([_gap_rmse(c, t, short=False) for _, t, c, _ in cleaned_takes])
    assert short < 0.5, short
    assert long < 1.0, long
    for _, _, c, _ in cleaned_takes:
        assert np.isfinite(c.markers).all()


def test_long_gap_is_reconstructed_not_held():
    """A 0.8 s gap on a moving marker: the fill follows the truth; a flat hold or a line would not."""
    raw, truth = synthetic_take(seed=11, n_gaps_short=0, n_gaps_long=0, n_swaps=0, n_spikes=0)
    k = int(np.argmax(np.ptp(truth.markers[:, 6:, 1], axis=0))) + 6  # the most moving face marker
    s, e = 150, 150 + 96
    x = raw.markers.copy()
    x[s:e, k] = np.nan
    cleaned, rep = clean_track(raw.with_markers(x), params=CleanParams())
    assert rep.values["gaps_lowrank"] == 1 and rep.values["frames_filled"] == e - s
    w, wt = cleaned.world()[s:e, k], truth.world()[s:e, k]
    err = np.sqrt(np.mean(np.sum((w - wt) ** 2, -1)))
    line = np.linspace(wt[0], wt[-1], e - s)
    err_line = np.sqrt(np.mean(np.sum((line - wt) ** 2, -1)))
    assert err < 1.0 and err < 0.25 * err_line, (err, err_line)


def test_frames_with_no_marker_at_all_are_bridged():
    """A 0.4 s whole-capture dropout (a video frame with no face): bridged on the line between
    the frames around it, in head coordinates, and the frames around it are left as they were."""
    raw, truth = synthetic_take(seed=12, n_gaps_short=0, n_gaps_long=0, n_swaps=0, n_spikes=0)
    s, e = 200, 248
    x = raw.markers.copy()
    x[s:e] = np.nan
    cleaned, rep = clean_track(raw.with_markers(x), params=CleanParams())
    reference, ref_rep = clean_track(raw, params=CleanParams())
    assert rep.values["frames_bridged"] == e - s and ref_rep.values["frames_bridged"] == 0
    assert np.isfinite(cleaned.markers).all() and np.isfinite(cleaned.head).all()
    # inside: on the straight line between the last and first seen frames (low-pass aside)
    line = np.linspace(cleaned.markers[s - 1], cleaned.markers[e], e - s + 2)[1:-1]
    assert np.abs(cleaned.markers[s:e] - line).max() < 1.0
    # the face stays near its own range: a wild fill would leave it far from every real pose
    mid = np.median(reference.markers, axis=0)
    assert np.abs(cleaned.markers[s:e] - mid).max() < 1.5 * np.abs(reference.markers - mid).max()
    # away from the dropout the cleaning is unchanged
    far = np.r_[0:s - 40, e + 40:raw.n_frames]
    assert np.abs(cleaned.markers[far] - reference.markers[far]).max() < 0.05


def test_bridge_frames_holds_the_ends():
    from animepipe.capture.clean.pipeline import bridge_frames

    x = np.arange(6, dtype=float)[:, None] * [1.0, 10.0]
    bad = np.array([True, False, True, True, False, True])
    y = bridge_frames(x, bad)
    assert np.allclose(y[:, 0], [1, 1, 2, 3, 4, 4]) and np.allclose(y[:, 1], 10 * y[:, 0])
    with pytest.raises(ValueError):
        bridge_frames(x, np.ones(6, bool))


def test_find_gaps_and_spline_fill():
    vis = np.ones((20, 2), bool)
    vis[3:6, 0] = False
    vis[0:2, 1] = False
    vis[19, 1] = False
    g = gp.find_gaps(vis)
    assert [(x.marker, x.start, x.end) for x in g] == [(0, 3, 5), (1, 0, 1), (1, 19, 19)]
    t = np.arange(20, dtype=float)
    y = np.stack([t**2, 2 * t, np.sin(t / 3)], 1)
    fill = gp.spline_fill(y, vis[:, 0], g[0], context=6)
    np.testing.assert_allclose(fill[:, :2], y[3:6, :2], rtol=1e-3, atol=1e-2)


def test_lowrank_model_completes_exact_low_rank_data():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(200, 4)) @ rng.normal(size=(4, 30)) + 5.0
    obs = rng.random(x.shape) > 0.1
    filled, model = gp.lowrank_fill(np.where(obs, x, np.nan), obs, energy=0.999999, max_rank=4, n_iter=15)
    assert model.basis_.shape[1] == 4
    np.testing.assert_allclose(filled, x, atol=1e-3)


# -------------------------------------------------------------------------- swaps
def test_swaps_are_found_and_repaired(cleaned_takes):
    hits = total = extra = 0
    for _, truth, _, rep in cleaned_takes:
        true = {(min(a, b), max(a, b)): (s, e) for a, b, s, e in truth.meta["swaps"]}
        got = {(sw.a, sw.b): (sw.start, sw.end + 1) for sw in rep.swaps}
        total += len(true)
        for pair, (s, e) in got.items():
            if pair in true and abs(true[pair][0] - s) <= 1 and abs(true[pair][1] - e) <= 1:
                hits += 1
            else:
                extra += 1
    assert hits >= total - 1 and extra <= 1, (hits, total, extra)
    # repaired: cleaned markers follow their own truth through the swapped frames
    raw, truth, cleaned, _ = cleaned_takes[0]
    w, wt = cleaned.world(), truth.world()
    for a, b, s, e in truth.meta["swaps"]:
        for k in (a, b):
            assert np.sqrt(np.mean(np.sum((w[s:e, k] - wt[s:e, k]) ** 2, -1))) < 0.5


def test_swap_inside_a_gap_of_one_marker_is_repaired():
    raw, truth = synthetic_take(seed=5, n_gaps_short=0, n_gaps_long=0, n_swaps=1, n_spikes=0)
    a, b, s, e = truth.meta["swaps"][0]
    x = raw.markers.copy()
    x[s + 3 : e + 4, a] = np.nan  # one of the pair unseen over the swap's end
    repaired, found = swaps.detect_swaps(x, ~np.isnan(x).any(2), k=4, min_flip_mm=1.5)
    assert [(sw.a, sw.b) for sw in found] == [(min(a, b), max(a, b))]
    wt = truth.world()
    seen = ~np.isnan(repaired[:, b]).any(-1)
    np.testing.assert_array_less(np.linalg.norm(repaired[seen, b] - wt[seen, b], axis=-1), 2.5)


def test_no_swaps_reported_on_clean_data():
    raw, _ = synthetic_take(seed=7, n_gaps_short=4, n_gaps_long=2, n_swaps=0, n_spikes=0)
    _, found = swaps.detect_swaps(raw.markers, ~np.isnan(raw.markers).any(2), k=4)
    assert found == []


# ------------------------------------------------------------------------- spikes
def test_spikes_are_removed(cleaned_takes):
    for _, truth, cleaned, rep in cleaned_takes:
        for k, f in truth.meta["spikes"]:
            assert rep.spikes[f, k], (k, f)
        w, wt = cleaned.world(), truth.world()
        for k, f in truth.meta["spikes"]:
            assert np.linalg.norm(w[f, k] - wt[f, k]) < 1.5
        assert rep.spikes.sum() <= len(truth.meta["spikes"]) + 3


def test_lowpass_is_zero_phase():
    t = np.arange(600) / RATE
    x = np.sin(2 * np.pi * 2.0 * t)[:, None]
    y = flt.lowpass(x, rate=RATE, cutoff_hz=12.0)
    np.testing.assert_allclose(y[60:-60], x[60:-60], atol=2e-3)  # no lag, no loss in the pass band
    noise = np.random.default_rng(0).normal(size=(600, 1))
    assert flt.lowpass(noise, rate=RATE, cutoff_hz=12.0).std() < 0.5 * noise.std()


# --------------------------------------------------------------------- head motion
def test_head_motion_removed(cleaned_takes):
    """Head coordinates equal the truth's up to one fixed rigid transform; head motion is recovered."""
    for _, truth, cleaned, rep in cleaned_takes:
        assert rep.values["rigid_rms_mm"] < 0.9  # 0.2-0.5 mm noise per axis
        err = _head_frame_error(cleaned, truth)
        assert err < 0.35, err


def _head_frame_error(cleaned: Track, truth: Track) -> float:
    """RMS distance (mm) between the truth's world markers taken into head coordinates by the estimated
    and by the true transform, after one rigid alignment of the two head frames."""
    w = truth.world()
    r, t = cleaned.head[:, :3, :3], cleaned.head[:, :3, 3]
    est = rigid.apply_inverse(r, t, w)
    flat_e, flat_t = est.reshape(-1, 3), truth.markers.reshape(-1, 3)
    rot, tr = rigid.kabsch(flat_e, flat_t[None], np.ones((1, len(flat_e))))
    aligned = flat_e @ rot[0].T + tr[0]
    return float(np.sqrt(np.mean(np.sum((aligned - flat_t) ** 2, -1))))


def test_head_fit_robust_to_one_bad_marker():
    raw, truth = synthetic_take(seed=2, n_gaps_short=0, n_gaps_long=0, n_swaps=0, n_spikes=0)
    x = raw.markers.copy()
    x[100:300, 1] += [6.0, -4.0, 3.0]  # a head marker knocked off for 200 frames
    cleaned, rep = clean_track(raw.with_markers(x), params=CleanParams())
    assert _head_frame_error(cleaned, truth) < 0.35
    assert rep.values["head_outliers"] >= 150


def test_head_frame_is_the_same_in_every_take():
    """Two takes with different mean head poses get the same head coordinates (to the noise)."""
    a_raw, a_truth = synthetic_take(seed=3, mean_pose_deg=0.0, n_swaps=0)
    b_raw, b_truth = synthetic_take(seed=4, mean_pose_deg=8.0, n_swaps=0)
    a, _ = clean_track(a_raw, params=CleanParams())
    b, _ = clean_track(b_raw, params=CleanParams())
    hi = slice(0, len(HEAD))
    np.testing.assert_allclose(a.markers[:, hi].mean(0), b.markers[:, hi].mean(0), atol=0.3)


def test_kabsch_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    rot = Rotation.random(5, random_state=1).as_matrix()
    tr = rng.normal(size=(5, 3)) * 100
    obs = rigid.apply(rot, tr, HEAD)
    r, t = rigid.kabsch(HEAD, obs, np.ones((5, len(HEAD))))
    np.testing.assert_allclose(r, rot, atol=1e-9)
    np.testing.assert_allclose(t, tr, atol=1e-7)


def test_clean_track_output_contract(cleaned_takes):
    raw, _, cleaned, rep = cleaned_takes[0]
    assert cleaned.markers.shape == raw.markers.shape and cleaned.names == raw.names
    assert cleaned.head.shape == (raw.n_frames, 4, 4)
    np.testing.assert_allclose(np.linalg.det(cleaned.head[:, :3, :3]), 1.0, atol=1e-9)
    assert cleaned.groups == raw.groups
    for key in ("gap_percent", "frames_filled", "swaps_repaired", "rigid_rms_mm", "spikes_removed"):
        assert key in rep.values
    assert rep.values["frames_filled"] == int(np.isnan(raw.markers).any(2).sum()) + int(
        rep.spikes.sum()
    ) - int((rep.spikes & np.isnan(raw.markers).any(2)).sum())


# ------------------------------------------------------------- simulated session
@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """A few utterances of the simulator's tiny session (speech, face motion, capture defects)."""
    from animepipe.capture.simulate import simulate_session

    out = tmp_path_factory.mktemp("sim") / "tiny"
    simulate_session(out, preset="tiny", seed=2005, limit=8)
    return out


def test_simulated_captures_clean_to_their_truth(simulated):
    """The issue's figures on a small simulated session (the benchmark runs the demo one)."""
    from animepipe.bench.clean import _accuracy
    from animepipe.config import load_config

    fig = _accuracy(simulated, load_config())
    assert fig["utterances"] == 8 and fig["gaps_short"] > 0
    assert fig["gap_fill_rmse_mm_short"] < 0.5, fig
    if fig["gaps_long"]:
        assert fig["gap_fill_rmse_mm_long"] < 1.5, fig
    if fig["swaps_injected"]:
        assert fig["swap_recall"] >= 0.9 and fig["swap_precision"] >= 0.9, fig
    assert fig["head_residual_mm"] < 0.5, fig
