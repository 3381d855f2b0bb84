"""Batch sheets: one clip to synthesize per row (TSV: clip, audio[, transcript, emotion,
intensity, spans]; audio paths relative to the sheet's folder).

One reader, :func:`read_batch_sheet`, serves both the workflow (:func:`batch_table`: every
clip and its audio, known before any job runs) and one synthesis job (:func:`batch_row`: the
options of one clip).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from animepipe.errors import InputError

#: the options a row may supply to ``animepipe synthesize``
OPTIONS = ("transcript", "emotion", "intensity", "spans")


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
        Columns clip, audio (paths usable from the workflow's folder).
    """
    if sheet:
        return read_batch_sheet(sheet)[["clip", "audio"]]
    base = Path(default_sheet).parent
    clips = list(demo_clips)
    return pd.DataFrame({"clip": clips, "audio": [os.fspath(base / f"{c}.wav") for c in clips]})


def batch_row(sheet: str | os.PathLike, clip: str) -> dict:
    """One clip's row as {audio, transcript, emotion, intensity (float), spans}, None where empty."""
    df = read_batch_sheet(sheet)
    rows = df[df["clip"] == clip]
    if len(rows) != 1:
        raise InputError(sheet, f"clip {clip!r} is not in the batch sheet")
    r = {k: (v or None) for k, v in rows.iloc[0].items()}
    out = {k: r.get(k) for k in ("audio", *OPTIONS)}
    if out["intensity"] is not None:
        try:
            out["intensity"] = float(out["intensity"])
        except ValueError:
            raise InputError(sheet, f"clip {clip!r}: intensity {r['intensity']!r} is not a number") from None
    return out
