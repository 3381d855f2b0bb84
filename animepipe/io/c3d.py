"""C3D motion-capture files (read and write) through ezc3d.

Markers come out as a :class:`~animepipe.track.Track` in millimetres with NaN for gaps
(invalid residuals); an audio channel stored among the analog channels comes out as an
:class:`~animepipe.audio.Audio`. The header is checked in Python before ezc3d sees the file,
so a truncated or corrupt file raises :class:`~animepipe.errors.InputError` (or, when only
the frame data is cut short, is read as far as it goes with a warning naming the frames).
"""

from __future__ import annotations

import io
import json
import logging
import os
import re
import select
import signal
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from animepipe.atomic import atomic_path
from animepipe.audio import Audio
from animepipe.errors import InputError
from animepipe.track import Track

log = logging.getLogger(__name__)

#: Analog channel labels taken as the microphone (case-insensitive search).
AUDIO_LABEL = re.compile(r"audio|mic|sound|voice", re.IGNORECASE)

_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "dm": 100.0, "in": 25.4, "inch": 25.4, "ft": 304.8}

#: The sample count of the audio channel before padding to whole point frames.
_AUDIO_SAMPLES = ("ANIMEPIPE", "AUDIO_SAMPLES")


@dataclass
class C3DCapture:
    """What a C3D file holds, in the pipeline's types.

    Attributes
    ----------
    track : Track
        Markers (n_frames, n_markers, 3) in mm, NaN where the residual is invalid, rate =
        POINT:RATE, names = POINT:LABELS (made unique), no groups.
    analog : Audio or None
        The first analog channel whose label looks like a microphone (AUDIO, MIC, ...), at
        ANALOG:RATE; None when there is none.
    meta : dict
        Header facts: point_rate, n_frames, header_frames, n_markers, units, analog_rate,
        analog_labels, first_frame, truncated, source.
    """

    track: Track
    analog: Audio | None
    meta: dict[str, Any] = field(default_factory=dict)


