"""Batch sheets: one clip to synthesize per row (TSV: clip, audio[, transcript, emotion,
intensity, spans]; audio paths relative to the sheet's folder).

One reader, :func:`read_batch_sheet`, serves both the workflow (:func:`batch_table`: every
clip and its audio, known before any job runs) and one synthesis job (:func:`batch_row`: the
options of one clip).
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from animepipe.errors import InputError

log = logging.getLogger(__name__)

#: the options a row may supply to ``animepipe synthesize``
OPTIONS = ("transcript", "emotion", "intensity", "spans")

#: a clip id: a folder name under R/clips (no path separators, no leading dot or dash);
#: ``heldout-`` is the held-out recordings' prefix
CLIP_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def row_problems(df: pd.DataFrame, sheet: str | os.PathLike) -> dict[int, str]:
    """The rows a workflow cannot build, by row index: a bad clip id, no audio, a missing file."""
    bad: dict[int, str] = {}
    for i, (clip, audio) in enumerate(zip(df["clip"], df["audio"])):
        where = f"row {i + 1} ({clip or '?'})"
        if not CLIP_ID.fullmatch(clip) or clip.startswith("heldout-"):
            bad[i] = f"{where}: clip id {clip!r} is not a plain name (letters, digits, '_', '.', '-'; " \
                     "not heldout-...)"
        elif not audio:
            bad[i] = f"{where}: no audio file"
        elif not Path(audio).is_file():
            bad[i] = f"{where}: audio file {audio!r} does not exist"
    return bad


def read_batch_sheet(sheet: str | os.PathLike) -> pd.DataFrame:
    """A batch sheet as strings ("" where empty), its ``audio`` made usable from here.

    Raises
    ------
    InputError
        Unreadable, without columns clip and audio, or a clip named twice.
    """
    try:
        df = pd.read_csv(sheet, sep="\t", dtype=str, keep_default_na=False)
    except UnicodeDecodeError:
        raise InputError(sheet, "cannot read batch sheet: not UTF-8 text") from None
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise InputError(sheet, f"cannot read batch sheet: {exc}") from None
    if not {"clip", "audio"} <= set(df.columns):
        raise InputError(sheet, "a batch sheet needs columns 'clip' and 'audio'")
    df = df.apply(lambda c: c.str.strip())
    dup = df["clip"][df["clip"].duplicated()]
    if len(dup):
        raise InputError(sheet, f"clip {dup.iloc[0]!r} appears twice")
    base = Path(sheet).parent
    df["audio"] = [a if not a or Path(a).is_absolute() else os.fspath(base / a) for a in df["audio"]]
    return df.reset_index(drop=True)


def batch_table(
    *, sheet: str | os.PathLike | None, default_sheet: str | os.PathLike, demo_clips: Sequence[str] = ()
) -> pd.DataFrame:
    """Clips of a batch sheet with their audio paths, known before any job runs.

    Parameters
    ----------
    sheet : path-like, optional
        A batch sheet that exists now.
    default_sheet : path-like
        The simulator's demo sheet (written by a job, so not read here): used with ``demo_clips``.
    demo_clips : sequence of str
        The demo clips' names (their audio is ``{clip}.wav`` beside ``default_sheet``).

    Returns
    -------
    DataFrame
        Columns clip, audio (paths usable from the workflow's folder). Rows of ``sheet`` that
        cannot be built (:func:`row_problems`) are logged as warnings and left out.
    """
    if sheet:
        df = read_batch_sheet(sheet)
        bad = row_problems(df, sheet)
        for msg in bad.values():  # reported when the config is read; the other rows still build
            log.warning("%s: %s: row left out", sheet, msg)
        return df.drop(index=list(bad))[["clip", "audio"]].reset_index(drop=True)
    base = Path(default_sheet).parent
    clips = list(demo_clips)
    return pd.DataFrame({"clip": clips, "audio": [os.fspath(base / f"{c}.wav") for c in clips]})


def batch_row(sheet: str | os.PathLike, clip: str) -> dict:
    """One clip's row as {audio, transcript, emotion, intensity (float), spans}, None where empty."""
    df = read_batch_sheet(sheet)
    rows = df[df["clip"] == clip]
    if len(rows) != 1:
        raise InputError(sheet, f"clip {clip!r} is not in the batch sheet")
    return row_options(sheet, rows.iloc[0].to_dict())


def row_options(sheet: str | os.PathLike, row: dict) -> dict:
    """A row of :func:`read_batch_sheet` as {audio, transcript, emotion, intensity (float), spans}."""
    r = {k: (v or None) for k, v in row.items()}
    out = {k: r.get(k) for k in ("audio", *OPTIONS)}
    if out["intensity"] is not None:
        try:
            out["intensity"] = float(out["intensity"])
        except ValueError:
            raise InputError(sheet, f"clip {r.get('clip')!r}: intensity {r['intensity']!r} "
                                    "is not a number") from None
    return out


#: columns of the batch's result table (``OUTDIR/batch.tsv``)
RESULT_COLUMNS = ("clip", "status", "error", "seconds")


def synthesize_sheet(sheet: str | os.PathLike, *, db, outdir: str | os.PathLike,
                     clips: Sequence[str] | None = None, spans_reader=None,
                     table: str | os.PathLike | None = None, jobs: int = 1,
                     db_config: dict | None = None) -> pd.DataFrame:
    """Synthesize every row of a batch sheet with one open database, one clip after another
    (``jobs`` > 1: in that many worker processes, each opening the database once).

    Each clip's folder ``outdir/<clip>`` (motion.h5, motion.c3d, meta.json) appears whole: a
    new one is written under a temporary name and renamed; in a folder that exists already
    (other outputs of the clip, e.g. its render) the three files are renamed together. A row
    that fails (unreadable audio, a bad option, an error in synthesis) leaves no folder and its
    error goes into the result table; the other rows go on.

    Parameters
    ----------
    sheet : path-like
        The batch sheet (:func:`read_batch_sheet`).
    db : Database
        The loaded database (:meth:`animepipe.synthesis.synthesize.Database.load`).
    outdir : path-like
        Where the clip folders and the result table ``batch.tsv`` go.
    clips : sequence of str, optional
        Only these rows (a chunk of the sheet), in this order; a name not in the sheet fails
        alone like a bad row.
    spans_reader : callable, optional
        Spans text -> list of spans (the CLI's ``--spans`` reader); required for rows with spans.
        With ``jobs`` > 1 it must be a module-level function (it is sent to the workers).
    table : path-like, optional
        Where the result table goes (default ``outdir/batch.tsv``; a chunk of a batch in the
        workflow writes its own).
    jobs : int
        Worker processes (1: this process). Each worker opens the database itself
        (``db.path`` with ``db_config``) and takes the next row when it is done with one, so
        the clips run ``jobs`` at a time; the result table keeps the sheet's order and every
        clip's files are those one process writes (a clip's synthesis depends on its row
        alone). Each worker holds its own copy of the database in memory.
    db_config : dict, optional
        The overrides ``db`` was loaded with (the workers load it the same way).

    Returns
    -------
    DataFrame
        One row per clip: clip, status (``ok`` or ``failed``), error ("" when ok), seconds
        (wall clock of the clip: audio read, synthesis, writing). Also written, atomically, to
        ``table``.
    """
    from animepipe.atomic import atomic_path

    df = read_batch_sheet(sheet)
    by_clip = {str(r["clip"]): r for r in df.to_dict("records")}
    names = list(by_clip) if clips is None else [str(c) for c in clips]
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = max(1, min(int(jobs), len(names)))
    if jobs == 1:
        results = [_clip(clip, sheet=sheet, by_clip=by_clip, db=db, out=out, spans_reader=spans_reader)
                   for clip in names]
    else:
        import multiprocessing

        if db.path is None:
            raise ValueError("a batch in worker processes needs a database loaded from a folder")
        # spawn: a fresh interpreter per worker (no fork of a process whose libraries hold threads)
        ctx = multiprocessing.get_context("spawn")
        init = (os.fspath(sheet), by_clip, os.fspath(db.path), db_config, os.fspath(out), spans_reader,
                logging.getLogger().getEffectiveLevel())
        with ctx.Pool(jobs, initializer=_worker_start, initargs=init) as pool:
            results = list(pool.imap(_worker_clip, names, chunksize=1))  # in the sheet's order
    result = pd.DataFrame(results, columns=list(RESULT_COLUMNS))
    with atomic_path(out / "batch.tsv" if table is None else table) as tmp:
        result.to_csv(tmp, sep="\t", index=False, float_format="%.4f")
    return result


def _clip(clip: str, *, sheet, by_clip: dict, db, out: Path, spans_reader) -> dict:
    """One row of :func:`synthesize_sheet`: synthesized and written, or its error; its result row."""
    import time
    import traceback

    from animepipe.atomic import atomic_dir
    from animepipe.audio import read_audio
    from animepipe.synthesis.synthesize import synthesize, write_synthesis

    t0 = time.perf_counter()
    try:
        if clip not in by_clip:
            raise InputError(sheet, f"clip {clip!r} is not in the batch sheet")
        opts = row_options(sheet, by_clip[clip])
        if not opts["audio"]:
            raise InputError(sheet, f"clip {clip!r}: no audio")
        spans = opts["spans"]
        if spans is not None:
            if spans_reader is None:
                raise InputError(sheet, f"clip {clip!r}: spans given but no reader for them")
            spans = spans_reader(spans)
        audio = read_audio(opts["audio"])
        syn = synthesize(audio, db=db, transcript=opts["transcript"], emotion=opts["emotion"],
                         intensity=1.0 if opts["intensity"] is None else opts["intensity"],
                         spans=spans, name=clip)
        syn.meta["audio"] = str(opts["audio"])
        folder = out / clip
        if folder.is_dir():
            write_synthesis(folder, syn, audio=audio)
        else:
            with atomic_dir(folder) as tmp:
                write_synthesis(tmp, syn, audio=audio)
        status, error = "ok", ""
    except Exception as exc:  # noqa: BLE001 - a bad row fails alone, its error in the table
        status, error = "failed", (str(exc) if isinstance(exc, InputError)
                                   else f"{type(exc).__name__}: {exc}")
        log.error("%s: %s", clip, error)
        log.debug("%s", traceback.format_exc())
    seconds = time.perf_counter() - t0
    log.info("%s: %s in %.2f s", clip, status, seconds)
    return {"clip": clip, "status": status, "error": " ".join(error.split()), "seconds": seconds}


_WORKER: dict = {}


def _worker_start(sheet: str, by_clip: dict, db_path: str, db_config: dict | None, out: str,
                  spans_reader, level: int) -> None:
    """A batch worker process: its logging like the parent's, one thread for the compiled
    search (the workers are the parallelism), the database opened once."""
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    from animepipe.synthesis.synthesize import Database

    _WORKER.update(sheet=sheet, by_clip=by_clip, db=Database.load(db_path, config=db_config),
                   out=Path(out), spans_reader=spans_reader)


def _worker_clip(clip: str) -> dict:
    w = _WORKER
    return _clip(clip, sheet=w["sheet"], by_clip=w["by_clip"], db=w["db"], out=w["out"],
                 spans_reader=w["spans_reader"])


def default_jobs() -> int:
    """The CPUs this process may run on (what the user, ``taskset`` or a cluster job gives it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)
