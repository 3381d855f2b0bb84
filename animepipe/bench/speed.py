"""``animepipe bench speed``: the user's path, whole processes, one clip and a batch (issue 17).

On a built database (``--db DIR``, default ``results``; when it has no graph, the ``tiny``
preset is built in ``--workdir`` as ``bench synth`` builds its database, with its smoother and
manifest), real speech (RAVDESS clips of ``--shared``, their two statements as transcripts,
back to back to 10 s and 60 s; without the shared folder, the database's own training audio
and the session sheet's transcripts):

- ``rtf_{transcript,no_transcript}_{10s,60s}``: audio seconds / wall-clock seconds of one
  ``animepipe synthesize clip.wav --db DB -o OUT`` process (interpreter start, imports, the
  database opened, every step, the outputs written), with ``--transcript`` and without
  (phone recognition); ``wall_s_*`` the wall clock, ``cpu_s_*`` its CPU seconds (user +
  system: what a loaded machine changes least), ``peak_rss_mb_*`` the process's peak
  memory, ``share_*`` each part's share of the wall clock (the step times the process logs,
  :func:`step_times`; ``other``: interpreter start, imports, opening the database, writing);
- ``startup_s``: wall clock of a process that imports the synthesis package and opens the
  database (interpreter start included), the best of three;
- ``batch100_rtf_no_transcript``: audio seconds / wall clock of one ``animepipe synthesize
  --sheet batch.tsv --jobs N`` process over 100 clips without transcripts (``--quick``: 20),
  ``N`` (``batch_jobs``) the CPUs the bench may use (``--jobs`` to choose);
- ``search_s_10s_10x_graph``, ``peak_rss_mb_10x_graph``: the graph search of 10 s of speech
  (phones given) on a graph of ten times the paper preset's ~10,000 nodes, made by tiling the
  database's graph with small deterministic perturbations (0.5 % of each column's spread) of
  every curve (:func:`tile_graph`), in a fresh process (its peak memory), the better of two
  searches (the first also loads the compiled search from numba's cache);
  ``search_s_10s_10x_graph_first`` the first; ``graph_nodes_10x`` its nodes.

``--against DIR`` runs the clip processes and the start-up with the code of another checkout
(e.g. the commit before a change) in the same run as well, keys ending in ``_against``: on a
loaded machine only figures of the same run compare. Goals (2 cores): one clip without a
transcript >= 10x real time, with one >= 30x; start-up <= 0.5 s; the batch >= 40x; the 10x
graph's search <= 1 s per 10 s of speech.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

GOALS = {
    "rtf_no_transcript_10s": 10.0,
    "rtf_transcript_10s": 30.0,
    "startup_s": 0.5,
    "batch100_rtf_no_transcript": 40.0,
    "search_s_10s_10x_graph": 1.0,
}
#: the paper preset's graph size (nodes), which the scale test multiplies by ten
PAPER_NODES = 10_000
#: RAVDESS statements (field 5 of the file name)
RAVDESS_STATEMENTS = {"01": "Kids are talking by the door.", "02": "Dogs are sitting by the door."}
PARTS = ("phonemes", "prosody", "emotion", "search", "post-processing", "markers")


# ------------------------------------------------------------------ inputs
def database(args, work: Path) -> Path:
    """``--db`` when it holds a graph, else the tiny preset built in ``work`` (cached)."""
    from animepipe.layout import Layout

    db = Path(getattr(args, "db", None) or "results")
    if Path(Layout(db).db("curves")).exists():
        return db
    from animepipe.bench.synth import build_demo_db
    from animepipe.config import load_config
    from animepipe.database.graph import AnimeGraph
    from animepipe.database.manifest import write_manifest
    from animepipe.synthesis.synthesize import fit_smoother

    log.info("%s has no database: building the tiny preset in %s", db, work)
    cfg = load_config(args.config)
    r, _ = build_demo_db(work / "db", cfg=cfg, config_path=args.config, preset="tiny")
    lay = Layout(r)
    if not Path(lay.manifest).exists():
        fit_smoother(AnimeGraph.load(lay.graph_dir), config=cfg).save(lay.db("smoother"))
        write_manifest(r, config=cfg)
    return r


def speech_clips(shared: Path | None, db: Path) -> list[tuple[Path, str]]:
    """Real speech clips with their transcripts: RAVDESS from ``shared``, else the database's own."""
    rav = None if shared is None else shared / "real" / "ravdess16k"
    if rav is not None and rav.is_dir():
        out = []
        for p in sorted(rav.glob("Actor_*/*.flac")):
            f = p.stem.split("-")
            if len(f) == 7 and f[4] in RAVDESS_STATEMENTS:
                out.append((p, RAVDESS_STATEMENTS[f[4]]))
        # every actor in turn, so that consecutive clips differ in speaker
        by_actor: dict[str, list] = {}
        for p, t in out:
            by_actor.setdefault(p.parent.name, []).append((p, t))
        mixed = [c for group in zip(*by_actor.values()) for c in group]
        if mixed:
            return mixed
    from animepipe.capture.sheet import read_sheet
    from animepipe.layout import Layout

    lay = Layout(db)
    sheet = read_sheet(lay.capture_sheet())
    return [(Path(lay.audio(u)), str(t)) for u, t in zip(sheet["utterance"], sheet["transcript"])
            if Path(lay.audio(u)).exists()]


