"""Video to capture: decoding, marker set, speaker normalisation, resampling, corpus, MediaPipe tracking."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from helpers import SHARED

from animepipe.capture.video import landmarks as vl
from animepipe.capture.video.corpus import VideoParams, discover_clips, read_transcript_txt
from animepipe.errors import InputError
from animepipe.track import kabsch

REAL = SHARED / "real"
CANONICAL = SHARED / "meshes" / "mediapipe" / "canonical_face_model.obj"
needs_mediapipe = pytest.mark.skipif(not vl.mediapipe_available(),
                                     reason="mediapipe not installed (pip install -e '.[video]')")
needs_real = pytest.mark.skipif(not (REAL / "grid").is_dir(), reason=f"real clips not found at {REAL}")


# ------------------------------------------------------------------------- marker set
def test_marker_set_is_the_simulators_and_fits_the_config_groups(root):
    from animepipe.capture.simulate.face import _marker_targets
    from animepipe.config import load_config, marker_groups

    labels = [lab for lab, _, _ in _marker_targets()]
    assert sorted(vl.MARKERS) == sorted(labels)
    idx = list(vl.MARKERS.values())
    assert len(set(idx)) == len(idx) and all(0 <= i < vl.N_LANDMARKS for i in idx)
    cfg = load_config(root / "config" / "config.yaml")
    names = list(vl.MARKERS)
    assert marker_groups(cfg, names) == vl.marker_groups(names)
    assert (vl.MARKERS["LIP_UI_0"], vl.MARKERS["LIP_LI_0"]) == vl.MOUTH_OPEN
    assert (vl.MARKERS["LIP_CORNER_R"], vl.MARKERS["LIP_CORNER_L"]) == vl.MOUTH_WIDTH


@pytest.mark.skipif(not CANONICAL.exists(), reason=f"MediaPipe canonical face not found at {CANONICAL}")
def test_marker_sides_and_mirror_pairs_on_the_canonical_face():
    v = np.array([[float(x) for x in ln.split()[1:4]] for ln in CANONICAL.read_text().splitlines()
                  if ln.startswith("v ")])
    for name, i in vl.MARKERS.items():
        mirror = name.replace("_L", "_R") if "_L" in name else name.replace("_R", "_L")
        if mirror != name and mirror in vl.MARKERS:
            j = vl.MARKERS[mirror]
            side = 1 if "_L" in name else -1
            assert side * v[i, 0] > 0, name  # _L: subject's left = +x of the canonical face
            assert np.allclose(v[i] * [-1, 1, 1], v[j], atol=1e-4), (name, mirror)
        elif not name.endswith(("_L", "_R")) and "_L" not in name and "_R" not in name:
            assert abs(v[i, 0]) < 1e-6, name  # midline markers


# ------------------------------------------------------------------ geometry helpers
def _rotation(rx, ry, rz):
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    rxm = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    rym = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rzm = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rzm @ rym @ rxm


def test_kabsch_recovers_a_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(8, 3)) * 30
    r = _rotation(0.3, -0.5, 0.2)
    dst = 1.7 * src @ r.T + [5, -3, 40]
    r2, t2, s2 = kabsch(src, dst, scale=True)
    assert np.allclose(r2, r, atol=1e-9) and np.isclose(s2, 1.7) and np.allclose(t2, [5, -3, 40])
    r3, _, s3 = kabsch(src, src @ r.T)
    assert s3 == 1.0 and np.allclose(r3, r)


def _speaker(rng, *, size, n_frames, wobble):
    """A synthetic speaker: rest face of the marker set, mouth opening curve, rigid head motion."""
    names = list(vl.MARKERS)
    from animepipe.capture.simulate.face import _marker_targets

    xy = {lab: (x, y) for lab, x, y in _marker_targets()}
    rest = np.array([[xy[n][0], xy[n][1], 60 - 0.004 * (xy[n][0] ** 2 + xy[n][1] ** 2)] for n in names])
    rest = rest * size + rng.normal(size=rest.shape) * 2.0  # identity: scale and shape
    opening = np.clip(np.sin(np.arange(n_frames) * 0.3), 0, None) * 8.0  # mm at size 1
    lower = np.array([n.startswith(("LIP_L", "LIP_LI", "CHIN", "MOUTH_D", "JAW")) for n in names])
    local = np.repeat(rest[None], n_frames, axis=0)
    local[:, lower, 1] -= size * opening[:, None]
    poses = np.zeros((n_frames, 4, 4))
    for f in range(n_frames):
        poses[f] = np.eye(4)
        poses[f, :3, :3] = _rotation(wobble * np.sin(f * 0.1), wobble * np.cos(f * 0.07), 0.05)
        poses[f, :3, 3] = [f * 0.2, 3.0, -10.0]
    return vl.to_world(local, poses), opening, names


def test_normalise_speakers_common_rest_face_scaled_motion_rigid_head():
    rng = np.random.default_rng(3)
    a, op_a, names = _speaker(rng, size=1.0, n_frames=90, wobble=0.15)
    b, op_b, _ = _speaker(rng, size=1.3, n_frames=80, wobble=0.1)
    a[20:25] = np.nan  # untracked frames stay untracked
    out, info = vl.normalise_speakers({"a": a, "b": b}, speakers={"a": "A", "b": "B"}, names=names)
    assert np.isnan(out["a"][20:25]).all() and np.isfinite(out["a"][:20]).all()
    head = vl.marker_groups(names)["head"]
    hi = [names.index(n) for n in head]
    iu, il = names.index("LIP_UI_0"), names.index("LIP_LI_0")
    # head markers stay a rigid body: each frame's head points are one rigid motion of frame 0's
    for clip in ("a", "b"):
        m = out[clip]
        for f in (0, 30, 60):
            r, t, _ = kabsch(m[0, hi], m[f, hi])
            assert np.abs(m[0, hi] @ r.T + t - m[f, hi]).max() < 1e-6
    # mouth opening deltas now agree: B's (1.3x larger) motion was scaled down by its face size
    gap_a = np.linalg.norm(out["a"][:, iu] - out["a"][:, il], axis=-1)
    gap_b = np.linalg.norm(out["b"][:, iu] - out["b"][:, il], axis=-1)
    amp_a = np.nanmax(gap_a) - np.nanmin(gap_a)
    amp_b = np.nanmax(gap_b) - np.nanmin(gap_b)
    assert amp_a == pytest.approx(amp_b, rel=0.03)
    ratio = info["speakers"]["B"]["scale"] / info["speakers"]["A"]["scale"]
    assert ratio == pytest.approx(1 / 1.3, rel=0.03)
    # both rest faces are the common one: closed-mouth frames (opening 0) have the same shape
    ra = vl.to_head(out["a"][:1], vl.head_poses(out["a"][:1], hi, out["b"][0, hi]))[0]
    assert np.abs(ra - out["b"][0]).max() < 0.5
    # without normalisation the two rest faces differ by the identity (several mm)
    assert np.abs(a[0] - b[0]).max() > 5


def test_normalise_speakers_pose_from_pose_points_makes_head_markers_rigid():
    rng = np.random.default_rng(5)
    a, _, names = _speaker(rng, size=1.0, n_frames=60, wobble=0.2)
    hi = [names.index(n) for n in vl.marker_groups(names)["head"]]
    # pose points: a rigid set carried by the same head motion as the face (the nose-bridge / eye
    # corner landmarks); the HEAD_* markers themselves get 1.5 mm of tracking noise
    noisy = a.copy()
    noisy[:, hi] += rng.normal(size=(60, len(hi), 3)) * 1.5
    lower = names.index("LIP_LI_0")
    pts = a[:, [names.index(n) for n in ("NOSE_MID", "NOSE_TIP", "HEAD_NOSE", "BROW_C", "FORE_C")]]
    out, _ = vl.normalise_speakers({"a": noisy}, speakers={"a": "A"}, names=names, pose_points={"a": pts})
    m = out["a"]
    for f in (10, 35, 59):
        r, t, _ = kabsch(m[0, hi], m[f, hi])
        assert np.abs(m[0, hi] @ r.T + t - m[f, hi]).max() < 1e-6  # noise gone: exactly rigid
    # the lips keep their motion relative to the (rigid) head: the gap curve is unchanged
    iu = names.index("LIP_UI_0")
    gap_in = np.linalg.norm(a[:, iu] - a[:, lower], axis=-1)
    gap_out = np.linalg.norm(m[:, iu] - m[:, lower], axis=-1)
    assert np.allclose(gap_out - gap_out.min(), gap_in - gap_in.min(), atol=1e-6)


def test_resample_markers_spline_accuracy_length_and_gaps():
    rate_from, rate_to = 25.0, 120.0
    t = np.arange(75) / rate_from
    m = np.stack([np.sin(2 * np.pi * 1.5 * t), np.cos(2 * np.pi * t), t], axis=-1)[:, None, :]
    m = np.repeat(m, 2, axis=1)
    out = vl.resample_markers(m, rate_from=rate_from, rate_to=rate_to)
    assert out.shape == (360, 2, 3)
    to = np.arange(360) / rate_to
    inside = to <= t[-1]
    assert np.abs(out[inside, 0, 0] - np.sin(2 * np.pi * 1.5 * to[inside])).max() < 0.01
    assert np.allclose(out[~inside], m[-1])  # held after the last frame
    g = m.copy()
    g[30:33] = np.nan
    out = vl.resample_markers(g, rate_from=rate_from, rate_to=rate_to)
    nan = np.isnan(out).any(axis=(1, 2))
    gap = (to > 29 / rate_from) & (to < 33 / rate_from)
    assert np.array_equal(nan, gap)


def test_mouth_open_ratio_and_interocular():
    lm = np.zeros((2, vl.N_LANDMARKS, 3))
    lm[:, 61], lm[:, 291] = [0, 0, 0], [50, 0, 0]
    lm[0, 13], lm[0, 14] = [25, -1, 0], [25, 1, 0]
    lm[1, 13], lm[1, 14] = [25, -10, 0], [25, 10, 0]
    assert np.allclose(vl.mouth_open_ratio(lm), [0.04, 0.4])
    lm[:, 263], lm[:, 362], lm[:, 33], lm[:, 133] = [80, 0, 0], [60, 0, 0], [0, 0, 0], [20, 0, 0]
    assert np.allclose(vl.interocular(lm), 60.0)
    mm, names, s = vl.landmarks_to_markers(lm, interocular_mm=63.0)
    assert s == pytest.approx(63 / 60) and mm.shape == (2, len(vl.MARKERS), 3)
    # image y down becomes y up
    i = names.index("LIP_UI_0")
    assert mm[1, i, 1] == pytest.approx(10 * 63 / 60)


# ----------------------------------------------------------------------- video decoding
def _write_clip(path: Path, *, n_frames=20, rate=25, size=(64, 48), tone=440.0, audio_rate=16000):
    import av

    with av.open(str(path), "w") as c:
        vs = c.add_stream("mpeg4", rate=rate)
        vs.width, vs.height, vs.pix_fmt = size[0], size[1], "yuv420p"
        a = c.add_stream("aac", rate=audio_rate)
        a.layout = "mono"
        for i in range(n_frames):
            img = np.full((size[1], size[0], 3), (i * 10) % 255, np.uint8)
            for p in vs.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(p)
        n = int(n_frames / rate * audio_rate)
        s = (0.3 * np.sin(2 * np.pi * tone * np.arange(n) / audio_rate)).astype(np.float32)
        for k in range(0, n, 1024):
            fr = av.AudioFrame.from_ndarray(s[None, k:k + 1024], format="flt", layout="mono")
            fr.sample_rate = audio_rate
            for p in a.encode(fr):
                c.mux(p)
        for st in (vs, a):
            for p in st.encode(None):
                c.mux(p)


def test_read_video_frames_rate_and_audio(tmp_path):
    from animepipe.io.video import read_video

    p = tmp_path / "clip.mp4"
    _write_clip(p, n_frames=20, rate=25, tone=440.0)
    v = read_video(p, audio_rate=48000)
    assert v.frames.shape == (20, 48, 64, 3) and v.frames.dtype == np.uint8
    assert v.rate == 25.0 and v.duration == pytest.approx(0.8)
    assert v.frames[10].mean() > v.frames[1].mean()  # frames in order
    assert v.audio.rate == 48000 and v.audio.duration == pytest.approx(0.8, abs=0.1)
    spec = np.abs(np.fft.rfft(v.audio.samples[4800:28800]))
    assert np.fft.rfftfreq(24000, 1 / 48000)[np.argmax(spec)] == pytest.approx(440, abs=5)


def test_read_video_bad_input(tmp_path):
    from animepipe.io.video import read_video

    with pytest.raises(InputError, match="does not exist"):
        read_video(tmp_path / "missing.mp4")
    (tmp_path / "junk.mp4").write_bytes(b"not a video at all" * 10)
    with pytest.raises(InputError, match="cannot open video"):
        read_video(tmp_path / "junk.mp4")


# ------------------------------------------------------------------------------ corpus
def test_discover_clips_transcripts_emotions_speakers(tmp_path, caplog):
    for d in ("grid", "lrs2", "cremad"):
        (tmp_path / d).mkdir()
    for stem in ("bbaf2n", "lbax4n", "untranscribed"):
        (tmp_path / "grid" / f"{stem}.mpg").write_bytes(b"")
    (tmp_path / "grid" / "transcripts.tsv").write_text("clip\ttranscript\nbbaf2n\tbin blue at f two now\n"
                                                       "lbax4n\tlay blue at x four now\n")
    (tmp_path / "lrs2" / "00001.mp4").write_bytes(b"")
    (tmp_path / "lrs2" / "00001.txt").write_text("Text:  AFTER JUST A COUPLE OF DAYS\nConf:  6\n")
    for code in ("ANG", "DIS", "HAP", "NEU"):
        (tmp_path / "cremad" / f"1001_DFA_{code}_XX.flv").write_bytes(b"")
    (tmp_path / "cremad" / "transcripts.tsv").write_text("sentence\ttranscript\nDFA\tdon't forget a jacket\n")
    with caplog.at_level(logging.WARNING):
        clips = discover_clips(tmp_path)
    by = {c.utterance: c for c in clips}
    assert "grid_untranscribed" not in by and any("no transcript" in r.message for r in caplog.records)
    assert by["grid_bbaf2n"].transcript == "bin blue at f two now" and by["grid_bbaf2n"].emotion == "neutral"
    assert by["lrs2_00001"].transcript == "AFTER JUST A COUPLE OF DAYS"
    assert by["cremad_1001_DFA_ANG_XX"].emotion == "angry"
    assert by["cremad_1001_DFA_DIS_XX"].emotion == "frustrated"
    assert any("DIS" in r.message and "frustrated" in r.message for r in caplog.records)
    assert {by[u].sentence for u in by if u.startswith("cremad")} == {"cremad_DFA"}
    assert {by[u].speaker for u in by if u.startswith("cremad")} == {"cremad_1001"}
    assert by["grid_bbaf2n"].speaker != by["grid_lbax4n"].speaker  # unknown speakers: one per clip
    # a null in the emotion table skips those clips; speakers.tsv names speakers
    (tmp_path / "grid" / "speakers.tsv").write_text("clip\tspeaker\nbbaf2n\ts1\nlbax4n\ts1\n")
    cfg = {"video": {"emotions": {"DIS": None}}}
    by = {c.utterance: c for c in discover_clips(tmp_path, config=cfg)}
    assert "cremad_1001_DFA_DIS_XX" not in by and "cremad_1001_DFA_HAP_XX" in by
    assert by["grid_bbaf2n"].speaker == by["grid_lbax4n"].speaker == "s1"
    assert VideoParams.from_config(cfg, whole=True).emotion_codes()["ANG"] == "angry"


def test_discover_clips_nothing_usable(tmp_path):
    (tmp_path / "a.mp4").write_bytes(b"")
    with pytest.raises(InputError, match="no video clip with a transcript"):
        discover_clips(tmp_path)


def test_read_transcript_txt_plain(tmp_path):
    p = tmp_path / "x.txt"
    p.write_text("\n  hello there world \n")
    assert read_transcript_txt(p) == "hello there world"


# ----------------------------------------------------------------- MediaPipe, real clips
@pytest.fixture(scope="module")
def real_capture(tmp_path_factory):
    if not vl.mediapipe_available():
        pytest.skip("mediapipe not installed (pip install -e '.[video]')")
    if not (REAL / "grid").is_dir():
        pytest.skip(f"real clips not found at {REAL}")
    from animepipe.capture.video.corpus import build_capture

    base = tmp_path_factory.mktemp("video")
    clips = [c for c in discover_clips(REAL) if c.utterance in
             ("grid_bbaf2n", "cremad_1001_DFA_HAP_XX", "cremad_1001_DFA_NEU_XX")]
    sheet = build_capture(clips, base / "capture", cache_dir=base / "cache",
                          config={"video": {"heldout_every": 3}})
    return base, sheet


@needs_mediapipe
@needs_real
def test_track_landmarks_real_grid_clip():
    from animepipe.io.video import read_video

    v = read_video(REAL / "grid" / "bbaf2n.mpg")
    lm = vl.track_landmarks(v.frames[:25])
    assert lm.shape == (25, 468, 3) and np.isfinite(lm).all()
    mm, names, _ = vl.landmarks_to_markers(lm)
    width = np.linalg.norm(mm[:, names.index("LIP_CORNER_L")] - mm[:, names.index("LIP_CORNER_R")], axis=-1)
    assert 35 < np.median(width) < 70  # an adult mouth at 63 mm between the eyes
    assert (mm[:, names.index("LIP_CORNER_L"), 0] > mm[:, names.index("LIP_CORNER_R"), 0]).all()
    assert (mm[:, names.index("HEAD_FORE_C"), 1] > mm[:, names.index("CHIN_LOW"), 1]).all()
    assert (mm[:, names.index("NOSE_TIP"), 2] > mm[:, names.index("HEAD_TEMPLE_L"), 2]).all()
    # a blank frame has no face: NaN, not a guess
    blank = vl.track_landmarks(np.zeros((2, 120, 160, 3), np.uint8))
    assert np.isnan(blank).all()


@needs_mediapipe
@needs_real
def test_build_capture_is_a_session_the_clean_stage_reads(real_capture, root):
    from animepipe.capture.clean.job import clean_utterance
    from animepipe.capture.sheet import read_sheet
    from animepipe.config import load_config
    from animepipe.io.c3d import read_c3d

    base, sheet = real_capture
    cap = base / "capture"
    df = read_sheet(cap / "sessions.tsv", check_files=True)
    assert list(df["utterance"]) == list(sheet["utterance"])
    assert dict(zip(df["utterance"], df["emotion"])) == {
        "cremad_1001_DFA_HAP_XX": "happy", "cremad_1001_DFA_NEU_XX": "neutral", "grid_bbaf2n": "neutral"}
    assert list(df["split"]) == ["train", "train", "heldout"]
    c = read_c3d(cap / "grid_bbaf2n.c3d")
    assert c.track.rate == 120.0 and c.track.n_markers == 97 and c.track.n_frames == 360
    assert c.analog is not None and c.analog.rate == 48000
    assert np.isfinite(c.track.markers).all()
    cfg = load_config(root / "config" / "config.yaml")
    row = clean_utterance(cap / "grid_bbaf2n.c3d", cap / "grid_bbaf2n.wav", cfg=cfg,
                          sheet=cap / "sessions.tsv", utterance="grid_bbaf2n", track_out=base / "t.h5",
                          audio_out=base / "a.wav",
                          qc_out=base / "q.tsv")
    assert row["rigid_rms_mm"] < 1.5  # the head markers move as one rigid body
    assert abs(row["av_mismatch_s"]) < 0.05
    # the two CREMA-D clips are one speaker (one rest pose and scale); the GRID clip is its own
    import json

    speakers = json.loads((cap / "video.json").read_text())["normalisation"]["speakers"]
    assert sorted(speakers["cremad_1001"]["clips"]) == ["cremad_1001_DFA_HAP_XX", "cremad_1001_DFA_NEU_XX"]
    assert speakers["grid_bbaf2n"]["clips"] == ["grid_bbaf2n"]
    # head markers are exactly rigid in the capture (the fitted pose carries them)
    head = c.track.index([n for n in c.track.names if n.startswith("HEAD_")])
    r, t, _ = kabsch(c.track.markers[0, head], c.track.markers[200, head])
    assert np.abs(c.track.markers[0, head] @ r.T + t - c.track.markers[200, head]).max() < 0.01


@needs_mediapipe
@needs_real
def test_cli_track_video_and_errors(tmp_path, real_capture):
    from animepipe.cli import main

    base, _ = real_capture
    lm = tmp_path / "lm.npz"
    # reuse the fixture's cached landmarks (tracking is the slow step)
    lm.write_bytes((base / "cache" / "grid_bbaf2n.npz").read_bytes())
    rc = main(["track-video", str(REAL / "grid" / "bbaf2n.mpg"), "--c3d", str(tmp_path / "u.c3d"),
               "--wav", str(tmp_path / "u.wav"), "--landmarks", str(lm)])
    assert rc == 0 and (tmp_path / "u.c3d").stat().st_size > 10000 and (tmp_path / "u.wav").exists()
    rc = main(["track-video", str(tmp_path / "nope.mp4"), "--c3d", str(tmp_path / "v.c3d")])
    assert rc == 2 and not (tmp_path / "v.c3d").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no partial files


# ------------------------------------------------------------------ frames without a face
def _face_track(n: int = 120, rate: float = 120.0):
    from animepipe.track import Track

    names = ["HEAD_A", "LIP_X", "LIP_Y"]
    t = np.arange(n) / rate
    m = np.zeros((n, 3, 3))
    m[:, 1, 1] = 5 * np.sin(2 * np.pi * 3 * t)  # a mouth opening and closing at 3 Hz
    m[:, 2, 0] = 0.1 * np.arange(n)
    return Track(m, rate, names, {"head": ["HEAD_A"], "lips": ["LIP_X", "LIP_Y"]},
                 head=np.repeat(np.eye(4)[None], n, axis=0), meta={"utterance": "u"})


def test_untracked_mask_whole_frames_only():
    from animepipe.capture.video.repair import untracked_mask

    raw = np.zeros((6, 2, 3))
    raw[1] = np.nan          # no face: every marker missing
    raw[2, 0] = np.nan       # one marker missing is an ordinary gap, the cleaning stage's
    mask = untracked_mask(raw, 8)
    assert mask.tolist() == [False, True, False, False, False, False, False, False]


def test_bridge_untracked_straight_line_margin_and_ends():
    from animepipe.capture.video.repair import bridge_untracked

    tr = _face_track()
    garbage = tr.markers.copy()
    garbage[40:60] = 95.0  # a fill far from any real pose
    bad = np.zeros(tr.n_frames, dtype=bool)
    bad[40:60] = True
    out = bridge_untracked(tr.with_markers(garbage), bad, margin_frames=3)
    assert out.meta["bridged_frames"] == 26 and out.meta["utterance"] == "u"
    kept = np.r_[0:37, 63:tr.n_frames]
    np.testing.assert_array_equal(out.markers[kept], garbage[kept])  # tracked frames untouched
    # frames 37..62 lie on the line from frame 36 to frame 63
    w = (np.arange(37, 63) - 36) / (63 - 36)
    line = (1 - w)[:, None, None] * garbage[36] + w[:, None, None] * garbage[63]
    np.testing.assert_allclose(out.markers[37:63], line, atol=1e-12)
    assert np.abs(out.markers).max() < 12  # the 95 mm fill is gone
    np.testing.assert_allclose(out.head, tr.head, atol=1e-12)  # identity poses stay identity
    # head poses across the run: translation on the line, rotation slerped (a proper rotation)
    from scipy.spatial.transform import Rotation

    head = np.repeat(np.eye(4)[None], tr.n_frames, axis=0)
    head[:, :3, :3] = Rotation.from_rotvec(np.outer(np.linspace(0, 0.5, tr.n_frames), [0, 1, 0])).as_matrix()
    head[:, 0, 3] = np.arange(tr.n_frames)
    junk = head.copy()
    junk[40:60, :3, 3] = 90.0
    hb = bridge_untracked(tr.with_markers(garbage, head=junk), bad, margin_frames=3).head
    np.testing.assert_allclose(hb[:, 0, 3], np.arange(tr.n_frames), atol=1e-9)
    np.testing.assert_allclose(hb[:, :3, :3], head[:, :3, :3], atol=1e-9)
    # a run at the start holds the first tracked frame; nothing untracked: the same track back
    bad2 = np.zeros(tr.n_frames, dtype=bool)
    bad2[:10] = True
    start = bridge_untracked(tr, bad2)
    np.testing.assert_array_equal(start.markers[:10], np.repeat(tr.markers[10:11], 10, axis=0))
    assert bridge_untracked(tr, np.zeros(tr.n_frames, dtype=bool)) is tr
    with pytest.raises(ValueError, match="no tracked frame"):
        bridge_untracked(tr, np.ones(tr.n_frames, dtype=bool))
    with pytest.raises(ValueError, match="untracked must be"):
        bridge_untracked(tr, np.ones(3, dtype=bool))


@needs_mediapipe
@needs_real
def test_clean_fill_of_a_faceless_run_is_bridged(real_capture, root, tmp_path):
    """A run of frames with no face (every marker missing) through the real cleaning stage."""
    from animepipe.audio import read_audio
    from animepipe.capture.clean.job import clean_utterance
    from animepipe.capture.video.repair import bridge_untracked, untracked_mask
    from animepipe.config import load_config
    from animepipe.io.c3d import read_c3d, write_c3d
    from animepipe.track import Track

    base, _ = real_capture
    cap = base / "capture"
    c = read_c3d(cap / "grid_bbaf2n.c3d")
    raw = c.track.markers.copy()
    raw[100:160] = np.nan  # half a second without a face
    write_c3d(tmp_path / "u.c3d", c.track.with_markers(raw), audio=read_audio(cap / "grid_bbaf2n.wav"))
    (tmp_path / "u.wav").write_bytes((cap / "grid_bbaf2n.wav").read_bytes())
    (tmp_path / "sessions.tsv").write_text(
        "utterance\tsentence\ttranscript\temotion\ttake\tsplit\n"
        "u\tu\tbin blue at f two now\tneutral\t1\ttrain\n")
    cfg = load_config(root / "config" / "config.yaml")
    clean_utterance(tmp_path / "u.c3d", tmp_path / "u.wav", cfg=cfg, sheet=tmp_path / "sessions.tsv",
                    utterance="u", track_out=tmp_path / "t.h5", audio_out=tmp_path / "a.wav",
                    qc_out=tmp_path / "q.tsv")
    tr = Track.load(tmp_path / "t.h5")
    bad = untracked_mask(read_c3d(tmp_path / "u.c3d").track.markers, tr.n_frames)
    assert bad.sum() == 60
    out = bridge_untracked(tr, bad, margin_frames=12)
    lips = out.index(out.groups["lips"])
    med = np.median(out.markers[~bad][:, lips], axis=0)
    dev = np.sqrt(np.mean(np.sum((out.markers[:, lips] - med) ** 2, axis=-1), axis=1))
    # the bridge stays within the range the tracked frames span
    assert dev[bad].max() <= dev[~bad].max() + 1e-9
    np.testing.assert_array_equal(out.markers[:88], tr.markers[:88])


# ------------------------------------------------------------------ articulation amplitude
def _speaker_track(amplitude: float, *, n: int = 240, seed: int = 0):
    from animepipe.track import Track

    rng = np.random.default_rng(seed)
    names = ["HEAD_A", "BROW_X", "LIP_UI_0", "LIP_LI_0"]
    m = np.zeros((n, 4, 3))
    m[:, 2, 1] = 5.0
    m[:, 3, 1] = -5.0
    opening = amplitude * np.abs(np.sin(2 * np.pi * 2 * np.arange(n) / 120.0))  # closes 4 times a second
    m[:, 3, 1] -= opening
    m[:, 1, 1] = 30 + 0.1 * opening + 0.01 * rng.standard_normal(n)
    return Track(m, 120.0, names, {"head": ["HEAD_A"], "upper": ["BROW_X"], "lips": ["LIP_UI_0", "LIP_LI_0"]})


def test_articulation_normaliser_median_amplitude_rest_kept(tmp_path):
    from animepipe.capture.video.articulation import ArticulationNormaliser

    tracks = {"a1": _speaker_track(2.0), "a2": _speaker_track(2.0, seed=1), "b": _speaker_track(4.0),
              "c": _speaker_track(8.0)}
    spk = {"a1": "A", "a2": "A", "b": "B", "c": "C"}
    norm = ArticulationNormaliser(rest_quantile=0.1).fit(tracks, speakers=spk)
    assert set(norm.amplitude_) == {"A", "B", "C"}
    assert norm.amplitude_["A"] < norm.amplitude_["B"] < norm.amplitude_["C"]
    assert norm.common_ == pytest.approx(norm.amplitude_["B"])  # the median speaker
    assert norm.gain("B") == pytest.approx(1.0)
    assert norm.gain("C") == pytest.approx(norm.amplitude_["B"] / norm.amplitude_["C"])
    out = norm.transform(tracks["c"], speaker="C")
    assert out.meta["articulation_gain"] == pytest.approx(norm.gain("C"), abs=1e-6)
    # the mouth now opens as far as the median speaker's; the rest pose (closed mouth) is kept
    gap = lambda t: t.markers[:, 2, 1] - t.markers[:, 3, 1]  # noqa: E731
    assert gap(out).max() == pytest.approx(gap(tracks["b"]).max(), rel=0.05)
    assert gap(out).min() == pytest.approx(gap(tracks["c"]).min(), abs=0.5)
    still = tracks["c"].with_markers(np.repeat(norm.rests_["C"][None], 5, axis=0))
    np.testing.assert_allclose(norm.transform(still, speaker="C").markers, still.markers, atol=1e-12)
    np.testing.assert_array_equal(out.markers[:, 0], tracks["c"].markers[:, 0])  # head markers
    # JSON round trip
    norm.save(tmp_path / "a.json")
    back = ArticulationNormaliser.load(tmp_path / "a.json")
    np.testing.assert_allclose(back.transform(tracks["a1"], speaker="A").markers,
                               norm.transform(tracks["a1"], speaker="A").markers, atol=1e-5)
    with pytest.raises(RuntimeError, match="not fitted"):
        ArticulationNormaliser().transform(tracks["b"], speaker="B")


def test_selection_groups_and_synthesis_overrides():
    from animepipe.bench.video import _with_synthesis, selection_groups

    utts = ([f"grid_{i}" for i in range(11)] + [f"lrs2_{i}" for i in range(10)]
            + [f"cremad_{i}" for i in range(6)])
    groups = selection_groups(utts, 9)
    assert len(groups) == 9 and sorted(sum(groups, [])) == sorted(utts)
    assert all(len(g) == 3 for g in groups)
    assert all(sum(u.startswith("cremad") for u in g) <= 1 for g in groups)  # one actor spread out
    assert selection_groups(utts[:4], 9) == [[u] for u in sorted(utts[:4])]  # never an empty group
    cfg = {"synthesis": {"search": {"weights": [100, 1, 0.01], "method": "exact"}, "average_n": 1}, "x": 1}
    out = _with_synthesis(cfg, {"average_n": 8, "search": {"method": "windowed"}})
    assert out["synthesis"]["average_n"] == 8 and out["x"] == 1
    assert out["synthesis"]["search"] == {"weights": [100, 1, 0.01], "method": "windowed"}
    assert cfg["synthesis"]["average_n"] == 1  # the config itself is not changed
