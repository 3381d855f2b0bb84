"""Regression runs: gather held-out metrics into one table and compare with a reference.

A metrics source is a TSV with columns ``metric`` and ``value`` or a JSON object of
``{metric: number}``. The reference table (``config/reference/{preset}.tsv``) has columns
``metric``, ``reference``, ``tolerance`` and ``better`` (``lower`` or ``higher``); a metric
fails when it is worse than its reference by more than its tolerance, or is missing.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pandas as pd

from animepipe.errors import InputError


def read_metrics(path: str | os.PathLike) -> pd.DataFrame:
    """One source as a DataFrame with columns metric, value, source."""
    path = Path(path)
    try:
        if path.suffix == ".json":
            data = json.loads(path.read_text())
            rows = [(k, float(v)) for k, v in data.items()
                    if isinstance(v, int | float) and not isinstance(v, bool)]
            df = pd.DataFrame(rows, columns=["metric", "value"])
        else:
            df = pd.read_csv(path, sep="\t")
            if {"setting", "kernel", "n_cepstrum", "accuracy"} <= set(df.columns):
                df = table1_metrics(df)
            if not {"metric", "value"} <= set(df.columns):
                raise InputError(path, "a metrics table needs columns 'metric' and 'value'")
            df = df[["metric", "value"]].astype({"metric": str, "value": float})
    except (OSError, ValueError) as exc:
        raise InputError(path, f"cannot read metrics: {exc}") from None
    df["source"] = path.name
    return df


def table1_metrics(table: pd.DataFrame) -> pd.DataFrame:
    """The classifier's Table I (setting, kernel, n_cepstrum, accuracy) as metric rows named
    ``classify_<setting>_<kernel>_<n_cepstrum>``."""
    names = ("classify_" + table["setting"].astype(str) + "_" + table["kernel"].astype(str) + "_"
             + table["n_cepstrum"].astype(str))
    return pd.DataFrame({"metric": names, "value": table["accuracy"].astype(float)})


def gather(paths: list[str | os.PathLike]) -> pd.DataFrame:
    """All sources in one table; a metric named twice is an error."""
    df = pd.concat([read_metrics(p) for p in paths], ignore_index=True)
    dup = df["metric"][df["metric"].duplicated()]
    if len(dup):
        raise InputError(paths[0], f"metric {dup.iloc[0]!r} is reported by more than one source")
    return df


def compare(metrics: pd.DataFrame, reference: pd.DataFrame) -> pd.DataFrame:
    """Join metrics with the reference and judge each one.

    Returns the reference rows with columns value, limit and status (``ok``, ``worse`` or
    ``missing``), in the reference's order.
    """
    out = reference.merge(metrics[["metric", "value"]], on="metric", how="left")
    lower = out["better"].str.lower() == "lower"
    out["limit"] = out["reference"] + out["tolerance"].where(lower, -out["tolerance"])
    worse = (out["value"] > out["limit"]).where(lower, out["value"] < out["limit"])
    out["status"] = "ok"
    out.loc[worse, "status"] = "worse"
    out.loc[out["value"].isna() | out["value"].map(lambda v: isinstance(v, float) and math.isinf(v)),
            "status"] = "missing"
    return out


def read_reference(path: str | os.PathLike) -> pd.DataFrame:
    """The reference table, checked for its columns and ``better`` values."""
    try:
        ref = pd.read_csv(path, sep="\t", comment="#")
    except (OSError, ValueError) as exc:
        raise InputError(path, f"cannot read reference metrics: {exc}") from None
    need = {"metric", "reference", "tolerance", "better"}
    if not need <= set(ref.columns):
        raise InputError(path, f"reference table needs columns {sorted(need)}")
    bad = ref.loc[~ref["better"].str.lower().isin(["lower", "higher"]), "metric"]
    if len(bad):
        raise InputError(path, f"metric {bad.iloc[0]!r}: better must be 'lower' or 'higher'")
    return ref


def failures(judged: pd.DataFrame) -> list[str]:
    """One line per failing metric: name, value, reference and limit."""
    lines = []
    for r in judged.itertuples():
        if r.status == "missing":
            lines.append(f"{r.metric}: missing (reference {r.reference:g})")
        elif r.status == "worse":
            lines.append(f"{r.metric}: {r.value:.4g} is worse than the reference {r.reference:.4g} "
                         f"(limit {r.limit:.4g}, {r.better} is better)")
    return lines
