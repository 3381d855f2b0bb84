"""The rendered clip as an H.264 MP4 with its audio (PyAV), and a contact sheet of frames.

Frames go to the encoder as they are rendered (the same 8-bit sRGB images the PNGs hold), on
a worker thread, so the video costs no second pass over the frame files.
"""

from __future__ import annotations

import os
import queue
import tempfile
import threading
from fractions import Fraction
from pathlib import Path

import numpy as np

from animepipe.atomic import atomic_path
from animepipe.audio import Audio


class VideoWriter:
    """Encode RGB frames to H.264 (yuv420p) in MP4, muxed with AAC audio, written atomically.

    Parameters
    ----------
    path : path-like
        The ``.mp4`` to write (appears only when :meth:`close` succeeds).
    fps : float
        Frame rate.
    width, height : int
        Frame size; both even (yuv420p).
    audio : Audio, optional
        The sound track, encoded whole (AAC).
    crf : int
        x264 constant rate factor (lower: better, larger).
    preset : str
        x264 preset.
    threads : int
        x264 threads (fixed, so the same input gives the same bytes).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        fps: float,
        width: int,
        height: int,
        audio: Audio | None = None,
        crf: int = 20,
        preset: str = "medium",
        threads: int = 1,
    ):
        import av

        if width % 2 or height % 2:
            raise ValueError(f"H.264 yuv420p needs an even frame size, got {width}x{height}")
        self._path = Path(path)
        self._path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self._path.stem}.", suffix=".tmp.mp4", dir=self._path.parent)
        os.close(fd)
        self._tmp = Path(tmp)
        self._audio = audio
        try:
            self._out = av.open(
                os.fspath(self._tmp), mode="w", format="mp4", container_options={"fflags": "+bitexact"}
            )
            rate = Fraction(fps).limit_denominator(1001)
            vs = self._out.add_stream("libx264", rate=rate)
            vs.width, vs.height, vs.pix_fmt = int(width), int(height), "yuv420p"
            vs.options = {"crf": str(int(crf)), "preset": preset, "threads": str(int(threads))}
            self._vs = vs
            self._as = None
            if audio is not None:
                a = self._out.add_stream("aac", rate=int(audio.rate))
                a.layout = "mono"
                self._as = a
        except BaseException:
            self._tmp.unlink(missing_ok=True)
            raise
        self._q: queue.Queue = queue.Queue(maxsize=8)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="video", daemon=True)
        self._thread.start()
        self.n_frames = 0

    def add(self, rgb: np.ndarray, done: threading.Event | None = None) -> None:
        """Queue one frame (height, width, 3) uint8, top row first. When ``done`` is given
        the caller may reuse the buffer once it is set; otherwise the frame is copied."""
        if self._error is not None:
            raise self._error
        self._q.put((rgb if done is not None else rgb.copy(), done))
        self.n_frames += 1

    def _run(self) -> None:
        import av

        while True:
            item = self._q.get()
            if item is None:
                return
            rgb, done = item
            try:
                if self._error is None:
                    frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
                    for packet in self._vs.encode(frame):
                        self._out.mux(packet)
            except BaseException as exc:  # reported by add()/close()
                self._error = exc
            finally:
                if done is not None:
                    done.set()

    def close(self) -> None:
        """Flush the encoders, mux the audio and move the file into place."""
        import av

        self._q.put(None)
        self._thread.join()
        try:
            if self._error is not None:
                raise self._error
            for packet in self._vs.encode(None):
                self._out.mux(packet)
            if self._as is not None:
                samples = np.ascontiguousarray(self._audio.mono().samples, dtype=np.float32)[None, :]
                frame = av.AudioFrame.from_ndarray(samples, format="flt", layout="mono")
                frame.sample_rate = int(self._audio.rate)
                frame.pts = 0
                for packet in self._as.encode(frame):
                    self._out.mux(packet)
                for packet in self._as.encode(None):
                    self._out.mux(packet)
            self._out.close()
        except BaseException:
            self._out.close()
            self._tmp.unlink(missing_ok=True)
            raise
        os.replace(self._tmp, self._path)

    def abort(self) -> None:
        """Stop without leaving a file."""
        self._q.put(None)
        self._thread.join()
        try:
            self._out.close()
        finally:
            self._tmp.unlink(missing_ok=True)


def probe_video(path: str | os.PathLike) -> dict:
    """Facts about an MP4: ``codec``, ``width``, ``height``, ``fps``, ``frames`` (decoded),
    ``audio_codec`` (or None), ``audio_rate``, ``duration`` (seconds)."""
    import av

    with av.open(os.fspath(path)) as c:
        vs = c.streams.video[0]
        info = {
            "codec": vs.codec_context.name,
            "width": vs.codec_context.width,
            "height": vs.codec_context.height,
            "fps": float(vs.average_rate or vs.base_rate or 0),
            "audio_codec": None,
            "audio_rate": None,
            "duration": float(c.duration / 1e6) if c.duration else None,
        }
        if c.streams.audio:
            a = c.streams.audio[0]
            info["audio_codec"], info["audio_rate"] = a.codec_context.name, a.codec_context.sample_rate
        info["frames"] = sum(1 for _ in c.decode(video=0))
    return info


# -------------------------------------------------------------------- contact sheet
def contact_indices(n_frames: int, n_cells: int) -> np.ndarray:
    """Evenly spaced frame indices for a sheet of ``n_cells`` (first and last included)."""
    n = min(n_frames, n_cells)
    return np.unique(np.round(np.linspace(0, n_frames - 1, n)).astype(np.int64))


def thumbnail(image: np.ndarray, *, width: int) -> np.ndarray:
    """A (h', width, 3) uint8 downscale of an RGB uint8 image: box filter by the whole factor,
    then nearest-pixel to the exact size (a few ms; OpenImageIO's resize takes ~0.5 s here)."""
    h, w = image.shape[:2]
    k = max(1, w // width)
    hh, ww = (h // k) * k, (w // k) * k
    small = image[:hh, :ww, :3].reshape(hh // k, k, ww // k, k, 3).mean(axis=(1, 3))
    height = max(1, round(h * width / w))
    ys = np.minimum((np.arange(height) + 0.5) * small.shape[0] / height, small.shape[0] - 1).astype(int)
    xs = np.minimum((np.arange(width) + 0.5) * small.shape[1] / width, small.shape[1] - 1).astype(int)
    return np.round(small[ys][:, xs]).astype(np.uint8)


def contact_sheet(
    path: str | os.PathLike,
    thumbs: list[np.ndarray],
    *,
    columns: int,
    labels: list[str] | None = None,
    gap: int = 4,
    background=(16, 16, 16),
) -> np.ndarray:
    """Lay thumbnails out in a grid, label each, and write a PNG (atomically).

    Parameters
    ----------
    path : path-like
    thumbs : list of ndarray, each (h, w, 3) uint8, all the same size
    columns : int
    labels : list of str, optional
        One caption per thumbnail (e.g. ``"frame 12  0.40 s"``), drawn at its top left.
    gap : int
        Pixels between cells.

    Returns
    -------
    ndarray, shape (H, W, 3), uint8: the sheet.
    """
    import OpenImageIO as oiio

    from animepipe.render.frames import write_png

    if not thumbs:
        raise ValueError("no frames for the contact sheet")
    h, w = thumbs[0].shape[:2]
    columns = max(1, min(columns, len(thumbs)))
    rows = -(-len(thumbs) // columns)
    sheet = np.empty((rows * h + (rows + 1) * gap, columns * w + (columns + 1) * gap, 3), dtype=np.uint8)
    sheet[:] = np.asarray(background, dtype=np.uint8)
    for i, t in enumerate(thumbs):
        r, c = divmod(i, columns)
        y, x = gap + r * (h + gap), gap + c * (w + gap)
        sheet[y : y + h, x : x + w] = t[..., :3]
    if labels:
        buf = oiio.ImageBuf(sheet)
        size = max(10, h // 12)
        for i, text in enumerate(labels):
            r, c = divmod(i, columns)
            oiio.ImageBufAlgo.render_text(
                buf, gap + c * (w + gap) + 4, gap + r * (h + gap) + size + 2, text, size, "", (0.9, 0.9, 0.9)
            )
        sheet = buf.get_pixels(oiio.UINT8)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        write_png(tmp, sheet, compression=6)
    return sheet
