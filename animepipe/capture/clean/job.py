"""One clean job: ingest a capture, clean it, write the four outputs all or none."""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Sequence

from animepipe.atomic import atomic_path, write_text
from animepipe.audio import write_wav
from animepipe.capture.clean.pipeline import CleanParams, clean_track
from animepipe.capture.clean.qc import concat_qc, plot_png, qc_text
from animepipe.capture.ingest import ingest

log = logging.getLogger(__name__)


def clean_utterance(
    c3d: str | os.PathLike,
    wav: str | os.PathLike,
    *,
    cfg: dict,
    sheet: str | os.PathLike,
    utterance: str,
    track_out: str | os.PathLike,
    audio_out: str | os.PathLike,
    qc_out: str | os.PathLike,
    plot_out: str | os.PathLike | None = None,
) -> dict:
    """Ingest, check and clean one utterance; write track, 16 kHz audio, QC row and QC plot.

    Every input check runs before anything is written, and the outputs are renamed into place
    together at the end, so a failure leaves none of them.

    Returns
    -------
    dict
        The QC row.
    """
    cap = ingest(c3d, wav, cfg=cfg, sheet=sheet, utterance=utterance)
    raw = cap.track
    cleaned, rep = clean_track(raw, params=CleanParams.from_config(cfg))
    swaps = [[raw.names[s.a], raw.names[s.b], int(s.start), int(s.end)] for s in rep.swaps]
    cleaned.meta = {**raw.meta, "swaps_repaired": swaps, "audio_offset_ms": cap.facts["audio_offset_ms"]}
    row = {k: raw.meta[k] for k in ("utterance", "emotion", "take", "split")}
    row.update(rep.values)
    row.update(cap.facts)
    png = None
    if plot_out is not None:
        png = plot_png(
            raw.markers,
            cleaned.world(),
            cleaned.markers,
            rep.filled,
            names=raw.names,
            rate=raw.rate,
            title=f"{utterance} ({raw.meta['emotion']}, take {raw.meta['take']}): "
            f"{row['gap_percent']:.2f}% gaps, {row['swaps_repaired']} swaps, "
            f"rigid fit {row['rigid_rms_mm']:.2f} mm",
        )
    with contextlib.ExitStack() as stack:
        t_track = stack.enter_context(atomic_path(track_out))
        t_audio = stack.enter_context(atomic_path(audio_out))
        t_qc = stack.enter_context(atomic_path(qc_out))
        cleaned.save(t_track)
        write_wav(t_audio, cap.audio)
        t_qc.write_text(qc_text(row), encoding="utf-8")
        if png is not None:
            stack.enter_context(atomic_path(plot_out)).write_bytes(png)
    log.info(
        "%s: %s",
        utterance,
        ", ".join(
            f"{k}={row[k]}"
            for k in (
                "gap_percent",
                "frames_filled",
                "spikes_removed",
                "swaps_repaired",
                "rigid_rms_mm",
                "audio_offset_ms",
            )
        ),
    )
    return row


def qc_table(paths: Sequence[str | os.PathLike], out: str | os.PathLike) -> int:
    """Concatenate per-utterance QC rows into one TSV; returns the number of rows."""
    df = concat_qc(paths)
    write_text(out, df.to_csv(sep="\t", index=False))
    return len(df)


__all__ = ["clean_utterance", "qc_table"]
