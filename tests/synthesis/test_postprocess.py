"""Post-processing: time-warping, blending at jumps, and the learned low-pass smoother."""

from __future__ import annotations

import json

import numpy as np
import pytest

from animepipe.errors import InputError
from animepipe.synthesis.postprocess import (
    LowPassSmoother,
    apply_warp,
    energy_cutoff,
    example_blend,
    extend_by_velocity,
    hat_weights,
    overlap_blend,
    stitch,
    time_warp,
    warp_path,
)

RATE = 120.0


def _smooth(rng, n, k, cutoff=3.0):
    """A smooth random curve (n, k): white noise low-passed in the frequency domain."""
    x = rng.normal(size=(n, k))
    f = np.fft.rfftfreq(n, 1 / RATE)
    return np.fft.irfft(np.fft.rfft(x, axis=0) * (f < cutoff)[:, None], n=n, axis=0) * 10


def _graph(seed=0):
    """A real AnimeGraph over three synthetic recorded utterances (smooth curves cut into phones).

    Nodes: u0 0-5 (sil HH AH L OW sil), u1 6-10 (sil B AH L sil), u2 11-13 (M OW AH).
    """
    import pandas as pd

    from animepipe.database.graph import COLUMNS, AnimeGraph

    rng = np.random.default_rng(seed)
    utts, rows = [], []
    curves = {k: [] for k in ("lips", "upper", "head", "prosody")}
    context = {k: [] for k in curves}
    offsets, ctx_off = [0], [0]
    for u, phones in enumerate(
        (["sil", "HH", "AH", "L", "OW", "sil"], ["sil", "B", "AH", "L", "sil"], ["M", "OW", "AH"])
    ):
        lengths = rng.integers(8, 20, size=len(phones))
        cuts = np.concatenate([[0], np.cumsum(lengths)])
        n = int(cuts[-1])
        full = {
            "lips": _smooth(rng, n, 4),
            "upper": _smooth(rng, n, 2),
            "head": _smooth(rng, n, 6) * 0.01,
            "prosody": _smooth(rng, n, 9),
        }
        first = len(rows)
        for p, (s, e) in enumerate(zip(cuts[:-1], cuts[1:])):
            i = len(rows)
            rows.append(
                dict(
                    node_id=i,
                    utterance=f"u{u}",
                    sentence=f"s{u}",
                    take=1,
                    emotion="neutral",
                    index=p,
                    phone=phones[p],
                    word="",
                    start_frame=int(s),
                    end_frame=int(e),
                    n_frames=int(e - s),
                    prev=i - 1 if p else -1,
                    next=i + 1 if p < len(phones) - 1 else -1,
                )
            )
            for k in curves:
                curves[k].append(full[k][s:e])
            offsets.append(offsets[-1] + int(e - s))
        for k in context:
            context[k].append(full[k])
        ctx_off.append(ctx_off[-1] + n)
        assert len(rows) - first == len(phones)
        utts.append((phones, cuts, full, full["prosody"]))
    g = AnimeGraph(
        nodes=pd.DataFrame(rows)[COLUMNS],
        curves={k: np.concatenate(v) for k, v in curves.items()},
        offsets=np.array(offsets),
        context={k: np.concatenate(v) for k, v in context.items()},
        context_offsets=np.array(ctx_off),
        utterances=["u0", "u1", "u2"],
        rate=RATE,
    )
    return g, utts


# ----------------------------------------------------------------------------- warping
def test_warp_identity_keeps_motion_exactly():
    rng = np.random.default_rng(1)
    c = _smooth(rng, 30, 9)
    m = _smooth(rng, 30, 3)
    np.testing.assert_array_equal(time_warp(m, source_prosody=c, target_prosody=c), m)


def test_warp_undoes_a_time_stretch():
    rng = np.random.default_rng(2)
    n = 80
    t = np.linspace(0, 1, n)
    slow = np.linspace(0, 1, 2 * n)
    base = np.stack([np.sin(2 * np.pi * t * f) for f in (1.0, 1.5, 2.0)], axis=1)
    target = base  # the input: n frames
    source = np.stack([np.interp(slow, t, base[:, j]) for j in range(3)], axis=1)  # node: 2n frames
    motion = source * 5 + 1  # motion that follows the node's prosody
    warped = time_warp(motion, source_prosody=source, target_prosody=target)
    assert warped.shape == (n, 3)
    assert np.abs(warped - (target * 5 + 1)).max() < 0.3  # half-frame averaging error
    # without the warp (plain truncation) the error is large
    assert np.abs(motion[:n] - (target * 5 + 1)).max() > 1.0
    del rng


def test_warp_path_single_frame_and_coverage():
    m = np.arange(10.0).reshape(5, 2)
    p = warp_path(np.zeros((1, 9)), np.zeros((5, 9)))
    np.testing.assert_allclose(apply_warp(m, p, 1), m.mean(axis=0, keepdims=True))
    p = warp_path(np.zeros((4, 9)), np.zeros((1, 9)))
    np.testing.assert_allclose(apply_warp(m[:1], p, 4), np.repeat(m[:1], 4, axis=0))
    with pytest.raises(ValueError):
        apply_warp(m, np.array([[0, 0], [2, 1]]), 3)


