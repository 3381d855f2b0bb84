"""Speed work must not change the motion (issue 17): the synthesized motion of the small database
of ``test_synthesize`` against digests generated from the code before the speed-ups, and the
one-process batch against one process per clip."""

from __future__ import annotations

import hashlib
import json

import numpy as np
from test_synthesize import BUILT_UNDER, CONFIG, HELDOUT, db, described  # noqa: F401 (fixtures)

#: sha256 of (markers and head transforms rounded to 0.1 um, the path), per case, from the code
#: at commit cba9fbc (before issue 17's changes); rounding keeps the digest to what a change of
#: summation order cannot move.
REFERENCE = {
    "plain": "8fc85d1ee413d62bb1d29ac7249f1fe805d4e69d63793f760bc8857c69aa2a09",
    "built_under": "27fe5631852320637fe5f8895a958f4f2b6500727be8447011aef007b8e80a9a",
}


def digest(track, path) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(np.round(track.markers, 4) + 0.0).tobytes())
    if track.head is not None:
        h.update(np.ascontiguousarray(np.round(track.head, 4) + 0.0).tobytes())
    h.update(json.dumps([int(i) for i in path]).encode())
    return h.hexdigest()


def _cases(db_fixture):
    from animepipe.synthesis.synthesize import Database, synthesize

    audio, table, _, _ = db_fixture["truth"]["h00_t1"]
    out = {}
    d = Database.load(db_fixture["path"], config=CONFIG)
    syn = synthesize(audio, db=d, phones=table, emotion="neutral", name="h00_t1")
    out["plain"] = digest(syn.track, syn.meta["path"])
    d = Database.load(db_fixture["path"], config={**CONFIG, **BUILT_UNDER})
    syn = synthesize(audio, db=d, phones=table, emotion="neutral", name="h00_t1")
    out["built_under"] = digest(syn.track, syn.meta["path"])
    return out


def test_motion_is_identical_to_before_the_speed_work(db):  # noqa: F811
    got = _cases(db)
    assert got == REFERENCE


def test_batch_in_one_process_equals_one_process_per_clip_and_a_bad_row_fails_alone(db, tmp_path):  # noqa: F811
    import shutil

    import pandas as pd

    from animepipe.cli import main
    from animepipe.track import Track

    for u in ("h00_t1", "h01_t1"):
        shutil.copy(db["path"] / "audio" / f"{u}.wav", tmp_path / f"{u}.wav")
    sheet = tmp_path / "batch.tsv"
    pd.DataFrame({
        "clip": ["a", "gone", "b", "loud"],
        "audio": ["h00_t1.wav", "missing.wav", "h01_t1.wav", "h01_t1.wav"],
        "transcript": [HELDOUT[0], "", HELDOUT[1], HELDOUT[1]],
        "emotion": ["neutral", "neutral", "neutral", "neutral"],
        "intensity": ["", "", "1", "very"],
    }).to_csv(sheet, sep="\t", index=False)
    out = tmp_path / "out"
    assert main(["synthesize", "--sheet", str(sheet), "--jobs", "1", "--db", str(db["path"]),
                 "-o", str(out)]) == 1
    table = pd.read_csv(out / "batch.tsv", sep="\t", keep_default_na=False)
    assert list(table.columns) == ["clip", "status", "error", "seconds"]
    assert list(table["status"]) == ["ok", "failed", "ok", "failed"]
    assert "missing.wav" in table["error"].iloc[1] and "intensity 'very'" in table["error"].iloc[3]
    assert (table["seconds"] > 0).all()
    assert sorted(p.name for p in out.iterdir()) == ["a", "b", "batch.tsv"]  # no folder of a bad row
    for clip, u in (("a", "h00_t1"), ("b", "h01_t1")):
        one = tmp_path / f"one-{clip}"
        assert main(["synthesize", str(tmp_path / f"{u}.wav"), "--transcript", table_text(sheet, clip),
                     "--emotion", "neutral", "--name", clip, "--db", str(db["path"]), "-o", str(one)]) == 0
        a, b = Track.load(out / clip / "motion.h5"), Track.load(one / "motion.h5")
        np.testing.assert_array_equal(a.markers, b.markers)
        np.testing.assert_array_equal(a.head, b.head)
        ma, mb = (json.loads((d / "meta.json").read_text()) for d in (out / clip, one))
        assert ma["path"] == mb["path"] and ma["utterance"] == clip
    # two worker processes: the same table (in the sheet's order) and the same clips, bad rows alone
    two = tmp_path / "two"
    assert main(["synthesize", "--sheet", str(sheet), "--jobs", "2", "--db", str(db["path"]),
                 "-o", str(two)]) == 1
    t2 = pd.read_csv(two / "batch.tsv", sep="\t", keep_default_na=False)
    pd.testing.assert_frame_equal(t2.drop(columns="seconds"), table.drop(columns="seconds"))
    assert sorted(p.name for p in two.iterdir()) == ["a", "b", "batch.tsv"]
    for clip in ("a", "b"):
        a, b = Track.load(out / clip / "motion.h5"), Track.load(two / clip / "motion.h5")
        np.testing.assert_array_equal(a.markers, b.markers)
        np.testing.assert_array_equal(a.head, b.head)
        assert (out / clip / "meta.json").read_bytes() == (two / clip / "meta.json").read_bytes()
        assert (out / clip / "motion.c3d").read_bytes() == (two / clip / "motion.c3d").read_bytes()
    # a chunk of the sheet: only the rows named, all good -> exit status 0
    assert main(["synthesize", "--sheet", str(sheet), "--clips", "b", "--db", str(db["path"]),
                 "-o", str(tmp_path / "chunk")]) == 0
    assert sorted(p.name for p in (tmp_path / "chunk").iterdir()) == ["b", "batch.tsv"]
    # options belong to the sheet in a batch
    assert main(["synthesize", "--sheet", str(sheet), "--emotion", "sad", "--db", str(db["path"]),
                 "-o", str(tmp_path / "x")]) == 2
    assert main(["synthesize", str(tmp_path / "h00_t1.wav"), "--jobs", "2", "--db", str(db["path"]),
                 "-o", str(tmp_path / "x")]) == 2  # --jobs is a batch's


