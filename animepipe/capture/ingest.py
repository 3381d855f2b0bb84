"""Ingest one capture: the sheet row, the C3D markers, the audio; every input check of the clean stage.

Everything that can be wrong with a capture is found here, before any output is written, and
raised as :class:`~animepipe.errors.InputError` naming the file and the problem:

- the sheet row: absent, a bad field (an unknown emotion, ...), a file that is missing or lies
  outside the data folder (only this utterance's row is checked, so one bad row does not stop
  the other utterances);
- the C3D: truncated or corrupt; a marker the config names but the file lacks; a marker missing
  in more than ``markers.max_gap_share`` of the frames; a frame rate other than the session's;
  NaN or infinite coordinates outside gaps (a gap is a frame where all three are NaN);
  coordinates that cannot be a face in millimetres (:mod:`animepipe.capture.plausibility`: a
  face smaller than ``clean.min_face_mm`` or larger than ``clean.max_face_mm``, a marker
  farther than ``clean.max_marker_distance_mm`` from the others, frequent impossible jumps);
- the audio: silent, clipped (more than ``clean.max_clipped_share`` of the samples at full
  scale; above ``clean.warn_clipped_share`` a
  warning), or longer or shorter than the motion by more than
  ``clean.max_av_mismatch_s``; stereo is mixed down with a warning. When the C3D also carries
  the audio on an analog channel, the two are cross-correlated: the offset is reported (and the
  WAV shifted onto the motion's clock), and audio that does not match is rejected.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from animepipe.audio import Audio, read_audio
from animepipe.capture.sheet import sheet_row
from animepipe.config import marker_groups
from animepipe.errors import InputError
from animepipe.params import known_fields
from animepipe.track import Track

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class IngestParams:
    """Input checks and audio settings (config sections ``clean`` and ``markers``)."""

    frame_rate: float | None = 120.0
    max_gap_share: float = 0.7
    audio_rate: int = 16000
    max_av_mismatch_s: float = 0.1
    silence_dbfs: float = -55.0
    clip_level: float = 0.999
    max_clipped_share: float = 0.01
    warn_clipped_share: float = 0.001
    max_audio_offset_s: float = 0.5
    min_audio_corr: float = 0.5
    sync_audio: bool = True
    min_face_mm: float = 30.0
    max_face_mm: float = 600.0
    max_marker_distance_mm: float = 400.0
    max_speed_mm_s: float = 20000.0
    max_jump_share: float = 0.05

    @classmethod
    def from_config(cls, cfg: dict) -> IngestParams:
        sec = dict(cfg.get("clean", {}))
        if "max_gap_share" in cfg.get("markers", {}):  # a marker-set fact, so it lives under markers
            sec["max_gap_share"] = cfg["markers"]["max_gap_share"]
        return cls(**known_fields(cls, sec))


@dataclass
class Capture:
    """One ingested utterance.

    Attributes
    ----------
    track : Track
        Raw markers in world coordinates (mm, NaN gaps), only the config's markers, ``groups``
        resolved, ``meta`` with the sheet row and the source files.
    audio : Audio
        Mono audio at ``IngestParams.audio_rate`` on the motion's clock, cut or zero-padded to
        the motion's duration.
    facts : dict
        QC facts: audio source, channels, offset to the C3D audio (ms), correlation, durations.
    """

    track: Track
    audio: Audio
    facts: dict[str, Any] = field(default_factory=dict)


# ------------------------------------------------------------------------------ sheet
def _same_file(given: str | os.PathLike, expected: Path, sheet: Path, what: str) -> None:
    if Path(given).resolve() != expected:
        raise InputError(
            sheet, f"the sheet names {expected} as the {what} of this utterance, but {given} was given"
        )


# ---------------------------------------------------------------------------- markers
def check_markers(track: Track, *, cfg: dict, params: IngestParams, path: str | os.PathLike) -> Track:
    """The config's markers of a raw C3D track, with groups, after the marker checks.

    Raises
    ------
    InputError
        A config marker the file lacks, a frame rate other than the session's, NaN or infinite
        coordinates outside gaps, a marker missing in too many frames, too few head markers.
    """
    if params.frame_rate is not None and abs(track.rate - float(params.frame_rate)) > 1e-6:
        raise InputError(
            path, f"frame rate {track.rate:g} Hz differs from the session's {float(params.frame_rate):g} Hz"
        )
    try:
        groups = marker_groups(cfg, track.names)
    except KeyError as exc:
        msg = str(exc.args[0])
        if "matches no marker" in msg:
            raise InputError(path, f"the config's {msg} of the file") from None
        raise InputError(path, f"{msg}, named in the config, is missing in the file") from None
    chosen = set().union(*groups.values())
    names = [n for n in track.names if n in chosen]
    dropped = len(track.names) - len(names)
    if dropped:
        log.info("%s: %d marker(s) outside the config's groups ignored", path, dropped)
    if len(groups["head"]) < 3:
        raise InputError(path, f"the head group has {len(groups['head'])} marker(s); a rigid fit needs 3")
    sel = track.select(names)
    x = sel.markers
    n_nan = np.isnan(x).sum(axis=2)
    bad = np.isinf(x).any(axis=2) | ((n_nan > 0) & (n_nan < 3))
    if bad.any():
        f, m = np.argwhere(bad)[0]
        raise InputError(
            path,
            f"marker {names[m]}: NaN or infinite coordinate outside a gap at frame {f} "
            f"({int(bad.sum())} such frame(s) in all)",
        )
    share = (n_nan == 3).mean(axis=0)
    worst = int(np.argmax(share))
    if share[worst] > params.max_gap_share:
        raise InputError(
            path,
            f"marker {names[worst]} is missing in {100 * share[worst]:.1f}% of the frames "
            f"(more than the configured {100 * params.max_gap_share:.1f}%)",
        )
    from animepipe.capture.plausibility import check_plausible

    check_plausible(x, names, rate=sel.rate, path=path, min_face_mm=params.min_face_mm,
                    max_face_mm=params.max_face_mm, max_marker_distance_mm=params.max_marker_distance_mm,
                    max_speed_mm_s=params.max_speed_mm_s, max_jump_share=params.max_jump_share)
    return Track(sel.markers, sel.rate, sel.names, groups=groups, units=sel.units, meta=dict(sel.meta))


# ------------------------------------------------------------------------------ audio
def check_audio(audio: Audio, *, params: IngestParams, path: str | os.PathLike) -> tuple[Audio, list[str]]:
    """Mono audio after the level checks; stereo is mixed down with a warning.

    Returns
    -------
    audio : Audio
        Mono, at its own rate.
    warnings : list of str
    """
    warnings = []
    s = audio.samples
    if s.size == 0:
        raise InputError(path, "audio holds no samples")
    if not np.isfinite(s).all():
        raise InputError(path, "audio holds NaN or infinite samples")
    peak_per_sample = np.abs(s) if s.ndim == 1 else np.abs(s).max(axis=1)
    clipped = float((peak_per_sample >= params.clip_level).mean())
    if clipped > params.max_clipped_share:
        raise InputError(
            path,
            f"clipped audio: {100 * clipped:.2f}% of the samples at full scale "
            f"(at most {100 * params.max_clipped_share:.2f}% allowed)",
        )
    if clipped > params.warn_clipped_share:
        # broadcast and webcam speech peaks at full scale now and then (GRID brbk7n: 0.3 % of
        # its samples) and is still good speech: a warning, not a rejection
        msg = f"{100 * clipped:.2f}% of the audio samples at full scale (some clipping)"
        log.warning("%s: %s", path, msg)
        warnings.append(msg)
    if audio.n_channels > 1:
        msg = f"{audio.n_channels}-channel audio mixed down to mono"
        log.warning("%s: %s", path, msg)
        warnings.append(msg)
        audio = audio.mono()
    rms = float(np.sqrt(np.mean(np.square(audio.samples, dtype=np.float64))))
    level = 20 * np.log10(max(rms, 1e-12))
    if level < params.silence_dbfs:
        raise InputError(
            path, f"silent audio: RMS level {level:.1f} dBFS (below {params.silence_dbfs:g} dBFS)"
        )
    return audio, warnings


def audio_offset(wav: Audio, ref: Audio, *, max_lag_s: float) -> tuple[float, float]:
    """Delay of ``wav`` relative to ``ref`` by cross-correlation (both mono, same rate).

    Returns
    -------
    offset_s : float
        Positive when ``wav``'s content comes later than ``ref``'s.
    corr : float
        Normalised cross-correlation at that lag (1 = identical up to gain).
    """
    from scipy.signal import correlate

    a = wav.samples.astype(np.float64)
    b = ref.samples.astype(np.float64)
    a = a - a.mean()
    b = b - b.mean()
    c = correlate(a, b, mode="full", method="fft")  # index k <-> lag k - (len(b) - 1)
    lags = np.arange(-(len(b) - 1), len(a))
    max_lag = int(round(max_lag_s * wav.rate))
    win = np.abs(lags) <= max_lag
    k = int(np.argmax(c[win]))
    lag = int(lags[win][k])
    norm = np.sqrt(np.dot(a, a) * np.dot(b, b))
    return lag / wav.rate, float(c[win][k] / norm) if norm > 0 else 0.0


def _shift(audio: Audio, offset_s: float) -> Audio:
    """Move content earlier by ``offset_s`` (later when negative), keeping the length."""
    n = int(round(offset_s * audio.rate))
    s = audio.samples
    if n > 0:
        s = np.concatenate([s[n:], np.zeros(n, dtype=s.dtype)])
    elif n < 0:
        s = np.concatenate([np.zeros(-n, dtype=s.dtype), s[:n]])
    return Audio(s, audio.rate)


def _fit_length(audio: Audio, n: int) -> Audio:
    """Cut or zero-pad to ``n`` samples, so that the audio spans exactly the motion's frames."""
    s = audio.samples[:n]
    if len(s) < n:
        s = np.concatenate([s, np.zeros(n - len(s), dtype=s.dtype)])
    return Audio(s, audio.rate)