# ---------------------------------------------------------------------------- blending
def test_hat_weights_peak_at_the_joint():
    w = hat_weights(4, 6)
    assert w.shape == (10,)
    assert np.all((w > 0) & (w < 1))
    assert np.argmax(w) in (3, 4) and w[3] > 0.85 and w[4] > 0.9
    assert w[0] < 0.2 and w[-1] < 0.1
    a, b = np.zeros((10, 1)), np.ones((10, 1))
    out = example_blend(a, b, joint=4)
    np.testing.assert_allclose(out[:, 0], w)


def test_velocity_extension_continues_a_ramp():
    ramp = np.arange(10.0)[:, None] * np.array([[1.0, -2.0]])
    np.testing.assert_allclose(
        extend_by_velocity(ramp, 3, after=True), np.arange(10.0, 13.0)[:, None] * [1, -2]
    )
    np.testing.assert_allclose(extend_by_velocity(ramp, 2, after=False), np.array([[-2.0], [-1.0]]) * [1, -2])


def test_overlap_blend_goes_from_one_side_to_the_other():
    out = overlap_blend(np.zeros((3, 1)), np.zeros((5, 1)), np.ones((3, 1)), np.ones((5, 1)))
    assert out.shape == (8, 1)
    assert np.all(np.diff(out[:, 0]) > 0) and out[0, 0] < 0.1 and out[-1, 0] > 0.9


def test_stitch_along_edges_rebuilds_the_recording():
    g, utts = _graph()
    phones, cuts, motion, prosody = utts[0]
    path = list(range(len(phones)))
    targets = [prosody[s:e] for s, e in zip(cuts[:-1], cuts[1:])]
    out = stitch(g, path, targets, groups=["lips", "upper", "head"])
    assert [j.kind for j in out.joins] == ["edge"] * (len(phones) - 1)
    for grp in ("lips", "upper", "head"):
        np.testing.assert_allclose(out.curves[grp], motion[grp])
    np.testing.assert_array_equal(out.bounds, cuts)


def _jump_size(curve, at):
    return float(np.linalg.norm(curve[at] - curve[at - 1]))


def test_stitch_jump_uses_a_transition_example_and_is_continuous():
    g, utts = _graph()
    # "AH" of u2 (node 13) then "L" of u0 (node 3): a jump; (AH, L) pairs exist in u0 and u1.
    ah, l_ = 13, 3
    assert g.phone_[ah] == "AH" and g.phone_[l_] == "L" and g.successor(ah) != l_
    targets = [g.prosody(ah), g.prosody(l_)]
    raw = stitch(g, [ah, l_], targets, groups=["lips"], blend=False)
    out = stitch(g, [ah, l_], targets, groups=["lips"])
    assert out.joins[0].kind == "example" and tuple(out.joins[0].example) in {(2, 3), (8, 9)}
    j = int(out.bounds[1])
    # the blended curve at the joint follows the (continuous) example, so the step is small
    step_raw, step = _jump_size(raw.curves["lips"], j), _jump_size(out.curves["lips"], j)
    typical = np.median(np.linalg.norm(np.diff(g.motion(3, "lips"), axis=0), axis=1))
    assert step_raw > 5 * typical
    assert step < 0.5 * step_raw
    # the ends of the segments stay (nearly) the anime's own motion
    np.testing.assert_allclose(out.curves["lips"][0], raw.curves["lips"][0], atol=0.1 * step_raw)


def test_stitch_jump_without_example_extends_and_cross_blends():
    g, _ = _graph()
    # "M" of u2 (node 11) then "L" of u0 (node 3): no connected (M, L) pair anywhere.
    m_, l_ = 11, 3
    assert g.connected_pairs("M", "L").shape == (0, 2)
    targets = [g.prosody(m_), g.prosody(l_)]
    raw = stitch(g, [m_, l_], targets, groups=["lips", "head"], blend=False)
    out = stitch(g, [m_, l_], targets, groups=["lips", "head"])
    assert out.joins[0].kind == "extend"
    j = int(out.bounds[1])
    assert _jump_size(out.curves["lips"], j) < 0.3 * _jump_size(raw.curves["lips"], j)
    # the first frame follows a_i, the last a_i+1
    np.testing.assert_allclose(
        out.curves["lips"][0], raw.curves["lips"][0], atol=0.2 * _jump_size(raw.curves["lips"], j)
    )


