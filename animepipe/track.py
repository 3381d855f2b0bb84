"""The motion data model that every stage shares.

A :class:`Track` holds marker trajectories of one utterance with everything needed to
interpret them: frame rate, marker names, motion groups, units, and (after cleaning) the
rigid head motion that was removed from the markers.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, replace
from typing import Any

import h5py
import numpy as np

from animepipe.atomic import atomic_path
from animepipe.errors import InputError

#: The paper's three motion groups (section 3.2).
GROUPS = ("head", "upper", "lips")

FORMAT = "animepipe.track/1"


def proper_rotation(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rotation nearest to a cross-covariance, with a reflection turned into a rotation.

    Parameters
    ----------
    cov : ndarray, shape (..., 3, 3)
        ``sum_k w_k dst_k src_k^T`` of centred point sets (one per leading index).

    Returns
    -------
    rot : ndarray, shape (..., 3, 3)
        Proper rotations (det +1) maximising ``trace(rot^T cov)``.
    sv : ndarray, shape (..., 3)
        The singular values of ``cov``.
    d : ndarray, shape (...)
        +1, or -1 where the last singular direction was flipped.
    """
    u, sv, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    d = np.where(d == 0, 1.0, d)
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return u @ vt, sv, d


def kabsch(src: np.ndarray, dst: np.ndarray, *, scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Rotation ``r``, translation ``t`` (and scale ``s``) with ``s * r @ src + t`` closest to ``dst``.

    The project's one least-squares fit of one point set onto another (Kabsch; Umeyama 1991
    with ``scale``); the weighted per-frame fit of the cleaning stage
    (:func:`animepipe.capture.clean.rigid.kabsch`) shares :func:`proper_rotation`.

    Parameters
    ----------
    src, dst : ndarray, shape (n_points, 3)
        Corresponding points (finite), any one unit (mm).
    scale : bool
        Also fit a uniform scale; else ``s`` is 1.

    Returns
    -------
    r : ndarray, shape (3, 3)
        A proper rotation (det +1).
    t : ndarray, shape (3,)
    s : float
    """
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mu_s, dst - mu_d
    r, sv, d = proper_rotation(b.T @ a)
    s = float((sv[0] + sv[1] + d * sv[2]) / np.sum(a**2)) if scale else 1.0
    return r, mu_d - s * r @ mu_s, s


def interp_gaps(x: np.ndarray, bad: np.ndarray | None = None, *, empty: float = 0.0) -> np.ndarray:
    """Entries of ``x`` replaced by linear interpolation along time (axis 0), ends held.

    The project's one linear gap fill: each column (every index but the first) is interpolated
    from its own good entries; before the first or after the last good one the nearest good
    value is held.

    Parameters
    ----------
    x : ndarray, shape (n_frames, ...)
        Per-frame values (markers in mm, coefficients, features).
    bad : ndarray of bool, shape (n_frames,) or like ``x``, optional
        Entries to replace: whole frames, or single entries; default the non-finite ones.
    empty : float
        The value of a column with no good entry.

    Returns
    -------
    ndarray, float64, the shape of ``x`` (a copy).
    """
    x = np.array(x, dtype=np.float64)
    flat = x.reshape(len(x), -1)
    if bad is None:
        bad = ~np.isfinite(flat)
    else:
        bad = np.asarray(bad, dtype=bool)
        bad = np.broadcast_to(bad[:, None], flat.shape) if bad.ndim == 1 else bad.reshape(flat.shape)
    t = np.arange(len(flat))
    for j in np.flatnonzero(bad.any(axis=0)):
        ok = ~bad[:, j]
        flat[~ok, j] = np.interp(t[~ok], t[ok], flat[ok, j]) if ok.any() else empty
    return x


@dataclass
class Track:
    """Marker trajectories of one take.

    Parameters
    ----------
    markers : ndarray, shape (n_frames, n_markers, 3)
        Positions, float64, in ``units``. NaN marks a gap (marker not seen in that frame).
    rate : float
        Frame rate in Hz.
    names : list of str, length n_markers
        Marker labels.
    groups : dict of str to list of str
        Motion group name (``head``, ``upper``, ``lips``) to the labels it holds.
    units : str
        Length unit of ``markers`` (``"mm"`` throughout the pipeline).
    head : ndarray, shape (n_frames, 4, 4), optional
        Rigid head transform per frame (head coordinates to world), set by the cleaning
        stage once it has removed head motion; ``markers`` are then in head coordinates.
    meta : dict
        JSON-serialisable facts (utterance id, emotion, take, source file, ...).
    """

    markers: np.ndarray
    rate: float
    names: list[str]
    groups: dict[str, list[str]] = field(default_factory=dict)
    units: str = "mm"
    head: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.markers = np.asarray(self.markers, dtype=np.float64)
        self.names = [str(n) for n in self.names]
        if self.markers.ndim != 3 or self.markers.shape[2] != 3:
            raise ValueError(f"markers must be (n_frames, n_markers, 3), got {self.markers.shape}")
        if self.markers.shape[1] != len(self.names):
            raise ValueError(f"{self.markers.shape[1]} marker columns but {len(self.names)} names")
        if len(set(self.names)) != len(self.names):
            raise ValueError("marker names must be unique")
        if not self.rate > 0:
            raise ValueError(f"rate must be positive, got {self.rate}")
        if self.head is not None:
            self.head = np.asarray(self.head, dtype=np.float64)
            if self.head.shape != (self.n_frames, 4, 4):
                raise ValueError(f"head must be ({self.n_frames}, 4, 4), got {self.head.shape}")
        known = set(self.names)
        for g, labels in self.groups.items():
            missing = [n for n in labels if n not in known]
            if missing:
                raise ValueError(f"group {g!r} names unknown markers {missing[:5]}")

    # ------------------------------------------------------------------ shape
    @property
    def n_frames(self) -> int:
        return self.markers.shape[0]

    @property
    def n_markers(self) -> int:
        return self.markers.shape[1]

    @property
    def duration(self) -> float:
        """Length in seconds (n_frames / rate)."""
        return self.n_frames / self.rate

    @property
    def times(self) -> np.ndarray:
        """Frame times in seconds, shape (n_frames,)."""
        return np.arange(self.n_frames) / self.rate

    # ------------------------------------------------------------- selection
    def index(self, names: list[str] | str) -> np.ndarray:
        """Column indices of the given marker names (or of a group's markers)."""
        if isinstance(names, str):
            names = self.groups[names]
        pos = {n: i for i, n in enumerate(self.names)}
        try:
            return np.array([pos[n] for n in names], dtype=np.int64)
        except KeyError as exc:
            raise KeyError(f"unknown marker {exc.args[0]!r}") from None

    def select(self, names: list[str] | str) -> Track:
        """A new track holding only the given markers (or one group's markers)."""
        if isinstance(names, str):
            names = self.groups[names]
        idx = self.index(names)
        keep = set(names)
        groups = {g: [n for n in labels if n in keep] for g, labels in self.groups.items()}
        return replace(self, markers=self.markers[:, idx].copy(), names=list(names),
                       groups={g: v for g, v in groups.items() if v}, meta=dict(self.meta))

    def flat(self, group: str | None = None) -> np.ndarray:
        """Markers as a (n_frames, 3 * n_markers) matrix (x, y, z of each marker in turn)."""
        m = self.markers if group is None else self.markers[:, self.index(group)]
        return m.reshape(m.shape[0], -1)

    def with_markers(self, markers: np.ndarray, **changes: Any) -> Track:
        """A copy with new marker positions (same names), plus any other field changes."""
        return replace(self, markers=np.asarray(markers, dtype=np.float64), **changes)

    def world(self) -> np.ndarray:
        """Markers in world coordinates: ``head`` applied when present, shape (n_frames, n_markers, 3)."""
        if self.head is None:
            return self.markers.copy()
        r, t = self.head[:, :3, :3], self.head[:, :3, 3]
        return np.einsum("fij,fmj->fmi", r, self.markers) + t[:, None, :]

    def in_head_frame_of(self, reference: Track, *, group: str = "head") -> Track:
        """This track re-expressed in the head frame of another (a rest pose, say).

        Head coordinates are defined per take by the cleaning stage (from the rigid head
        markers), and a face mesh has its own. A rigid fit of this track's head markers (their
        median over frames) onto the reference's (its first frame) maps one frame to the
        other; ``head`` is updated so that :meth:`world` is unchanged.
        """
        names = [n for n in self.groups.get(group, []) if n in set(reference.names)]
        if len(names) < 3:
            raise ValueError(f"need three {group!r} markers shared with the reference, got {len(names)}")
        src = np.nanmedian(self.markers[:, self.index(names)], axis=0)
        dst = reference.markers[0, reference.index(names)]
        ok = np.isfinite(src).all(axis=1) & np.isfinite(dst).all(axis=1)
        if ok.sum() < 3:
            raise ValueError(f"fewer than three {group!r} markers are seen in both tracks")
        rot, trans, _ = kabsch(src[ok], dst[ok])
        markers = self.markers @ rot.T + trans
        head = None
        if self.head is not None:
            inv = np.eye(4)
            inv[:3, :3], inv[:3, 3] = rot.T, -rot.T @ trans
            head = self.head @ inv
        return replace(self, markers=markers, head=head, meta=dict(self.meta))

    # -------------------------------------------------------------------- I/O
    def save(self, path: str | os.PathLike) -> None:
        """Write to HDF5 atomically (layout in ``data_schemas/track.md``).

        The file is built in memory and written in one go, so a full disk or a file-size
        limit is one OSError (HDF5 failing inside its close would only print tracebacks).
        """
        import io

        buf = io.BytesIO()
        with h5py.File(buf, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["rate"] = float(self.rate)
            f.attrs["units"] = self.units
            f.attrs["meta"] = json.dumps(self.meta, sort_keys=True)
            f.create_dataset("markers", data=self.markers)
            f.create_dataset("names", data=np.array(self.names, dtype=h5py.string_dtype()))
            g = f.create_group("groups")
            for name, labels in self.groups.items():
                g.create_dataset(name, data=np.array(labels, dtype=h5py.string_dtype()))
            if self.head is not None:
                f.create_dataset("head", data=self.head)
        with atomic_path(path) as tmp:
            tmp.write_bytes(buf.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike) -> Track:
        """Read a track written by :meth:`save`."""
        from animepipe.checks import reading

        try:
            with reading(path, "HDF5 track"), h5py.File(path, "r") as f:
                if f.attrs.get("format") != FORMAT:
                    raise InputError(path, f"not an animepipe track (format {f.attrs.get('format')!r})")
                names = [s.decode() if isinstance(s, bytes) else s for s in f["names"][()]]
                groups = {k: [s.decode() if isinstance(s, bytes) else s for s in v[()]]
                          for k, v in f["groups"].items()}
                head = f["head"][()] if "head" in f else None
                return cls(markers=f["markers"][()], rate=float(f.attrs["rate"]), names=names,
                           groups=groups, units=str(f.attrs["units"]), head=head,
                           meta=json.loads(f.attrs["meta"]))
        except OSError as exc:
            raise InputError(path, f"cannot read HDF5 track: {exc}") from None
