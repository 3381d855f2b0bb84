"""Mapping marker motion onto the mesh: region-wise RBF interpolation of displacements.

Paper section 7: every frame is a displacement from the rest frame; the displacements of the
markers' mesh points are extended to the whole face by radial basis function interpolation,
one interpolant per region, driven only by that region's markers, and the regions are blended
with smooth per-vertex weights. The rigid head motion is applied afterwards (by the renderer,
as the model matrix).

RBF interpolation is linear in the data, so the whole mapping is one precomputed matrix
``G`` (n_vertices x n_markers): interpolating the identity gives each marker's influence on
each vertex, the region weights blend the rows, and a frame is ``rest + G @ D``.
"""

from __future__ import annotations

import logging
import os

import numpy as np

from animepipe.errors import InputError
from animepipe.render.bind import Binding
from animepipe.track import interp_gaps

log = logging.getLogger(__name__)

#: Lowest polynomial degree each scipy RBF kernel needs (scipy.interpolate.RBFInterpolator).
_MIN_DEGREE = {
    "linear": 0,
    "thin_plate_spline": 1,
    "cubic": 1,
    "quintic": 2,
    "multiquadric": 0,
    "inverse_multiquadric": -1,
    "inverse_quadratic": -1,
    "gaussian": -1,
}


