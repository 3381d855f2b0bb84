"""A clip's preview: one self-contained HTML page that plays its glTF with its audio in sync.

The page inlines everything it needs, so that it opens from disk (``file://``) in any browser
with no server and fetches nothing: the viewer (three.js with its GLTFLoader and OrbitControls,
bundled from the npm registry's packages by ``web/build.mjs`` into the package data file
``viewer.min.js``), the clip's ``.glb`` as base64 and its audio as a base64 16-bit PCM WAV.
The audio is the page's clock; ``window.animepipePreview`` is its handle (``web/src/viewer.js``
documents it), which :mod:`animepipe.preview.browser` drives from a headless Chromium.
"""

from __future__ import annotations

import base64
import html
import io
import logging
import os
import struct
from importlib import resources

import numpy as np

from animepipe.atomic import atomic_path
from animepipe.errors import InputError

log = logging.getLogger(__name__)

#: The bundled viewer (package data, built by ``web/build.mjs``).
VIEWER = "viewer.min.js"

_PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta name="generator" content="animepipe preview">
<title>{title}</title>
<style>
html, body {{ margin: 0; height: 100%; background: #3a3d42; color: #e8e8e8;
  font: 14px system-ui, sans-serif; overflow: hidden; }}
#animepipe-view {{ display: block; width: 100vw; height: calc(100vh - 44px); }}
#animepipe-bar {{ display: flex; align-items: center; gap: 12px; height: 44px; padding: 0 12px;
  box-sizing: border-box; background: #24262a; }}
#animepipe-bar button {{ min-width: 64px; }}
#animepipe-seek {{ flex: 1; }}
#animepipe-time {{ font-variant-numeric: tabular-nums; }}
#animepipe-error {{ position: absolute; top: 8px; left: 8px; right: 8px; padding: 8px;
  background: #7a1f1f; white-space: pre-wrap; }}
</style>
</head>
<body>
<canvas id="animepipe-view"></canvas>
<div id="animepipe-bar">
<button id="animepipe-play" type="button">Play</button>
<input id="animepipe-seek" type="range" min="0" max="1" step="0.01" value="0" aria-label="time">
<span id="animepipe-time">0:00.00</span>
<span>{caption}</span>
</div>
<div id="animepipe-error" hidden></div>
<audio id="animepipe-audio" preload="auto" src="data:audio/wav;base64,{audio}"></audio>
<script type="application/octet-stream" id="animepipe-glb">{glb}</script>
<script>{viewer}</script>
</body>
</html>
"""


def viewer_script() -> str:
    """The bundled viewer's source (package data).

    Raises
    ------
    InputError
        When the package was installed without it.
    """
    try:
        return resources.files(__name__).joinpath(VIEWER).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(None, f"the package lacks animepipe/preview/{VIEWER}: run make bundle") from None


def glb_animation(path: str | os.PathLike) -> dict:
    """Check a binary glTF 2.0 file and read its first animation's extent.

    Parameters
    ----------
    path : path-like
        A ``.glb`` (as :func:`animepipe.export.gltf.write_glb` writes).

    Returns
    -------
    dict
        ``bytes`` (the file), ``duration_s`` (the animation's last key time, s), ``frames``
        (its key count), ``fps`` (``animations[0].extras.fps``, or None).

    Raises
    ------
    InputError
        Not a glTF 2.0 binary, or without an animation.
    """
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror}") from None
    return _glb_info(data, path)


def _glb_info(data: bytes, path) -> dict:
    import json

    if len(data) < 20 or data[:4] != b"glTF" or struct.unpack_from("<I", data, 4)[0] != 2:
        raise InputError(path, "not a binary glTF 2.0 file")
    length, ctype = struct.unpack_from("<II", data, 12)
    if ctype != 0x4E4F534A or 20 + length > len(data):
        raise InputError(path, "not a binary glTF 2.0 file (no JSON chunk)")
    try:
        doc = json.loads(data[20 : 20 + length])
        anim = doc["animations"][0]
        acc = doc["accessors"][anim["samplers"][0]["input"]]
        duration, frames = float(acc["max"][0]), int(acc["count"])
    except (ValueError, KeyError, IndexError, TypeError):
        raise InputError(path, "glTF has no animation with timed keys") from None
    fps = (anim.get("extras") or {}).get("fps")
    return {"bytes": len(data), "duration_s": duration, "frames": frames, "fps": fps}


def wav_bytes(audio) -> bytes:
    """The audio as a mono 16-bit PCM WAV file in memory (every browser plays it).

    Parameters
    ----------
    audio : Audio
        Any rate and channel count; channels are averaged.
    """
    import soundfile as sf

    mono = audio.mono()
    buf = io.BytesIO()
    sf.write(buf, np.clip(mono.samples, -1.0, 1.0), mono.rate, subtype="PCM_16", format="WAV")
    return buf.getvalue()


def write_preview(
    path: str | os.PathLike,
    *,
    glb: str | os.PathLike,
    audio: str | os.PathLike,
    title: str | None = None,
) -> dict:
    """Write the self-contained preview page of a clip (atomically).

    Parameters
    ----------
    path : path-like
        The ``.html`` to write.
    glb : path-like
        The clip's binary glTF (mesh, morph targets, weight animation).
    audio : path-like
        The clip's audio (WAV/FLAC/OGG), inlined as a mono 16-bit WAV.
    title : str, optional
        The page title (default: the glb's file name without extension).

    Returns
    -------
    dict
        ``bytes`` (the page), ``glb_bytes``, ``audio_bytes`` (the inlined WAV), ``audio_s``
        (its duration, s), ``animation_s`` (the glTF animation's, s), ``frames``, ``fps``.

    Raises
    ------
    InputError
        A glb or audio that cannot be read, or audio of no length.
    """
    from animepipe.audio import read_audio

    try:
        with open(glb, "rb") as fh:
            glb_data = fh.read()
    except OSError as exc:
        raise InputError(glb, f"cannot read: {exc.strerror}") from None
    anim = _glb_info(glb_data, glb)
    sound = read_audio(audio)
    if sound.samples.shape[0] == 0:
        raise InputError(audio, "audio has no samples")
    if abs(sound.duration - anim["duration_s"]) > 0.25:
        log.warning(
            "%s: the animation lasts %.2f s, the audio %.2f s",
            os.fspath(glb),
            anim["duration_s"],
            sound.duration,
        )
    wav = wav_bytes(sound)
    name = title or os.path.splitext(os.path.basename(os.fspath(glb)))[0]
    fps = anim["fps"]
    caption = f"{html.escape(name)} &middot; {anim['frames']} frames" + (f" at {fps:g} fps" if fps else "")
    page = _PAGE.format(
        title=html.escape(name),
        caption=caption,
        audio=base64.b64encode(wav).decode("ascii"),
        glb=base64.b64encode(glb_data).decode("ascii"),
        viewer=viewer_script(),
    )
    data = page.encode("utf-8")
    with atomic_path(path, suffix=".html") as tmp:
        tmp.write_bytes(data)
    return {
        "bytes": len(data),
        "glb_bytes": anim["bytes"],
        "audio_bytes": len(wav),
        "audio_s": round(sound.duration, 6),
        "animation_s": round(anim["duration_s"], 6),
        "frames": anim["frames"],
        "fps": fps,
    }
