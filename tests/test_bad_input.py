"""Bad input, as a new user gives it (issue 19): every case ends in exit 0 with correct output
(plus a warning where the input is doubtful), or a non-zero exit with one line
``error: <file>: <problem>`` on stderr: no traceback, no NaN in an output, nothing partial
left behind and no earlier good output lost.

The cases run in this process (``animepipe.cli.main``) on a small database built from the
synthetic corpus (no speech engine); only the file-size limit needs a subprocess. The
workflow's cases (bad batch rows, an unknown config key, a failed rerun keeping its clip,
byte-identical reruns) are in tests/test_workflow.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pytest
from synthetic import HEADM, LIPS, UPPER, synth_corpus

from animepipe.audio import Audio, write_wav
from animepipe.cli import main
from animepipe.errors import InputError

CONFIG = {"markers": {"groups": {"head": ["HEAD_*"], "upper": ["BROW_*"], "lips": ["LIP_*"]}}}
SR = 16000


# ------------------------------------------------------------------------------------ fixtures
def _speechlike(duration: float, *, seed: int = 0) -> np.ndarray:
    """A voiced, syllable-modulated signal (harmonics of a gliding pitch, plus breath noise)."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(duration * SR)) / SR
    f0 = 120 + 20 * np.sin(2 * np.pi * 0.7 * t)
    phase = 2 * np.pi * np.cumsum(f0) / SR
    x = sum(np.sin(k * phase) / k for k in range(1, 12))
    env = 0.5 * (1 - np.cos(2 * np.pi * 4.0 * t)) * np.clip(np.sin(np.pi * t / duration) * 3, 0, 1)
    return (0.3 * env * x / 3 + 0.01 * rng.normal(size=t.size)).astype(np.float32)


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    """A small database folder (motion model, graph, smoother; no manifest) and a clip to synthesize."""
    from animepipe.database.decompose import MotionModel
    from animepipe.database.graph import build_graph
    from animepipe.speech.align import save_phones
    from animepipe.synthesis.synthesize import fit_smoother

    r = tmp_path_factory.mktemp("db")
    tracks, phones, prosody, sheet = synth_corpus(12, seed=0)
    model = MotionModel(seed=0).fit(list(tracks.values()))
    model.save(r / "models" / "pca_ica.npz")
    graph = build_graph(tracks=tracks, phones=phones, prosody=prosody, sheet=sheet, model=model,
                        prosody_rate=100.0, min_candidates=1)
    graph.save(r / "graph")
    (r / "config.yaml").write_text(json.dumps(CONFIG))
    fit_smoother(graph).save(r / "models" / "smoother.json")
    clip = tmp_path_factory.mktemp("clip")
    write_wav(clip / "speech.wav", Audio(_speechlike(1.2), SR))
    table = phones["u000"].copy()
    table[["start", "end"]] *= 1.2 / float(table["end"].iloc[-1])  # tile the clip
    table["utterance"] = "speech"
    save_phones(clip / "speech.parquet", table)
    return {"path": r, "clip": clip, "phones": table}


@pytest.fixture
def dbcopy(db, tmp_path):
    """A copy of the database that a case may damage."""
    import shutil

    r = tmp_path / "R"
    shutil.copytree(db["path"], r)
    return r


def _synth(db_path: Path, clip: Path, out: Path, *extra: str, audio: Path | None = None,
           phones: bool = True) -> int:
    argv = ["synthesize", str(audio or clip / "speech.wav"), "--emotion", "neutral", "--db", str(db_path),
            "-o", str(out), *extra]
    if phones:
        argv += ["--phones", str(clip / "speech.parquet")]
    return main(argv)


def _one_error(capsys, rc: int, *, names: str | os.PathLike | None = None, says: str | None = None) -> str:
    """The case failed cleanly: non-zero exit, exactly one ``error: <file>: <problem>`` line."""
    err = capsys.readouterr().err
    assert rc != 0, err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, err
    line = lines[0]
    assert line.count(": ") >= 2, line  # error: <file>: <problem>
    if names is not None:
        assert str(names) in line, line
    if says is not None:
        assert says in line, line
    return line


def _no_leftovers(folder: Path) -> None:
    if folder.exists():
        left = [p.name for p in folder.rglob("*") if ".tmp" in p.name]
        assert not left, left


