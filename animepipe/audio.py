"""Audio that carries its own sampling rate; reading, resampling and atomic writing."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from animepipe.atomic import atomic_path
from animepipe.errors import InputError


@dataclass
class Audio:
    """Mono or multi-channel audio.

    Parameters
    ----------
    samples : ndarray, shape (n_samples,) or (n_samples, n_channels)
        float32 samples in [-1, 1].
    rate : int
        Sampling rate in Hz.
    """

    samples: np.ndarray
    rate: int

    def __post_init__(self) -> None:
        self.samples = np.asarray(self.samples, dtype=np.float32)
        self.rate = int(self.rate)

    @property
    def n_channels(self) -> int:
        return 1 if self.samples.ndim == 1 else self.samples.shape[1]

    @property
    def duration(self) -> float:
        """Length in seconds."""
        return self.samples.shape[0] / self.rate

    def mono(self) -> Audio:
        """Channels averaged to one."""
        if self.samples.ndim == 1:
            return self
        return Audio(self.samples.mean(axis=1), self.rate)

    def resample(self, rate: int) -> Audio:
        """Resampled with soxr (very high quality), same channel layout."""
        if int(rate) == self.rate:
            return self
        import soxr

        return Audio(soxr.resample(self.samples, self.rate, int(rate), quality="VHQ"), int(rate))


def read_audio(path: str | os.PathLike) -> Audio:
    """Read WAV / FLAC / OGG with soundfile; a clear :class:`InputError` when unreadable."""
    import soundfile as sf

    try:
        data, rate = sf.read(os.fspath(path), dtype="float32", always_2d=False)
    except Exception as exc:  # soundfile raises several types for bad files
        raise InputError(path, f"cannot read audio: {exc}") from None
    return Audio(data, rate)


def write_wav(path: str | os.PathLike, audio: Audio, *, subtype: str = "PCM_16") -> None:
    """Write a WAV file atomically (16-bit PCM by default)."""
    import soundfile as sf

    with atomic_path(path) as tmp:
        sf.write(os.fspath(tmp), np.clip(audio.samples, -1.0, 1.0), audio.rate, subtype=subtype,
                 format="WAV")
