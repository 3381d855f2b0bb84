"""The session sheet: one row per recorded utterance (``data_schemas/sessions.schema.yaml``).

The one reader of the sheet: :func:`read_sheet` checks every row (``animepipe validate``: the
first bad row is an error), :func:`session_rows` the rows a build can use (the workflow, when
it reads the config, and every stage that needs the whole session: a bad row, or one whose files
are missing, is reported and left out, and the rest builds), :func:`sheet_row` only one
utterance's row (the clean stage). All give the same checks and messages for a row.
"""

from __future__ import annotations

import functools
import logging
import os
from pathlib import Path
from typing import Any

import pandas as pd

from animepipe.config import load_schema
from animepipe.errors import InputError
from animepipe.vocab import EMOTIONS

log = logging.getLogger(__name__)

COLUMNS = ["utterance", "sentence", "transcript", "emotion", "take", "split"]


def read_sheet(path: str | os.PathLike, *, check_files: bool = False,
               bad_rows: str = "raise") -> pd.DataFrame:
    """Read and validate a session sheet TSV.

    Every row is checked against the schema; the first bad row raises :class:`InputError`
    naming the sheet, the row number (1 = first data row) and the field. With
    ``check_files`` the capture and audio files must exist inside the sheet's folder.

    Parameters
    ----------
    bad_rows : {"raise", "skip"}
        ``"skip"``: a bad row (and every row of an utterance named twice) is logged as a warning
        and left out instead; a sheet without any good row still raises.

    Returns
    -------
    DataFrame
        One row per utterance, sheet order: :data:`COLUMNS` (``take`` as int), any optional
        columns, and ``c3d`` / ``wav`` (file names; ``{utterance}.c3d`` / ``.wav`` by default).
    """
    if bad_rows not in ("raise", "skip"):
        raise ValueError(f"bad_rows must be 'raise' or 'skip', not {bad_rows!r}")
    path = Path(path)
    df = _read_table(path)
    if df.empty:
        raise InputError(path, "session sheet has no rows")
    skip = bad_rows == "skip"
    rows, left_out = [], []
    for i, rec in enumerate(df.to_dict("records"), start=1):
        try:
            rows.append(_with_files(path, _check_row(path, rec, i), i, check_files))
        except InputError as exc:
            if not skip:
                raise
            left_out.append(exc.message)
    out = pd.DataFrame(rows)
    if not out.empty:
        twice = out["utterance"].duplicated(keep=False)
        if twice.any():
            name = out["utterance"][twice].iloc[0]
            if not skip:
                raise InputError(path, f"utterance {name!r} appears twice")
            left_out += [f"utterance {u!r} appears twice" for u in dict.fromkeys(out["utterance"][twice])]
            out = out[~twice].reset_index(drop=True)
    for msg in left_out:  # reported when the workflow reads its config; the other rows still build
        log.warning("%s: %s: left out", path, msg)
    if out.empty:
        raise InputError(path, f"session sheet has no {'usable ' if left_out else ''}rows")
    return out


def session_rows(path: str | os.PathLike) -> pd.DataFrame:
    """The rows of a session sheet that a build can use: :func:`read_sheet` with the files
    checked and bad rows reported (warnings) and left out. The workflow and every stage that
    reads the whole session use this, so they agree on the utterances."""
    return read_sheet(path, check_files=True, bad_rows="skip")


def write_session(sheet: str | os.PathLike, out: str | os.PathLike) -> int:
    """Write the session as built (:func:`session_rows` of ``sheet``) to ``out`` (TSV, atomic).

    The stages after cleaning read this table, not the capture folder's sheet, so that they use
    the utterances the workflow planned. The capture file columns are dropped: those stages read
    the cleaned tracks and audio, never the capture files. Returns the number of utterances.
    """
    from animepipe.atomic import write_text

    df = session_rows(sheet).drop(columns=["c3d", "wav"])
    write_text(out, df.to_csv(sep="\t", index=False, lineterminator="\n"))
    return len(df)


