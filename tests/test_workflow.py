"""The workflow: lint, dry-run caching behaviour, and the whole DAG on the tiny preset.

The end-to-end run (simulate -> clean -> align -> graph -> classifier, emotion maps ->
synthesis -> render/export -> regression) is the slowest test of the suite (a few minutes on
two cores); later tests reuse its results. The SLURM test runs the batch-synthesis part of
the same DAG through ``--executor slurm`` on a single-node cluster started on this machine
and compares its outputs with the local run.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from helpers import ROOT

SNAKEMAKE = str(Path(sys.executable).parent / "snakemake")


def _config(tmp: Path, **changes) -> Path:
    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    cfg["capture"]["preset"] = "tiny"
    cfg["results"] = str(tmp / "results")
    cfg["logs"] = str(tmp / "logs")
    cfg["benchmarks"] = str(tmp / "benchmarks")
    cfg["render"]["width"], cfg["render"]["height"] = 320, 240
    cfg["render"]["heldout_clips"] = 1
    for dotted, value in changes.items():
        node = cfg
        *parents, leaf = dotted.split("__")
        for k in parents:
            node = node.setdefault(k, {})
        node[leaf] = value
    p = tmp / "config.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def _smk(configfile: Path, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run([SNAKEMAKE, "--cores", "2", "--configfile", str(configfile), *args],
                       cwd=ROOT, capture_output=True, text=True, env=env)
    if check and r.returncode != 0:
        raise AssertionError(f"snakemake {' '.join(args)} failed:\n{r.stdout[-3000:]}\n{r.stderr[-6000:]}")
    return r


def _planned_rules(out: str) -> set[str]:
    """Rule names of a dry run's job table."""
    rules, in_table = set(), False
    for line in out.splitlines():
        s = line.strip()
        if s.startswith("job") and "count" in s:
            in_table = True
            continue
        if in_table:
            if not s or s.startswith("total"):
                break
            if not s.startswith("-"):
                rules.add(s.split()[0])
    return rules


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("workflow")
    cfg = _config(tmp)
    _smk(cfg)
    return tmp, cfg


