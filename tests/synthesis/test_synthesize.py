"""Synthesis from a built database: Database.load, synthesize, the CLI, and the held-out regression.

The database is built here through the real stages (MotionModel, build_graph, RASTA-PLP prosody)
from real espeak-ng speech and a small articulation model of our own: lip markers follow viseme
targets of the speech's own phoneme timing, smoothed over neighbouring phonemes (co-articulation),
the brows follow loudness, and the head sways.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from animepipe.audio import Audio, write_wav
from animepipe.track import Track
from animepipe.vocab import viseme_of

RATE = 120.0
TRAIN = [
    "Bob ate a plum by the moon.",
    "Move the map up to the boat.",
    "Pass me the fish and the soup.",
    "We buy five pies at noon.",
    "My father found five maps.",
    "Please move the blue boat before noon.",
    "The big brown bear ate my pumpkin pie.",
    "She opened the window and saw the sea.",
    "The old man keeps sheep on the hill.",
    "Bring me a bowl of warm bread.",
]
HELDOUT = ["The farmer found a blue bowl.", "Move the sheep to the windy hill."]

# viseme -> (lip opening mm, mouth width change mm, protrusion mm)
VISEME_POSE = {
    "bilabial": (0.0, 0.0, 1.0),
    "labiodental": (3.0, 1.0, -1.0),
    "dental": (5.0, 1.0, 0.0),
    "alveolar": (6.0, 1.0, 0.0),
    "postalveolar": (5.0, -2.0, 4.0),
    "velar": (8.0, 0.0, 0.0),
    "approximant_r": (5.0, -3.0, 3.0),
    "rounded": (7.0, -8.0, 6.0),
    "spread": (5.0, 6.0, -1.0),
    "open": (14.0, 2.0, 0.0),
    "silence": (1.0, 0.0, 0.0),
}
LIPS = ["LIP_UC", "LIP_LC", "LIP_L", "LIP_R", "LIP_UL", "LIP_LL", "JAW_C"]
UPPER = ["BROW_L", "BROW_R", "FORE_C"]
HEAD = ["HEAD_L", "HEAD_R", "HEAD_T"]
CONFIG = {
    "markers": {"groups": {"head": ["HEAD_*"], "upper": ["BROW_*", "FORE_*"], "lips": ["LIP_*", "JAW_*"]}}
}


def speak(text: str, take: int):
    """espeak-ng speech (16 kHz) and its ARPAbet phoneme table."""
    from animepipe.speech.espeak import espeak_arpabet_one, synthesize

    audio, events = synthesize(text, rate_wpm=160 + 15 * take, pitch=45 + 5 * take, sample_rate=16000)
    rows = []
    for k, ev in enumerate(events):
        end = events[k + 1].time if k + 1 < len(events) else audio.duration
        phones = espeak_arpabet_one(ev.phoneme)
        if not phones or end <= ev.time:
            continue
        step = (end - ev.time) / len(phones)
        for j, p in enumerate(phones):
            rows.append(
                {
                    "phone": p,
                    "start": ev.time + j * step,
                    "end": ev.time + (j + 1) * step,
                    "word": ev.word if p != "sil" else "",
                }
            )
    df = pd.DataFrame(rows)
    if df["start"].iloc[0] > 0:
        df = pd.concat(
            [pd.DataFrame([{"phone": "sil", "start": 0.0, "end": df["start"].iloc[0], "word": ""}]), df]
        )
    df["end"] = np.append(df["start"].to_numpy()[1:], audio.duration)
    df = df[df["end"] > df["start"]].reset_index(drop=True)
    return audio, df


def articulate(phones: pd.DataFrame, audio: Audio, *, take: int, seed: int) -> Track:
    """The marker motion (head coordinates + head transforms) for a phoneme table."""
    from scipy.ndimage import gaussian_filter1d

    rng = np.random.default_rng(seed)
    n = int(round(audio.duration * RATE))
    params = np.zeros((n, 3))
    for r in phones.itertuples(index=False):
        s, e = int(round(r.start * RATE)), max(int(round(r.end * RATE)), int(round(r.start * RATE)) + 1)
        params[s:e] = VISEME_POSE[viseme_of(r.phone)]
    params = gaussian_filter1d(params, sigma=4.0, axis=0, mode="nearest") * (1.0 + 0.05 * (take - 1))
    op, wd, pr = params.T
    m = np.zeros((n, len(LIPS) + len(UPPER) + len(HEAD), 3))
    m[:, 0] = np.stack([0 * op, 6 + 0.3 * op, 80 + pr], 1)
    m[:, 1] = np.stack([0 * op, -6 - 0.7 * op, 80 + pr], 1)
    m[:, 2] = np.stack([25 + wd / 2, -0.2 * op, 72 + 0.5 * pr], 1)
    m[:, 3] = np.stack([-25 - wd / 2, -0.2 * op, 72 + 0.5 * pr], 1)
    m[:, 4] = np.stack([12 + wd / 4, 5 + 0.25 * op, 77 + 0.8 * pr], 1)
    m[:, 5] = np.stack([12 + wd / 4, -5 - 0.6 * op, 77 + 0.8 * pr], 1)
    m[:, 6] = np.stack([0 * op, -45 - 0.9 * op, 70 + 0 * op], 1)
    env = np.abs(audio.samples)
    hop = len(env) / n
    loud = np.array([env[int(i * hop) : int((i + 1) * hop) + 1].mean() for i in range(n)])
    loud = gaussian_filter1d(loud / (loud.max() + 1e-9), sigma=10.0)
    for j, (x, y, z) in enumerate([(30, 45, 75), (-30, 45, 75), (0, 65, 80)]):
        m[:, len(LIPS) + j] = np.stack([np.full(n, x), y + 2.0 * loud, np.full(n, z)], 1)
    for j, (x, y, z) in enumerate([(70, 20, 0), (-70, 20, 0), (0, 110, 10)]):
        m[:, len(LIPS) + len(UPPER) + j] = (x, y, z)
    m[:, : len(LIPS) + len(UPPER)] += rng.normal(scale=0.05, size=(n, len(LIPS) + len(UPPER), 3))
    t = np.arange(n) / RATE
    ang = 0.03 * np.sin(2 * np.pi * 0.4 * t + take)
    head = np.tile(np.eye(4), (n, 1, 1))
    head[:, 0, 0], head[:, 0, 2], head[:, 2, 0], head[:, 2, 2] = (
        np.cos(ang),
        np.sin(ang),
        -np.sin(ang),
        np.cos(ang),
    )
    head[:, :3, 3] = np.stack([2 * np.sin(t), 1000 + 0 * t, 5 * np.cos(0.5 * t)], 1)
    groups = {"head": HEAD, "upper": UPPER, "lips": LIPS}
    return Track(m, RATE, LIPS + UPPER + HEAD, groups, head=head, meta={"take": take})


def _phone_table(df: pd.DataFrame, utt: str) -> pd.DataFrame:
    out = df.copy()
    out.insert(0, "utterance", utt)
    out.insert(1, "index", np.arange(len(out)))
    return out[["utterance", "index", "phone", "start", "end", "word"]]


@pytest.fixture(scope="session")
def db(tmp_path_factory):
    """A results folder R with tracks/, audio/, phones/, prosody/, models/pca_ica.npz, graph/."""
    from animepipe.database.decompose import MotionModel
    from animepipe.database.graph import build_graph
    from animepipe.speech.align import save_phones
    from animepipe.speech.prosody import prosody_features, save_prosody

    r = tmp_path_factory.mktemp("R")
    rows, tracks, phones, pros, truth = [], {}, {}, {}, {}
    items = [
        (f"s{i:02d}_t{take}", f"s{i:02d}", s, take, "train") for i, s in enumerate(TRAIN) for take in (1, 2)
    ]
    items += [(f"h{i:02d}_t1", f"h{i:02d}", s, 1, "heldout") for i, s in enumerate(HELDOUT)]
    for k, (utt, sentence, text, take, split) in enumerate(items):
        audio, ph = speak(text, take)
        table = _phone_table(ph, utt)
        track = articulate(table, audio, take=take, seed=k)
        track.meta["utterance"] = utt
        track.save(r / "tracks" / f"{utt}.h5")
        write_wav(r / "audio" / f"{utt}.wav", audio)
        save_phones(r / "phones" / f"{utt}.parquet", table)
        feats = prosody_features(audio, frame_rate=RATE, n_frames=track.n_frames)
        save_prosody(r / "prosody" / f"{utt}.h5", feats, RATE)
        rows.append(
            {
                "utterance": utt,
                "sentence": sentence,
                "transcript": text,
                "emotion": "neutral",
                "take": take,
                "split": split,
            }
        )
        truth[utt] = (audio, table, track, feats)
        if split == "train":
            tracks[utt], phones[utt], pros[utt] = track, table, feats
    sheet = pd.DataFrame(rows)
    sheet.to_csv(r / "sessions.tsv", sep="\t", index=False)
    model = MotionModel(seed=0).fit(list(tracks.values()))
    model.save(r / "models" / "pca_ica.npz")
    graph = build_graph(
        tracks=tracks, phones=phones, prosody=pros, sheet=sheet, model=model, min_candidates=1
    )
    graph.save(r / "graph")
    (r / "config.yaml").write_text(json.dumps(CONFIG))
    return {"path": r, "truth": truth, "sheet": sheet}


def _lip_rmse(a: Track, b: Track) -> float:
    n = min(a.n_frames, b.n_frames)
    d = a.markers[:n, a.index("lips")] - b.markers[:n, b.index("lips")]
    return float(np.sqrt(np.mean(np.sum(d**2, axis=-1))))


def _neutral_synthesizer(db, utt: str):
    """``syn(cfg)``: synthesize training take ``utt`` (neutral) with ``cfg`` as the synthesis section."""
    from animepipe.synthesis.synthesize import Database, synthesize

    d = Database.load(db["path"], config=CONFIG)
    audio, table, truth, _ = db["truth"][utt]

    def syn(cfg):
        return synthesize(audio, db=d, phones=table, emotion="neutral", config={"synthesis": cfg})

    return syn, d, truth


def test_database_load_learns_smoothing_when_missing(db):
    from animepipe.synthesis.postprocess import LowPassSmoother
    from animepipe.synthesis.synthesize import Database, fit_smoother

    d = Database.load(db["path"], config=CONFIG)
    assert len(d.graph) > 100 and d.emotion_maps is None
    assert d.info["classifier"] == "real_speech"  # no svm.h5: the shipped real-speech model
    assert set(d.smoother.cutoffs_) == {"lips", "upper", "head"}
    lips_cut = d.smoother.cutoffs_["lips"]
    assert lips_cut.shape == (d.model.n_components_["lips"],)
    assert np.all((lips_cut >= 1.0) & (lips_cut < 30.0))  # speech motion lives below ~15 Hz
    assert d.template.groups == {"head": HEAD, "upper": UPPER, "lips": LIPS}
    # the saved smoother (the smoother-fit command) is what Database.load uses when present
    sm = fit_smoother(d.graph)
    np.testing.assert_array_equal(sm.cutoffs_["lips"], lips_cut)
    assert isinstance(sm, LowPassSmoother)


def test_synthesize_training_utterance_reproduces_the_recording(db):
    from animepipe.synthesis.synthesize import Database, synthesize

    d = Database.load(db["path"], config=CONFIG)
    audio, table, track, _ = db["truth"]["s03_t1"]
    syn = synthesize(audio, db=d, phones=table, emotion="neutral", name="s03_t1")
    # its own phonemes and audio: the search follows the recorded utterance with no jump
    assert syn.meta["cost"]["n_jumps"] == 0
    nodes = d.graph.nodes
    assert set(nodes["utterance"].iloc[syn.meta["path"]]) == {"s03_t1"}
    assert _lip_rmse(syn.track, track) < 0.6
    assert syn.track.n_frames == int(round(audio.duration * RATE))


def test_synthesize_new_sentence(db):
    from animepipe.synthesis.synthesize import Database, synthesize

    d = Database.load(db["path"], config=CONFIG)
    audio, table, truth, _ = db["truth"]["h00_t1"]
    syn = synthesize(audio, db=d, phones=table, emotion="neutral", name="h00_t1")
    t = syn.track
    assert t.n_frames == int(round(audio.duration * RATE)) and t.names == d.template.names
    assert t.head is not None and t.head.shape == (t.n_frames, 4, 4)
    assert (
        np.isfinite(t.markers[:, t.index("lips")]).all() and np.isfinite(t.markers[:, t.index("upper")]).all()
    )
    m = syn.meta
    assert len(m["path"]) == len(m["phones"]) and m["phones"][0]["start_frame"] == 0
    assert m["phones"][-1]["end_frame"] == t.n_frames
    assert (
        m["cost"]["n_jumps"] >= 1
        and m["joins"]["edge"] + m["joins"]["example"] + m["joins"]["extend"] == len(m["path"]) - 1
    )
    steps = {"phonemes", "prosody", "emotion", "search", "post-processing", "markers"}
    assert "timings_s" not in m and set(syn.timings) == steps  # run times stay out of meta.json
    json.dumps(m)  # meta is JSON-serialisable
    # better than the mean-pose baseline fitted on the same training set
    from animepipe.evaluation.baselines import MeanPoseBaseline

    train = [u for u in db["truth"] if u.startswith("s")]
    mp = MeanPoseBaseline().fit([db["truth"][u][2] for u in train], [db["truth"][u][1] for u in train])
    base = mp.predict(table, n_frames=truth.n_frames, rate=RATE)
    assert _lip_rmse(t, truth) < 0.8 * _lip_rmse(base, truth)
    # deterministic
    again = synthesize(audio, db=d, phones=table, emotion="neutral", name="h00_t1")
    np.testing.assert_array_equal(again.track.markers, t.markers)


def test_postprocessing_steps_each_help(db):
    """Blending and smoothing lower the frame-to-frame jerk at the joins of jump matches."""
    from animepipe.synthesis.synthesize import Database, synthesize

    d = Database.load(db["path"], config=CONFIG)
    audio, table, _, _ = db["truth"]["h01_t1"]

    def jerk(cfg):
        syn = synthesize(audio, db=d, phones=table, emotion="neutral", config={"synthesis": cfg})
        x = syn.curves["lips"]
        return float(np.abs(np.diff(x, n=2, axis=0)).max())

    raw = jerk({"blend": False, "smooth": False})
    blended = jerk({"blend": True, "smooth": False})
    full = jerk({})
    assert blended < raw and full < blended


def test_search_and_blend_extensions_reach_the_search_and_the_stitching(db):
    """The config's extension settings arrive: silence position, marker jump cost, blend window."""
    syn, d, truth = _neutral_synthesizer(db, "h01_t1")

    plain = syn({"smooth": False})
    ext = syn({"smooth": False, "search": {"silence_weight": 1e4, "jump_metric": "marker"}})
    assert ext.meta["search"]["silence_weight"] == 1e4 and ext.meta["search"]["jump_metric"] == "marker"
    assert plain.meta["cost"]["extra_cost"] == 0
    g = d.graph
    phones, path = [p["phone"] for p in ext.meta["phones"]], ext.meta["path"]
    assert phones[-1] == "sil"  # a final silence
    for i, p in enumerate(phones):
        if p == "sil":
            initial, final = g.prev_[path[i]] < 0, g.next_[path[i]] < 0
            assert (initial, final) == ((True, False) if i == 0 else (False, True) if i == len(path) - 1
                                        else (False, False))
    # a short blend window leaves every frame farther than it from a joint as the segments were
    raw = syn({"smooth": False, "blend": False})
    win = syn({"smooth": False, "blend_window_s": 2 / RATE})
    bounds = np.array([p["start_frame"] for p in raw.meta["phones"]][1:])
    far = np.ones(raw.track.n_frames, dtype=bool)
    for b in bounds:
        far[max(b - 2, 0) : b + 2] = False
    np.testing.assert_array_equal(win.curves["lips"][far], raw.curves["lips"][far])
    assert not np.array_equal(win.curves["lips"], raw.curves["lips"])
    assert _lip_rmse(win.track, truth) < 2 * _lip_rmse(plain.track, truth)


