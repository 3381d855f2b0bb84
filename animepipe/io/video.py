"""Talking-face video (mp4, flv, mpg, ...) through PyAV: RGB frames, frame rate and the audio track.

Times are put on one clock whose zero is the first video frame: audio before it is dropped,
audio starting later is zero-padded at the front, so sample ``k`` of :attr:`Video.audio` and
frame ``i`` of :attr:`Video.frames` are at ``k / audio.rate`` and ``i / rate`` seconds.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from animepipe.audio import Audio
from animepipe.errors import InputError

log = logging.getLogger(__name__)

#: extensions taken as video clips by folder scans
VIDEO_EXTENSIONS = (".mp4", ".flv", ".mpg", ".mpeg", ".avi", ".mov", ".mkv", ".webm")


@dataclass
class Video:
    """A decoded clip.

    Attributes
    ----------
    frames : ndarray, shape (n_frames, height, width, 3)
        uint8 RGB frames.
    rate : float
        Nominal frame rate of the video stream, Hz.
    audio : Audio or None
        Mono float32 audio on the frames' clock (sample 0 = the first frame's time); None when
        the file has no audio stream.
    meta : dict
        source, codec names, width, height, n_frames, first_frame_s (stream time of the first
        frame), frame_interval_jitter_s (largest departure of a frame time from ``i / rate``).
    """

    frames: np.ndarray
    rate: float
    audio: Audio | None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def duration(self) -> float:
        """Seconds covered by the frames (n_frames / rate)."""
        return self.n_frames / self.rate


def _open(path: Path):
    import av

    if not path.exists():
        raise InputError(path, "video file does not exist")
    try:
        return av.open(os.fspath(path))
    except Exception as exc:  # PyAV raises its own error tree (av.error.*)
        raise InputError(path, f"cannot open video: {exc}") from None


def iter_frames(path: str | os.PathLike) -> Iterator[tuple[float, np.ndarray]]:
    """Yield ``(time_s, rgb)`` for each video frame, ``rgb`` uint8 of shape (height, width, 3)."""
    path = Path(path)
    with _open(path) as c:
        if not c.streams.video:
            raise InputError(path, "no video stream")
        try:
            for fr in c.decode(video=0):
                yield float(fr.time if fr.time is not None else np.nan), fr.to_ndarray(format="rgb24")
        except Exception as exc:
            raise InputError(path, f"cannot decode video: {exc}") from None


def _read_audio_stream(path: Path, *, rate: int | None) -> tuple[Audio, float] | None:
    """The first audio stream as mono float32 at its own (or ``rate``) Hz, and its start time (s)."""
    import av

    with _open(path) as c:
        if not c.streams.audio:
            return None
        stream = c.streams.audio[0]
        native = int(stream.rate or stream.codec_context.sample_rate)
        resampler = av.AudioResampler(format="flt", layout="mono", rate=native)
        chunks, start = [], None
        try:
            for frame in c.decode(audio=0):
                if start is None and frame.time is not None:
                    start = float(frame.time)
                for out in resampler.resample(frame):
                    chunks.append(out.to_ndarray().reshape(-1))
            for out in resampler.resample(None):
                chunks.append(out.to_ndarray().reshape(-1))
        except Exception as exc:
            raise InputError(path, f"cannot decode audio: {exc}") from None
    if not chunks:
        return None
    audio = Audio(np.concatenate(chunks).astype(np.float32), native)
    if rate is not None:
        audio = audio.resample(int(rate))
    return audio, float(start or 0.0)


def read_video(path: str | os.PathLike, *, audio_rate: int | None = 48000) -> Video:
    """Decode every frame and the audio track of a clip.

    Parameters
    ----------
    path : path-like
        Any container and codec FFmpeg (PyAV) reads: GRID's MPEG-1 ``.mpg``, LRS2's H.264/AAC
        ``.mp4``, CREMA-D's FLV.
    audio_rate : int or None
        Resample the (mono-mixed) audio to this rate, Hz; None keeps the stream's rate.

    Returns
    -------
    Video
        Frames (n_frames, height, width, 3) uint8, nominal rate, audio on the frames' clock.

    Raises
    ------
    InputError
        Missing file, no video stream, undecodable data, or no frames.
    """
    path = Path(path)
    with _open(path) as c:
        if not c.streams.video:
            raise InputError(path, "no video stream")
        vs = c.streams.video[0]
        rate = float(vs.average_rate or vs.base_rate or vs.guessed_rate or 0)
        codec = vs.codec_context.name
        audio_codec = c.streams.audio[0].codec_context.name if c.streams.audio else None
    if not rate > 0:
        raise InputError(path, "video stream has no frame rate")
    times, frames = [], []
    for t, rgb in iter_frames(path):
        times.append(t)
        frames.append(rgb)
    if not frames:
        raise InputError(path, "video has no frames")
    times_a = np.asarray(times, dtype=np.float64)
    if not np.isfinite(times_a).all():
        times_a = times_a[0] + np.arange(len(times_a)) / rate if np.isfinite(times_a[0]) \
            else np.arange(len(times_a)) / rate
    first = float(times_a[0])
    jitter = float(np.max(np.abs(times_a - first - np.arange(len(times_a)) / rate)))
    if jitter > 0.5 / rate:
        log.warning("%s: frame times depart up to %.3f s from a constant %.3f fps", path, jitter, rate)
    audio = None
    got = _read_audio_stream(path, rate=audio_rate)
    if got is not None:
        a, a_start = got
        shift = int(round((first - a_start) * a.rate))  # samples of audio before the first frame
        s = a.samples
        s = s[shift:] if shift >= 0 else np.concatenate([np.zeros(-shift, np.float32), s])
        audio = Audio(s, a.rate)
    meta = {"source": os.fspath(path), "codec": codec, "audio_codec": audio_codec,
            "width": int(frames[0].shape[1]), "height": int(frames[0].shape[0]),
            "n_frames": len(frames), "first_frame_s": first, "frame_interval_jitter_s": jitter}
    return Video(frames=np.stack(frames), rate=rate, audio=audio, meta=meta)


def find_videos(folder: str | os.PathLike) -> list[Path]:
    """Video files in ``folder`` and its sub-folders, sorted by path."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "not a folder")
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS)