class RegionRBF:
    """Region-wise RBF displacement mapping (an estimator: ``fit`` then ``transform``).

    Parameters
    ----------
    kernel : str
        scipy RBF kernel; ``linear`` (phi(r) = -r, the 3D biharmonic spline) by default.
    degree : int or None
        Polynomial degree added to each interpolant; None: 1 where the region's markers span
        3D (at least 4, not coplanar), else 0, so even a one-marker eyelid is well posed.
    smoothing : float
        scipy smoothing (0 interpolates exactly).
    epsilon : float, optional
        Shape parameter, for the kernels that need one (in mesh units).
    falloff : (float, float), optional
        ``(near, far)`` in mesh units: a vertex farther than ``near`` from every marker of
        its region moves less, and one beyond ``far`` only follows the head. Interpolants
        extrapolate badly far from their markers (the back of a head, the neck); real faces
        do not move there.

    Attributes
    ----------
    G_ : ndarray, shape (n_active, n_markers), float32
        Displacement of each active vertex per unit displacement of each marker.
    active_ : ndarray, shape (n_active,)
        Vertices that move with the markers (the others only follow the head).
    rest_ : ndarray, shape (n_vertices, 3), float32
        Rest positions, mesh units.
    names_ : list of str
        Marker labels, the columns of ``G_``.
    scale_ : float
        Mesh units per millimetre (displacements are given in mm).
    """

    def __init__(
        self,
        *,
        kernel: str = "linear",
        degree: int | None = None,
        smoothing: float = 0.0,
        epsilon: float | None = None,
        falloff: tuple[float, float] | None = None,
    ):
        if falloff is not None and not 0 <= falloff[0] < falloff[1]:
            raise ValueError(f"falloff must be (near, far) with 0 <= near < far, got {falloff}")
        self.falloff = falloff
        if kernel not in _MIN_DEGREE:
            raise ValueError(f"unknown RBF kernel {kernel!r}; known: {sorted(_MIN_DEGREE)}")
        self.kernel = kernel
        self.degree = degree
        self.smoothing = smoothing
        self.epsilon = epsilon

    def fit(self, vertices: np.ndarray, binding: Binding) -> RegionRBF:
        """Precompute the mapping for a mesh at rest.

        Parameters
        ----------
        vertices : ndarray, shape (n_vertices, 3)
            The mesh at rest, mesh units.
        binding : Binding
        """
        from scipy.interpolate import RBFInterpolator

        vertices = np.asarray(vertices, dtype=np.float64)
        centres = binding.points(vertices)
        n, k = len(vertices), binding.n_markers
        w = binding.weights
        g = np.zeros((n, k))
        for r, region in enumerate(binding.regions):
            idx = np.where(binding.drives[:, r])[0]
            rows = np.where(w[:, r] > 1e-6)[0]
            if not len(idx) or not len(rows):
                continue
            pts = centres[idx]
            _check_distinct(pts, [binding.names[i] for i in idx], region)
            kernel, degree = self._choose(pts)
            kw = {"epsilon": self.epsilon} if self.epsilon is not None else {}
            interp = RBFInterpolator(
                pts, np.eye(len(idx)), kernel=kernel, degree=degree, smoothing=self.smoothing, **kw
            )
            wr = w[rows, r]
            if self.falloff is not None:
                from scipy.spatial import cKDTree

                d = cKDTree(pts).query(vertices[rows])[0]
                x = np.clip((d - self.falloff[0]) / (self.falloff[1] - self.falloff[0]), 0.0, 1.0)
                wr = wr * (1.0 - x * x * (3.0 - 2.0 * x))
            g[np.ix_(rows, idx)] += wr[:, None] * interp(vertices[rows])
            log.debug(
                "region %s: %d markers, %d vertices, kernel %s degree %d",
                region,
                len(idx),
                len(rows),
                kernel,
                degree,
            )
        self.active_ = np.where(np.abs(g).sum(axis=1) > 0)[0]
        self.G_ = np.ascontiguousarray(g[self.active_], dtype=np.float32)
        self.rest_ = np.ascontiguousarray(vertices, dtype=np.float32)
        self.names_ = list(binding.names)
        self.scale_ = 1.0 / binding.mm_per_unit
        return self

    def _choose(self, pts: np.ndarray) -> tuple[str, int]:
        if self.degree is not None:
            degree = self.degree
        else:
            spans = len(pts) >= 4 and np.linalg.matrix_rank(pts - pts.mean(0), tol=1e-6 * np.ptp(pts)) == 3
            degree = 1 if spans else 0
        kernel = self.kernel
        if degree < _MIN_DEGREE[kernel] or (degree == 1 and len(pts) < 4):
            kernel, degree = "linear", 0  # too few markers for this kernel's polynomial
        return kernel, degree

    def displacements(self, marker_disp: np.ndarray) -> np.ndarray:
        """Vertex displacements, mesh units.

        Parameters
        ----------
        marker_disp : ndarray, shape (n_frames, n_markers, 3) or (n_markers, 3)
            Marker displacements from the rest frame, mm (NaN not allowed).

        Returns
        -------
        ndarray, shape (n_frames, n_vertices, 3) or (n_vertices, 3), float32
        """
        d = np.asarray(marker_disp, dtype=np.float32) * np.float32(self.scale_)
        single = d.ndim == 2
        d = d[None] if single else d
        out = np.zeros((len(d), len(self.rest_), 3), dtype=np.float32)
        out[:, self.active_] = np.einsum("vk,fkd->fvd", self.G_, d)
        return out[0] if single else out

    def transform(self, marker_disp: np.ndarray) -> np.ndarray:
        """Deformed vertices ``rest + displacements``, same shapes as :meth:`displacements`."""
        return self.rest_ + self.displacements(marker_disp)

    def deform_into(self, marker_disp: np.ndarray, out: np.ndarray, scratch: np.ndarray) -> np.ndarray:
        """One frame without allocation: ``out[:] = rest + G @ D`` (float32).

        Parameters
        ----------
        marker_disp : ndarray, shape (n_markers, 3), float32, mm
        out : ndarray, shape (n_vertices, 3), float32
        scratch : ndarray, shape (n_active, 3), float32
        """
        np.matmul(self.G_, marker_disp, out=scratch)
        scratch *= np.float32(self.scale_)
        out[:] = self.rest_
        out[self.active_] += scratch
        return out

    # ------------------------------------------------------------------ I/O
    def save(self, path: str | os.PathLike) -> None:
        """Write the fitted mapping to npz (atomically)."""
        from animepipe.atomic import atomic_path

        with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as f:
            np.savez(
                f,
                G=self.G_,
                active=self.active_,
                rest=self.rest_,
                names=np.array(self.names_),
                scale=self.scale_,
                kernel=self.kernel,
            )

    @classmethod
    def load(cls, path: str | os.PathLike) -> RegionRBF:
        with np.load(path, allow_pickle=False) as z:
            self = cls(kernel=str(z["kernel"]))
            self.G_, self.active_, self.rest_ = z["G"], z["active"], z["rest"]
            self.names_ = [str(s) for s in z["names"]]
            self.scale_ = float(z["scale"])
        return self


