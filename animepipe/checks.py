"""Checks of inputs before any output is touched: damaged model files, non-finite values,
unusable speech and emotion spans. Each failure is an :class:`InputError` naming the file.

Loaders wrap their reads in :func:`reading`, so a truncated, empty or bit-flipped file, or one
that lacks a dataset or attribute, is one line naming it instead of a traceback; learned
arrays go through :func:`require_finite`, so a model holding NaN never yields NaN motion.
"""

from __future__ import annotations

import contextlib
import os
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from animepipe.errors import InputError

#: what a broken npz / HDF5 / JSON file raises inside numpy, h5py, zipfile and json
DAMAGE = (OSError, ValueError, KeyError, IndexError, TypeError, EOFError, zipfile.BadZipFile,
          UnicodeDecodeError)


@contextlib.contextmanager
def reading(path: str | os.PathLike, what: str) -> Iterator[None]:
    """Turn the exceptions of a damaged file into ``InputError(path, "damaged <what>: ...")``."""
    try:
        yield
    except InputError:
        raise
    except KeyError as exc:
        raise InputError(path, f"damaged {what}: it lacks {exc}") from None
    except DAMAGE as exc:
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(path, f"damaged {what}: {detail}") from None


def require_finite(path: str | os.PathLike, what: str, arrays: Mapping[str, Any]) -> None:
    """InputError when a float array (or a dict of them) among ``arrays`` holds NaN or Inf."""
    for name, a in arrays.items():
        if isinstance(a, Mapping):
            require_finite(path, what, {f"{name}/{k}": v for k, v in a.items()})
            continue
        a = np.asarray(a) if isinstance(a, (np.ndarray, list, tuple, float)) else None
        if a is not None and a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
            raise InputError(path, f"{what} holds NaN or Inf values ({name}): rebuild it")


def learned_arrays(obj: Any) -> dict[str, Any]:
    """An estimator's learned float attributes (names ending in ``_``), for :func:`require_finite`."""
    return {k: v for k, v in vars(obj).items()
            if k.endswith("_") and isinstance(v, (np.ndarray, Mapping, float))}


def speech_audio(samples: np.ndarray, *, path: str | os.PathLike | None, min_peak: float = 1e-4) -> None:
    """Speech to synthesize, align or classify: finite samples, not digital silence.

    Parameters
    ----------
    samples : ndarray (n_samples,) or (n_samples, n_channels)
        Amplitudes in [-1, 1].
    path : path-like, optional
        The audio file (named in the error).
    min_peak : float
        Below this peak amplitude (1e-4: -80 dBFS) the clip holds no speech to follow.
    """
    x = np.asarray(samples)
    if x.size == 0:
        raise InputError(path, "the audio holds no samples")
    if not np.all(np.isfinite(x)):
        raise InputError(path, "the audio holds NaN or Inf samples")
    peak = float(np.max(np.abs(x)))
    if peak < min_peak:
        raise InputError(path, f"the audio is digital silence (peak {peak:.1e}): no speech to follow")


def emotion_spans(spans: Sequence[Sequence[Any]] | None, *, duration_s: float,
                  source: str | os.PathLike | None) -> list[tuple[float, float, str, float]] | None:
    """Emotion spans checked against the clip: each ``[start_s, end_s, emotion, intensity]``
    with numbers that are finite, ``0 <= start < end``, starting inside the clip."""
    from animepipe.vocab import EMOTIONS

    if spans is None:
        return None
    out = []
    for i, s in enumerate(spans, start=1):
        if isinstance(s, (str, bytes)) or not isinstance(s, Sequence) or len(s) != 4:
            raise InputError(source, f"span {i}: need [start_s, end_s, emotion, intensity], got {s!r}")
        try:
            start, end, level = float(s[0]), float(s[1]), float(s[3])
        except (TypeError, ValueError):
            raise InputError(source, f"span {i}: start, end and intensity must be numbers, got {list(s)!r}") \
                from None
        emo = s[2]
        if not isinstance(emo, str) or emo not in EMOTIONS:
            raise InputError(source, f"span {i}: unknown emotion {emo!r} (known: {', '.join(EMOTIONS)})")
        if not all(np.isfinite([start, end, level])):
            raise InputError(source, f"span {i}: start, end and intensity must be finite")
        if start < 0 or not end > start:
            raise InputError(source, f"span {i}: need 0 <= start < end, got {start:g} to {end:g} s")
        if start >= duration_s:
            raise InputError(source, f"span {i}: starts at {start:g} s, after the clip ends "
                                     f"({duration_s:.3f} s)")
        if not 0 <= level <= 1:
            raise InputError(source, f"span {i}: intensity {level:g} is not in [0, 1]")
        out.append((start, end, emo, level))
    return out


def phones_fit(phones: Any, *, duration_s: float, path: str | os.PathLike | None,
               slack_s: float = 0.25) -> None:
    """A given phoneme table must belong to this audio: finite times inside the clip.

    A table ending well after the clip (by more than ``slack_s``) or covering less than half
    of it was aligned on another utterance.
    """
    start = np.asarray(phones["start"], dtype=np.float64)
    end = np.asarray(phones["end"], dtype=np.float64)
    if len(start) == 0:
        raise InputError(path, "the phoneme table has no rows")
    if not (np.all(np.isfinite(start)) and np.all(np.isfinite(end))):
        raise InputError(path, "the phoneme table holds NaN or infinite times")
    if start.min() < 0 or np.any(end < start):
        raise InputError(path, "the phoneme table has negative times or phones ending before they start")
    last = float(end.max())
    if last > duration_s + slack_s or last < 0.5 * duration_s:
        raise InputError(path, f"the phones end at {last:.2f} s but the audio lasts {duration_s:.2f} s: "
                               "phones of another utterance?")