def long_clip(clips: list[tuple[Path, str]], seconds: float, out: Path) -> tuple[Path, str, float]:
    """Whole clips back to back (16 kHz mono) until at least ``seconds``: the WAV, its transcript,
    its duration (the real-time factors use the duration)."""
    from animepipe.audio import Audio, read_audio, write_wav

    parts, words, t, k = [], [], 0.0, 0
    while t < seconds:  # whole sentences only (the transcript must match): at least ``seconds``
        p, text = clips[k % len(clips)]
        a = read_audio(p).mono().resample(16000)
        parts.append(a.samples)
        words.append(text)
        t += a.duration
        k += 1
    audio = Audio(np.concatenate(parts), 16000)
    write_wav(out, audio)
    return out, " ".join(words), audio.duration


# ------------------------------------------------------------------ processes
def _env(code: Path | None) -> dict:
    env = dict(os.environ)
    if code is not None:
        env["PYTHONPATH"] = str(code)
    return env


def run_process(cmd: list[str], *, code: Path | None,
                cpu: list | None = None) -> tuple[float, float, int, str]:
    """Run ``cmd``: (wall s, its own peak RSS MiB, exit status, its stderr); ``cpu``, when
    given, gets the CPU seconds (user + system) of the process and of the children it waited for."""
    import tempfile

    with tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        # cwd: ``python -m`` puts the working folder first on sys.path, before PYTHONPATH
        p = subprocess.Popen(cmd, env=_env(code), cwd=str(code) if code is not None else None,
                             stdout=subprocess.DEVNULL, stderr=err)
        _, status, ru = os.wait4(p.pid, 0)  # this child's own rusage (not the children's maximum)
        wall = time.perf_counter() - t0
        if cpu is not None:
            cpu.append(ru.ru_utime + ru.ru_stime)
        p.returncode = os.waitstatus_to_exitcode(status)
        err.seek(0)
        text = err.read().decode(errors="replace")
    return wall, ru.ru_maxrss / 1024.0, p.returncode, text


def clip_figures(wav: Path, transcript: str | None, duration: float, *, db: Path, out: Path,
                 code: Path | None) -> dict:
    """One whole ``animepipe synthesize`` process: wall clock, RTF, peak memory, shares."""
    cmd = [sys.executable, "-m", "animepipe", "synthesize", str(wav), "--db", str(db), "-o", str(out)]
    if transcript:
        cmd[5:5] = ["--transcript", transcript]
    cpu: list = []
    wall, rss, rc, err = run_process(cmd, code=code, cpu=cpu)
    if rc != 0:
        raise RuntimeError(f"synthesize failed ({rc}): {err[-2000:]}")
    timings = step_times(err)
    shares = {k: float(timings.get(k, 0.0)) / wall for k in PARTS}
    shares["other"] = max(0.0, 1.0 - sum(shares.values()))
    return {"wall_s": round(wall, 3), "rtf": round(duration / wall, 2), "peak_rss_mb": round(rss, 1),
            "cpu_s": round(cpu[0], 3),
            "share": {k: round(v, 3) for k, v in shares.items()}}


