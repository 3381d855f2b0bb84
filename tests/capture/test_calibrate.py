"""The articulation calibrated on tracked real faces (issue 23): fit, table, simulator."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

from animepipe.capture.simulate import articulation as art
from animepipe.capture.simulate import calibrate as cal
from animepipe.vocab import PHONES, VISEMES


def _synthetic_clips(*, lead: float, theta_scale: float, anticipation: float, n: int = 8, seed: int = 0):
    """Clips whose opening is the model's own curve (known targets and timing) plus noise,
    each with its own gain and level."""
    rng = np.random.default_rng(seed)
    table = {"alpha": {v: 1.0 for v in VISEMES}, "lead_s": lead, "theta_scale": theta_scale,
             "anticipation": anticipation,
             "viseme_opening_mm": {v: 0.0 for v in VISEMES},
             "phone_opening_mm": {p: {"bilabial": 0.0, "open": 9.0, "spread": 4.0, "rounded": 3.0,
                                      "silence": 1.0}.get(cal._viseme(p), 2.0) for p in PHONES}}
    speech = [p for p in PHONES if p != "sil"]
    clips = []
    for c in range(n):
        t, segs = 0.3, [("sil", 0.0, 0.3)]
        while t < 6.0:
            d = float(rng.uniform(0.05, 0.16))
            segs.append((str(rng.choice(speech)), t, t + d))
            t += d
        segs.append(("sil", t, t + 0.4))
        rate = 30.0
        times = np.arange(int((t + 0.4) * rate)) / rate
        clean = art.opening_curve(segs, times, table=table)
        y = 0.7 * (1 + 0.3 * c / n) * clean + 2.0 + rng.normal(0, 0.2, len(times))
        y[rng.random(len(y)) < 0.05] = np.nan  # frames without a face
        clips.append(cal.RealClip(utterance=f"u{c}", speaker=f"s{c % 4}", opening=y, rate=rate, segments=segs,
                                  asymmetry=0.01 * (c % 3 - 1)))
    return clips


def test_fit_recovers_known_timing_and_targets():
    clips = _synthetic_clips(lead=0.04, theta_scale=0.7, anticipation=0.6)
    t = cal.fit(clips)
    assert t["lead_s"] == pytest.approx(0.04)
    assert t["theta_scale"] == pytest.approx(0.7)
    assert t["anticipation"] == pytest.approx(0.6)
    assert t["mean_r"] > 0.9
    vo = t["viseme_opening_mm"]
    assert vo["bilabial"] == 0.0
    # the gains' geometric mean is 1: targets come back in the clips' mean scale (~0.7 x 9 mm)
    assert 4.5 < vo["open"] < 9.5
    assert vo["open"] > vo["spread"] > vo["rounded"] > vo["bilabial"]
    assert t["simulator_mean_r"] > t["simulator_mean_r_hand"]


def test_fit_is_deterministic_and_needs_clips():
    clips = _synthetic_clips(lead=0.0, theta_scale=1.0, anticipation=0.8, n=4, seed=3)
    assert json.dumps(cal.fit(clips), sort_keys=True) == json.dumps(cal.fit(clips), sort_keys=True)
    with pytest.raises(ValueError, match="at least 2"):
        cal.fit(clips[:1])


def test_committed_table_is_complete_and_sane():
    t = cal.load_table()
    assert t["format"] == cal.FORMAT
    assert set(t["phone_opening_mm"]) == set(PHONES)
    assert set(t["alpha"]) == set(VISEMES) == set(t["viseme_opening_mm"])
    assert t["viseme_opening_mm"]["bilabial"] == 0.0
    assert t["viseme_opening_mm"]["open"] > t["viseme_opening_mm"]["alveolar"]
    assert t["lead_s"] in cal.LEADS and t["theta_scale"] in cal.THETA_SCALES
    assert t["anticipation"] in cal.ANTICIPATIONS
    for k in ("amplitude_log_sd", "rate_log_sd", "asymmetry_sd"):
        assert 0 <= t[k] < 1.5
    assert t["clips"] >= 20 and t["speakers"] >= 10
    # the simulated face follows real mouths better calibrated than hand-set (same phones)
    assert t["simulator_mean_r"] > t["simulator_mean_r_hand"]


def test_bad_table_is_one_line_error(tmp_path):
    from animepipe.errors import InputError

    p = tmp_path / "t.json"
    p.write_text('{"format": "other"}')
    with pytest.raises(InputError, match="not an articulation table"):
        cal.load_table(p)


def test_jaw_matching_gives_the_wanted_opening():
    from animepipe.capture.simulate.face import build_face

    face = build_face()
    names = list(face.marker_names)
    iu, il, cl, cr = (names.index(n) for n in ("LIP_UI_0", "LIP_LI_0", "LIP_CORNER_L", "LIP_CORNER_R"))
    n = 50
    want = np.linspace(0.0, 15.0, n)
    ctl = {"round": np.linspace(0, 1, n), "spread": np.linspace(0.5, 0, n), "closure": np.full(n, 0.2)}
    jaw = art.jaw_matching(want, ctl)
    m = face.deform({**ctl, "jaw": jaw})
    rest = face.marker_rest
    ratio = np.linalg.norm(m[:, iu] - m[:, il], axis=-1) / np.linalg.norm(m[:, cl] - m[:, cr], axis=-1)
    rest_ratio = np.linalg.norm(rest[iu] - rest[il]) / np.linalg.norm(rest[cl] - rest[cr])
    got = (ratio - rest_ratio) * np.linalg.norm(rest[cl] - rest[cr])
    assert np.corrcoef(got, want)[0, 1] > 0.995
    assert np.abs(got - want).max() < 1.5


def test_asymmetry_moves_one_side_more():
    from animepipe.capture.simulate.face import build_face

    face = build_face()
    m = face.deform({"jaw": np.array([10.0])})
    lips = face.groups["lips"]
    out = art.apply_asymmetry(m, face.marker_rest, names=face.marker_names, lips=lips, asymmetry=0.2)
    names = list(face.marker_names)
    disp = np.linalg.norm(out - face.marker_rest[None], axis=-1)[0]
    base = np.linalg.norm(m - face.marker_rest[None], axis=-1)[0]
    left, right = names.index("JAW_L1"), names.index("JAW_R1")
    assert disp[left] > base[left] > 0 and disp[right] < base[right]
    head = names.index("HEAD_NOSE")
    assert disp[head] == pytest.approx(base[head])


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*.c3d")):
        h.update(p.read_bytes())
    return h.hexdigest()


def test_calibrated_session_varies_speakers_and_is_deterministic(tmp_path):
    from animepipe.capture.simulate import simulate_session
    from animepipe.track import Track

    a, b, h, one = tmp_path / "a", tmp_path / "b", tmp_path / "h", tmp_path / "one"
    for out, mode in ((a, "calibrated"), (b, "calibrated"), (h, "hand")):
        simulate_session(out, preset="tiny", seed=5, limit=4, articulation=mode, speaker_variety=True)
    simulate_session(one, preset="tiny", seed=5, limit=4, articulation="calibrated")
    assert _digest(a) == _digest(b) != _digest(h)
    assert _digest(one) not in (_digest(a), _digest(h))
    assert {Track.load(p).meta["speaker"]["index"] for p in (one / "truth").glob("*[0-9].h5")} == {0}
    metas = [Track.load(p).meta for p in sorted((a / "truth").glob("*[0-9].h5"))]
    assert all(m["articulation"] == "calibrated" for m in metas)
    spk = [m["speaker"] for m in metas]
    assert len({s["index"] for s in spk}) >= 2
    assert all(0.2 < s["amplitude"] < 5 and 0.3 < s["rate"] < 3 for s in spk)
    with pytest.raises(ValueError, match="unknown articulation"):
        simulate_session(tmp_path / "x", preset="tiny", seed=5, limit=1, articulation="other")


@pytest.mark.slow
def test_committed_table_agrees_with_the_command(shared_data, tmp_path):
    """The refit of the committed tables: the GRID subset (its own table, ~1 min: tracking, alignment
    and fit of 11 clips) always; the whole table too when ``ANIMEPIPE_LIPSYNC_WORKDIR`` names a
    prepared ``bench lipsync`` work folder (``<workdir>/lipsync``; every clip tracked and aligned)."""
    from animepipe.capture.video import mediapipe_available
    from animepipe.cli import main

    if not mediapipe_available():
        pytest.skip("mediapipe 0.10.14 not installed (pip install -e '.[video]')")
    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "grid.json"
    wd = tmp_path / "wd"
    assert main(["articulation-fit", "--shared", str(shared_data), "--workdir", str(wd), "--corpora", "grid",
                 "--config", str(root / "config" / "config.yaml"), "-o", str(out)]) == 0
    assert out.read_text() == cal.TABLE.with_name("articulation_grid.json").read_text()
    full = os.environ.get("ANIMEPIPE_LIPSYNC_WORKDIR")
    if full:
        out = tmp_path / "all.json"
        assert main(["articulation-fit", "--shared", str(shared_data), "--workdir", full,
                     "--config", str(root / "config" / "config.yaml"), "-o", str(out)]) == 0
        assert out.read_text() == cal.TABLE.read_text()


def test_speakers_are_seeded_and_can_be_switched_off():
    from animepipe.capture.simulate.calibrate import SpeakerTraits
    from animepipe.capture.simulate.session import speaker_of

    t = cal.load_table()
    a = [speaker_of(f"u{i}", seed=1, table=t) for i in range(20)]
    assert a == [speaker_of(f"u{i}", seed=1, table=t) for i in range(20)]
    assert len({k for k, _ in a}) > 2 and len({s.amplitude for _, s in a}) > 2
    assert speaker_of("u0", seed=1, table={**t, "speaker_variety": False}) == (0, SpeakerTraits())