def test_cli_synthesize_writes_track_c3d_meta(db, tmp_path):
    from animepipe.io.c3d import read_c3d

    audio_path = db["path"] / "audio" / "h01_t1.wav"
    phones = db["path"] / "phones" / "h01_t1.parquet"
    out = tmp_path / "clip"
    r = _synthesize_cli(audio_path, phones, "neutral", db["path"], out)
    assert r.returncode == 0, r.stderr
    assert "it/s" not in r.stderr and "step/s" not in r.stderr  # no progress bar off a terminal
    t = Track.load(out / "motion.h5")
    meta = json.loads((out / "meta.json").read_text())
    assert meta["utterance"] == "h01_t1" and meta["emotion"] == "neutral" and len(meta["path"]) > 5
    cap = read_c3d(out / "motion.c3d")
    assert cap.track.n_frames == t.n_frames
    np.testing.assert_allclose(cap.track.markers, t.world(), atol=1e-3)  # world coordinates, float32
    assert cap.analog is not None and abs(cap.analog.duration - t.duration) < 0.01
    assert not list(out.glob(".*tmp*"))  # no temporary files left behind
    # bad input: one line on stderr, exit 2, nothing written
    bad = tmp_path / "bad"
    r = _synthesize_cli(audio_path, phones, "bored", db["path"], bad)
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].startswith("error:")
    assert not bad.exists() or not any(bad.iterdir())