# ----------------------------------------------------------------------------- ingest
def ingest(
    c3d: str | os.PathLike, wav: str | os.PathLike, *, cfg: dict, sheet: str | os.PathLike, utterance: str
) -> Capture:
    """Read and check one utterance's capture.

    Parameters
    ----------
    c3d, wav : path-like
        The capture files (the sheet's files for this utterance).
    cfg : dict
        Validated config (:func:`animepipe.config.load_config`).
    sheet : path-like
        The session sheet.
    utterance : str

    Returns
    -------
    Capture

    Raises
    ------
    InputError
        Any bad input (see the module docstring).
    """
    from animepipe.io.c3d import read_c3d

    params = IngestParams.from_config(cfg)
    sheet = Path(sheet)
    row = sheet_row(sheet, utterance)
    _same_file(c3d, row["c3d_path"], sheet, "C3D file")
    _same_file(wav, row["wav_path"], sheet, "WAV file")

    cap = read_c3d(c3d)
    if cap.meta.get("truncated"):
        raise InputError(
            c3d,
            f"truncated C3D file: it holds {cap.meta['n_frames']} of the {cap.meta['header_frames']} "
            "frames the header announces",
        )
    track = check_markers(cap.track, cfg=cfg, params=params, path=c3d)

    raw = read_audio(wav)
    audio, warnings = check_audio(raw, params=params, path=wav)
    facts: dict[str, Any] = {
        "audio_source": "wav",
        "audio_channels": raw.n_channels,
        "audio_rate_in": raw.rate,
    }
    audio = audio.resample(params.audio_rate)
    offset_ms, corr = float("nan"), float("nan")
    if cap.analog is not None and cap.analog.samples.size:
        analog = cap.analog.mono().resample(params.audio_rate)
        off, corr = audio_offset(audio, analog, max_lag_s=params.max_audio_offset_s)
        offset_ms = 1000.0 * off
        log.info("%s: WAV vs C3D audio channel: offset %.2f ms, correlation %.3f", wav, offset_ms, corr)
        if corr < params.min_audio_corr:
            raise InputError(
                wav,
                f"audio does not match the C3D's audio channel {cap.meta.get('audio_channel')!r}"
                f" (cross-correlation {corr:.2f} < {params.min_audio_corr:g})",
            )
        if params.sync_audio and abs(off) * params.audio_rate >= 1:
            audio = _shift(audio, off)
            warnings.append(f"WAV shifted by {offset_ms:.1f} ms onto the C3D clock")
    mismatch = audio.duration - track.duration
    if abs(mismatch) > params.max_av_mismatch_s:
        word = "longer" if mismatch > 0 else "shorter"
        raise InputError(
            wav,
            f"audio ({audio.duration:.3f} s) is {abs(mismatch):.3f} s {word} than the motion "
            f"({track.duration:.3f} s); at most {params.max_av_mismatch_s:g} s allowed",
        )
    in_duration = audio.duration
    audio = _fit_length(audio, int(round(track.duration * audio.rate)))
    facts.update(
        audio_offset_ms=round(offset_ms, 3),
        audio_corr=round(corr, 4),
        audio_duration_s=round(in_duration, 4),
        motion_duration_s=round(track.duration, 4),
        av_mismatch_s=round(mismatch, 4),
        warnings="; ".join(warnings),
    )
    meta = {
        "utterance": utterance,
        "sentence": row["sentence"],
        "transcript": row["transcript"],
        "emotion": row["emotion"],
        "take": int(row["take"]),
        "split": row["split"],
        "source_c3d": os.fspath(c3d),
        "source_wav": os.fspath(wav),
        "source_sheet": os.fspath(sheet),
    }
    track = Track(track.markers, track.rate, track.names, groups=track.groups, units=track.units, meta=meta)
    return Capture(track=track, audio=audio, facts=facts)
