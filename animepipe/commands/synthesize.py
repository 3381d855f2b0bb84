"""``animepipe synthesize``: facial motion for one clip of speech from a built database;
``animepipe smoother-fit``: learn the smoothing cut-offs of a database;
``animepipe refine-fit``: learn the lip refinement of a database (:mod:`animepipe.synthesis.refine_fit`).

``synthesize`` takes its settings from the database (its manifest); ``--config`` and ``--set``
change settings by name (:func:`animepipe.database.manifest.read_overrides`)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

log = logging.getLogger(__name__)


def add_arguments_synthesize(p: argparse.ArgumentParser) -> None:
    p.add_argument("audio", nargs="?", help="speech (WAV, FLAC, ...); leave out with --sheet alone: the "
                   "whole batch")
    p.add_argument("--transcript", help="what is said (forced alignment); without it: phone recognition")
    p.add_argument("--phones", help="a phoneme table (Parquet from `animepipe align`) instead of aligning")
    p.add_argument("--emotion", help="neutral, happy, sad, angry or frustrated (default: the classifier's)")
    p.add_argument("--intensity", type=float, default=None, help="emotion intensity in [0, 1] (default: 1)")
    p.add_argument(
        "--spans",
        help="emotion per time span: JSON text or a .json file holding a list of "
        "[start_s, end_s, emotion, intensity] (or objects with those keys)",
    )
    p.add_argument("--db", required=True, help="the built database (the workflow's results folder)")
    p.add_argument("--config", help="settings to change from the database's own (its manifest's): the "
                   "keys this config file sets (synthesis, align, prosody)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="change one setting (value as YAML), e.g. synthesis.average_n=3; repeatable")
    p.add_argument("--name", help="clip id used in meta (default: --clip, else the audio file's stem)")
    p.add_argument(
        "--sheet",
        help="a batch sheet (TSV: clip, audio, transcript, emotion, intensity) whose "
        "row --clip supplies the options not given here; without audio and --clip: every row (or the "
        "--clips), in one process, into OUTDIR/<clip>/, with OUTDIR/batch.tsv (clip, status, error, "
        "seconds); exit status 1 when a row failed",
    )
    p.add_argument("--clip", help="the batch sheet row to use")
    p.add_argument("--clips", nargs="+", metavar="CLIP", help="with --sheet alone: only these rows")
    p.add_argument("--table", help="with --sheet alone: the result table (default OUTDIR/batch.tsv)")
    p.add_argument("--jobs", type=int, metavar="N", help="with --sheet alone: clips synthesized N at a "
                   "time in worker processes, each opening the database once (default: the CPUs this "
                   "process may use; 1: in this process)")
    p.add_argument("-o", "--outdir", required=True, help="output folder: motion.h5, motion.c3d, meta.json "
                   "(a batch: one folder per clip)")


def _spans(text: str | None):
    from animepipe.errors import InputError

    if text is None:
        return None
    src = "--spans"
    if not text.lstrip().startswith("["):
        src = text
        try:
            text = Path(text).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(src, f"cannot read spans: {exc}") from None
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise InputError(src, f"spans are not JSON: {exc}") from None
    if not isinstance(data, list):
        raise InputError(src, "spans must be a JSON list")
    out = []
    for s in data:
        if isinstance(s, dict):
            if not {"start", "end", "emotion"} <= set(s):
                raise InputError(src, f"a span lacks {sorted({'start', 'end', 'emotion'} - set(s))}")
            try:
                s = [s["start"], s["end"], s["emotion"], s.get("intensity", 1.0)]
            except KeyError as exc:
                raise InputError(src, f"a span lacks {exc}") from None
        out.append(s)
    return out


def _spans_source(text: str) -> str:
    """What an error about the spans names: their file, or the option for JSON text."""
    return "--spans" if text.lstrip().startswith("[") else text


def run_synthesize(args: argparse.Namespace) -> int:
    from animepipe.audio import read_audio
    from animepipe.database.manifest import read_overrides
    from animepipe.synthesis.synthesize import Database, synthesize, write_synthesis

    if Path(args.outdir).exists() and not Path(args.outdir).is_dir():
        from animepipe.errors import InputError

        raise InputError(args.outdir, "-o names a file: give a folder")  # before any work
    overrides = read_overrides(args.config, args.set) or None
    if args.sheet and args.audio is None and not args.clip:
        return _run_batch(args, overrides)
    if args.audio is None:
        from animepipe.errors import InputError

        raise InputError(None, "give the audio to synthesize (or --sheet alone for a whole batch)")
    if args.clips or args.table or args.jobs is not None:
        from animepipe.errors import InputError

        raise InputError(args.sheet, "--clips, --table and --jobs go with --sheet alone (a batch)")
    if args.sheet or args.clip:
        from animepipe.errors import InputError
        from animepipe.synthesis.batch import batch_row

        if not (args.sheet and args.clip):
            raise InputError(args.sheet, "--sheet and --clip go together")
        row = batch_row(args.sheet, args.clip)
        args.transcript = args.transcript if args.transcript is not None else row.get("transcript")
        args.emotion = args.emotion if args.emotion is not None else row.get("emotion")
        args.spans = args.spans if args.spans is not None else row.get("spans")
        if args.intensity is None:
            args.intensity = row.get("intensity")
        args.name = args.name or args.clip
    if args.intensity is None:
        args.intensity = 1.0
    from animepipe import checks

    audio = read_audio(args.audio)
    checks.speech_audio(audio.samples, path=args.audio)
    spans = None
    if args.spans is not None:
        spans = checks.emotion_spans(_spans(args.spans), duration_s=audio.duration,
                                     source=_spans_source(args.spans))
    phones = None
    if args.phones:
        from animepipe.speech.align import load_phones

        phones = load_phones(args.phones)
        checks.phones_fit(phones, duration_s=audio.duration, path=args.phones)
    db = Database.load(args.db, config=overrides)
    name = args.name or Path(args.audio).stem
    syn = synthesize(
        audio,
        db=db,
        transcript=args.transcript,
        phones=phones,
        emotion=args.emotion,
        intensity=args.intensity,
        spans=spans,
        progress=sys.stderr.isatty(),
        name=name,
    )
    syn.meta["audio"] = str(args.audio)
    write_synthesis(args.outdir, syn, audio=audio)
    c = syn.meta["cost"]
    log.info(
        "%s: %d frames, %d phones, %s jumps, cost %s, emotion %s -> %s",
        name,
        syn.track.n_frames,
        len(syn.meta["phones"]),
        c.get("n_jumps"),
        c.get("cost"),
        syn.meta["emotion"],
        args.outdir,
    )
    return 0


def _run_batch(args: argparse.Namespace, overrides: dict | None) -> int:
    """``--sheet`` alone: the batch in this process, the database opened once."""
    from animepipe.errors import InputError
    from animepipe.synthesis.batch import default_jobs, read_batch_sheet, synthesize_sheet
    from animepipe.synthesis.synthesize import Database

    given = [o for o in ("transcript", "phones", "emotion", "intensity", "spans", "name")
             if getattr(args, o) is not None]
    if given:
        raise InputError(args.sheet, f"a batch takes its options from the sheet, not --{given[0]}")
    jobs = default_jobs() if args.jobs is None else args.jobs
    if jobs < 1:
        raise InputError(None, f"--jobs must be at least 1, got {jobs}")
    read_batch_sheet(args.sheet)  # a sheet that cannot be read fails before the database is opened
    db = Database.load(args.db, config=overrides)  # here too: a bad database fails before any worker
    table = synthesize_sheet(args.sheet, db=db, outdir=args.outdir, clips=args.clips, spans_reader=_spans,
                             table=args.table, jobs=jobs, db_config=overrides)
    failed = table[table["status"] != "ok"]
    log.info("batch: %d clips, %d failed, %.1f s -> %s", len(table), len(failed), table["seconds"].sum(),
             args.table or Path(args.outdir) / "batch.tsv")
    return 1 if len(failed) else 0


def add_arguments_smoother_fit(p: argparse.ArgumentParser) -> None:
    p.add_argument("--db", required=True, help="the built database (reads DB/graph)")
    p.add_argument("--config", help="workflow config (synthesis.smoothing settings)")
    p.add_argument("-o", "--output", required=True, help="smoother JSON (e.g. DB/models/smoother.json)")


def run_smoother_fit(args: argparse.Namespace) -> int:
    from animepipe.config import load_config
    from animepipe.database.graph import AnimeGraph
    from animepipe.layout import Layout
    from animepipe.synthesis.synthesize import fit_smoother

    cfg = load_config(args.config) if args.config else None
    graph = AnimeGraph.load(Layout(args.db).graph_dir)
    sm = fit_smoother(graph, config=cfg)
    sm.save(args.output)
    for g, c in sorted(sm.cutoffs_.items()):
        log.info("%s: cut-offs %s Hz", g, ", ".join(f"{v:.2f}" for v in c))
    return 0


def add_arguments_refine_fit(p: argparse.ArgumentParser) -> None:
    p.add_argument("--db", required=True, help="the built database (graph, models, and the training "
                   "utterances' audio/, phones/, tracks/)")
    p.add_argument("--sheet", required=True, help="session sheet (sentence, emotion and split per utterance)")
    p.add_argument("--config", help="workflow config (synthesis and synthesis.refine settings)")
    p.add_argument("--tracks-dir", help="the training tracks the database was built from (default DB/tracks)")
    p.add_argument("-o", "--output", required=True, help="refinement model (e.g. DB/models/refiner.npz)")


def run_refine_fit(args: argparse.Namespace) -> int:
    from animepipe.capture.sheet import read_sheet
    from animepipe.config import load_config
    from animepipe.synthesis.refine_fit import fit_refiner

    cfg = load_config(args.config) if args.config else None
    ref = fit_refiner(args.db, sheet=read_sheet(args.sheet), config=cfg, tracks_dir=args.tracks_dir)
    ref.save(args.output)
    log.info("refinement: alpha %g chosen; cross-validated lip RMSE %s", ref.alpha_, ref.cv_rmse_)
    print(json.dumps({"alpha": ref.alpha_, "cv_rmse": ref.cv_rmse_, "frames": ref.n_frames_}))
    return 0