def _synthesize_cli(audio_path, phones, emotion, db_path, out):
    """``animepipe synthesize`` in a subprocess (not a terminal: no progress bar)."""
    cmd = [sys.executable, "-m", "animepipe", "synthesize", str(audio_path), "--phones", str(phones),
           "--emotion", emotion, "--db", str(db_path), "--config", str(db_path / "config.yaml"),
           "-o", str(out)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def test_cli_synthesize_with_transcript_uses_the_aligner(db, tmp_path):
    from animepipe.cli import main

    audio_path = db["path"] / "audio" / "h00_t1.wav"
    out = tmp_path / "clip"
    assert (
        main(
            [
                "synthesize",
                str(audio_path),
                "--transcript",
                HELDOUT[0],
                "--db",
                str(db["path"]),
                "-o",
                str(out),
            ]
        )
        == 0
    )
    meta = json.loads((out / "meta.json").read_text())
    words = {p["word"].lower() for p in meta["phones"]}
    assert {"farmer", "blue", "bowl"} <= words
    # no --emotion: the shipped real-speech classifier chose it, with calibrated probabilities
    assert meta["emotion_source"] == "classifier"
    probs = meta["emotion_probabilities"]
    assert set(probs) == {"neutral", "happy", "sad", "angry"} and sum(probs.values()) == pytest.approx(1.0)
    assert meta["emotion"] == max(probs, key=probs.get) or max(probs.values()) < 0.4


def test_cli_heldout_regression_with_baselines(db, tmp_path):
    """smoother-fit, baselines-fit, synthesize per held-out utterance, then evaluate (in-process CLI)."""
    from animepipe.cli import main

    r_dir = db["path"]
    cfg = str(r_dir / "config.yaml")
    assert main(["smoother-fit", "--db", str(r_dir), "-o", str(r_dir / "models" / "smoother.json")]) == 0
    assert (
        main(
            [
                "baselines-fit",
                "--db",
                str(r_dir),
                "--sheet",
                str(r_dir / "sessions.tsv"),
                "-o",
                str(r_dir / "models" / "baselines.npz"),
            ]
        )
        == 0
    )
    for i in range(len(HELDOUT)):
        utt = f"h{i:02d}_t1"
        assert (
            main(
                [
                    "synthesize",
                    str(r_dir / "audio" / f"{utt}.wav"),
                    "--phones",
                    str(r_dir / "phones" / f"{utt}.parquet"),
                    "--emotion",
                    "neutral",
                    "--db",
                    str(r_dir),
                    "--config",
                    cfg,
                    "-o",
                    str(r_dir / "clips" / f"heldout-{utt}"),
                ]
            )
            == 0
        )
    out = tmp_path / "heldout.tsv"
    assert (
        main(
            [
                "evaluate",
                "--config",
                cfg,
                "--db",
                str(r_dir),
                "--sheet",
                str(r_dir / "sessions.tsv"),
                "-o",
                str(out),
                "--plot",
                str(tmp_path / "heldout.png"),
                "--metrics",
                str(tmp_path / "metrics.tsv"),
            ]
        )
        == 0
    )
    table = pd.read_csv(out, sep="\t")
    assert set(table["method"]) == {"anime", "mean_pose", "ridge"}
    assert set(table["utterance"]) == {"h00_t1", "h01_t1", "overall"}
    ov = table[table["utterance"] == "overall"].set_index("method")
    assert ov.loc["anime", "lip_rmse_mm"] < ov.loc["mean_pose", "lip_rmse_mm"]
    assert ov.loc["anime", "lip_rmse_mm"] < ov.loc["ridge", "lip_rmse_mm"]
    assert ov.loc["anime", "mouth_open_corr"] > 0.5
    assert (tmp_path / "heldout.png").stat().st_size > 10_000
    metrics = pd.read_csv(tmp_path / "metrics.tsv", sep="\t").set_index("metric")["value"]
    assert metrics["lip_rmse_mm"] == pytest.approx(ov.loc["anime", "lip_rmse_mm"], rel=1e-3)
    assert "baseline_ridge_lip_rmse_mm" in metrics


def test_emotion_maps_change_the_synthesized_emotion(db, tmp_path):
    """With emotion maps in the database, another emotion, an intensity or spans go through them."""
    import shutil

    from animepipe.emotion.maps import EmotionMapper
    from animepipe.synthesis.synthesize import Database, synthesize

    r = tmp_path / "R"
    shutil.copytree(db["path"] / "graph", r / "graph")
    shutil.copytree(db["path"] / "models", r / "models")
    # "happy" = the neutral recording with a wider mouth (corners 3 mm out) and raised brows
    offset = np.zeros((1, len(LIPS) + len(UPPER) + len(HEAD), 3))
    offset[0, LIPS.index("LIP_L"), 0], offset[0, LIPS.index("LIP_R"), 0] = 3.0, -3.0
    offset[0, len(LIPS) : len(LIPS) + len(UPPER), 1] = 2.0
    sets = {}
    for utt, (_, _, track, _) in db["truth"].items():
        if utt.startswith("s"):
            sent = utt.split("_")[0]
            happy = track.with_markers(track.markers + offset)
            sets.setdefault(sent, {"neutral": [], "happy": []})
            sets[sent]["neutral"].append(track)
            sets[sent]["happy"].append(happy)
    EmotionMapper(emotions=("neutral", "happy"), n_centres=40, seed=0).fit(sets).save(
        r / "models" / "emotion_maps.h5"
    )
    d = Database.load(r, config=CONFIG)
    assert d.emotion_maps is not None
    audio, table, _, _ = db["truth"]["h00_t1"]
    li, ri = d.template.index(["LIP_L", "LIP_R"])

    def width(t):
        return t.markers[:, li, 0] - t.markers[:, ri, 0]

    base = synthesize(audio, db=d, phones=table, emotion="neutral")
    assert base.meta["emotion_map"] is None
    happy = synthesize(audio, db=d, phones=table, emotion="happy")
    assert happy.meta["emotion_map"]["source"] == "neutral" and happy.meta["emotion"] == "happy"
    gain = np.median(width(happy.track) - width(base.track))
    assert 4.0 < gain < 8.0  # about 6 mm wider
    half = synthesize(audio, db=d, phones=table, emotion="happy", intensity=0.5)
    assert np.median(width(half.track) - width(base.track)) == pytest.approx(gain / 2, rel=0.3)
    mid = audio.duration / 2
    spans = synthesize(audio, db=d, phones=table, emotion="happy", spans=[(0.0, mid, "happy", 1.0)])
    n = base.track.n_frames
    dw = width(spans.track) - width(base.track)
    assert np.median(dw[: n // 3]) > 0.7 * gain and abs(np.median(dw[-n // 4 :])) < 0.3 * gain


def test_classifier_picks_the_emotion_when_none_is_given(db, tmp_path):
    import shutil

    from animepipe.emotion.classify import EmotionClassifier
    from animepipe.speech.espeak import synthesize as speak_espeak
    from animepipe.synthesis.synthesize import Database, synthesize

    r = tmp_path / "R"
    shutil.copytree(db["path"] / "graph", r / "graph")
    shutil.copytree(db["path"] / "models", r / "models")
    audios, labels = [], []
    for k, text in enumerate(TRAIN[:6]):
        for label, pitch, rate in (("neutral", 30, 150), ("happy", 85, 200)):
            a, _ = speak_espeak(text, pitch=pitch, pitch_range=30 + k, rate_wpm=rate, sample_rate=16000)
            audios.append(a)
            labels.append(label)
    EmotionClassifier(n_cepstrum=50, calibration_folds=2).fit(audios, labels).save(r / "models" / "svm.h5")
    d = Database.load(r, config={**CONFIG, "synthesis": {**CONFIG.get("synthesis", {}),
                                                         "emotion_classifier": "database"}})
    assert isinstance(d.classifier, EmotionClassifier)
    audio, table, _, _ = db["truth"]["h00_t1"]  # spoken at the neutral settings' middle
    syn = synthesize(audio, db=d, phones=table)
    m = syn.meta
    assert m["emotion_source"] == "classifier" and m["emotion"] in ("neutral", "happy")
    probs = m["emotion_probabilities"]
    assert set(probs) == {"neutral", "happy"} and sum(probs.values()) == pytest.approx(1.0)
    assert m["emotion"] == max(probs, key=probs.get)
    high, _ = speak_espeak(HELDOUT[0], pitch=85, pitch_range=35, rate_wpm=200, sample_rate=16000)
    assert (
        synthesize(high, db=d, phones=table.assign(start=table["start"] * 0.8, end=table["end"] * 0.8)).meta[
            "emotion"
        ]
        == "happy"
    )


def test_batch_sheet_row_supplies_the_options(db, tmp_path):
    import shutil

    from animepipe.cli import main
    from animepipe.errors import InputError
    from animepipe.synthesis.batch import batch_table
    from animepipe.synthesis.synthesize import database_files

    shutil.copy(db["path"] / "audio" / "h01_t1.wav", tmp_path / "c1.wav")
    sheet = tmp_path / "clips.tsv"
    pd.DataFrame(
        {
            "clip": ["c1"],
            "audio": ["c1.wav"],
            "transcript": [HELDOUT[1]],
            "emotion": ["neutral"],
            "intensity": ["1.0"],
        }
    ).to_csv(sheet, sep="\t", index=False)
    bt = batch_table(sheet=sheet, default_sheet="unused/clips.tsv")
    assert list(bt["clip"]) == ["c1"] and bt["audio"].iloc[0] == str(tmp_path / "c1.wav")
    demo = batch_table(sheet=None, default_sheet="R/capture/demo/clips.tsv", demo_clips=["a", "b"])
    assert list(demo["audio"]) == ["R/capture/demo/a.wav", "R/capture/demo/b.wav"]
    files = database_files("R", emotion_maps=True)
    assert files["smoother"] == "R/models/smoother.json" and "svm" not in files
    out = tmp_path / "out"
    assert (
        main(
            [
                "synthesize",
                str(tmp_path / "c1.wav"),
                "--sheet",
                str(sheet),
                "--clip",
                "c1",
                "--db",
                str(db["path"]),
                "-o",
                str(out),
            ]
        )
        == 0
    )
    meta = json.loads((out / "meta.json").read_text())
    assert meta["utterance"] == "c1" and meta["emotion"] == "neutral" and meta["emotion_source"] == "given"
    assert {"sheep", "windy", "hill"} <= {p["word"].lower() for p in meta["phones"]}
    assert (
        main(
            [
                "synthesize",
                str(tmp_path / "c1.wav"),
                "--sheet",
                str(sheet),
                "--clip",
                "nope",
                "--db",
                str(db["path"]),
                "-o",
                str(tmp_path / "bad"),
            ]
        )
        == 2
    )
    pd.DataFrame({"clip": ["c1", "c1"], "audio": ["a.wav", "b.wav"]}).to_csv(sheet, sep="\t", index=False)
    with pytest.raises(InputError):
        batch_table(sheet=sheet, default_sheet="x")


def test_spans_from_json_text_objects_or_a_file(tmp_path):
    from animepipe.commands.synthesize import _spans
    from animepipe.errors import InputError
    from animepipe.synthesis.synthesize import _check_spans

    assert _spans(None) is None
    assert _spans('[[0, 1.5, "happy", 0.5]]') == [[0, 1.5, "happy", 0.5]]
    p = tmp_path / "spans.json"
    p.write_text(json.dumps([{"start": 0, "end": 1, "emotion": "sad"}]))
    assert _spans(str(p)) == [[0, 1, "sad", 1.0]]
    with pytest.raises(InputError):
        _spans(str(tmp_path / "missing.json"))
    with pytest.raises(InputError):
        _spans("[not json")
    assert _check_spans([[0, 1, "sad", 1.0]]) == [(0.0, 1.0, "sad", 1.0)]
    for bad in ([[0, 1, "bored", 1.0]], [[1, 0, "sad", 1.0]], [[0, 1, "sad", 2.0]], [[0, 1]]):
        with pytest.raises(InputError):
            _check_spans(bad)


def test_average_of_n_best_sequences(db):
    """average_n > 1: the curves are the mean of the n-best node sequences, each stitched alone."""
    from animepipe.synthesis.postprocess import stitch

    syn, d, truth = _neutral_synthesizer(db, "h00_t1")

    one = syn({"smooth": False})
    same = syn({"smooth": False, "average_n": 1})
    np.testing.assert_array_equal(one.curves["lips"], same.curves["lips"])
    assert one.meta["average"] is None and one.search.alternatives is None
    avg = syn({"smooth": False, "average_n": 3})
    assert avg.meta["average"] == {"n": 3, "temperature": None}
    alts = avg.search.alternatives
    np.testing.assert_array_equal(alts[:, 0], one.meta["path"])
    targets = [np.zeros((p["end_frame"] - p["start_frame"], 9)) for p in avg.meta["phones"]]
    # linear warping ignores the target prosody's values, so zero targets of the right length suffice
    parts = [
        stitch(d.graph, [int(x) for x in alts[:, j]], targets, groups=d.graph.groups, warp="linear",
               blend_frames=None).curves["lips"]
        for j in range(3)
    ]
    cfg_lin = {"smooth": False, "average_n": 3, "warp": "linear"}
    np.testing.assert_allclose(syn(cfg_lin).curves["lips"], np.mean(parts, axis=0), atol=1e-12)
    # only the lips are averaged: the upper face and head keep the path's own dynamics
    for g in ("upper", "head"):
        np.testing.assert_array_equal(avg.curves[g], one.curves[g])
    both = syn({"smooth": False, "average_n": 3, "average_groups": ["lips", "upper"]})
    assert not np.allclose(both.curves["upper"], one.curves["upper"])
    weighted = syn({"smooth": False, "average_n": 3, "average_temperature": 1.0})
    assert not np.allclose(weighted.curves["lips"], avg.curves["lips"])
    from animepipe.errors import InputError

    with pytest.raises(InputError, match="average_n"):
        syn({"average_n": 0})


def test_cross_emotion_view_and_its_fallback(db, caplog):
    """cross_emotion on a one-emotion database changes nothing; a missing emotion falls back."""
    import logging

    from animepipe.synthesis.synthesize import Database, synthesize

    d = Database.load(db["path"], config=CONFIG)
    audio, table, _, _ = db["truth"]["h01_t1"]

    def syn(cfg, emotion="neutral"):
        return synthesize(audio, db=d, phones=table, emotion=emotion, config={"synthesis": cfg})

    plain = syn({})
    cross = syn({"cross_emotion": True})
    assert cross.meta["cross_emotion"] and not plain.meta["cross_emotion"]
    # upper face and head come from the paper's search among the wanted emotion's nodes
    assert cross.meta["expression_path"] == plain.meta["path"] and plain.meta["expression_path"] is None
    np.testing.assert_allclose(cross.curves["lips"], plain.curves["lips"], atol=1e-12)
    assert "neutral" in d._views  # built once and kept for the next clip
    with caplog.at_level(logging.WARNING, logger="animepipe.synthesis.synthesize"):
        missing = syn({"cross_emotion": True}, emotion="happy")
    assert not missing.meta["cross_emotion"] and "cross_emotion off" in caplog.text


def test_lip_refinement_is_learned_leave_one_sentence_out_and_applied(db):
    import dataclasses

    from animepipe.synthesis.refine import LipRefiner, frame_labels
    from animepipe.synthesis.refine_fit import loso_samples
    from animepipe.synthesis.synthesize import Database, segment, synthesize

    d = Database.load(db["path"], config=CONFIG)
    sheet = db["sheet"]
    train = sheet[sheet["split"] == "train"]
    items = [{"utterance": u, "sentence": s, "emotion": "neutral", "audio": db["truth"][u][0],
              "phones": db["truth"][u][1], "track": db["truth"][u][2]}
             for u, s in zip(train["utterance"], train["sentence"])]
    samples = loso_samples(d, items, config=CONFIG)
    assert [s.group for s in samples] == sorted(train["sentence"])  # one sample per take, by sentence
    # a take synthesized without its sentence jumps: it is not a copy of its own recording
    own = items[0]
    recorded = d.model.transform(own["track"])["lips"][: len(samples[0].synthesized)]
    assert np.abs(samples[0].synthesized - recorded).max() > 0.1

    ref = LipRefiner(rate=RATE, audio_context_s=[None], alphas=[1.0, 100.0]).fit(samples)
    assert set(ref.cv_rmse_) == {"unrefined", "1", "100"}
    ref.identity_ = False  # whatever the small corpus says, check that synthesis applies it
    audio, table, _, _ = db["truth"]["h00_t1"]
    plain = synthesize(audio, db=d, phones=table, emotion="neutral", name="h00_t1")
    fine = synthesize(audio, db=dataclasses.replace(d, refiner=ref), phones=table, emotion="neutral",
                      name="h00_t1")
    assert plain.meta["refine"] is None and fine.meta["refine"]["alpha"] == ref.alpha_
    n = plain.curves["lips"].shape[0]
    seg = segment(table, n_frames=n, rate=RATE)
    want = d.smoother.transform({"lips": ref.predict(plain.curves["lips"], *frame_labels(seg, n), "neutral")})
    np.testing.assert_allclose(fine.curves["lips"], want["lips"], atol=1e-9)
    np.testing.assert_allclose(fine.curves["upper"], plain.curves["upper"])  # lips only
    off = synthesize(audio, db=dataclasses.replace(d, refiner=ref), phones=table, emotion="neutral",
                     config={**CONFIG, "synthesis": {"refine": {"enabled": False}}}, name="h00_t1")
    np.testing.assert_array_equal(off.curves["lips"], plain.curves["lips"])


# --------------------------------------------------------------------------- the database's manifest
#: settings the database is built under that differ from the code's defaults (as the workflow's do)
BUILT_UNDER = {"synthesis": {"warp": "linear", "blend_window_s": 0.075, "average_n": 3,
                             "search": {"silence_weight": 50.0}}}


@pytest.fixture
def described(db, tmp_path):
    """A copy of the small database built under BUILT_UNDER, with its smoother and manifest."""
    import shutil

    from animepipe.config import load_config
    from animepipe.database.graph import AnimeGraph
    from animepipe.database.manifest import write_manifest
    from animepipe.synthesis.synthesize import fit_smoother

    r = tmp_path / "R"
    shutil.copytree(db["path"], r, ignore=shutil.ignore_patterns("clips", "regression"))
    (r / "config.yaml").write_text(json.dumps({**CONFIG, **BUILT_UNDER}))
    cfg = load_config(r / "config.yaml")
    fit_smoother(AnimeGraph.load(r / "graph"), config=cfg).save(r / "models" / "smoother.json")
    for extra in ("emotion_maps.h5", "svm.h5", "refiner.npz", "baselines.npz"):
        (r / "models" / extra).unlink(missing_ok=True)
    write_manifest(r, config=cfg)
    return r


def _readme_synthesize(r, out, *extra):
    """The README's one-clip command (with the held-out take's transcript) in this process."""
    from animepipe.cli import main

    return main(["synthesize", str(r / "audio" / "h00_t1.wav"), "--transcript", HELDOUT[0], "--db", str(r),
                 "-o", str(out), *extra])


def test_readme_command_takes_the_databases_settings_with_or_without_config(described, tmp_path):
    r = described
    assert _readme_synthesize(r, tmp_path / "a") == 0
    assert _readme_synthesize(r, tmp_path / "b", "--config", str(r / "config.yaml")) == 0
    a, b = Track.load(tmp_path / "a" / "motion.h5"), Track.load(tmp_path / "b" / "motion.h5")
    np.testing.assert_array_equal(a.markers, b.markers)
    np.testing.assert_array_equal(a.head, b.head)
    meta = json.loads((tmp_path / "a" / "meta.json").read_text())
    used = meta["settings"]["synthesis"]
    assert used["warp"] == "linear" and used["average_n"] == 3 and used["search"]["silence_weight"] == 50.0
    assert meta["average"]["n"] == 3 and meta["database"]["settings_from"] == "manifest"
    assert meta["database"]["overrides"] == []
    # a named override is applied (and recorded), not ignored
    assert _readme_synthesize(r, tmp_path / "c", "--set", "synthesis.average_n=1") == 0
    c = json.loads((tmp_path / "c" / "meta.json").read_text())
    assert c["settings"]["synthesis"]["average_n"] == 1
    assert c["database"]["overrides"] == ["synthesis.average_n"]
    assert not np.array_equal(Track.load(tmp_path / "c" / "motion.h5").markers, a.markers)


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert err and err[-1].startswith("error: ")
    return err[-1]


def test_a_changed_or_missing_model_file_is_a_one_line_error(described, tmp_path, capsys):
    r = described
    model = r / "models" / "pca_ica.npz"
    model.write_bytes(model.read_bytes() + b"\0")
    assert _readme_synthesize(r, tmp_path / "a") == 2
    line = _one_line_error(capsys)
    assert str(model) in line and "changed or damaged" in line
    assert not (tmp_path / "a" / "motion.h5").exists()
    (r / "graph" / "curves.h5").unlink()
    model.write_bytes(model.read_bytes()[:-1])  # restored: now the missing curves are named
    assert _readme_synthesize(r, tmp_path / "b") == 2
    assert "curves.h5: missing" in _one_line_error(capsys)


def test_a_manifest_of_another_format_is_a_one_line_error(described, tmp_path, capsys):
    r = described
    man = json.loads((r / "manifest.json").read_text())
    (r / "manifest.json").write_text(json.dumps({**man, "format": 99}))
    assert _readme_synthesize(r, tmp_path / "a") == 2
    line = _one_line_error(capsys)
    assert "manifest.json" in line and "format 99" in line and "rebuild" in line


def test_an_override_of_a_trained_under_setting_is_refused(described, tmp_path, capsys):
    r = described
    assert _readme_synthesize(r, tmp_path / "a", "--set", "synthesis.smoothing.energy=0.9") == 2
    line = _one_line_error(capsys)
    assert "smoother.json" in line and "synthesis.smoothing.energy" in line
    over = tmp_path / "over.yaml"
    over.write_text("prosody:\n  win_s: 0.03\n")
    assert _readme_synthesize(r, tmp_path / "b", "--config", str(over)) == 2
    assert "curves.h5" in _one_line_error(capsys)
    # without the smoother, its settings are free
    assert _readme_synthesize(r, tmp_path / "c", "--set", "synthesis.smooth=false",
                              "--set", "synthesis.smoothing.energy=0.9") == 0


def test_render_export_and_classify_take_the_databases_settings(described, tmp_path, capsys):
    from animepipe.cli import main
    from animepipe.database.manifest import request_config

    cfg = request_config(described)  # what render and export read with --db
    assert cfg["synthesis"]["warp"] == "linear" and cfg["render"]["fps"] == 30
    over = tmp_path / "over.yaml"
    over.write_text("render:\n  fps: 25\n")
    cfg = request_config(described, over)
    assert cfg["render"]["fps"] == 25 and cfg["synthesis"]["average_n"] == 3
    # this database has no classifier: classify --db says so in one line
    assert main(["classify", "--db", str(described), str(described / "audio" / "h00_t1.wav")]) == 2
    assert "no emotion classifier" in _one_line_error(capsys)


def test_an_unconfident_classifier_answers_neutral():
    from types import SimpleNamespace

    from animepipe.audio import Audio
    from animepipe.synthesis.params import SynthesisParams
    from animepipe.synthesis.synthesize import _choose_emotion

    class Unsure:
        classes_ = ["neutral", "happy", "sad", "angry"]
        neutral_threshold = 0.4

        def predict_proba(self, audios, speakers=None):
            return np.array([[0.2, 0.35, 0.25, 0.2]])

    graph = SimpleNamespace(emotion_=np.array(["neutral", "happy"], dtype=object))
    d = SimpleNamespace(classifier=Unsure(), emotion_maps=None, graph=graph)
    audio = Audio(samples=np.zeros(1600, dtype=np.float32), rate=16000)
    emo = _choose_emotion(d, audio, emotion=None, intensity=1.0, spans=None, params=SynthesisParams())
    assert emo.emotion == "neutral" and emo.source == "classifier"
    assert emo.probabilities["happy"] == pytest.approx(0.35)