def table_text(sheet, clip: str) -> str:
    import pandas as pd

    df = pd.read_csv(sheet, sep="\t", dtype=str, keep_default_na=False)
    return str(df.loc[df["clip"] == clip, "transcript"].iloc[0])


def test_tiled_graph_for_the_scale_benchmark(db):  # noqa: F811
    """bench speed's 10x graph: copies side by side, edges within a copy; without perturbation the
    exact search's optimum is the original graph's (duplicates add ties, not better paths)."""
    from animepipe.bench.speed import tile_graph
    from animepipe.database.graph import AnimeGraph, phone_curves
    from animepipe.synthesis.search import search

    g = AnimeGraph.load(db["path"] / "graph")
    big = tile_graph(g, copies=3, jitter=0.0)
    n = len(g)
    assert len(big) == 3 * n and big.offsets[-1] == 3 * g.offsets[-1]
    nxt = big.next_[big.next_ >= 0]
    src = np.flatnonzero(big.next_ >= 0)
    assert np.array_equal(src // n, nxt // n)  # no edge between copies
    np.testing.assert_array_equal(big.curve("lips")[g.offsets[-1]:2 * g.offsets[-1]], g.curve("lips"))
    audio, table, _, feats = db["truth"]["h01_t1"]
    curves = phone_curves(table, feats, rate=g.rate)
    a = search(g, phones=list(table["phone"]), prosody=curves, emotion="neutral")
    b = search(big, phones=list(table["phone"]), prosody=curves, emotion="neutral")
    assert np.isclose(a.cost, b.cost, rtol=1e-12)
    jittered = tile_graph(g, copies=2)
    assert not np.array_equal(jittered.curve("lips")[: g.offsets[-1]], g.curve("lips"))


def test_bench_reads_the_step_times_from_the_log():
    """meta.json holds no run times (reruns give the same bytes): bench speed takes a clip's
    step times from the last ``step times`` line the process logs."""
    from animepipe.bench.speed import step_times

    log = ("2026-01-01 10:00:00,000 INFO animepipe.speech.align: aligned\n"
           "2026-01-01 10:00:01,000 INFO animepipe.synthesis.synthesize: clip: step times phonemes 3.06 s, "
           "prosody 0.09 s, emotion 0.71 s, search 0.25 s, post-processing 0.13 s, markers 0.28 s\n"
           "2026-01-01 10:00:01,100 INFO animepipe.commands.synthesize: wrote out/\n")
    assert step_times(log) == {"phonemes": 3.06, "prosody": 0.09, "emotion": 0.71, "search": 0.25,
                               "post-processing": 0.13, "markers": 0.28}
    assert step_times("no such line\n") == {}
