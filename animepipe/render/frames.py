"""Writing rendered frames with OpenImageIO: PNG (8-bit sRGB) and EXR (linear half or float).

Frame files are numbered by frame, ``frame_000000.png`` / ``frame_000000.exr``, starting at 0
(frame j shows time j / fps). :class:`FrameWriter` writes them on a thread pool (OpenImageIO
compresses outside the GIL), so the renderer keeps drawing while earlier frames are encoded.
"""

from __future__ import annotations

import os
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

#: File name pattern of frame j: ``FRAME_NAME.format(j, ext)``.
FRAME_NAME = "frame_{:06d}.{}"

#: libpng's "up" row filter: about half the time of the default adaptive choice of filters,
#: for files a few per cent larger (rendered faces on a flat background).
PNG_FILTER_UP = 32

#: EXR compressions OpenImageIO writes.
EXR_COMPRESSIONS = ("none", "rle", "zip", "zips", "piz", "pxr24", "b44", "dwaa", "dwab")


def frame_name(index: int, ext: str) -> str:
    """The file name of frame ``index`` (0-based), e.g. ``frame_000012.png``."""
    return FRAME_NAME.format(index, ext)


def write_png(path: str | os.PathLike, image: np.ndarray, *, compression: int = 1) -> None:
    """Write an 8-bit sRGB PNG.

    Parameters
    ----------
    path : path-like
    image : ndarray, shape (height, width, 3 or 4), uint8
        Rows top-down, sRGB-encoded; a 4th channel is written as unassociated alpha.
    compression : int
        zlib level 0-9 (1: fast; OpenImageIO's default 6 takes about twice as long).
    """
    import OpenImageIO as oiio

    h, w, c = image.shape
    spec = oiio.ImageSpec(w, h, c, "uint8")
    spec.attribute("png:compressionLevel", int(compression))
    spec.attribute("png:filter", PNG_FILTER_UP)
    spec.attribute("oiio:ColorSpace", "sRGB")
    if c == 4:
        spec.attribute("oiio:UnassociatedAlpha", 1)
    _write(path, spec, image)


def write_exr(
    path: str | os.PathLike, image: np.ndarray, *, dtype: str = "half", compression: str = "rle"
) -> None:
    """Write a linear-light OpenEXR image.

    Parameters
    ----------
    path : path-like
    image : ndarray, shape (height, width, 3 or 4), float16 or float32
        Linear values, rows top-down.
    dtype : str
        ``half`` or ``float`` pixels in the file.
    compression : str
        One of :data:`EXR_COMPRESSIONS`.
    """
    import OpenImageIO as oiio

    if dtype not in ("half", "float"):
        raise ValueError(f"EXR dtype must be half or float, got {dtype!r}")
    if compression not in EXR_COMPRESSIONS:
        raise ValueError(f"unknown EXR compression {compression!r}")
    h, w, c = image.shape
    spec = oiio.ImageSpec(w, h, c, dtype)
    spec.attribute("compression", compression)
    spec.attribute("oiio:ColorSpace", "lin_rec709")
    spec.attribute("DateTime", "")  # else OpenEXR stamps the write time: reruns would differ
    if c == 4:
        spec.channelnames = ("R", "G", "B", "A")
    _write(path, spec, image)


def _write(path: str | os.PathLike, spec, image: np.ndarray) -> None:
    import OpenImageIO as oiio

    path = os.fspath(path)
    out = oiio.ImageOutput.create(path)
    if out is None:
        raise OSError(f"OpenImageIO cannot write {path}: {oiio.geterror()}")
    try:
        if not out.open(path, spec) or not out.write_image(np.ascontiguousarray(image)):
            raise OSError(f"OpenImageIO failed writing {path}: {out.geterror()}")
    finally:
        out.close()


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image as float32 (height, width, channels): PNG values in [0, 1] as stored
    (sRGB, alpha not premultiplied), EXR linear."""
    import OpenImageIO as oiio

    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)  # else PNG colours come back premultiplied
    buf = oiio.ImageBuf(os.fspath(path), 0, 0, config)
    if buf.has_error:
        raise OSError(f"cannot read {path}: {buf.geterror()}")
    return buf.get_pixels(oiio.FLOAT)


class FrameWriter:
    """Writes numbered PNG and/or EXR frames into a folder on a thread pool.

    Parameters
    ----------
    folder : path-like
        Existing output folder.
    png, exr : bool
        Which files to write per frame.
    threads : int
        Writer threads.
    png_compression : int
    exr_dtype : str
    exr_compression : str
    """

    def __init__(
        self,
        folder: str | os.PathLike,
        *,
        png: bool = True,
        exr: bool = True,
        threads: int = 2,
        png_compression: int = 1,
        exr_dtype: str = "half",
        exr_compression: str = "rle",
    ):
        self.folder = Path(folder)
        self.png, self.exr = png, exr
        self.png_compression = png_compression
        self.exr_dtype, self.exr_compression = exr_dtype, exr_compression
        self._pool = ThreadPoolExecutor(max_workers=max(1, threads), thread_name_prefix="frames")

    def submit(self, index: int, srgb: np.ndarray | None, linear: np.ndarray | None) -> Future:
        """Queue frame ``index``; the buffers must stay untouched until the future is done."""
        return self._pool.submit(self._write, index, srgb, linear)

    def _write(self, index: int, srgb: np.ndarray | None, linear: np.ndarray | None) -> None:
        if self.png and srgb is not None:
            write_png(self.folder / frame_name(index, "png"), srgb, compression=self.png_compression)
        if self.exr and linear is not None:
            write_exr(
                self.folder / frame_name(index, "exr"),
                linear,
                dtype=self.exr_dtype,
                compression=self.exr_compression,
            )

    def close(self) -> None:
        """Wait for every queued frame (re-raising the first write error)."""
        self._pool.shutdown(wait=True)

    def __enter__(self) -> FrameWriter:
        return self

    def __exit__(self, *exc) -> None:
        self._pool.shutdown(wait=True, cancel_futures=exc[0] is not None)
