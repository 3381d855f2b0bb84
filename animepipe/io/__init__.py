"""File formats the pipeline reads and writes outside its own HDF5 tracks (C3D motion capture)."""

from animepipe.io.c3d import C3DCapture, read_c3d, write_c3d

__all__ = ["C3DCapture", "read_c3d", "write_c3d"]