def step_times(log_text: str) -> dict[str, float]:
    """The step times of the last ``<name>: step times phonemes 0.12 s, ...`` line of a
    synthesize process's log (meta.json holds no run times: reruns give the same bytes)."""
    import re

    lines = [ln for ln in log_text.splitlines() if ": step times " in ln]
    if not lines:
        return {}
    return {m.group(1): float(m.group(2))
            for m in re.finditer(r"([A-Za-z-]+) ([0-9.]+) s", lines[-1].split(": step times ", 1)[1])}


def startup_seconds(db: Path, *, code: Path | None, repeat: int = 3) -> float:
    """Best wall clock of a process that imports synthesis and opens the database."""
    src = ("import sys; from animepipe.synthesis.synthesize import Database; "
           f"Database.load({str(db)!r})")
    best = None
    for _ in range(repeat):
        wall, _, rc, err = run_process([sys.executable, "-c", src], code=code)
        if rc != 0:
            raise RuntimeError(f"start-up failed: {err[-2000:]}")
        best = wall if best is None else min(best, wall)
    return float(best)


def _cpus() -> int:
    from animepipe.synthesis.batch import default_jobs

    return default_jobs()


# ------------------------------------------------------------------ the 10x graph
def tile_graph(graph, *, copies: int, seed: int = 0, jitter: float = 0.005):
    """``copies`` copies of ``graph`` side by side, each copy's curves perturbed.

    Copy k's utterances are renamed ``<utt>~k``; edges stay within a copy; every curve row
    (node and context curves, motion and prosody) gets Gaussian noise of ``jitter`` times the
    column's standard deviation (copy 0 included, seed ``seed``), so that no two candidates
    tie and the search does the work of a graph that size.
    """
    import pandas as pd

    from animepipe.database.graph import PROSODY, AnimeGraph

    rng = np.random.default_rng(seed)
    graph.load_context()
    n, rows, urows = len(graph), int(graph.offsets[-1]), int(graph.context_offsets[-1])
    names = (*graph.groups, PROSODY)

    def tiled(arr: np.ndarray, m: int) -> np.ndarray:
        sd = arr.std(axis=0, keepdims=True) * jitter
        return np.tile(arr, (copies, 1)) + rng.standard_normal((m * copies, arr.shape[1])) * sd

    curves = {g: tiled(graph.curve(g), rows) for g in names}
    context = {g: tiled(graph._ctx(g), urows) for g in names}
    nodes = []
    for k in range(copies):
        d = graph.nodes.copy()
        d["utterance"] = d["utterance"].astype(str) + f"~{k}"
        for col in ("prev", "next"):
            x = d[col].to_numpy(dtype=np.int64)
            d[col] = np.where(x >= 0, x + k * n, -1)
        nodes.append(d)
    table = pd.concat(nodes, ignore_index=True)
    table["node_id"] = np.arange(len(table))
    offsets = np.concatenate([graph.offsets[:-1] + k * rows for k in range(copies)] + [[rows * copies]])
    coff = np.concatenate([graph.context_offsets[:-1] + k * urows for k in range(copies)]
                          + [[urows * copies]])
    utts = [f"{u}~{k}" for k in range(copies) for u in graph.utterances]
    return AnimeGraph(nodes=table, curves=curves, offsets=offsets, context=context, context_offsets=coff,
                      utterances=utts, rate=graph.rate, model=graph.model,
                      min_candidates=graph.min_candidates)


def search_10x(db: Path, wav: Path, transcript: str, *, nodes: int, repeat: int = 2) -> dict:
    """In this process: the database's graph tiled to ``nodes``, the search of ``wav``'s phones."""
    import dataclasses

    from animepipe.audio import read_audio
    from animepipe.bench._util import peak_rss_mb
    from animepipe.speech.align import align
    from animepipe.synthesis.synthesize import Database, synthesize

    base = Database.load(db)
    audio = read_audio(wav)
    phones = align(audio.mono().resample(16000), transcript, utterance="speed", config=base.config)
    copies = max(1, int(np.ceil(nodes / len(base.graph))))
    t0 = time.perf_counter()
    big = dataclasses.replace(base, graph=tile_graph(base.graph, copies=copies), _views={})
    build_s = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        syn = synthesize(audio, db=big, phones=phones, name="speed")
        times.append(float(syn.timings["search"]))
    scale = 10.0 / audio.duration
    return {"search_s_10s_10x_graph": round(min(times) * scale, 4),
            "search_s_10s_10x_graph_first": round(times[0] * scale, 4),
            "peak_rss_mb_10x_graph": round(peak_rss_mb(), 1),
            "graph_nodes_10x": len(big.graph), "graph_build_s_10x": round(build_s, 2),
            "search_input_s_10x": round(audio.duration, 2)}