# ------------------------------------------------------------------------ header check
def _check_header(path: Path) -> dict:
    """Validate the 512-byte header and the parameter section's extent; return header facts."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(512)
            if len(head) < 512:
                raise InputError(path, f"not a C3D file: {size} bytes, shorter than the 512-byte header")
            param_block = head[0]
            if head[1] != 0x50:
                raise InputError(path, f"not a C3D file: header key byte is {head[1]:#x}, expected 0x50")
            f.seek((param_block - 1) * 512)
            phead = f.read(4)
    except OSError as exc:
        raise InputError(path, f"cannot read C3D file: {exc}") from None
    if param_block < 2 or len(phead) < 4:
        raise InputError(path, f"truncated C3D file: no parameter section at block {param_block}")
    n_param_blocks, processor = phead[2], phead[3]
    if processor not in (84, 85, 86):
        raise InputError(path, f"corrupt C3D file: unknown processor type {processor} "
                               "in the parameter section")
    endian = ">" if processor == 86 else "<"
    if size < (param_block - 1 + n_param_blocks) * 512:
        raise InputError(path, f"truncated C3D file: {size} bytes, the parameter section needs "
                               f"{(param_block - 1 + n_param_blocks) * 512}")
    n_points, n_analog_per_frame, first, last = struct.unpack(endian + "HHHH", head[2:10])
    scale_raw = head[12:16]
    data_block = struct.unpack(endian + "H", head[16:18])[0]
    if processor == 85:  # DEC float: the exponent is biased by 2 more; the sign is what matters here
        scale_negative = bool(scale_raw[1] & 0x80)
    else:
        scale_negative = struct.unpack(endian + "f", scale_raw)[0] < 0
    n_frames = max(0, last - first + 1)
    bytes_per = 4 if scale_negative else 2
    frame_bytes = (4 * n_points + n_analog_per_frame) * bytes_per
    if data_block < 1:
        raise InputError(path, f"corrupt C3D file: data block {data_block}")
    available = max(0, size - (data_block - 1) * 512)
    readable = n_frames if frame_bytes == 0 else min(n_frames, available // frame_bytes)
    return {"header_frames": n_frames, "readable_frames": int(readable), "processor": processor,
            "n_points_header": n_points, "first_frame": int(first), "size": size}


def _unique(labels: list[str]) -> list[str]:
    out, seen = [], {}
    for i, lab in enumerate(labels):
        lab = str(lab).strip() or f"M{i + 1:03d}"
        if lab in seen:
            seen[lab] += 1
            lab = f"{lab}_{seen[lab]}"
        seen.setdefault(lab, 0)
        out.append(lab)
    return out


def _param(params: dict, group: str, name: str, default: Any = None) -> Any:
    try:
        return params[group][name]["value"]
    except KeyError:
        return default


# ----------------------------------------------------------------------------- reading
#: seconds a C3D parse may take (plus one per MiB of file) before the file is declared broken
READ_TIMEOUT = 30.0


class _ChildFailed(Exception):
    """The isolated parser crashed, hung or raised."""


def _extract(path: str) -> tuple[dict[str, np.ndarray], dict]:
    """Parse with ezc3d: raw markers (NaN where the residual is invalid), the audio channel and
    the parameters read_c3d needs. Runs in a forked child (see :func:`_isolated`)."""
    import ezc3d

    try:
        c = ezc3d.c3d(path, extract_forceplat_data=False)
    except Exception as exc:  # ezc3d raises RuntimeError / ValueError with its own text
        raise ValueError(str(exc)) from None
    params = c["parameters"]
    pts = np.asarray(c["data"]["points"], dtype=np.float64)  # (4, n_markers, n_frames)
    if pts.ndim != 3 or pts.shape[0] < 3:
        raise ValueError(f"point data of shape {pts.shape}")
    markers = pts[:3].transpose(2, 1, 0).copy()
    resid = c["data"].get("meta_points", {}).get("residuals")
    if resid is not None:
        r = np.asarray(resid)[0].T  # (n_frames, n_markers)
        if r.shape == markers.shape[:2]:
            markers[r < 0] = np.nan
    units = _param(params, "POINT", "UNITS", ["mm"])
    unit = (str(units[0]) if len(units) else "mm").strip().lower() or "mm"
    rate = float(np.asarray(_param(params, "POINT", "RATE", [0.0])).ravel()[0])
    if not rate > 0:
        rate = float(c["header"]["points"]["frame_rate"])
    labels = [str(x) for x in _param(params, "POINT", "LABELS", [])]
    for extra in ("LABELS2", "LABELS3", "LABELS4"):
        labels += [str(x) for x in _param(params, "POINT", extra, [])]
    a_labels = [str(x).strip() for x in _param(params, "ANALOG", "LABELS", [])]
    a_rate = float(np.asarray(_param(params, "ANALOG", "RATE", [0.0])).ravel()[0] or 0.0)
    analogs = np.asarray(c["data"]["analogs"])
    hit = next((i for i, lab in enumerate(a_labels) if AUDIO_LABEL.search(lab)), None)
    arrays = {"markers": markers}
    if hit is not None and analogs.ndim == 3 and hit < analogs.shape[1] and a_rate > 0:
        samples = analogs[0, hit].astype(np.float32)
        n_keep = _param(params, *_AUDIO_SAMPLES)
        if n_keep is not None and len(n_keep):
            samples = samples[: int(round(float(np.asarray(n_keep).ravel()[0])))]
        arrays["audio"] = samples
    else:
        hit = None
    info = {"unit": unit, "rate": rate, "labels": labels, "analog_labels": a_labels, "analog_rate": a_rate,
            "audio_index": hit}
    return arrays, info


def _limit_memory(extra: int) -> None:
    """Cap this process's address space at its current size plus ``extra`` bytes."""
    try:
        import resource

        with open("/proc/self/statm") as f:
            vsz = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
        hard = resource.getrlimit(resource.RLIMIT_AS)[1]
        cap = vsz + extra if hard == resource.RLIM_INFINITY else min(hard, vsz + extra)
        resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    except (OSError, ValueError, ImportError):
        pass