def _check_distinct(pts: np.ndarray, names: list[str], region: str) -> None:
    from scipy.spatial import cKDTree

    pairs = cKDTree(pts).query_pairs(1e-9 * max(np.ptp(pts), 1.0))
    if pairs:
        i, j = sorted(pairs)[0]
        raise InputError(
            None,
            f"markers {names[i]!r} and {names[j]!r} are bound to the same mesh point "
            f"and both drive region {region!r}",
        )


# ----------------------------------------------------------------------- timing
def resample(
    markers: np.ndarray, head: np.ndarray | None, *, rate: float, fps: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resample a motion to the video frame rate.

    Markers are interpolated linearly; the head rotation by slerp and its translation
    linearly.

    Parameters
    ----------
    markers : ndarray, shape (n_frames, n_markers, 3)
        Without gaps (see :func:`animepipe.track.interp_gaps`).
    head : ndarray, shape (n_frames, 4, 4), optional
        Head-to-world transforms; None gives identities.
    rate : float
        Motion frame rate, Hz.
    fps : float
        Video frame rate, Hz.

    Returns
    -------
    markers : ndarray, shape (n_video, n_markers, 3)
    head : ndarray, shape (n_video, 4, 4)
    times : ndarray, shape (n_video,)
        Seconds; frame j is at j / fps, for all j with j / fps within the motion.
    """
    from scipy.interpolate import interp1d
    from scipy.spatial.transform import Rotation, Slerp

    n = len(markers)
    t_src = np.arange(n) / rate
    n_out = int(np.floor(t_src[-1] * fps + 1e-9)) + 1
    times = np.arange(n_out) / fps
    if n == 1:
        out = np.repeat(markers, n_out, axis=0)
    else:
        out = interp1d(t_src, markers, axis=0, assume_sorted=True)(times)
    hv = np.tile(np.eye(4), (n_out, 1, 1))
    if head is not None:
        if n == 1:
            hv[:] = head[0]
        else:
            rot = Rotation.from_matrix(head[:, :3, :3])
            hv[:, :3, :3] = Slerp(t_src, rot)(times).as_matrix()
            hv[:, :3, 3] = interp1d(t_src, head[:, :3, 3], axis=0, assume_sorted=True)(times)
    return out, hv, times


def rest_displacements(
    motion, names: list[str], rest: np.ndarray, *, fps: float, what: str = "the motion"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Displacements of bound markers from their rest positions, resampled to ``fps``.

    The one preparation of a motion for a face or a rig (render, export and the export
    binding's calibration): the markers ``names`` with their gaps filled
    (:func:`~animepipe.track.interp_gaps`; a marker never seen is at 0), minus ``rest``, then
    :func:`resample`.

    Parameters
    ----------
    motion : Track
        Markers in head coordinates, mm (``head``: head-to-world transforms or None).
    names : list of str
        Bound markers (all in the motion).
    rest : ndarray, shape (len(names), 3)
        Rest positions, mm.
    fps : float
        Output frame rate, Hz.
    what : str
        How an error names the motion.

    Returns
    -------
    disp : ndarray, shape (n_out, len(names), 3), mm
    head : ndarray, shape (n_out, 4, 4)
    times : ndarray, shape (n_out,), seconds
    """
    pos = {n: i for i, n in enumerate(motion.names)}
    missing = [n for n in names if n not in pos]
    if missing:
        raise InputError(None, f"{what} lacks bound markers {missing[:5]}")
    disp = interp_gaps(motion.markers[:, [pos[n] for n in names]]) - rest[None]
    return resample(disp, motion.head, rate=motion.rate, fps=fps)