# ------------------------------------------------------------------ the benchmark
def run(args) -> dict:
    from animepipe.bench._util import shared_data, workdir

    against = Path(args.against).resolve() if getattr(args, "against", None) else None
    with workdir(args.workdir) as work:
        work = Path(work).resolve()
        db = database(args, work).resolve()
        clips = speech_clips(shared_data(args.shared), db)
        if not clips:
            raise RuntimeError("no speech: neither the shared RAVDESS clips nor the database's audio")
        fig: dict = {"db": str(db), "speech": "ravdess" if "ravdess" in str(clips[0][0]) else "database"}
        inputs = {s: long_clip(clips, s, work / f"speech_{s}s.wav") for s in (10, 60)}
        code_self = Path(__file__).resolve().parents[2]
        for tag, code in [("", code_self)] + ([("_against", against)] if against else []):
            fig[f"startup_s{tag}"] = round(startup_seconds(db, code=code), 3)
            for s, (wav, text, dur) in inputs.items():
                for kind, tr in (("transcript", text), ("no_transcript", None)):
                    if s == 60 and kind == "transcript" and args.quick:
                        continue
                    f = clip_figures(wav, tr, dur, db=db, out=work / f"out{tag}_{kind}_{s}s", code=code)
                    fig[f"rtf_{kind}_{s}s{tag}"] = f["rtf"]
                    fig[f"wall_s_{kind}_{s}s{tag}"] = f["wall_s"]
                    fig[f"peak_rss_mb_{kind}_{s}s{tag}"] = f["peak_rss_mb"]
                    fig[f"cpu_s_{kind}_{s}s{tag}"] = f["cpu_s"]
                    fig[f"share_{kind}_{s}s{tag}"] = f["share"]
            fig[f"input_s_10s{tag}"], fig[f"input_s_60s{tag}"] = (round(inputs[s][2], 2) for s in (10, 60))
        # the batch: one process, the database opened once, clips without transcripts
        n = 20 if args.quick else 100
        import pandas as pd

        from animepipe.audio import read_audio

        rows = [clips[k % len(clips)] for k in range(n)]
        pd.DataFrame({"clip": [f"b{k:03d}" for k in range(n)], "audio": [str(p) for p, _ in rows]}).to_csv(
            work / "batch.tsv", sep="\t", index=False)
        total = sum(read_audio(p).duration for p, _ in rows)
        jobs = int(getattr(args, "jobs", None) or 0) or _cpus()
        cmd = [sys.executable, "-m", "animepipe", "synthesize", "--sheet", str(work / "batch.tsv"),
               "--jobs", str(jobs), "--db", str(db), "-o", str(work / "batch")]
        cpu = []
        wall, rss, rc, err = run_process(cmd, code=code_self, cpu=cpu)
        if rc != 0:
            raise RuntimeError(f"batch failed ({rc}): {err[-2000:]}")
        fig["batch_cpu_s"] = round(cpu[0], 2)  # the workers' included
        fig["batch100_rtf_no_transcript"] = round(total / wall, 2)
        fig["batch_clips"], fig["batch_audio_s"], fig["batch_wall_s"] = n, round(total, 1), round(wall, 2)
        fig["batch_peak_rss_mb"] = round(rss, 1)  # the parent's (each worker holds its own database)
        fig["batch_jobs"] = jobs
        # the 10x graph, in a fresh process for its peak memory
        wav, text, _ = inputs[10]
        src = ("import json, sys; from pathlib import Path; from animepipe.bench.speed import search_10x; "
               f"print(json.dumps(search_10x(Path({str(db)!r}), Path({str(wav)!r}), {text!r}, "
               f"nodes={10 * PAPER_NODES})))")
        p = subprocess.run([sys.executable, "-c", src], env=_env(code_self), capture_output=True, text=True)
        if p.returncode != 0:
            raise RuntimeError(f"10x graph search failed: {p.stderr[-2000:]}")
        fig.update(json.loads(p.stdout.strip().splitlines()[-1]))
        fig["goals"] = GOALS
        fig["cores"] = os.cpu_count()
        fig["load_average_1min"] = round(os.getloadavg()[0], 2)
    return fig