def test_lint_is_clean():
    r = subprocess.run([SNAKEMAKE, "--lint"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]


def test_batch_clips_in_chunks_of_one_process_each(tmp_path):
    """batch.chunk_clips = N: one job per N clips (`synthesize --sheet --clips`), same outputs."""
    r = _smk(_config(tmp_path, batch__chunk_clips=1), "-n", "-p")
    rules = _planned_rules(r.stdout)
    assert {"synthesize_batch_chunk0", "synthesize_batch_chunk1"} <= rules and "synthesize_batch" not in rules
    assert "--clips clip_happy " in r.stdout and "clips/clip_happy/motion.h5" in r.stdout
    assert "--jobs 1 " in r.stdout  # the job's threads: clips synthesized that many at a time
    whole = _smk(_config(tmp_path, batch__chunk_clips=2), "-n")
    assert "synthesize_batch_chunk0" in _planned_rules(whole.stdout)
    assert "synthesize_batch_chunk1" not in _planned_rules(whole.stdout)


def test_bad_config_stops_with_the_field_named(tmp_path):
    cfg = _config(tmp_path, capture__preset="enormous")
    r = _smk(cfg, "-n", check=False)
    assert r.returncode != 0
    assert "preset" in (r.stdout + r.stderr) and "enormous" in (r.stdout + r.stderr)


def test_tiny_dag_builds_every_stage(tiny_run):
    tmp, _ = tiny_run
    res = tmp / "results"
    for rel in ["capture/sessions.tsv", "qc/qc.tsv", "models/pca_ica.npz", "graph/nodes.parquet",
                "graph/curves.h5", "models/refiner.npz", "models/svm.h5", "classify/table1.tsv",
                "models/emotion_maps.h5",
                "regression/heldout.tsv", "regression/metrics.tsv"]:
        assert (res / rel).is_file(), rel
    videos = sorted(res.glob("clips/*/clip.mp4"))
    assert videos and all(v.stat().st_size > 10_000 for v in videos)
    assert sorted(res.glob("clips/*/frames/*.png")) and sorted(res.glob("clips/*/frames/*.exr"))
    # nothing half-written left behind
    assert not [p for p in res.rglob("*") if ".tmp" in p.name]


def test_long_rules_log_their_progress(tiny_run):
    tmp, _ = tiny_run
    logs = tmp / "logs"
    for log, prefix in (("simulate.log", "simulate: "), ("graph.log", "graph: "), ("table1.log", "table I: "),
                        (next((logs / "render").glob("*.log")).relative_to(logs), "render: ")):
        text = (logs / log).read_text()
        assert f"{prefix}0/" in text and "done in" in text, (log, text[-2000:])
        assert "\r" not in text  # lines, not a redrawn bar


def test_rendered_frames_show_a_moving_face(tiny_run):
    from animepipe.render.frames import read_image

    tmp, _ = tiny_run
    frames = sorted((tmp / "results" / "clips").glob("clip_*/frames/*.png"))
    imgs = np.stack([read_image(f)[..., :3] for f in frames[:: max(1, len(frames) // 12)]]).astype(float)
    background = imgs[:, :3, :3].reshape(len(imgs), -1, 3).mean(axis=1)[:, None, None]
    face = np.abs(imgs - background).sum(axis=-1) > 0.12  # lit skin vs the backdrop (0-1 floats)
    # one solid face in view: a motion in the wrong head frame tears the mesh into pieces
    assert face.mean(axis=(1, 2)).min() > 0.1
    for mask in face:
        rows = [np.flatnonzero(r) for r in mask]
        fill = [len(x) / (x[-1] - x[0] + 1) for x in rows if len(x) > 5]
        assert np.mean(fill) > 0.95
    assert np.abs(np.diff(imgs, axis=0)).max() > 0.1  # and it moves


def test_report_is_one_self_contained_html(tiny_run):
    tmp, cfg = tiny_run
    out = tmp / "report.html"
    _smk(cfg, "--report", str(out))
    html = out.read_text(errors="replace")
    assert out.stat().st_size > 100_000 and "<html" in html.lower()
    for caption in ("Table I", "Held-out regression", "Graph-search path", "Cleaning QC"):
        assert caption in html, caption


def test_second_run_does_nothing(tiny_run):
    _, cfg = tiny_run
    r = _smk(cfg, "-n")
    assert "Nothing to be done" in r.stdout + r.stderr


def test_changing_one_stage_reruns_only_what_depends_on_it(tiny_run):
    tmp, _ = tiny_run
    cfg = _config(tmp, render__fps=24)
    planned = _planned_rules(_smk(cfg, "-n").stdout)
    assert planned and planned <= {"render", "export", "preview", "all"}, planned
    cfg = _config(tmp, classify__C=2.0)
    planned = _planned_rules(_smk(cfg, "-n").stdout)
    # the classifier feeds synthesis (clips without a given emotion), so clips follow; upstream not
    upstream = {"simulate", "clean", "align", "decompose", "graph", "emotion_map", "baselines"}
    assert "classify_fit" in planned and not planned & upstream, planned
    _config(tmp)  # restore


def test_a_bad_batch_row_fails_alone(tiny_run, tmp_path):
    tmp, _ = tiny_run
    demo = tmp / "results" / "capture" / "demo"
    (tmp_path / "good.wav").write_bytes((demo / "clip_happy.wav").read_bytes())
    (tmp_path / "bad.wav").write_bytes(b"RIFF....WAVEfmt not really audio")
    sheet = tmp_path / "batch.tsv"
    sheet.write_text("clip\taudio\ttranscript\temotion\tintensity\n"
                     "b_good\tgood.wav\tMy brother plays music by the big fountain.\thappy\t1.0\n"
                     "b_bad\tbad.wav\tThis file is broken.\tsad\t1.0\n")
    cfg = _config(tmp, batch__sheet=str(sheet))
    res = tmp / "results" / "clips"
    r = _smk(cfg, "--keep-going", str(res / "b_good" / "motion.h5"), str(res / "b_bad" / "motion.h5"),
             check=False)
    _config(tmp)  # restore
    assert r.returncode != 0
    assert (res / "b_good" / "motion.h5").is_file() and not (res / "b_bad").joinpath("motion.h5").exists()
    log = (tmp / "logs" / "synthesize" / "b_bad.log").read_text().strip().splitlines()
    assert log[-1].startswith("error: ") and "bad.wav" in log[-1]


def _slurm_available() -> str | None:
    if shutil.which("sbatch") is None:
        return "SLURM is not installed (make slurm-test installs it)"
    r = subprocess.run(["sinfo", "-h", "-o", "%T"], capture_output=True, text=True)
    if r.returncode != 0 or not r.stdout.strip():
        return "no SLURM cluster is running (tests/slurm/cluster.sh start)"
    return None


@pytest.mark.slurm
def test_batch_synthesis_through_slurm_equals_local(tiny_run, tmp_path):
    reason = _slurm_available()
    if reason:
        pytest.skip(reason)
    tmp, _ = tiny_run
    local = tmp / "results"
    clips = sorted(p.parent.name for p in local.glob("clips/clip_*/motion.h5"))  # the demo batch
    assert clips
    # The cluster run starts from the local database with the batch clips removed.
    remote = tmp_path / "results"
    shutil.copytree(local, remote, symlinks=True, copy_function=shutil.copy2)
    for c in clips:
        shutil.rmtree(remote / "clips" / c)
    cfg = _config(tmp_path)
    targets = [str(remote / "clips" / c / "motion.h5") for c in clips]
    r = subprocess.run([SNAKEMAKE, "--profile", "workflow/profiles/slurm", "--configfile", str(cfg),
                        "--jobs", "4", *targets], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-6000:]
    assert "slurm" in (r.stdout + r.stderr).lower()
    for c in clips:
        a_path, b_path = local / "clips" / c / "motion.h5", remote / "clips" / c / "motion.h5"
        with h5py.File(a_path) as a, h5py.File(b_path) as b:
            np.testing.assert_array_equal(a["markers"][()], b["markers"][()])
            np.testing.assert_array_equal(a["head"][()], b["head"][()])


def test_an_unknown_config_key_is_one_line_naming_it_and_its_section(tmp_path):
    cfg = _config(tmp_path, clean__frobnicate=1)
    r = _smk(cfg, "-n", check=False)
    assert r.returncode != 0
    out = r.stdout + r.stderr
    lines = [ln for ln in out.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "clean" in lines[0] and "'frobnicate'" in lines[0], out[-2000:]
    assert "additionalProperties" not in out and len(out.splitlines()) < 10  # not the whole schema


def test_bad_batch_rows_are_reported_when_the_config_is_read_and_left_out(tmp_path):
    (tmp_path / "good.wav").write_bytes(b"RIFF")  # only its existence matters for the DAG
    sheet = tmp_path / "batch.tsv"
    sheet.write_text("clip\taudio\nb_ok\tgood.wav\n../x\tgood.wav\nb_missing\tnope.wav\n")
    cfg = _config(tmp_path, batch__sheet=str(sheet))
    r = _smk(cfg, "-n")  # the DAG builds: no MissingInputException
    out = r.stdout + r.stderr
    assert "row 2 (../x)" in out and "row 3 (b_missing)" in out and "left out" in out
    assert "clips/b_ok/motion.h5" in out and "b_missing/motion.h5" not in out


def test_a_failed_rerun_keeps_the_earlier_good_clip(tiny_run, tmp_path):
    tmp, _ = tiny_run
    demo = tmp / "results" / "capture" / "demo"
    wav = tmp_path / "speech.wav"
    wav.write_bytes((demo / "clip_happy.wav").read_bytes())
    sheet = tmp_path / "batch.tsv"
    row = "clip\taudio\ttranscript\temotion\tintensity\nb_keep\tspeech.wav\t{}\thappy\t1.0\n"
    sheet.write_text(row.format("My brother plays music by the big fountain."))
    cfg = _config(tmp, batch__sheet=str(sheet))
    clip = tmp / "results" / "clips" / "b_keep"
    try:
        _smk(cfg, "--keep-going", str(clip / "motion.h5"))  # (--configfile takes every value up to an option)
        before = {p.name: p.read_bytes() for p in clip.iterdir()}
        wav.write_bytes(b"RIFF....WAVEfmt not really audio")  # the row's audio is now corrupt
        r = _smk(cfg, "--keep-going", str(clip / "motion.h5"), check=False)
    finally:
        _config(tmp)  # restore
    assert r.returncode != 0
    assert {p.name: p.read_bytes() for p in clip.iterdir()} == before, "the good clip was lost"
    log = (tmp / "logs" / "synthesize" / "b_keep.log").read_text().strip().splitlines()
    assert log[-1].startswith("error: ") and "speech.wav" in log[-1]


def test_a_clean_rerun_gives_byte_identical_clip_folders(tiny_run):
    tmp, cfg = tiny_run
    clips = tmp / "results" / "clips"
    clip = next(p for p in sorted(clips.iterdir())
                if (p / "clip.mp4").is_file() and (p / "arkit.csv").is_file())

    def files():
        return {str(p.relative_to(clip)): p.read_bytes() for p in sorted(clip.rglob("*")) if p.is_file()}

    before = files()
    assert any(k.endswith(".exr") for k in before) or any(k.endswith(".png") for k in before)
    targets = [str(clip / n) for n in ("meta.json", "clip.mp4", "arkit.csv")]
    rules = ("synthesize_batch", "synthesize_heldout", "render", "export")
    _smk(cfg, "--keep-going", *targets, "--forcerun", *rules)
    after = files()
    assert after.keys() == before.keys()
    differ = [k for k in before if before[k] != after[k]]
    assert not differ, differ


def test_bad_session_rows_are_reported_when_the_config_is_read_and_left_out(tmp_path):
    cap = tmp_path / "capture"
    cap.mkdir()
    head = "utterance\tsentence\ttranscript\temotion\ttake\tsplit\n"
    rows = ["a1\ts1\thello there\tneutral\t1\ttrain", "a2\ts1\thello there\thappy\t1\ttrain",
            "a3\ts1\thello there\tjoyful\t1\ttrain",  # unknown emotion
            "a4\ts1\thello there\tsad\t1\theldout",  # its C3D is missing
            "a5\ts1\thello there\tsad\t2\theldout"]
    (cap / "sessions.tsv").write_text(head + "\n".join(rows) + "\n")
    for u in ("a1", "a2", "a3", "a5"):
        (cap / f"{u}.c3d").write_bytes(b"")  # only their existence matters for the DAG
    for u in ("a1", "a2", "a3", "a4", "a5"):
        (cap / f"{u}.wav").write_bytes(b"")
    (cap / "face").mkdir()
    for name in ("rest.h5", "face_markers.json", "face.obj"):  # the face the clips render on
        (cap / "face" / name).write_bytes(b"")
    cfg = _config(tmp_path, capture__source="folder", capture__folder=str(cap))
    r = _smk(cfg, "-n")  # the DAG builds
    out = r.stdout + r.stderr
    assert "row 3 (a3): unknown emotion 'joyful'" in out and "row 4 (a4): file 'a4.c3d'" in out
    assert out.count("left out") >= 2
    assert all(f"tracks/{u}.h5" in out for u in ("a1", "a2", "a5"))
    assert "tracks/a3.h5" not in out and "tracks/a4.h5" not in out
    assert "results/session.tsv" in out  # the session as built, read by the stages after cleaning