def _isolated(fn, arg: str, *, timeout: float, memory: int) -> tuple[dict[str, np.ndarray], dict]:
    """Run ``fn(arg) -> (arrays, info)`` in a forked child and return its result.

    ezc3d is C++: some corrupt parameter sections crash it (segmentation fault) or make it
    allocate gigabytes. In a child that costs only the child: its address space is capped
    at ``memory`` bytes more than it starts with, and a parse that hangs is killed after
    ``timeout`` seconds. Arrays come back as an in-memory ``.npz``, ``info`` as JSON.
    """
    if not hasattr(os, "fork"):
        return fn(arg)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: no Python clean-up, no logging, just the answer
        try:
            os.close(r)
            try:
                _limit_memory(memory)
                arrays, info = fn(arg)
                buf = io.BytesIO()
                np.savez(buf, **arrays)
                payload = buf.getvalue()
                head = json.dumps({"ok": True, "info": info}).encode()
            except Exception as exc:  # noqa: BLE001 - reported to the parent
                payload, head = b"", json.dumps({"ok": False, "error": str(exc)}).encode()
            with os.fdopen(w, "wb") as f:
                f.write(struct.pack("<QQ", len(head), len(payload)) + head + payload)
        finally:
            os._exit(0)
    os.close(w)
    chunks: list[bytes] = []
    deadline = time.monotonic() + timeout
    with os.fdopen(r, "rb", buffering=0) as f:
        while True:
            left = deadline - time.monotonic()
            ready = select.select([f], [], [], max(0.0, left))[0] if left > 0 else []
            if not ready:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                raise _ChildFailed(f"the parser did not finish within {timeout:.0f} s")
            block = f.read(1 << 20)
            if not block:
                break
            chunks.append(block)
    _, status = os.waitpid(pid, 0)
    data = b"".join(chunks)
    if os.WIFSIGNALED(status):
        raise _ChildFailed(f"ezc3d crashed parsing it (signal {os.WTERMSIG(status)})")
    if status != 0 or len(data) < 16:
        raise _ChildFailed("the parser stopped without an answer")
    n_head, n_payload = struct.unpack("<QQ", data[:16])
    head = json.loads(data[16:16 + n_head])
    if not head["ok"]:
        raise ValueError(head["error"])
    with np.load(io.BytesIO(data[16 + n_head:16 + n_head + n_payload])) as z:
        arrays = {k: z[k] for k in z.files}
    return arrays, head["info"]


def read_c3d(path: str | os.PathLike) -> C3DCapture:
    """Read a C3D file.

    Parameters
    ----------
    path : path-like
        The C3D file.

    Returns
    -------
    C3DCapture
        Markers in mm (NaN gaps), the audio channel if any, header facts.

    Raises
    ------
    InputError
        Not a C3D file, a header or parameter section that is cut short or corrupt, or no
        frame at all. A file whose frame data stops early is read up to the last whole frame
        with a warning naming how many of the header's frames were read.
    """
    path = Path(path)
    facts = _check_header(path)
    if facts["header_frames"] > 0 and facts["readable_frames"] == 0:
        raise InputError(path, f"truncated C3D file: the header announces {facts['header_frames']} "
                               "frames but the file holds none")
    try:
        arrays, info = _isolated(_extract, os.fspath(path), timeout=READ_TIMEOUT + facts["size"] / 2**20,
                                 memory=(1 << 30) + 64 * facts["size"])
    except _ChildFailed as exc:
        raise InputError(path, f"corrupt C3D file: {exc}") from None
    except ValueError as exc:
        raise InputError(path, f"cannot read C3D file: {exc}") from None
    markers = arrays["markers"]
    n_frames = markers.shape[0]
    unit = info["unit"]
    if unit not in _TO_MM:
        raise InputError(path, f"unknown POINT:UNITS {unit!r}")
    markers *= _TO_MM[unit]
    rate = info["rate"]
    if not rate > 0:
        raise InputError(path, "C3D file has no point rate")
    n_markers = markers.shape[1]
    labels = _unique(info["labels"][:n_markers] + [""] * max(0, n_markers - len(info["labels"])))
    truncated = n_frames < facts["header_frames"]
    if truncated:
        log.warning("%s: truncated C3D file: read %d of the %d frames the header announces",
                    path, n_frames, facts["header_frames"])
    if n_frames == 0:
        raise InputError(path, "C3D file holds no frames")
    a_labels, a_rate, hit = info["analog_labels"], info["analog_rate"], info["audio_index"]
    analog = None
    if hit is not None:
        if a_rate != round(a_rate):
            raise InputError(path, f"analog rate {a_rate} Hz is not a whole number")
        analog = Audio(arrays["audio"], int(round(a_rate)))
    meta = {"source": os.fspath(path), "point_rate": rate, "n_frames": int(n_frames),
            "header_frames": int(facts["header_frames"]), "n_markers": int(markers.shape[1]),
            "units": unit, "analog_rate": a_rate, "analog_labels": a_labels,
            "first_frame": facts["first_frame"], "truncated": bool(truncated),
            "audio_channel": None if hit is None else a_labels[hit]}
    track = Track(markers=markers, rate=rate, names=labels, units="mm",
                  meta={"source": os.fspath(path)})
    return C3DCapture(track=track, analog=analog, meta=meta)


