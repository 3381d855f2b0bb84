"""Per-speaker articulation normalisation as a workflow step (issue 11).

``animepipe normalise-articulation`` on small synthetic tracks of two speakers (amplitudes
equalised, the JSON reproduces the written tracks, bad input: one line, exit 2, nothing
written); with the raw C3D captures, frames without a face bridged first as ``bench video``
does (a straight line across them plus the margin, every other frame only rescaled; a bad
capture: one line, exit 2, nothing written); and the DAG: with a speaker-bearing capture (its
``video.tsv``) decompose and graph learn from ``R/tracks_db`` (the bridged, normalised training
tracks; the rule reads the training captures), otherwise from ``R/tracks`` (dry runs, a few
seconds each, and one real run of the rule, which a new ``video.bridge_margin_s`` re-runs).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import ROOT

from animepipe.capture.video.articulation import ArticulationNormaliser
from animepipe.cli import main
from animepipe.track import Track

SNAKEMAKE = str(Path(sys.executable).parent / "snakemake")
NAMES = ["HEAD_A", "BROW_X", "LIP_UI_0", "LIP_LI_0", "LIP_CORNER_L"]
GROUPS = {"head": ["HEAD_A"], "upper": ["BROW_X"], "lips": ["LIP_UI_0", "LIP_LI_0", "LIP_CORNER_L"]}


def _track(amplitude: float, *, n: int = 360, seed: int = 0, hz: float = 2.0) -> Track:
    """A mouth opening ``amplitude`` mm at most, closing ``2 * hz`` times a second (head coords)."""
    rng = np.random.default_rng(seed)
    m = np.zeros((n, len(NAMES), 3))
    m[:, 0] = [0.0, 60.0, -40.0]
    m[:, 2, 1], m[:, 3, 1] = 5.0, -5.0
    m[:, 4] = [25.0, 0.0, 0.0]
    opening = amplitude * np.abs(np.sin(2 * np.pi * hz * np.arange(n) / 120.0 + seed))
    m[:, 3, 1] -= opening
    m[:, 4, 0] -= 0.2 * opening
    m[:, 1, 1] = 30 + 0.1 * opening
    m += 0.01 * rng.standard_normal(m.shape)
    return Track(m, 120.0, NAMES, GROUPS, meta={"utterance": f"s{seed}"})


def _amplitude(tracks: list[Track]) -> float:
    return ArticulationNormaliser(rest_quantile=0.1).fit({str(i): t for i, t in enumerate(tracks)},
                                                       speakers={str(i): "x" for i in range(len(tracks))}
                                                       ).amplitude_["x"]


@pytest.fixture()
def two_speakers(tmp_path):
    """Three clips of a small-mouthed speaker A, two of a wide-mouthed B, one held out of B."""
    d = tmp_path / "tracks"
    clips = {"a1": ("A", 2.0), "a2": ("A", 2.2), "a3": ("A", 1.8), "b1": ("B", 7.0), "b2": ("B", 6.5),
             "b3": ("B", 7.5)}
    for k, (u, (_, amp)) in enumerate(clips.items()):
        _track(amp, seed=k).save(d / f"{u}.h5")
    (tmp_path / "speakers.tsv").write_text("utterance\tspeaker\n" + "".join(
        f"{u}\t{s}\n" for u, (s, _) in clips.items()))
    head = "utterance\tsentence\ttranscript\temotion\ttake\tsplit\n"
    (tmp_path / "sessions.tsv").write_text(head + "".join(
        f"{u}\t{u}\thello there\tneutral\t1\t{'heldout' if u == 'b3' else 'train'}\n" for u in clips))
    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    cfg["video"]["rest_quantile"] = 0.1
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
    return tmp_path, ["a1", "a2", "a3", "b1", "b2"]


def _cli(tmp: Path, utts: list[str], *, out: str = "db", speakers: str = "speakers.tsv", extra=()) -> int:
    return main(["normalise-articulation", "--tracks", *[str(tmp / "tracks" / f"{u}.h5") for u in utts],
                 "--speakers", str(tmp / speakers), "--config", str(tmp / "config.yaml"),
                 "--sheet", str(tmp / "sessions.tsv"), "--out-dir", str(tmp / out),
                 "-o", str(tmp / "models" / "articulation.json"), *extra])


def test_cli_equalises_two_speakers_amplitudes(two_speakers):
    tmp, train = two_speakers
    raw = {u: Track.load(tmp / "tracks" / f"{u}.h5") for u in train}
    a, b = _amplitude([raw[u] for u in train[:3]]), _amplitude([raw[u] for u in train[3:]])
    assert b > 3 * a  # the two speakers differ before
    assert _cli(tmp, train) == 0
    out = {u: Track.load(tmp / "db" / f"{u}.h5") for u in train}
    assert sorted(p.name for p in (tmp / "db").iterdir()) == sorted(f"{u}.h5" for u in train)
    a2, b2 = _amplitude([out[u] for u in train[:3]]), _amplitude([out[u] for u in train[3:]])
    assert a2 == pytest.approx(b2, rel=0.02)  # ... and speak alike after
    assert min(a, b) < a2 < max(a, b)
    d = json.loads((tmp / "models" / "articulation.json").read_text())
    assert d["rest_quantile"] == 0.1  # from the config's video section
    assert set(d["speakers"]) == {"A", "B"}
    assert d["common_mm"] == pytest.approx(a2, rel=0.02)
    assert d["speakers"]["A"]["gain"] > 1 > d["speakers"]["B"]["gain"]
    for u in train:
        assert out[u].markers.shape == raw[u].markers.shape and out[u].names == raw[u].names
        # the rigid head marker barely moves in head coordinates: only its noise is scaled
        np.testing.assert_allclose(out[u].markers[:, 0], raw[u].markers[:, 0], atol=0.1)
        gain = d["speakers"][u[0].upper()]["gain"]
        assert out[u].meta["articulation_gain"] == pytest.approx(gain, abs=1e-6)
        assert out[u].meta["utterance"] == raw[u].meta["utterance"]
    # JSON round trip: the saved normaliser reproduces the written tracks
    back = ArticulationNormaliser.load(tmp / "models" / "articulation.json")
    for u in train:
        np.testing.assert_allclose(back.transform(raw[u], speaker=u[0].upper()).markers, out[u].markers,
                                   atol=1e-5)
    # the input tracks are never rewritten
    np.testing.assert_array_equal(Track.load(tmp / "tracks" / "b1.h5").markers, raw["b1"].markers)


def _fails_cleanly(tmp: Path, capsys, rc: int, *, match: str) -> None:
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("error: ") and match in err[0], err
    assert not (tmp / "db").exists() or not list((tmp / "db").iterdir())
    assert not (tmp / "models").exists() or not list((tmp / "models").iterdir())


def test_cli_bad_input_one_line_exit_2_nothing_written(two_speakers, capsys):
    tmp, train = two_speakers
    (tmp / "short.tsv").write_text("utterance\tspeaker\na1\tA\na2\tA\n")
    _fails_cleanly(tmp, capsys, _cli(tmp, train, speakers="short.tsv"), match="no speaker for utterance 'a3'")
    (tmp / "nospk.tsv").write_text("utterance\twho\na1\tA\n")
    _fails_cleanly(tmp, capsys, _cli(tmp, train, speakers="nospk.tsv"), match="lacks columns ['speaker']")
    _fails_cleanly(tmp, capsys, _cli(tmp, train, speakers="missing.tsv"), match="cannot read speaker table")
    # a held-out recording is never rescaled
    _fails_cleanly(tmp, capsys, _cli(tmp, [*train, "b3"]), match="'b3' is not a training utterance")
    # writing over the input tracks
    rc = _cli(tmp, train, out="tracks")
    assert rc == 2 and "overwrite the input tracks" in capsys.readouterr().err
    # another marker set
    t = Track.load(tmp / "tracks" / "b2.h5")
    t.select(["HEAD_A", "LIP_UI_0", "LIP_LI_0"]).save(tmp / "tracks" / "b2.h5")
    _fails_cleanly(tmp, capsys, _cli(tmp, train), match="marker names differ")
    t.save(tmp / "tracks" / "b2.h5")
    (tmp / "tracks" / "junk.h5").write_bytes(b"not hdf5")
    (tmp / "sessions.tsv").write_text((tmp / "sessions.tsv").read_text()
                                      + "junk\tjunk\thello there\tneutral\t1\ttrain\n")
    (tmp / "speakers.tsv").write_text((tmp / "speakers.tsv").read_text() + "junk\tB\n")
    _fails_cleanly(tmp, capsys, _cli(tmp, [*train, "junk"]), match="junk.h5")


def test_failure_while_writing_leaves_no_output(two_speakers, monkeypatch):
    from animepipe.capture.video.articulation import normalise_track_files

    tmp, train = two_speakers
    saved = []
    real_save = Track.save

    def save_twice_then_fail(self, path):
        if len(saved) == 2:
            raise OSError("disk full")
        saved.append(path)
        real_save(self, path)

    monkeypatch.setattr(Track, "save", save_twice_then_fail)
    with pytest.raises(OSError, match="disk full"):
        normalise_track_files([tmp / "tracks" / f"{u}.h5" for u in train], speakers=tmp / "speakers.tsv",
                              out_dir=tmp / "db", model_out=tmp / "models" / "articulation.json")
    assert len(saved) == 2
    assert not list((tmp / "db").iterdir()) and not list((tmp / "models").iterdir())  # no temporaries left


# ------------------------------------------------------ frames without a face, bridged first
#: runs of frames where the raw capture has no marker at all (no face found): clip -> (first, end)
UNTRACKED = {"a1": (100, 130), "b1": (0, 20)}
MARGIN_S, MARGIN = 0.05, 6  # 0.05 s at 120 Hz


@pytest.fixture()
def with_captures(two_speakers):
    """The two speakers' clips with raw C3D captures: a1 and b1 have a run without a face.

    The cleaned tracks carry a fill 95 mm off the face there (what the cleaning stage can leave
    in frames with nothing to regress from); a2's capture misses one marker for a while, an
    ordinary gap, not a frame without a face.
    """
    from animepipe.io.c3d import write_c3d

    tmp, train = two_speakers
    cap = tmp / "capture"
    for u in [*train, "b3"]:
        t = Track.load(tmp / "tracks" / f"{u}.h5")
        raw = t.markers.copy()
        if u in UNTRACKED:
            lo, hi = UNTRACKED[u]
            raw[lo:hi] = np.nan
            filled = t.markers.copy()
            filled[lo:hi] += 95.0
            t.with_markers(filled).save(tmp / "tracks" / f"{u}.h5")
        if u == "a2":
            raw[50:70, 2] = np.nan
        write_c3d(cap / f"{u}.c3d", t.with_markers(raw))
    return tmp, train


def _captures(tmp: Path, utts: list[str]) -> list[str]:
    return ["--captures", *[str(tmp / "capture" / f"{u}.c3d") for u in utts]]


def _bridged_span(u: str) -> tuple[int, int]:
    lo, hi = UNTRACKED[u]
    return max(lo - MARGIN, 0), hi + MARGIN


def test_cli_bridges_frames_without_a_face_then_normalises(with_captures):
    from animepipe.capture.video.articulation import normalise_tracks
    from animepipe.capture.video.repair import bridge_capture_gaps
    from animepipe.io.c3d import read_c3d

    tmp, train = with_captures
    raw = {u: Track.load(tmp / "tracks" / f"{u}.h5") for u in train}
    assert _cli(tmp, train, extra=[*_captures(tmp, train), "--bridge-margin-s", str(MARGIN_S)]) == 0
    out = {u: Track.load(tmp / "db" / f"{u}.h5") for u in train}
    d = json.loads((tmp / "models" / "articulation.json").read_text())
    for u in train:
        spk = u[0].upper()
        rest, g = np.asarray(d["speakers"][spk]["rest"]), d["speakers"][spk]["gain"]
        keep = np.ones(out[u].n_frames, dtype=bool)
        if u in UNTRACKED:
            a, b = _bridged_span(u)
            keep[a:b] = False
            assert out[u].meta["bridged_frames"] == b - a and out[u].meta["bridge_margin_s"] == MARGIN_S
            x = out[u].markers
            if a == 0:  # a run at the start holds the first kept frame
                np.testing.assert_allclose(x[:b], np.repeat(x[b:b + 1], b, axis=0), atol=1e-9)
            else:  # a straight line from the last kept frame before to the first after
                w = (np.arange(a, b) - (a - 1)) / (b - (a - 1))
                line = (1 - w)[:, None, None] * x[a - 1] + w[:, None, None] * x[b]
                np.testing.assert_allclose(x[a:b], line, atol=1e-9)
        else:  # a2's one-marker gap is the cleaning stage's business: nothing bridged
            assert "bridged_frames" not in out[u].meta and "bridge_margin_s" not in out[u].meta
        # every other frame only rescaled about the speaker's rest
        np.testing.assert_allclose(out[u].markers[keep], rest + g * (raw[u].markers[keep] - rest), atol=1e-5)
        assert np.abs(out[u].markers).max() < 61  # the 95 mm fill is gone (head marker at 60 mm)
    # the bench's database step (bridge_capture_gaps, then normalise_tracks) gives the same tracks
    bench = {u: bridge_capture_gaps(raw[u], read_c3d(tmp / "capture" / f"{u}.c3d").track.markers,
                                    margin_s=MARGIN_S) for u in train}
    norm, ref = normalise_tracks(bench, speakers={u: u[0].upper() for u in train}, rest_quantile=0.1)
    for u in train:
        np.testing.assert_allclose(out[u].markers, ref[u].markers, atol=1e-9)
    assert d["common_mm"] == pytest.approx(norm.common_, rel=1e-9)
    # the input tracks are never rewritten
    for u in UNTRACKED:
        np.testing.assert_array_equal(Track.load(tmp / "tracks" / f"{u}.h5").markers, raw[u].markers)
    # without bridging (video.bridge_margin_s: null) the fill stays and inflates speaker A's amplitude
    assert _cli(tmp, train, out="db_none", extra=[*_captures(tmp, train), "--bridge-margin-s", "none"]) == 0
    plain = json.loads((tmp / "models" / "articulation.json").read_text())
    assert plain["speakers"]["A"]["amplitude_mm"] > 3 * d["speakers"]["A"]["amplitude_mm"]
    a1 = Track.load(tmp / "db_none" / "a1.h5")
    assert "bridged_frames" not in a1.meta and np.abs(a1.markers).max() > 100


def test_cli_margin_from_the_config(with_captures):
    tmp, train = with_captures
    cfg = yaml.safe_load((tmp / "config.yaml").read_text())
    cfg["video"]["bridge_margin_s"] = 0.1  # 12 frames
    (tmp / "config.yaml").write_text(yaml.safe_dump(cfg))
    assert _cli(tmp, train, extra=_captures(tmp, train)) == 0
    out = Track.load(tmp / "db" / "a1.h5")
    assert out.meta["bridge_margin_s"] == 0.1 and out.meta["bridged_frames"] == 30 + 2 * 12


def test_cli_bad_capture_one_line_exit_2_nothing_written(with_captures, capsys):
    tmp, train = with_captures
    bridge = ["--bridge-margin-s", str(MARGIN_S)]
    (tmp / "capture" / "b2.c3d").write_bytes(b"not a c3d file at all" * 40)
    _fails_cleanly(tmp, capsys, _cli(tmp, train, extra=[*_captures(tmp, train), *bridge]), match="b2.c3d")
    _fails_cleanly(tmp, capsys, _cli(tmp, train, extra=[*_captures(tmp, train[:-1]), *bridge]),
                   match="4 captures for 5 tracks")
    _fails_cleanly(tmp, capsys, _cli(tmp, train, extra=bridge), match="--bridge-margin-s needs --captures")
    from animepipe.io.c3d import write_c3d

    t = Track.load(tmp / "tracks" / "b2.h5")
    write_c3d(tmp / "capture" / "b2.c3d", t.with_markers(np.full_like(t.markers, np.nan)))
    _fails_cleanly(tmp, capsys, _cli(tmp, train, extra=[*_captures(tmp, train), *bridge]),
                   match="no tracked frame")
    write_c3d(tmp / "capture" / "b2.c3d", Track(t.markers, 60.0, t.names, t.groups))
    _fails_cleanly(tmp, capsys, _cli(tmp, train, extra=[*_captures(tmp, train), *bridge]),
                   match="capture at 60 Hz, its track b2.h5 at 120 Hz")


# ------------------------------------------------------------------------------ the workflow
def _session(tmp: Path, *, speakers: bool, normalise: bool = True) -> Path:
    """A folder capture of four clips of three speakers (one held out) and a config for it.

    The capture's C3D and WAV are empty files: the dry runs below never read them.
    """
    cap = tmp / "capture"
    cap.mkdir()
    rows = [("grid_a", "s1", "train"), ("grid_b", "s2", "train"), ("cremad_c", "c1", "train"),
            ("cremad_d", "c1", "heldout")]
    (cap / "sessions.tsv").write_text("utterance\tsentence\ttranscript\temotion\ttake\tsplit\n" + "".join(
        f"{u}\t{u}\tbin blue at f two now\tneutral\t1\t{split}\n" for u, _, split in rows))
    if speakers:
        (cap / "video.tsv").write_text("utterance\tspeaker\tvideo_rate\n" + "".join(
            f"{u}\t{s}\t25\n" for u, s, _ in rows))
    for u, _, _ in rows:
        (cap / f"{u}.c3d").touch()
        (cap / f"{u}.wav").touch()
    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    cfg["capture"].update(source="folder", folder=str(cap))
    cfg["results"], cfg["logs"], cfg["benchmarks"] = str(tmp / "R"), str(tmp / "logs"), str(tmp / "bench")
    cfg["video"]["normalise_articulation"] = normalise
    cfg["video"]["bridge_margin_s"] = 0.1
    p = tmp / "config.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def _dry_run(cfg: Path, *targets: str) -> dict[str, list[dict[str, list[str]]]]:
    """Planned jobs of ``snakemake -n``: rule -> [{"input": [...], "output": [...]}, ...]."""
    r = subprocess.run([SNAKEMAKE, *targets, "-n", "--cores", "1", "--configfile", str(cfg)], cwd=ROOT,
                       capture_output=True, text=True, env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    jobs: dict[str, list[dict[str, list[str]]]] = {}
    job = None
    for line in r.stdout.splitlines():
        s = line.strip()
        if line.startswith("rule ") and s.endswith(":"):
            job = {}
            jobs.setdefault(s[5:-1], []).append(job)
        elif job is not None and s.split(":")[0] in ("input", "output"):
            key, _, rest = s.partition(": ")
            job[key] = rest.split(", ")
    return jobs


def test_dag_reads_normalised_training_tracks_with_speakers(tmp_path):
    cfg = _session(tmp_path, speakers=True)
    r = tmp_path / "R"
    jobs = _dry_run(cfg, str(r / "graph" / "nodes.parquet"))
    train = ["grid_a", "grid_b", "cremad_c"]
    db = [str(r / "tracks_db" / f"{u}.h5") for u in train]
    (graph,), (decompose,), (norm,) = jobs["graph"], jobs["decompose"], jobs["normalise_articulation"]
    assert [p for p in graph["input"] if "/tracks" in p] == db
    assert [p for p in decompose["input"] if "/tracks" in p] == db
    # the normaliser learns from the training recordings only; the held-out one is never read
    assert [p for p in norm["input"] if "/tracks" in p] == [str(r / "tracks" / f"{u}.h5") for u in train]
    assert str(tmp_path / "capture" / "video.tsv") in norm["input"]
    # ... and the raw captures of those recordings (to bridge their frames without a face)
    assert [p for p in norm["input"] if p.endswith(".c3d")] == [str(tmp_path / "capture" / f"{u}.c3d")
                                                                for u in train]
    assert sorted(norm["output"]) == sorted([*db, str(r / "models" / "articulation.json")])
    assert not any("cremad_d" in p for j in (graph, decompose, norm) for p in j["input"])
    assert len(jobs["clean"]) == 3 and "evaluate" not in jobs


def test_rule_runs_and_a_new_margin_reruns_it(tmp_path):
    """The rule's job for real on synthetic tracks and captures, then dry runs after a change."""
    from animepipe.io.c3d import write_c3d

    cfg = _session(tmp_path, speakers=True)
    r, cap = tmp_path / "R", tmp_path / "capture"
    train = ["grid_a", "grid_b", "cremad_c"]
    for k, u in enumerate([*train, "cremad_d"]):
        t = _track(2.0 + k, seed=k)
        raw = t.markers.copy()
        raw[200:230] = np.nan
        write_c3d(cap / f"{u}.c3d", t.with_markers(raw))
    for k, u in enumerate([*train, "cremad_d"]):  # the clean jobs' outputs, newer than the capture
        _track(2.0 + k, seed=k).save(r / "tracks" / f"{u}.h5")
        for out in (r / "audio" / f"{u}.wav", r / "qc" / f"{u}.tsv", r / "qc" / f"{u}.png"):
            out.parent.mkdir(parents=True, exist_ok=True)
            out.touch()
    target = str(r / "models" / "articulation.json")
    run = subprocess.run([SNAKEMAKE, target, "--cores", "1", "--configfile", str(cfg)], cwd=ROOT,
                         capture_output=True, text=True, env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    log = (tmp_path / "logs" / "normalise_articulation.log").read_text()
    assert "bridged (margin 0.1 s): grid_a 54, grid_b 54, cremad_c 54" in log, log
    for u in train:
        t = Track.load(r / "tracks_db" / f"{u}.h5")
        assert t.meta["bridged_frames"] == 30 + 2 * 12 and t.meta["bridge_margin_s"] == 0.1
    assert not (r / "tracks_db" / "cremad_d.h5").exists()  # the held-out recording is not touched
    assert "normalise_articulation" not in _dry_run(cfg, target)  # up to date
    c = yaml.safe_load(cfg.read_text())
    c["video"]["bridge_margin_s"] = None  # no bridging: this job again, without reading any capture
    cfg.write_text(yaml.safe_dump(c))
    jobs = _dry_run(cfg, target)
    assert list(jobs) == ["normalise_articulation"]
    (norm,) = jobs["normalise_articulation"]
    assert not [p for p in norm["input"] if p.endswith(".c3d")] and len(norm["input"]) == 2 + len(train)


@pytest.mark.parametrize("speakers,normalise", [(False, True), (True, False)])
def test_dag_unchanged_without_speakers_or_when_off(tmp_path, speakers, normalise):
    cfg = _session(tmp_path, speakers=speakers, normalise=normalise)
    r = tmp_path / "R"
    jobs = _dry_run(cfg, str(r / "graph" / "nodes.parquet"))
    assert "normalise_articulation" not in jobs
    for rule in ("graph", "decompose"):
        assert [p for p in jobs[rule][0]["input"] if "/tracks" in p] == [
            str(r / "tracks" / f"{u}.h5") for u in ("grid_a", "grid_b", "cremad_c")]


def test_lint_is_clean_with_the_normalisation_rule(tmp_path):
    cfg = _session(tmp_path, speakers=True)
    r = subprocess.run([SNAKEMAKE, "--lint", "--configfile", str(cfg)], cwd=ROOT, capture_output=True,
                       text=True)
    assert r.returncode == 0 and "good condition" in r.stdout + r.stderr, r.stdout[-3000:] + r.stderr[-3000:]
    assert "normalise_articulation" not in r.stdout + r.stderr