def _finite_clip(out: Path) -> None:
    from animepipe.track import Track

    t = Track.load(out / "motion.h5")
    assert np.isfinite(t.markers).all() and np.isfinite(t.head).all()
    assert "NaN" not in (out / "meta.json").read_text() and "Infinity" not in (out / "meta.json").read_text()


def test_the_database_synthesizes_its_clip(db, tmp_path):
    out = tmp_path / "out"
    assert _synth(db["path"], db["clip"], out) == 0
    _finite_clip(out)
    assert "timings_s" not in json.loads((out / "meta.json").read_text())


def test_two_runs_give_byte_identical_clips(db, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert _synth(db["path"], db["clip"], a) == 0 and _synth(db["path"], db["clip"], b) == 0
    for name in ("motion.h5", "motion.c3d", "meta.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


# ----------------------------------------------------------------------------- text files
BINARY = b"\xff\xfe\x00\x81 not text \xc3\x28\n\x9f"


@pytest.mark.parametrize("content,says", [
    (BINARY, "not UTF-8"),
    (b"clean: [unclosed\n", "cannot read config"),
    (b"- a\n- list\n", "(top level)"),
    (b"clean:\n  frobnicate: 1\n", "'frobnicate' was unexpected"),
    (b"clean:\n  lowpass_hz: fast\n", "clean/lowpass_hz"),
])
def test_bad_config_is_one_line(tmp_path, capsys, content, says):
    cfg = tmp_path / "config.yaml"
    cfg.write_bytes(content)
    line = _one_error(capsys, main(["validate", str(cfg)]), names=cfg, says=says)
    if "frobnicate" in says:
        assert "clean" in line  # the key and its section, in one line


def test_missing_config_is_one_line(tmp_path, capsys):
    _one_error(capsys, main(["validate", str(tmp_path / "nope.yaml")]), names=tmp_path / "nope.yaml")


def test_binary_config_of_synthesize_is_one_line(db, tmp_path, capsys):
    cfg = tmp_path / "over.yaml"
    cfg.write_bytes(BINARY)
    rc = _synth(db["path"], db["clip"], tmp_path / "out", "--config", str(cfg))
    _one_error(capsys, rc, names=cfg, says="not UTF-8")
    assert not (tmp_path / "out").exists()


SHEET_HEAD = "utterance\tsentence\ttranscript\temotion\ttake\tsplit"


@pytest.mark.parametrize("content,says", [
    (BINARY, "not UTF-8"),
    (b"", "cannot read session sheet"),
    (b"utterance\temotion\nu1\tsad\n", "missing columns"),
    (f"{SHEET_HEAD}\nu1\ts1\thi\tbored\t1\ttrain\n".encode(), "unknown emotion 'bored'"),
    (f"{SHEET_HEAD}\nu1\ts1\thi\tsad\tone\ttrain\n".encode(), "take 'one' is not an integer"),
    (f"{SHEET_HEAD}\nu1\ts1\thi\tsad\t1\ttrain\nu1\ts1\thi\tsad\t2\ttrain\n".encode(), "appears twice"),
])
def test_bad_session_sheet_is_one_line(tmp_path, capsys, content, says):
    cfg = tmp_path / "config.yaml"
    cfg.write_text("{}\n")
    sheet = tmp_path / "sessions.tsv"
    sheet.write_bytes(content)
    _one_error(capsys, main(["validate", str(cfg), "--sheet", str(sheet)]), names=sheet, says=says)


def test_an_empty_optional_c3d_cell_is_the_default_file_not_nan(tmp_path):
    from animepipe.capture.sheet import read_sheet

    sheet = tmp_path / "sessions.tsv"
    sheet.write_text(f"{SHEET_HEAD}\tc3d\nu1\ts1\thi\tsad\t1\ttrain\tother.c3d\nu2\ts1\thi\tsad\t2\ttrain\t\n")
    df = read_sheet(sheet)
    assert list(df["c3d"]) == ["other.c3d", "u2.c3d"] and list(df["wav"]) == ["u1.wav", "u2.wav"]
    sheet.write_text(f"{SHEET_HEAD}\tc3d\nu1\ts1\thi\tsad\t1\ttrain\t\n")  # a column with no value at all
    assert list(read_sheet(sheet)["c3d"]) == ["u1.c3d"]


@pytest.mark.parametrize("row,says", [
    ("u2\ts1\thi\tbored\t1\ttrain", "row 2 (u2): unknown emotion 'bored'"),
    ("u2\ts1\thi\tsad\tone\ttrain", "row 2 (u2): take 'one' is not an integer"),
    ("u2\ts1\thi\tsad\t1\ttrain\tnope.c3d", "row 2 (u2): file 'nope.c3d' does not exist"),
    ("u2\ts1\thi\tsad\t1\ttrain\t../u1.c3d", "lies outside the data folder"),
    ("u1\ts1\thi\tsad\t2\ttrain", "utterance 'u1' appears twice"),
])
def test_a_bad_session_row_is_reported_and_left_out(tmp_path, caplog, row, says):
    from animepipe.capture.sheet import read_sheet, session_rows

    folder = tmp_path / "cap"
    folder.mkdir()
    for name in ("u1.c3d", "u1.wav", "u2.wav", "u3.c3d", "u3.wav"):
        (folder / name).write_bytes(b"")
    (tmp_path / "u1.c3d").write_bytes(b"")
    sheet = folder / "sessions.tsv"
    sheet.write_text(f"{SHEET_HEAD}\tc3d\nu1\ts1\thi\tsad\t1\ttrain\t\n{row}\n"
                     "u3\ts1\thi\thappy\t1\theldout\t\n")
    with caplog.at_level("WARNING"):
        df = session_rows(sheet)
    kept = ["u3"] if "twice" in says else ["u1", "u3"]
    assert list(df["utterance"]) == kept
    said = [r.getMessage() for r in caplog.records]
    assert any(says in m and "left out" in m and str(sheet) in m for m in said), said
    with pytest.raises(InputError, match="row 2|appears twice"):  # validate's reading: an error
        read_sheet(sheet, check_files=True)
    # the session as built: what the stages after cleaning read (strictly)
    assert main(["session", str(sheet), "-o", str(tmp_path / "session.tsv")]) == 0
    assert list(read_sheet(tmp_path / "session.tsv")["utterance"]) == kept


def test_a_session_sheet_without_a_usable_row_is_an_error(tmp_path):
    from animepipe.capture.sheet import session_rows

    sheet = tmp_path / "sessions.tsv"
    sheet.write_text(f"{SHEET_HEAD}\nu1\ts1\thi\tsad\t1\ttrain\n")  # u1.c3d, u1.wav missing
    with pytest.raises(InputError, match="no usable rows"):
        session_rows(sheet)


BATCH_HEAD = "clip\taudio\ttranscript\temotion\tintensity"


@pytest.mark.parametrize("content,clip,says", [
    (BINARY, "a", "not UTF-8"),
    (f"{BATCH_HEAD}\na\tspeech.wav\t\tsad\t1\n".encode(), "b", "not in the batch sheet"),
    (f"{BATCH_HEAD}\na\tspeech.wav\t\tsad\tloud\n".encode(), "a", "intensity 'loud' is not a number"),
    (b"name\tfile\na\tspeech.wav\n", "a", "needs columns 'clip' and 'audio'"),
    (f"{BATCH_HEAD}\na\tspeech.wav\t\tsad\t1\na\tspeech.wav\t\tsad\t1\n".encode(), "a", "appears twice"),
])
def test_bad_batch_sheet_is_one_line(db, tmp_path, capsys, content, clip, says):
    sheet = db["clip"] / f"batch_{abs(hash(content)) % 10**8}.tsv"
    sheet.write_bytes(content)
    try:
        rc = main(["synthesize", str(db["clip"] / "speech.wav"), "--sheet", str(sheet), "--clip", clip,
                   "--phones", str(db["clip"] / "speech.parquet"), "--db", str(db["path"]),
                   "-o", str(tmp_path / "out")])
    finally:
        sheet.unlink()
    _one_error(capsys, rc, names=sheet, says=says)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("row,says", [
    ("../x\tspeech.wav", "not a plain name"),
    ("heldout-x\tspeech.wav", "not a plain name"),
    ("sub/x\tspeech.wav", "not a plain name"),
    ("missing\tnope.wav", "does not exist"),
    ("noaudio\t", "no audio file"),
])
def test_a_bad_batch_row_is_reported_and_left_out(db, caplog, row, says):
    from animepipe.synthesis.batch import batch_table

    sheet = db["clip"] / "rows.tsv"
    sheet.write_text(f"clip\taudio\ngood\tspeech.wav\n{row}\n")
    try:
        with caplog.at_level("WARNING"):
            table = batch_table(sheet=sheet, default_sheet=sheet)
    finally:
        sheet.unlink()
    assert list(table["clip"]) == ["good"]
    assert any(says in r.getMessage() and "left out" in r.getMessage() for r in caplog.records)


# ----------------------------------------------------------------------------------- spans
@pytest.mark.parametrize("spans,says", [
    ("[1, 2, 3]", "span 1: need [start_s, end_s, emotion, intensity]"),
    ('[["a", "b", "sad", 1]]', "must be numbers"),
    ('[[0, 0.5, "bored", 1]]', "unknown emotion 'bored'"),
    ('[[-1, 0.5, "sad", 1]]', "need 0 <= start < end"),
    ('[[0.5, 0.2, "sad", 1]]', "need 0 <= start < end"),
    ('[[5, 9, "sad", 1]]', "after the clip ends"),
    ('[[0, 0.5, "sad", 2]]', "not in [0, 1]"),
    ('[[0, NaN, "sad", 1]]', "must be finite"),
    ('[{"start": 0}]', "a span lacks"),
    ("[[0, 0.5, sad, 1]]", "not JSON"),
    ('[[0, 0.5, 3, 1]]', "unknown emotion 3"),
    ('[[0, 0.5, "sad", 1], "x"]', "span 2"),
])
def test_bad_spans_are_one_line(db, tmp_path, capsys, spans, says):
    rc = _synth(db["path"], db["clip"], tmp_path / "out", "--spans", spans)
    _one_error(capsys, rc, names="--spans", says=says)
    assert not (tmp_path / "out").exists()


def test_spans_from_a_missing_or_binary_file(db, tmp_path, capsys):
    f = tmp_path / "spans.json"
    _one_error(capsys, _synth(db["path"], db["clip"], tmp_path / "o", "--spans", str(f)), names=f)
    f.write_bytes(BINARY)
    _one_error(capsys, _synth(db["path"], db["clip"], tmp_path / "o", "--spans", str(f)), names=f)


# ----------------------------------------------------------------------------------- audio
def _audio_case(tmp_path: Path, kind: str) -> Path:
    import soundfile as sf

    p = tmp_path / f"{kind}.wav"
    x = _speechlike(1.2)
    if kind == "silence":
        sf.write(p, np.zeros_like(x), SR, subtype="PCM_16")
    elif kind in ("nan", "inf"):
        x[100:200] = np.nan if kind == "nan" else np.inf
        sf.write(p, x, SR, subtype="FLOAT")
    elif kind == "empty":
        sf.write(p, np.zeros(0, np.float32), SR, subtype="PCM_16")
    elif kind == "text":
        p.write_text("this is not audio\n")
    elif kind == "truncated":
        write_wav(p, Audio(x, SR))
        p.write_bytes(p.read_bytes()[:30])
    return p


AUDIO_CASES = [("silence", "digital silence"), ("nan", "NaN"), ("inf", "NaN or Inf"), ("empty", "no samples"),
               ("text", "cannot read audio"), ("truncated", "cannot read audio"),
               ("missing", "cannot read audio")]


@pytest.mark.parametrize("kind,says", AUDIO_CASES)
def test_synthesize_refuses_unusable_audio(db, tmp_path, capsys, kind, says):
    wav = _audio_case(tmp_path, kind)
    rc = _synth(db["path"], db["clip"], tmp_path / "out", audio=wav)
    _one_error(capsys, rc, names=wav, says=says)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("kind,says", [("silence", "digital silence"), ("nan", "NaN")])
def test_align_refuses_silence_and_nan(tmp_path, capsys, kind, says):
    wav = _audio_case(tmp_path, kind)
    out = tmp_path / "p.parquet"
    rc = main(["align", str(wav), "--transcript", "hello there", "--phones", str(out)])
    _one_error(capsys, rc, names=wav, says=says)
    assert not out.exists()


@pytest.mark.parametrize("kind,says", [("silence", "digital silence"), ("nan", "NaN"),
                                       ("text", "cannot read")])
def test_classify_refuses_silence(classifier, tmp_path, capsys, kind, says):
    wav = _audio_case(tmp_path, kind)
    _one_error(capsys, main(["classify", "--model", str(classifier), str(wav)]), names=wav, says=says)


@pytest.fixture(scope="module")
def classifier(tmp_path_factory):
    from animepipe.emotion.classify import EmotionClassifier

    audios = [Audio(_speechlike(1.0 + 0.1 * (i % 3), seed=i) * (0.5 + (i % 2)), SR) for i in range(10)]
    labels = ["sad" if i % 2 else "happy" for i in range(10)]
    model = EmotionClassifier(kernel="linear", n_cepstrum=100, seed=0).fit(audios, labels)
    p = tmp_path_factory.mktemp("svm") / "svm.h5"
    model.save(p)
    return p


def test_classify_of_speech_answers(classifier, tmp_path, capsys):
    wav = tmp_path / "s.wav"
    write_wav(wav, Audio(_speechlike(1.1, seed=3), SR))
    assert main(["classify", "--model", str(classifier), str(wav)]) == 0
    out = capsys.readouterr().out
    assert "nan" not in out.lower() and ("happy" in out or "sad" in out)


# ---------------------------------------------------------------------------------- phones
@pytest.mark.parametrize("change,says", [
    ("stretch", "phones of another utterance"),
    ("shrink", "phones of another utterance"),
    ("negative", "not contiguous"),
    ("nan", "NaN"),
])
def test_phones_of_another_utterance_are_refused(db, tmp_path, capsys, change, says):
    from animepipe.speech.align import save_phones

    t = db["phones"].copy()
    if change == "stretch":
        t[["start", "end"]] *= 3.0
    elif change == "shrink":
        t[["start", "end"]] *= 0.3
    elif change == "negative":
        t.loc[0, "start"] = -0.5
    else:
        t.loc[1, "end"] = np.nan
    p = tmp_path / "p.parquet"
    save_phones(p, t)
    rc = main(["synthesize", str(db["clip"] / "speech.wav"), "--phones", str(p), "--emotion", "neutral",
               "--db", str(db["path"]), "-o", str(tmp_path / "out")])
    _one_error(capsys, rc, names=p, says=says)


def test_a_phone_table_that_is_not_parquet(db, tmp_path, capsys):
    p = tmp_path / "p.parquet"
    p.write_bytes(BINARY)
    rc = main(["synthesize", str(db["clip"] / "speech.wav"), "--phones", str(p), "--emotion", "neutral",
               "--db", str(db["path"]), "-o", str(tmp_path / "out")])
    _one_error(capsys, rc, names=p)


# ------------------------------------------------------------------------- damaged database
def _damage(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "bitflip":
        b = bytearray(data)
        for i in range(len(b) // 3, len(b) // 3 + 64):
            b[i] ^= 0xFF
        path.write_bytes(bytes(b))
    elif how == "garbage":
        path.write_bytes(BINARY * 50)


@pytest.mark.parametrize("how", ["truncated", "empty", "bitflip", "garbage"])
def test_damaged_motion_model_is_one_line(dbcopy, db, tmp_path, capsys, how):
    model = dbcopy / "models" / "pca_ica.npz"
    _damage(model, how)
    _one_error(capsys, _synth(dbcopy, db["clip"], tmp_path / "out"), names=model)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("how", ["truncated", "empty", "garbage"])
def test_damaged_refiner_is_one_line(dbcopy, db, tmp_path, capsys, how):
    ref = dbcopy / "models" / "refiner.npz"
    ref.write_bytes((dbcopy / "models" / "pca_ica.npz").read_bytes())  # an npz of another kind
    if how != "garbage":
        _damage(ref, how)
    _one_error(capsys, _synth(dbcopy, db["clip"], tmp_path / "out"), names=ref)


def test_motion_model_holding_nan_is_refused(dbcopy, db, tmp_path, capsys):
    model = dbcopy / "models" / "pca_ica.npz"
    with np.load(model) as z:
        arrays = {k: z[k] for k in z.files}
    key = next(k for k in arrays if k.endswith("/components"))
    arrays[key] = arrays[key].copy()
    arrays[key].flat[0] = np.nan
    with open(model, "wb") as fh:
        np.savez(fh, **arrays)
    _one_error(capsys, _synth(dbcopy, db["clip"], tmp_path / "out"), names=model, says="NaN")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("what", ["offsets", "groups-attr", "nan-curves", "truncated"])
def test_damaged_graph_curves_are_one_line(dbcopy, db, tmp_path, capsys, what):
    curves = dbcopy / "graph" / "curves.h5"
    if what == "truncated":
        _damage(curves, "truncated")
    else:
        with h5py.File(curves, "a") as f:
            if what == "offsets":
                del f["offsets"]
            elif what == "groups-attr":
                del f.attrs["groups"]
            else:
                g = json.loads(f.attrs["groups"])[0]
                data = f[g][()]
                data.flat[0] = np.nan
                f[g][...] = data
    _one_error(capsys, _synth(dbcopy, db["clip"], tmp_path / "out"), names=curves)


@pytest.mark.parametrize("how", ["garbage", "empty"])
def test_damaged_node_table_is_one_line(dbcopy, db, tmp_path, capsys, how):
    nodes = dbcopy / "graph" / "nodes.parquet"
    _damage(nodes, how)
    _one_error(capsys, _synth(dbcopy, db["clip"], tmp_path / "out"), names=nodes)


@pytest.mark.parametrize("content", [b"", b"{not json", b"[1, 2]", b'{"format": "x"}'])
def test_damaged_smoother_is_one_line(dbcopy, db, tmp_path, capsys, content):
    sm = dbcopy / "models" / "smoother.json"
    sm.write_bytes(content)
    _one_error(capsys, _synth(dbcopy, db["clip"], tmp_path / "out"), names=sm)


@pytest.mark.parametrize("what", ["classes", "garbage", "nan"])
def test_damaged_classifier_is_one_line(classifier, tmp_path, capsys, what):
    import shutil

    svm = tmp_path / "svm.h5"
    shutil.copy(classifier, svm)
    if what == "garbage":
        _damage(svm, "garbage")
    else:
        with h5py.File(svm, "a") as f:
            if what == "classes":
                del f.attrs["classes"]
            else:
                name = next(k for k in f if isinstance(f[k], h5py.Dataset) and f[k].dtype.kind == "f")
                data = f[name][()]
                data.flat[0] = np.nan
                f[name][...] = data
    wav = tmp_path / "s.wav"
    write_wav(wav, Audio(_speechlike(1.0), SR))
    _one_error(capsys, main(["classify", "--model", str(svm), str(wav)]), names=svm)


def test_damaged_emotion_maps_are_one_line(dbcopy, db, tmp_path, capsys):
    maps = dbcopy / "models" / "emotion_maps.h5"
    maps.write_bytes(BINARY * 10)
    _one_error(capsys, _synth(dbcopy, db["clip"], tmp_path / "out"), names=maps)


def test_a_bit_flip_under_a_manifest_is_named(dbcopy, db, tmp_path, capsys):
    from animepipe.config import load_config
    from animepipe.database.manifest import write_manifest

    write_manifest(dbcopy, config=load_config(dbcopy / "config.yaml"))
    assert _synth(dbcopy, db["clip"], tmp_path / "good") == 0
    model = dbcopy / "models" / "pca_ica.npz"
    _damage(model, "bitflip")
    _one_error(capsys, _synth(dbcopy, db["clip"], tmp_path / "out"), names=model, says="changed or damaged")


@pytest.mark.parametrize("stage", ["render", "export"])
@pytest.mark.parametrize("what", ["garbage", "no-names", "other-hdf5"])
def test_render_and_export_of_a_damaged_motion_are_one_line(db, tmp_path, capsys, stage, what):
    out = tmp_path / "clip"
    assert _synth(db["path"], db["clip"], out) == 0
    motion = out / "motion.h5"
    if what == "garbage":
        _damage(motion, "garbage")
    elif what == "no-names":
        with h5py.File(motion, "a") as f:
            del f["names"]
    else:
        motion.write_bytes((db["path"] / "graph" / "curves.h5").read_bytes())
    capsys.readouterr()
    argv = [stage, str(motion), *(["--video", str(tmp_path / "c.mp4"), "--mesh", str(tmp_path / "f.obj"),
                                   "--binding", str(tmp_path / "b.json")] if stage == "render" else
                                  ["--rest", str(motion), "--arkit-csv", str(tmp_path / "a.csv")])]
    _one_error(capsys, main(argv), names=motion)
    assert not (tmp_path / "c.mp4").exists() and not (tmp_path / "a.csv").exists()


# --------------------------------------------------------------------------- output faults
def test_output_naming_an_existing_file(db, tmp_path, capsys):
    out = tmp_path / "taken"
    out.write_text("precious\n")
    _one_error(capsys, _synth(db["path"], db["clip"], out), names=out)
    assert out.read_text() == "precious\n"
    _no_leftovers(tmp_path)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_output_in_a_read_only_folder(db, tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        _one_error(capsys, _synth(db["path"], db["clip"], ro / "out"), names=ro)
    finally:
        ro.chmod(0o755)


def test_a_failed_rerun_keeps_the_earlier_clip(db, tmp_path, capsys):
    out = tmp_path / "out"
    assert _synth(db["path"], db["clip"], out) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    bad = _audio_case(tmp_path, "nan")
    _one_error(capsys, _synth(db["path"], db["clip"], out, audio=bad), names=bad)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    _no_leftovers(tmp_path)


def test_a_clip_folder_appears_whole_and_keeps_other_files(db, tmp_path):
    out = tmp_path / "out"
    assert _synth(db["path"], db["clip"], out) == 0
    assert sorted(p.name for p in out.iterdir()) == ["meta.json", "motion.c3d", "motion.h5"]
    (out / "clip.mp4").write_bytes(b"a render")  # a later stage's file in the same folder survives
    assert _synth(db["path"], db["clip"], out, "--name", "again") == 0
    assert (out / "clip.mp4").read_bytes() == b"a render"
    assert json.loads((out / "meta.json").read_text())["utterance"] == "again"
    _no_leftovers(tmp_path)


_LIMITED = """
import resource, sys
resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit}))
from animepipe.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("limit", [0, 20000])
def test_a_file_size_limit_is_one_line_and_keeps_the_earlier_clip(db, tmp_path, limit):
    out = tmp_path / "out"
    assert _synth(db["path"], db["clip"], out) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    argv = ["synthesize", str(db["clip"] / "speech.wav"), "--phones", str(db["clip"] / "speech.parquet"),
            "--emotion", "neutral", "--db", str(db["path"]), "-o", str(out)]
    r = subprocess.run([sys.executable, "-c", _LIMITED.format(limit=limit), *argv], capture_output=True,
                       text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "too large" in lines[0].lower(), r.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    _no_leftovers(tmp_path)


@pytest.fixture
def small_disk(tmp_path):
    """A real file system of 2 MiB (tmpfs; needs root and a kernel that lets the sandbox mount)."""
    if os.geteuid() != 0:
        pytest.skip("mounting a small file system needs root")
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_full_disk_is_one_line_and_keeps_the_earlier_clip(db, small_disk, capsys):
    out = small_disk / "out"
    assert _synth(db["path"], db["clip"], out) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    free = os.statvfs(small_disk).f_bavail * os.statvfs(small_disk).f_frsize
    # leave room for a part of a clip only: the rerun runs out of space while writing it
    (small_disk / "filler").write_bytes(b"\0" * max(0, free - sum(map(len, before.values())) // 3))
    capsys.readouterr()
    rc = _synth(db["path"], db["clip"], out, "--name", "again")
    line = _one_error(capsys, rc, names=small_disk)
    assert "space" in line.lower(), line
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    _no_leftovers(small_disk)


# ------------------------------------------------------------------------ impossible captures
def _face(n_frames: int = 240, *, seed: int = 0) -> np.ndarray:
    """A plausible face (mm): head, brow and lip markers about 150 mm across, moving a little."""
    rng = np.random.default_rng(seed)
    n = len(HEADM) + len(UPPER) + len(LIPS)
    base = rng.uniform(-75, 75, size=(n, 3))
    t = np.arange(n_frames)[:, None, None] / 120.0
    return base[None] + 2.0 * np.sin(2 * np.pi * 1.5 * t + base[None] / 50) + [0, 1500, 0]


def _check(markers: np.ndarray) -> None:
    from animepipe.capture.ingest import IngestParams, check_markers
    from animepipe.config import load_config
    from animepipe.track import Track

    names = HEADM + UPPER + LIPS
    cfg = load_config(None)
    cfg["markers"]["groups"] = CONFIG["markers"]["groups"]
    params = IngestParams.from_config(cfg)
    check_markers(Track(markers, 120.0, names), cfg=cfg, params=params, path="take.c3d")


def test_a_plausible_face_passes():
    _check(_face())


@pytest.mark.parametrize("change,says", [
    ("metres", "metres labelled as millimetres"),
    ("x1e4", "wrong units or scale"),
    ("far", "from the face's centre"),
    ("origin", "every marker at one point"),
    ("jumps", "jumps faster than"),
])
def test_impossible_captures_are_refused(change, says):
    x = _face()
    if change == "metres":
        x = x / 1000.0
    elif change == "x1e4":
        x = x * 1e4
    elif change == "far":
        x[:, 5] += [1e7, 0, 0]  # one marker 10 km away
    elif change == "origin":
        x = np.zeros_like(x)
    else:
        x[::2, 4] += 300.0  # a marker flickering 300 mm every other frame
    with pytest.raises(InputError, match=says) as exc:
        _check(x)
    assert exc.value.path == "take.c3d"


def test_plausibility_thresholds_are_settings():
    from animepipe.capture.ingest import IngestParams

    p = IngestParams.from_config({"clean": {"max_face_mm": 5000.0, "min_face_mm": 1.0}})
    assert p.max_face_mm == 5000.0 and p.min_face_mm == 1.0
    from animepipe.config import load_config

    assert load_config(None)["clean"]["max_marker_distance_mm"] == IngestParams().max_marker_distance_mm


def test_clean_cli_refuses_a_capture_in_metres(simulated_session, tmp_path, capsys):
    from animepipe.io.c3d import read_c3d, write_c3d

    cap = simulated_session()
    sheet = pd.read_csv(cap / "sessions.tsv", sep="\t", dtype=str)
    utt = sheet["utterance"].iloc[0]
    import shutil

    work = tmp_path / "capture"
    shutil.copytree(cap, work)
    c3d = work / f"{utt}.c3d"
    raw = read_c3d(c3d)
    raw.track.markers = raw.track.markers / 1000.0  # metres, still labelled mm
    write_c3d(c3d, raw.track)
    cfg = tmp_path / "config.yaml"
    cfg.write_text("{}\n")
    out = tmp_path / "R"
    rc = main(["clean", str(c3d), str(work / f"{utt}.wav"), "--config", str(cfg), "--sheet",
               str(work / "sessions.tsv"), "--utterance", utt, "--track", str(out / "t.h5"),
               "--audio", str(out / "a.wav"), "--qc", str(out / "q.tsv")])
    _one_error(capsys, rc, names=c3d, says="metres")
    assert not out.exists() or not any(out.iterdir())


# ----------------------------------------------------------------------------- transcripts
@pytest.fixture
def mary():
    """The praatio reference recording ("mary had a little lamb") at 16 kHz, and its path."""
    pytest.importorskip("pocketsphinx")
    from helpers import SHARED

    wav = SHARED / "alignment" / "praatio" / "mary.wav"
    if not wav.is_file():
        pytest.skip(f"reference data not found at {wav}")
    from animepipe.audio import read_audio

    return read_audio(wav).mono().resample(16000), wav


def test_a_transcript_of_another_sentence_warns(mary, caplog):
    from animepipe.speech.align import align

    audio, wav = mary
    with caplog.at_level("WARNING"):
        align(audio, "mary had a little lamb", path=wav)
    assert not any("does not match" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level("WARNING"):
        table = align(audio, "hello", path=wav)
    assert list(table["phone"]) and any("transcript does not match the audio" in r.getMessage()
                                        for r in caplog.records)


def test_a_german_transcript_with_the_english_model_warns(mary, caplog):
    from animepipe.speech.align import align

    audio, wav = mary
    with caplog.at_level("WARNING"):
        align(audio, "mary had a little lamb", path=wav)
    assert not any("not English" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level("WARNING"):
        try:
            align(audio, "Maria hatte ein kleines Lämmchen, weiß wie Schnee", path=wav)
        except InputError:
            pass  # the warning names the likely cause even when the alignment then fails
    said = [r.getMessage() for r in caplog.records if "not English" in r.getMessage()]
    assert said and "mary.wav" in said[0] and "lammchen" in said[0] and "weiss" in said[0]