# ----------------------------------------------------------------------------- writing
def analog_rate_for(point_rate: float, audio_rate: int) -> int:
    """The analog rate used for audio: ``audio_rate`` if it is a whole multiple of the point
    rate, else 48 kHz if that is one, else the smallest multiple above ``audio_rate``."""
    if point_rate != int(point_rate):
        raise ValueError(f"point rate {point_rate} must be a whole number to carry audio")
    pr = int(point_rate)
    if audio_rate % pr == 0:
        return int(audio_rate)
    if 48000 % pr == 0 and audio_rate <= 48000:
        return 48000
    return int(-(-audio_rate // pr) * pr)


def write_c3d(path: str | os.PathLike, track: Track, *, audio: Audio | None = None) -> None:
    """Write markers (and optionally audio as the analog channel ``AUDIO``) to a C3D file.

    Parameters
    ----------
    path : path-like
        Output file, written atomically.
    track : Track
        Markers in world coordinates if ``track.head`` is set (``track.world()`` is written),
        any unit (converted to mm); NaN gaps are stored with residual -1. Points are stored as
        float32, so coordinates round to float32.
    audio : Audio, optional
        Mono audio. Its rate must be (or it is resampled to, see :func:`analog_rate_for`) a
        whole multiple of the point rate; it is zero-padded or cut to the frames' duration and
        its own length is kept in parameter ANIMEPIPE:AUDIO_SAMPLES so it reads back exactly.
    """
    import ezc3d

    unit = track.units.strip().lower()
    if unit not in _TO_MM:
        raise ValueError(f"cannot convert units {track.units!r} to mm")
    if track.n_frames > 65535:
        raise ValueError(f"C3D headers hold at most 65535 frames, track has {track.n_frames}")
    markers = track.world() * _TO_MM[unit]
    gaps = ~np.isfinite(markers).all(axis=2)  # (n_frames, n_markers)
    c = ezc3d.c3d()
    p = c["parameters"]
    p["POINT"]["RATE"]["value"] = [float(track.rate)]
    p["POINT"]["LABELS"]["value"] = tuple(track.names)
    c.add_parameter("POINT", "UNITS", ["mm"])
    data = np.ones((4, track.n_markers, track.n_frames))
    data[:3] = np.where(gaps[..., None], np.nan, markers).transpose(2, 1, 0)
    c["data"]["points"] = data
    resid = np.where(gaps, -1.0, 0.0).T[None]
    masks = np.zeros((7,) + resid.shape[1:], dtype=bool)  # ezc3d wants 7 camera rows
    c["data"]["meta_points"] = {"residuals": resid, "camera_masks": masks}
    if audio is not None:
        mono = audio.mono()
        a_rate = analog_rate_for(track.rate, mono.rate)
        mono = mono.resample(a_rate)
        ratio = a_rate // int(track.rate)
        n = track.n_frames * ratio
        s = np.zeros(n, dtype=np.float64)
        k = min(n, mono.samples.shape[0])
        s[:k] = mono.samples[:k]
        p["ANALOG"]["RATE"]["value"] = [float(a_rate)]
        p["ANALOG"]["LABELS"]["value"] = ("AUDIO",)
        p["ANALOG"]["UNITS"]["value"] = ["V"]
        c["data"]["analogs"] = s[None, None, :]
        c.add_parameter(*_AUDIO_SAMPLES, [float(k)])
    with atomic_path(path) as tmp:
        c.write(os.fspath(tmp))
