"""Quality control of cleaning: the one-row QC table per utterance, the table of all, the QC plot."""

from __future__ import annotations

import io
import os
from collections.abc import Sequence

import numpy as np

from animepipe.errors import InputError

#: Leading QC columns, in order; any further facts follow.
QC_COLUMNS = (
    "utterance",
    "emotion",
    "take",
    "split",
    "n_frames",
    "n_markers",
    "rate_hz",
    "gap_percent",
    "gaps",
    "frames_filled",
    "gaps_spline",
    "gaps_lowrank",
    "gaps_local",
    "gaps_over_max",
    "longest_gap_s",
    "frames_bridged",
    "spikes_removed",
    "swaps_repaired",
    "swap_frames",
    "rigid_rms_mm",
    "rigid_max_mm",
    "rigid_final_rms_mm",
    "head_outliers",
    "head_unfitted_frames",
    "lowrank_rank",
    "audio_source",
    "audio_channels",
    "audio_rate_in",
    "audio_offset_ms",
    "audio_corr",
    "audio_duration_s",
    "motion_duration_s",
    "av_mismatch_s",
    "warnings",
)


def qc_text(row: dict) -> str:
    """A one-row TSV (header + values) of QC facts, columns in :data:`QC_COLUMNS` order first."""
    cols = [c for c in QC_COLUMNS if c in row] + sorted(c for c in row if c not in QC_COLUMNS)

    def fmt(v) -> str:
        if isinstance(v, float):
            return "nan" if np.isnan(v) else repr(round(v, 6))
        return str(v).replace("\t", " ").replace("\n", " ")

    return "\t".join(cols) + "\n" + "\t".join(fmt(row[c]) for c in cols) + "\n"


def concat_qc(paths: Sequence[str | os.PathLike]):
    """The QC rows of many utterances as one DataFrame (columns of the first file first)."""
    import pandas as pd

    frames = []
    for p in paths:
        try:
            frames.append(pd.read_csv(p, sep="\t", dtype=str, keep_default_na=False))
        except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
            raise InputError(p, f"cannot read QC table: {exc}") from None
        if "utterance" not in frames[-1].columns:
            raise InputError(p, "not a QC table: no utterance column")
    if not frames:
        raise InputError(None, "no QC tables given")
    return pd.concat(frames, ignore_index=True, sort=False).fillna("")


def plot_png(
    raw: np.ndarray,
    world: np.ndarray,
    head_coords: np.ndarray,
    filled: np.ndarray,
    *,
    names: Sequence[str],
    rate: float,
    title: str,
    n_markers: int = 4,
) -> bytes:
    """QC figure: a few marker trajectories before and after cleaning, as PNG bytes.

    Parameters
    ----------
    raw : ndarray, shape (n_frames, n_markers, 3)
        Raw world positions (NaN gaps), mm.
    world : ndarray, shape (n_frames, n_markers, 3)
        Cleaned world positions, mm.
    head_coords : ndarray, shape (n_frames, n_markers, 3)
        Cleaned positions in head coordinates, mm.
    filled : ndarray of bool, shape (n_frames, n_markers)
        Frames that were filled (gaps, spikes).
    names : list of str
    rate : float
    title : str
    n_markers : int
        How many markers to show: those with the most filled frames, then the most moving.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f, m, _ = raw.shape
    motion = np.nan_to_num(np.nanstd(head_coords, axis=0).sum(axis=1))
    order = np.lexsort((-motion, -filled.sum(axis=0)))
    show = list(order[: min(n_markers, m)])
    t = np.arange(f) / rate
    fig, axes = plt.subplots(len(show), 2, figsize=(11, 2.2 * len(show)), squeeze=False, sharex=True)
    for row, j in enumerate(show):
        ax = axes[row, 0]
        for d, col in zip(range(3), ("tab:red", "tab:green", "tab:blue")):
            base = np.nanmedian(world[:, j, d])
            ax.plot(t, raw[:, j, d] - base, ".", ms=2, color="0.6")
            ax.plot(t, world[:, j, d] - base, "-", lw=1, color=col, label="xyz"[d])
        _shade(ax, t, filled[:, j])
        ax.set_ylabel(f"{names[j]}\nmm")
        ax = axes[row, 1]
        for d, col in zip(range(3), ("tab:red", "tab:green", "tab:blue")):
            ax.plot(t, head_coords[:, j, d] - np.median(head_coords[:, j, d]), "-", lw=1, color=col)
        _shade(ax, t, filled[:, j])
    axes[0, 0].set_title("world: raw (grey) and cleaned; filled frames shaded")
    axes[0, 1].set_title("head coordinates (rigid head motion removed)")
    axes[0, 0].legend(loc="upper right", fontsize=7, ncol=3)
    for ax in axes[-1]:
        ax.set_xlabel("s")
    fig.suptitle(title)
    fig.subplots_adjust(
        left=0.09, right=0.98, top=0.9, bottom=0.08, hspace=0.15, wspace=0.15
    )  # tight_layout is slow
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    return buf.getvalue()


def _shade(ax, t: np.ndarray, mask: np.ndarray) -> None:
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    dt = t[1] - t[0] if len(t) > 1 else 1.0
    for s, e in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
        ax.axvspan(t[s] - dt / 2, t[e - 1] + dt / 2, color="orange", alpha=0.25, lw=0)
