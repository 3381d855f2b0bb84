"""The session sheet: one row per recorded utterance (``data_schemas/sessions.schema.yaml``)."""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd

from animepipe.config import validate
from animepipe.errors import InputError

COLUMNS = ["utterance", "sentence", "transcript", "emotion", "take", "split"]


def read_sheet(path: str | os.PathLike, *, check_files: bool = False) -> pd.DataFrame:
    """Read and validate a session sheet TSV.

    Every row is checked against the schema; the first bad row raises :class:`InputError`
    naming the sheet, the row number (1 = first data row) and the field. With
    ``check_files`` the capture and audio files must exist inside the sheet's folder.
    """
    path = Path(path)
    try:
        df = pd.read_csv(path, sep="\t", dtype=str, keep_default_na=False)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise InputError(path, f"cannot read session sheet: {exc}") from None
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise InputError(path, f"missing columns {missing}")
    rows = []
    for i, rec in enumerate(df.to_dict("records"), start=1):
        rec = {k: v for k, v in rec.items() if v != "" or k in COLUMNS}
        try:
            rec["take"] = int(rec["take"])
        except ValueError:
            raise InputError(path, f"row {i}: take {rec['take']!r} is not an integer") from None
        try:
            validate(rec, "sessions", source=path, set_defaults=False)
        except InputError as exc:
            raise InputError(path, f"row {i} ({rec.get('utterance', '?')}): {exc.message}") from None
        rows.append(rec)
    out = pd.DataFrame(rows)
    if out.empty:
        raise InputError(path, "session sheet has no rows")
    dup = out["utterance"][out["utterance"].duplicated()]
    if len(dup):
        raise InputError(path, f"utterance {dup.iloc[0]!r} appears twice")
    for col, ext in (("c3d", ".c3d"), ("wav", ".wav")):
        if col not in out:
            out[col] = out["utterance"] + ext
        out[col] = out[col].where(out[col].astype(bool), out["utterance"] + ext)
    if check_files:
        for rec in out.to_dict("records"):
            for col in ("c3d", "wav"):
                capture_file(path, rec[col])
    return out


def capture_file(sheet: str | os.PathLike, name: str) -> Path:
    """Resolve a file named by the sheet: it must exist and lie inside the sheet's folder."""
    base = Path(sheet).resolve().parent
    p = (base / name).resolve()
    if base not in p.parents:
        raise InputError(sheet, f"file {name!r} lies outside the data folder {base}")
    if not p.exists():
        raise InputError(sheet, f"file {name!r} does not exist")
    return p