@pytest.mark.parametrize("pair", [(13, 3), (11, 3)])  # with a transition example / extension
def test_stitch_blend_window_leaves_frames_away_from_the_joint(pair):
    g, _ = _graph()
    a, b = pair
    targets = [g.prosody(a), g.prosody(b)]
    raw = stitch(g, [a, b], targets, groups=["lips"], blend=False)
    full = stitch(g, [a, b], targets, groups=["lips"])
    h = 3
    out = stitch(g, [a, b], targets, groups=["lips"], blend_frames=h)
    assert out.joins[0].kind == full.joins[0].kind
    j = int(out.bounds[1])
    r, o = raw.curves["lips"], out.curves["lips"]
    # outside [j - h, j + h) the chosen nodes' own (warped) motion is untouched ...
    np.testing.assert_array_equal(o[: j - h], r[: j - h])
    np.testing.assert_array_equal(o[j + h :], r[j + h :])
    # ... while the joint is still smoothed
    assert not np.allclose(o[j - h : j + h], r[j - h : j + h])
    assert _jump_size(o, j) < 0.5 * _jump_size(r, j)
    # a window covering both segments is the paper's whole-segment blend
    wide = stitch(g, [a, b], targets, groups=["lips"], blend_frames=10_000)
    np.testing.assert_allclose(wide.curves["lips"], full.curves["lips"])


def test_stitch_checks_its_inputs():
    g, _ = _graph()
    with pytest.raises(ValueError):
        stitch(g, [0, 1], [g.prosody(0)], groups=["lips"])
    with pytest.raises(ValueError):
        stitch(g, [0], [np.zeros((0, 9))], groups=["lips"])


# --------------------------------------------------------------------------- smoothing
def _tones(n, amps_freqs, k=1):
    t = np.arange(n) / RATE
    x = sum(a * np.sin(2 * np.pi * f * t) for a, f in amps_freqs)
    return np.repeat(x[:, None], k, axis=1)


def test_energy_cutoff_finds_the_band_of_99_percent():
    lo = [_tones(600, [(1.0, 2.0)]) for _ in range(3)]
    # 2 Hz tone plus a weak 20 Hz one (under 1% of energy): cut-off stays near 2 Hz
    weak = [_tones(600, [(1.0, 2.0), (0.05, 20.0)])]
    # equal energies: the cut-off must include 20 Hz
    strong = [_tones(600, [(1.0, 2.0), (1.0, 20.0)])]
    assert 1.5 < energy_cutoff(lo, rate=RATE)[0] < 4.0
    assert 1.5 < energy_cutoff(weak, rate=RATE)[0] < 4.0
    assert 19.0 < energy_cutoff(strong, rate=RATE)[0] < 22.0
    with pytest.raises(ValueError):
        energy_cutoff([np.zeros((2, 1))], rate=RATE)


def test_smoother_removes_jitter_keeps_speech_band(tmp_path):
    rng = np.random.default_rng(3)
    train = {
        "lips": [_tones(500, [(5.0, 3.0)], k=2) + rng.normal(size=(500, 2)) * 0.01 for _ in range(4)],
        "head": [_tones(500, [(1.0, 0.5)], k=1) for _ in range(4)],
    }
    sm = LowPassSmoother().fit(train, rate=RATE)
    assert sm.cutoffs_["lips"].shape == (2,) and np.all(sm.cutoffs_["lips"] < 8.0)
    assert sm.cutoffs_["head"][0] == pytest.approx(1.0)  # floor of the cut-off
    clean = _tones(400, [(5.0, 2.0)], k=2)
    noisy = clean + _tones(400, [(1.0, 40.0)], k=2)
    out = sm.transform({"lips": noisy, "upper": noisy})
    assert np.sqrt(np.mean((out["lips"] - clean)[20:-20] ** 2)) < 0.1  # 40 Hz of amplitude 1 removed
    np.testing.assert_array_equal(out["upper"], noisy)  # a group without cut-offs passes
    # save / load gives the same filter
    sm.save(tmp_path / "smoother.json")
    sm2 = LowPassSmoother.load(tmp_path / "smoother.json")
    np.testing.assert_array_equal(sm2.transform({"lips": noisy})["lips"], out["lips"])
    assert json.loads((tmp_path / "smoother.json").read_text())["format"] == "animepipe.smoother/1"
    with pytest.raises(ValueError):
        sm.filter(np.zeros((10, 3)), group="lips")
    short = sm.filter(np.ones((3, 2)), group="lips")
    np.testing.assert_array_equal(short, np.ones((3, 2)))


def test_smoother_load_rejects_bad_files(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(InputError):
        LowPassSmoother.load(p)
    p.write_text(json.dumps({"format": "other"}))
    with pytest.raises(InputError):
        LowPassSmoother.load(p)
    with pytest.raises(RuntimeError):
        LowPassSmoother().transform({"lips": np.zeros((10, 2))})


def test_stitch_jump_at_utterance_ends_extends_by_velocity():
    g, _ = _graph()
    # "AH" ends u2 (no frames after it), "sil" starts u0 (no frames before): velocity extension.
    ah, sil = 13, 0
    assert (
        g.successor(ah) == -1 and g.predecessor(sil) == -1 and g.connected_pairs("AH", "sil").shape == (0, 2)
    )
    targets = [g.prosody(ah), g.prosody(sil)]
    raw = stitch(g, [ah, sil], targets, groups=["lips"], blend=False)
    out = stitch(g, [ah, sil], targets, groups=["lips"])
    assert out.joins[0].kind == "extend"
    j = int(out.bounds[1])
    assert np.isfinite(out.curves["lips"]).all()
    assert _jump_size(out.curves["lips"], j) < 0.3 * _jump_size(raw.curves["lips"], j)

