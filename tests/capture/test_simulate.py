"""The simulated capture session: plans, files, truth, articulation, defects, determinism."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import ROOT

from animepipe.capture.sheet import read_sheet
from animepipe.capture.simulate import plan, simulate_session
from animepipe.config import load_config, marker_groups
from animepipe.io.c3d import read_c3d
from animepipe.track import Track
from animepipe.vocab import EMOTIONS, PHONES

SEED = 11


@pytest.fixture(scope="session")
def tiny(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "capture"
    simulate_session(out, preset="tiny", seed=SEED, threads=1)
    return out


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


# ---------------------------------------------------------------------------- plans
def test_plan_imports_nothing_heavy():
    code = ("import sys, animepipe.capture.simulate; "
            "print(sorted(m for m in ('numpy', 'scipy', 'h5py', 'ezc3d', 'soundfile') if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


def test_tiny_plan():
    df = plan(preset="tiny", seed=1)
    assert list(df.columns) == ["utterance", "sentence", "transcript", "emotion", "take", "split"]
    assert 15 <= len(df) <= 20 and df["utterance"].is_unique
    train = df[df.split == "train"]
    per_sentence = train.groupby("sentence")["emotion"].apply(set)
    assert sum(s == set(EMOTIONS) for s in per_sentence) >= 3
    held = df[df.split == "heldout"]
    assert len(held) >= 1 and not set(held.sentence) & set(train.sentence)


def test_demo_plan():
    df = plan(preset="demo", seed=1)
    assert 120 <= len(df) <= 160 and df["utterance"].is_unique
    assert df.groupby("emotion").size().min() >= 20
    full = df.groupby("sentence")["emotion"].apply(lambda e: set(e) == set(EMOTIONS))
    assert full.sum() >= 8
    # many distinct training sentences: the graph's coverage of phone contexts
    assert df[df.split == "train"].sentence.nunique() >= 90
    held = df[df.split == "heldout"]
    assert full[held.sentence.unique()].sum() == 2  # two all-five sentences held out (emotion maps)
    assert held.groupby("emotion").size().min() >= 2
    # every take and emotion of a held-out sentence is held out
    assert set(df[df.sentence.isin(held.sentence)].split) == {"heldout"}


def test_paper_plan_matches_the_paper():
    df = plan(preset="paper", seed=1)
    assert len(df) == 1326 and df["utterance"].is_unique
    pairs = df.drop_duplicates(["sentence", "emotion"])
    assert len(pairs) == 442
    assert pairs.groupby("emotion").size().to_dict() == \
        {"frustrated": 59, "happy": 85, "neutral": 86, "sad": 100, "angry": 112}
    assert (pairs.groupby("sentence").size() == 5).sum() == 10
    assert set(df.groupby(["sentence", "emotion"]).size()) == {3}
    assert df.transcript.nunique() == df.sentence.nunique() == 402
    assert 0 < (df.split == "heldout").mean() < 0.2
    assert plan(preset="paper", seed=2).equals(df)


def test_plan_rejects_unknown_preset():
    with pytest.raises(ValueError, match="unknown preset"):
        plan(preset="huge", seed=1)


# ---------------------------------------------------------------------------- files
def test_session_files(tiny):
    sheet = read_sheet(tiny / "sessions.tsv", check_files=True)
    assert sheet[["utterance", "sentence", "transcript", "emotion", "split"]].equals(
        plan(preset="tiny", seed=SEED)[["utterance", "sentence", "transcript", "emotion", "split"]])
    for utt in sheet.utterance:
        for rel in (f"{utt}.c3d", f"{utt}.wav", f"truth/{utt}.h5", f"truth/{utt}.head.h5",
                    f"truth/{utt}.phones.tsv"):
            assert (tiny / rel).is_file(), rel
    for rel in ("face/face.obj", "face/face_markers.json", "face/rest.h5", "demo/clips.tsv"):
        assert (tiny / rel).is_file(), rel
    assert not [p for p in tiny.rglob(".*")]  # no temporary leftovers


def test_c3d_and_wav_hold_the_same_audio(tiny):
    import soundfile as sf

    utt = "t01_happy_1"
    cap = read_c3d(tiny / f"{utt}.c3d")
    info = sf.info(tiny / f"{utt}.wav")
    assert info.samplerate == 48000 and info.subtype == "PCM_16" and info.channels == 1
    wav, _ = sf.read(tiny / f"{utt}.wav", dtype="float32")
    assert cap.analog.rate == 48000 and np.array_equal(cap.analog.samples, wav)
    assert cap.track.rate == 120.0 and cap.track.units == "mm"
    assert cap.track.n_frames * 400 == wav.shape[0]
    assert 1.0 < cap.track.duration < 2.6


def test_simulated_c3d_round_trips_through_ezc3d(tiny, tmp_path):
    import ezc3d

    from animepipe.io.c3d import write_c3d

    for utt in ("t02_sad_1", "t04_angry_1"):
        c = ezc3d.c3d(str(tiny / f"{utt}.c3d"))
        c.write(str(tmp_path / "again.c3d"))
        d = ezc3d.c3d(str(tmp_path / "again.c3d"))
        assert np.array_equal(c["data"]["points"], d["data"]["points"], equal_nan=True)
        assert np.array_equal(c["data"]["analogs"], d["data"]["analogs"])
        cap = read_c3d(tiny / f"{utt}.c3d")
        write_c3d(tmp_path / "ours.c3d", cap.track, audio=cap.analog)
        back = read_c3d(tmp_path / "ours.c3d")
        assert np.array_equal(back.track.markers, cap.track.markers, equal_nan=True)
        assert np.array_equal(back.analog.samples, cap.analog.samples)


def test_markers_and_groups(tiny):
    cap = read_c3d(tiny / "t01_neutral_1.c3d")
    names = cap.track.names
    assert 90 <= len(names) <= 110
    cfg = load_config(ROOT / "config" / "config.yaml")
    groups = marker_groups(cfg, names)
    assert sorted(sum(groups.values(), [])) == sorted(names)  # every marker in exactly one group
    assert len(groups["head"]) >= 4 and len(groups["upper"]) >= 25 and len(groups["lips"]) >= 30
    truth = Track.load(tiny / "truth" / "t01_neutral_1.h5")
    assert truth.groups == groups and truth.names == names


def test_truth_tracks(tiny):
    utt = "t03_angry_1"
    world = Track.load(tiny / "truth" / f"{utt}.h5")
    head = Track.load(tiny / "truth" / f"{utt}.head.h5")
    assert world.meta["coordinates"] == "world" and head.meta["coordinates"] == "head"
    assert np.isfinite(world.markers).all() and np.isfinite(head.markers).all()
    rot = world.head[:, :3, :3]
    assert np.allclose(rot @ rot.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(rot), 1.0)
    assert np.allclose(head.world(), world.markers, atol=1e-9)
    # head markers are rigid in head coordinates; the head moves in the world
    hidx = head.index("head")
    assert np.ptp(head.markers[:, hidx], axis=0).max() < 1e-6
    assert np.ptp(world.markers[:, hidx], axis=0).max() > 1.0
    rest = Track.load(tiny / "face" / "rest.h5")
    assert np.allclose(rest.markers[0, hidx], head.markers[0, hidx])
    for key in ("gaps", "swaps", "spikes", "emotion", "transcript", "prosody"):
        assert key in world.meta


def test_defects_match_the_record(tiny):
    sheet = read_sheet(tiny / "sessions.tsv")
    n_gaps = n_long = n_short = n_swaps = n_spikes = 0
    for utt in sheet.utterance:
        cap = read_c3d(tiny / f"{utt}.c3d")
        truth = Track.load(tiny / "truth" / f"{utt}.h5")
        meta = truth.meta
        expected = np.zeros(cap.track.markers.shape[:2], bool)
        for lab, s, e in meta["gaps"]:
            expected[s:e, truth.names.index(lab)] = True
            n_long += (e - s) / truth.rate >= 0.3
            n_short += (e - s) / truth.rate < 0.25
        n_gaps += len(meta["gaps"])
        assert np.array_equal(np.isnan(cap.track.markers).any(axis=2), expected)
        # noise: observed - clean is 0.2-0.5 mm per axis where nothing else was done
        err = cap.track.markers - truth.markers
        clean = ~expected.copy()
        for a, b, s, e in meta["swaps"]:
            clean[s:e, [truth.names.index(a), truth.names.index(b)]] = False
            n_swaps += 1
            ia, ib = truth.names.index(a), truth.names.index(b)
            seg = slice(s, e)
            ok = np.isfinite(cap.track.markers[seg, ia]).all(axis=1)
            assert np.allclose(cap.track.markers[seg, ia][ok], truth.markers[seg, ib][ok], atol=3)
        for lab, f in meta["spikes"]:
            clean[f, truth.names.index(lab)] = False
            n_spikes += 1
            if not expected[f, truth.names.index(lab)]:
                assert np.linalg.norm(err[f, truth.names.index(lab)]) > 4.0
        sd = np.nanstd(np.where(clean[..., None], err, np.nan), axis=(0, 2))
        assert 0.15 < sd.min() and sd.max() < 0.6
    assert n_gaps >= 10 and n_short >= 5 and n_long >= 1
    assert n_swaps >= 1 and n_spikes >= 1


def test_gaps_rarely_hit_head_markers(tiny):
    sheet = read_sheet(tiny / "sessions.tsv")
    hit = []
    for utt in sheet.utterance:
        meta = Track.load(tiny / "truth" / f"{utt}.h5").meta
        hit += [lab.split("_")[0] for lab, _, _ in meta["gaps"]]
    assert hit.count("HEAD") <= max(1, len(hit) // 10)


def test_phone_tables(tiny):
    for p in sorted((tiny / "truth").glob("*.phones.tsv")):
        df = pd.read_csv(p, sep="\t", keep_default_na=False)
        assert list(df.columns) == ["utterance", "index", "phone", "start", "end", "word"]
        assert set(df.phone) <= set(PHONES)
        assert df.start.iloc[0] == 0.0 and df.phone.iloc[0] == "sil" and df.phone.iloc[-1] == "sil"
        assert np.allclose(df.start.iloc[1:].to_numpy(), df.end.iloc[:-1].to_numpy())
        assert (df.end > df.start).all()
        inner = df.iloc[1:-1]
        assert ((inner.end - inner.start)[inner.phone == "sil"] >= 0.04).all()
        words = [w for w in df.word if w]
        transcript = Track.load(p.with_name(p.name.replace(".phones.tsv", ".h5"))).meta["transcript"]
        assert set(words) <= {w.strip(".,").lower() for w in transcript.split()}


def _lip_gap(head: Track) -> np.ndarray:
    u, l = head.index(["LIP_UI_0", "LIP_LI_0"])
    return np.linalg.norm(head.markers[:, u] - head.markers[:, l], axis=1)


def test_lips_close_on_bilabials(tiny):
    rest = Track.load(tiny / "face" / "rest.h5")
    rest_gap = float(_lip_gap(rest)[0])
    closed, opened = [], []
    for p in sorted((tiny / "truth").glob("*.head.h5")):
        head = Track.load(p)
        gap = _lip_gap(head) - rest_gap
        phones = pd.read_csv(str(p).replace(".head.h5", ".phones.tsv"), sep="\t", keep_default_na=False)
        for r in phones.itertuples():
            f = int(round(0.5 * (r.start + r.end) * head.rate))
            if r.phone in ("P", "B", "M"):
                closed.append(gap[f])
            elif r.phone in ("AA", "AE", "AY", "AW", "AO"):
                opened.append(gap[f])
    assert len(closed) >= 20 and len(opened) >= 10
    assert np.mean(closed) < 0.25 * np.mean(opened), (np.mean(closed), np.mean(opened))
    assert np.mean(closed) < 1.5 and np.mean(opened) > 4.0


def test_emotions_change_the_face(tiny):
    """Smile widens the mouth, anger lowers the brows, sadness shrinks the jaw."""
    def load(utt):
        return Track.load(tiny / "truth" / f"{utt}.head.h5")

    stats = {}
    for emo in EMOTIONS:
        width = brow = jaw = 0.0
        for s in ("t01", "t02", "t03"):
            h = load(f"{s}_{emo}_1")
            cl, cr = h.index(["LIP_CORNER_L", "LIP_CORNER_R"])
            width += np.median(np.linalg.norm(h.markers[:, cl] - h.markers[:, cr], axis=1))
            brow += np.median(h.markers[:, h.index(["BROW_L1", "BROW_R1"]), 1])
            chin = h.markers[:, h.index(["CHIN_C"])[0], 1]
            jaw += np.percentile(chin, 95) - np.percentile(chin, 5)
        stats[emo] = (width / 3, brow / 3, jaw / 3)
    assert stats["happy"][0] > stats["neutral"][0] + 2.0
    assert stats["angry"][1] < stats["neutral"][1] - 1.5
    assert stats["frustrated"][1] < stats["neutral"][1] - 0.5
    assert stats["sad"][2] < 0.8 * stats["neutral"][2]
    assert stats["angry"][2] > stats["sad"][2]


def test_takes_differ():
    from animepipe.capture.simulate.face import build_face
    from animepipe.capture.simulate.session import render_utterance

    row = {"utterance": "x_happy_1", "sentence": "x", "transcript": "Move the map up.", "emotion": "happy",
           "take": 1, "split": "train"}
    a = render_utterance(row, seed=3, face=build_face())
    b = render_utterance({**row, "utterance": "x_happy_2", "take": 2}, seed=3, face=build_face())
    again = render_utterance(row, seed=3, face=build_face())
    assert np.array_equal(a["pcm"], again["pcm"]) and np.array_equal(a["observed"], again["observed"],
                                                                       equal_nan=True)
    assert not np.array_equal(a["pcm"][: b["pcm"].size], b["pcm"][: a["pcm"].size])
    assert a["meta"]["prosody"] != b["meta"]["prosody"] or a["n_frames"] != b["n_frames"]
    n = min(a["n_frames"], b["n_frames"])
    assert np.abs(a["head_markers"][:n] - b["head_markers"][:n]).max() > 1.0


def test_head_motion_follows_prosody(tiny):
    """The head moves more when speaking loudly (angry) than when sad."""
    def motion(utt):
        h = Track.load(tiny / "truth" / f"{utt}.h5").head
        ang = np.degrees(np.arccos(np.clip((np.trace(h[1:, :3, :3] @ h[:-1, :3, :3].transpose(0, 2, 1),
                                                      axis1=1, axis2=2) - 1) / 2, -1, 1)))
        return ang.sum() / (len(h) / 120.0)  # degrees per second

    angry = np.mean([motion(f"t0{i}_angry_1") for i in (1, 2, 3)])
    sad = np.mean([motion(f"t0{i}_sad_1") for i in (1, 2, 3)])
    assert angry > 1.5 * sad


def test_blinks_close_the_eyes(tiny):
    for p in sorted((tiny / "truth").glob("*.head.h5")):
        head = Track.load(p)
        world = Track.load(str(p).replace(".head.h5", ".h5"))
        if not world.meta["blinks"]:
            continue
        lid = head.markers[:, head.index(["LID_UP_L"])[0], 1]
        t = world.meta["blinks"][0]
        f = int(round((t + 0.075) * head.rate))
        if f < head.n_frames:
            assert lid[f] < np.median(lid) - 3.0
            return
    pytest.fail("no blink in the tiny session")


def test_face_mesh_and_binding(tiny):
    lines = (tiny / "face" / "face.obj").read_text().splitlines()
    verts = np.array([[float(x) for x in ln.split()[1:]] for ln in lines if ln.startswith("v ")])
    faces = np.array([[int(x) - 1 for x in ln.split()[1:]] for ln in lines if ln.startswith("f ")])
    assert faces.shape[0] >= 10000 and faces.min() == 0 and faces.max() < len(verts)
    binding = json.loads((tiny / "face" / "face_markers.json").read_text())
    assert binding["units"] == "mm"
    regions = binding["vertex_regions"]
    assert set(regions) == {"lower_jaw", "upper_jaw", "left_eyelid", "right_eyelid", "upper_face"}
    every = np.concatenate([np.asarray(v) for v in regions.values()])
    assert len(every) == len(verts) and set(every) == set(range(len(verts)))
    rest = Track.load(tiny / "face" / "rest.h5")
    idx = np.array([binding["markers"][n] for n in rest.names])
    assert np.allclose(verts[idx], rest.markers[0], atol=1e-3)
    # lips: lower-lip markers in the lower jaw region, upper-lip ones not
    lower = set(regions["lower_jaw"])
    assert binding["markers"]["LIP_L0"] in lower and binding["markers"]["CHIN_C"] in lower
    assert binding["markers"]["LIP_U0"] not in lower and binding["markers"]["NOSE_TIP"] not in lower
    assert binding["markers"]["LID_UP_L"] in set(regions["left_eyelid"])
    assert binding["markers"]["BROW_L2"] in set(regions["upper_face"])
    # the mouth is a slit: two vertices at the same place, one in each jaw region
    _, inverse, counts = np.unique(np.round(verts, 4), axis=0, return_inverse=True, return_counts=True)
    twins = np.nonzero(counts[inverse.ravel()] == 2)[0]
    assert len(twins) >= 10 and len(set(twins) & lower) == len(twins) // 2


def test_demo_clips(tiny):
    import soundfile as sf

    clips = pd.read_csv(tiny / "demo" / "clips.tsv", sep="\t")
    assert list(clips.columns) == ["clip", "audio", "transcript", "emotion", "intensity"]
    assert 2 <= len(clips) <= 3 and clips.emotion.is_unique and set(clips.emotion) <= set(EMOTIONS)
    session = set(read_sheet(tiny / "sessions.tsv").transcript)
    for row in clips.itertuples():
        assert row.transcript not in session
        info = sf.info(tiny / "demo" / row.audio)
        assert info.samplerate == 16000 and info.subtype == "PCM_16" and info.duration > 1.0


def test_determinism(tiny, tmp_path):
    again = tmp_path / "capture"
    simulate_session(again, preset="tiny", seed=SEED, threads=2)
    assert _digests(again) == _digests(tiny)
    other = tmp_path / "other"
    simulate_session(other, preset="tiny", seed=SEED + 1, threads=1, limit=2)
    first = sorted(k for k in _digests(other) if k.endswith(".c3d"))[0]
    assert _digests(other)[first] != _digests(tiny)[first]


def test_cli(tmp_path):
    out = tmp_path / "cap"
    res = subprocess.run([sys.executable, "-m", "animepipe", "simulate", "--preset", "tiny", "--seed", "5",
                          "--limit", "2", "-o", str(out)],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["utterances"] == 2 and summary["markers"] == 97
    assert len(list(out.glob("*.c3d"))) == 2