def _with_files(path: Path, rec: dict[str, Any], number: int, check: bool) -> dict[str, Any]:
    """``rec`` with its c3d and wav file names (``{utterance}.c3d`` / ``.wav`` where the optional
    cell is empty, never the file "nan"); with ``check`` they must exist."""
    for col, ext in (("c3d", ".c3d"), ("wav", ".wav")):
        rec[col] = rec.get(col) or f"{rec['utterance']}{ext}"
        if check:
            try:
                capture_file(path, rec[col])
            except InputError as exc:
                raise InputError(path, f"row {number} ({rec['utterance']}): {exc.message}") from None
    return rec


def sheet_row(sheet: str | os.PathLike, utterance: str) -> dict[str, Any]:
    """The validated sheet row of one utterance, with its files resolved.

    Only this row is checked, so a bad row elsewhere fails only its own utterance.

    Returns
    -------
    dict
        The row's fields (``take`` as int) plus ``c3d_path`` and ``wav_path`` (absolute).
    """
    sheet = Path(sheet)
    df = _read_table(sheet)
    hits = (df["utterance"] == utterance).to_numpy().nonzero()[0]
    if len(hits) == 0:
        raise InputError(sheet, f"no row for utterance {utterance!r}")
    if len(hits) > 1:
        raise InputError(sheet, f"utterance {utterance!r} appears {len(hits)} times")
    i = int(hits[0])
    rec = _check_row(sheet, df.iloc[i].to_dict(), i + 1)
    for col, ext in (("c3d", ".c3d"), ("wav", ".wav")):
        name = rec.get(col) or utterance + ext
        rec[col] = name
        try:
            rec[col + "_path"] = capture_file(sheet, name)
        except InputError as exc:
            raise InputError(sheet, f"row {i + 1} ({utterance}): {exc.message}") from None
    return rec


def capture_file(sheet: str | os.PathLike, name: str) -> Path:
    """Resolve a file named by the sheet: it must exist and lie inside the sheet's folder."""
    base = Path(sheet).resolve().parent
    p = (base / name).resolve()
    if base not in p.parents:
        raise InputError(sheet, f"file {name!r} lies outside the data folder {base}")
    if not p.exists():
        raise InputError(sheet, f"file {name!r} does not exist")
    return p


def _read_table(path: Path) -> pd.DataFrame:
    """The sheet's cells as strings (empty cells ``""``), its fixed columns present."""
    try:
        df = pd.read_csv(path, sep="\t", dtype=str, keep_default_na=False)
    except UnicodeDecodeError:
        raise InputError(path, "cannot read session sheet: not UTF-8 text") from None
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise InputError(path, f"cannot read session sheet: {exc}") from None
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise InputError(path, f"missing columns {missing}")
    return df


def _check_row(path: Path, rec: dict[str, str], number: int) -> dict[str, Any]:
    """One row validated (``number``: 1 = first data row); empty optional cells dropped."""
    rec = {k: v for k, v in rec.items() if v != "" or k in COLUMNS}
    where = f"row {number} ({rec.get('utterance') or '?'})"
    if rec["emotion"] not in EMOTIONS:
        raise InputError(path, f"{where}: unknown emotion {rec['emotion']!r} (known: {', '.join(EMOTIONS)})")
    try:
        rec["take"] = int(rec["take"])
    except ValueError:
        raise InputError(path, f"{where}: take {rec['take']!r} is not an integer") from None
    errors = sorted(_row_validator().iter_errors(rec), key=lambda e: list(e.absolute_path))
    if errors:
        field = "/".join(str(p) for p in errors[0].absolute_path) or "(row)"
        raise InputError(path, f"{where}: {field}: {errors[0].message}")
    return rec


@functools.lru_cache(maxsize=1)
def _row_validator():
    """The session-sheet row schema's validator, built once per process (the YAML parse is slow)."""
    import jsonschema

    schema = load_schema("sessions")
    return jsonschema.validators.validator_for(schema)(schema)
