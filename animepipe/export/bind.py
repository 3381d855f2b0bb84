"""The markers' places on a rig, and the rig the config asks for.

The ICT head's face differs from the performer's, so the markers are carried onto it by a
similarity transform fitted to a few landmark correspondences and then bound to the nearest
surface point (:func:`bind_to_rig`). The motion must be in the rest pose's head frame
(:func:`in_rest_frame`; synthesized clips live in the database's), the head markers are rigid
(no shape moves them, :attr:`RigBinding.rigid`), and, since two faces of different build move
differently at corresponding points, the markers' places are refined on training motion within
a few millimetres of the geometric binding (:func:`calibrate_binding`).
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from animepipe.errors import InputError
from animepipe.export.params import ExportParams
from animepipe.export.rig import Rig, bind_surface, load_ict_rig, pca_rig
from animepipe.export.solve import BlendshapeSolver
from animepipe.progress import progress
from animepipe.track import kabsch

log = logging.getLogger(__name__)


@dataclass
class RigBinding:
    """Markers placed on a rig, and the similarity that carries motion onto it.

    Attributes
    ----------
    names : list of str
    vertex_ids, bary : ndarray, shape (n_markers, 3)
        Surface point of each marker on the rig mesh.
    scale : float
        Rig millimetres per motion millimetre.
    rotation : ndarray, shape (3, 3)
        Motion (head) axes to rig axes.
    fit_error_mm : float
        RMS distance of the landmark pairs after the similarity (rig mm); 0 without one.
    rigid : ndarray of bool, shape (n_markers,), optional
        Markers fixed to the skull (the head group): in head coordinates no expression moves
        them, whatever the skin of the rig does under them. None: none.
    """

    names: list[str]
    vertex_ids: np.ndarray
    bary: np.ndarray
    scale: float = 1.0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    fit_error_mm: float = 0.0
    rigid: np.ndarray | None = None

    def basis(self, rig: Rig) -> np.ndarray:
        """Marker displacement of each shape at full weight, rig mm, shape (n_markers, 3, n_shapes).

        Rows of rigid markers are 0: the head markers define the head frame, so a shape that
        moves the rig's skin where one is bound (the forehead under ``browOuterUp``, the nose
        bridge under ``noseSneer``) must not be credited or blamed for it.
        """
        d = np.einsum("mj,kmjd->mdk", self.bary, rig.deltas[:, self.vertex_ids].astype(np.float64))
        if self.rigid is not None:
            d[np.asarray(self.rigid, dtype=bool)] = 0.0
        return d * rig.mm_per_unit

    def to_rig(self, disp: np.ndarray) -> np.ndarray:
        """Motion displacements (..., n_markers, 3), mm, to rig mm."""
        return self.scale * np.asarray(disp) @ self.rotation.T

    def save(self, path: str | os.PathLike, *, meta: dict | None = None) -> None:
        """Write as JSON (atomically)."""
        from animepipe.atomic import write_text

        doc = {
            "names": list(self.names),
            "vertex_ids": np.asarray(self.vertex_ids).astype(int).tolist(),
            "bary": np.asarray(self.bary, dtype=float).tolist(),
            "scale": float(self.scale),
            "rotation": np.asarray(self.rotation, dtype=float).tolist(),
            "fit_error_mm": float(self.fit_error_mm),
            "rigid": [] if self.rigid is None else np.asarray(self.rigid, dtype=bool).tolist(),
            "meta": meta or {},
        }
        write_text(path, json.dumps(doc, indent=1) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> RigBinding:
        try:
            doc = json.loads(Path(path).read_text(encoding="utf-8"))
            n = len(doc["names"])
            b = cls(
                names=list(doc["names"]),
                vertex_ids=np.asarray(doc["vertex_ids"], dtype=np.int64).reshape(n, 3),
                bary=np.asarray(doc["bary"], dtype=np.float64).reshape(n, 3),
                scale=float(doc["scale"]),
                rotation=np.asarray(doc["rotation"], dtype=np.float64).reshape(3, 3),
                fit_error_mm=float(doc.get("fit_error_mm", 0.0)),
                rigid=np.asarray(doc["rigid"], dtype=bool) if doc.get("rigid") else None,
            )
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(path, f"not a rig binding: {exc}") from None
        return b


def bind_to_rig(
    *,
    rig: Rig,
    names: list[str],
    rest: np.ndarray,
    landmarks: dict[str, int] | None,
    surface: np.ndarray | None = None,
    warp: bool = True,
    rigid: list[str] | None = None,
) -> RigBinding:
    """Place markers on a rig.

    Parameters
    ----------
    rig : Rig
    names : list of str
        Marker labels.
    rest : ndarray, shape (n_markers, 3)
        Marker rest positions, mm, head coordinates.
    landmarks : dict of str to int, optional
        Marker label -> rig vertex for at least 4 markers: a similarity (scale, rotation,
        translation) fitted to these pairs carries all markers onto the rig, where each is
        bound to the nearest surface point. None: the rig shares the markers' frame (a face
        modelled on the markers, e.g. the demo face), so markers bind where they are.
    surface : ndarray of bool, shape (n_triangles,), optional
        Triangles markers may bind to (default: all).
    warp : bool
        After the similarity, warp space (thin-plate spline, at least 5 landmarks) so that every
        landmark lands on its vertex; displacements still use the similarity's scale.
    rigid : list of str, optional
        Labels of markers fixed to the skull (see :attr:`RigBinding.rigid`).
    """
    from animepipe.render.bind import closest_points_on_mesh

    rest = np.asarray(rest, dtype=np.float64)
    mm = rig.mm_per_unit
    s, r, t, err = 1.0, np.eye(3), np.zeros(3), 0.0
    if landmarks:
        pos = {n: i for i, n in enumerate(names)}
        pairs = [(pos[k], int(v)) for k, v in landmarks.items() if k in pos]
        if len(pairs) < 4:
            raise InputError(
                None, f"need at least 4 landmark markers present in the motion, got {len(pairs)}"
            )
        if max(v for _, v in pairs) >= rig.mesh.n_vertices:
            raise InputError(None, "a landmark names a vertex outside the rig mesh")
        src = rest[[i for i, _ in pairs]]
        dst = rig.mesh.vertices[[v for _, v in pairs]] * mm
        r, t, s = kabsch(src, dst, scale=True)
        err = float(np.sqrt(((s * src @ r.T + t - dst) ** 2).sum(1).mean()))
        log.info("markers carried onto the rig: scale %.3f, landmark RMS error %.2f mm", s, err)
    placed = s * rest @ r.T + t
    if landmarks and warp and len(pairs) >= 5:
        from scipy.interpolate import RBFInterpolator

        # the two faces differ in proportion: a thin-plate warp takes each landmark exactly
        # onto its rig vertex and carries the markers between them smoothly along
        moved = s * src @ r.T + t
        placed = placed + RBFInterpolator(moved, dst - moved, kernel="thin_plate_spline", degree=1)(placed)
    placed = placed / mm
    mesh = rig.mesh
    sub_index = None
    if surface is not None:
        mesh, sub_index = rig.mesh.submesh(surface)
    tri, bary, _ = closest_points_on_mesh(placed, mesh)
    vids = mesh.triangles[tri]
    if sub_index is not None:
        vids = sub_index[vids]
    fixed = np.isin(list(names), list(rigid or []))
    return RigBinding(
        names=list(names), vertex_ids=vids, bary=bary, scale=s, rotation=r, fit_error_mm=err, rigid=fixed
    )


def calibrate_binding(
    *,
    rig: Rig,
    binding: RigBinding,
    disp: np.ndarray,
    radius_mm: float,
    surface: np.ndarray | None = None,
    n_rounds: int = 2,
    solver_args: dict | None = None,
) -> tuple[RigBinding, dict]:
    """Refine where the markers sit on the rig from training motion (a range-of-motion calibration).

    The geometric binding carries marker *positions* onto the rig, but two faces of different
    build move differently at corresponding points: the demo face's jaw swings its lateral lower
    face (the JAW, CHEEK_6 and MOUTH_SIDE markers) about three times as far as ICT-FaceKit's
    ``jawOpen`` moves the skin the markers land on, so no weights in [0, 1] reproduce them.
    Alternately solve the training frames' weights and move each non-rigid marker to the rig
    vertex within ``radius_mm`` of its geometric place whose shape offsets best reproduce that
    marker's training displacements under those weights (least squares, from the sufficient
    statistics W^T W and W^T d, so each round costs one solve).

    Parameters
    ----------
    rig : Rig
    binding : RigBinding
        The geometric binding (:func:`bind_to_rig`).
    disp : ndarray, shape (n_frames, n_markers, 3)
        Training displacements from the rest pose, motion mm, head coordinates.
    radius_mm : float
        How far (rig mm) a marker may move from its geometric place: below the misfit of the
        geometric correspondence itself (``binding.fit_error_mm``, landmark RMS).
    surface : ndarray of bool, shape (n_triangles,), optional
        Triangles markers may bind to (default: all).
    n_rounds : int
    solver_args : dict, optional
        Keyword arguments of :class:`BlendshapeSolver`.

    Returns
    -------
    binding : RigBinding
        Moved markers sit on a vertex (barycentric weights 1, 0, 0).
    info : dict
        ``moved`` (markers moved), ``mean_move_mm``, ``max_move_mm``, ``train_residual_mm``
        before and after (motion mm).
    """
    from scipy.spatial import cKDTree

    disp = np.asarray(disp, dtype=np.float64)
    if disp.ndim != 3 or disp.shape[1] != len(binding.names) or not np.isfinite(disp).all():
        raise InputError(None, "calibration displacements must be finite, (n_frames, n_markers, 3)")
    mm = rig.mm_per_unit
    verts = rig.mesh.vertices * mm
    deltas = rig.deltas  # (K, V, 3) rig units
    tris = rig.mesh.triangles if surface is None else rig.mesh.triangles[np.asarray(surface, bool)]
    allowed = np.unique(tris)
    tree = cKDTree(verts[allowed])
    home = np.einsum("mj,mjd->md", binding.bary, verts[binding.vertex_ids])
    target = binding.to_rig(disp)  # rig mm
    rigid = np.zeros(len(binding.names), bool) if binding.rigid is None else np.asarray(binding.rigid, bool)
    vids, bary = binding.vertex_ids.copy(), binding.bary.copy()
    out = RigBinding(
        names=list(binding.names), vertex_ids=vids, bary=bary, scale=binding.scale,
        rotation=binding.rotation, fit_error_mm=binding.fit_error_mm, rigid=binding.rigid,
    )  # fmt: skip
    solver_args = dict(solver_args or {})
    residuals = []
    for _ in progress(range(n_rounds), desc="calibrate binding", unit="rounds"):
        solver = BlendshapeSolver(**solver_args).fit(out.basis(rig))
        w = solver.transform(target)
        residuals.append(float(solver.residual_mm_.mean()) / binding.scale)
        q = w.T @ w  # (K, K)
        basis = out.basis(rig)  # (M, 3, K) rig mm
        for m in np.nonzero(~rigid)[0]:
            c = w.T @ target[:, m]  # (K, 3)
            cand = allowed[tree.query_ball_point(home[m], radius_mm)]
            dc = np.transpose(deltas[:, cand].astype(np.float64) * mm, (1, 2, 0))  # (C, 3, K)
            cost = np.einsum("cdk,kl,cdl->c", dc, q, dc) - 2 * np.einsum("cdk,kd->c", dc, c)
            now = basis[m]  # (3, K)
            cost_now = np.einsum("dk,kl,dl->", now, q, now) - 2 * np.einsum("dk,kd->", now, c)
            if len(cand) and cost.min() < cost_now:
                j = int(np.argmin(cost))
                vids[m], bary[m] = cand[j], (1.0, 0.0, 0.0)
    solver = BlendshapeSolver(**solver_args).fit(out.basis(rig))
    solver.transform(target)
    residuals.append(float(solver.residual_mm_.mean()) / binding.scale)
    now = np.einsum("mj,mjd->md", bary, verts[vids])
    move = np.linalg.norm(now - home, axis=1)
    moved = move > 1e-9
    info = {
        "moved": int(moved.sum()),
        "mean_move_mm": round(float(move[moved].mean()) if moved.any() else 0.0, 3),
        "max_move_mm": round(float(move.max()), 3),
        "radius_mm": float(radius_mm),
        "frames": int(len(disp)),
        "train_residual_mm": [round(r, 4) for r in residuals],
    }
    log.info("binding calibrated on %d frames: %s", len(disp), info)
    return out, info


def training_displacements(
    tracks, *, rest_path, names: list[str], rest: np.ndarray, fps: float | None, max_frames: int
) -> np.ndarray:
    """Displacements from the rest pose of training motions, for :func:`calibrate_binding`.

    Parameters
    ----------
    tracks : iterable of Track
        Head-coordinate motions (cleaned takes); each is carried into the rest pose's frame.
    rest_path : path-like
    names : list of str
        Bound markers (all in every track).
    rest : ndarray, shape (n_markers, 3)
    fps : float or None
        Export rate (None: each track's).
    max_frames : int
        Evenly spaced frames kept at most.

    Returns
    -------
    ndarray, shape (n_frames, n_markers, 3), mm
    """
    from animepipe.render.deform import rest_displacements

    parts = []
    for track in tracks:
        m = in_rest_frame(track, rest_path)
        d, _, _ = rest_displacements(m, names, rest, fps=float(fps or m.rate), what="a training track")
        parts.append(d[np.isfinite(d).all(axis=(1, 2))])
    if not parts:
        raise InputError(None, "no training motion to calibrate the binding on")
    disp = np.concatenate(parts)
    if len(disp) > max_frames:
        disp = disp[np.linspace(0, len(disp) - 1, max_frames).round().astype(int)]
    return disp


def in_rest_frame(motion, rest_path):
    """A motion re-expressed in the head frame of the rest pose the rig binding was made from.

    The cleaning stage gives every take its own head frame and synthesis inherits the
    database's, while the rest pose (``face/rest.h5``) lives in the face's: without this rigid
    fit of the head markers the displacements from the rest pose are mostly the offset between
    the two frames (tens of millimetres). A motion without head markers is returned unchanged
    (it must already be in the rest pose's frame).

    Parameters
    ----------
    motion : Track
    rest_path : path-like
        One-frame track of the rest positions.
    """
    from animepipe.track import Track

    if not motion.groups.get("head"):
        return motion
    try:
        return motion.in_head_frame_of(Track.load(rest_path))
    except ValueError as exc:
        raise InputError(rest_path, str(exc)) from None


def load_rig(
    cfg: dict,
    *,
    mesh_path=None,
    binding_path=None,
    pca_path=None,
    rest_path=None,
    names=None,
    render_cfg: dict | None = None,
    rig_binding=None,
):
    """The rig the config asks for, and the markers placed on it.

    ``export.rig``: ``ict`` (the ICT-FaceKit head of ``export.rig_dir``, or the one shipped with
    the package when that is null), ``pca`` (the demo face ``mesh_path`` + ``binding_path``
    with shapes from the PCA model ``pca_path``) or ``auto`` (ict: from ``rig_dir`` when that
    folder exists, else the shipped head).

    ``rig_binding``: a calibrated binding (``animepipe export-bind``, JSON) used for the ict
    rig instead of the geometric one; it must place every marker of ``names``.

    Returns
    -------
    rig : Rig
    binding : RigBinding
    rest : ndarray, shape (n_markers, 3)
        Rest positions of ``binding.names``, mm.
    """
    from animepipe.track import Track

    kind = cfg["rig"]
    # relative to the working directory, like the rest of the config's paths
    rig_dir = Path(cfg["rig_dir"]) if cfg.get("rig_dir") else None
    if kind == "auto":
        kind = "ict"
        if rig_dir is not None and not (rig_dir / "expression_deltas.npz").is_file():
            log.info("no ICT-FaceKit folder at %s: the head shipped with animepipe", rig_dir)
            rig_dir = None
    if rest_path is None:
        raise InputError(None, "the marker rest positions (--rest) are needed")
    rest_track = Track.load(rest_path)
    names = [n for n in (names or rest_track.names) if n in rest_track.names]
    rpos = {n: i for i, n in enumerate(rest_track.names)}
    rest = rest_track.markers[0, [rpos[n] for n in names]]
    rigid = [n for g in cfg.get("rigid_groups", ["head"]) for n in rest_track.groups.get(g, [])]
    if kind == "ict":
        if rig_dir is not None and not rig_dir.is_dir():
            raise InputError(rig_dir, "ICT-FaceKit rig folder not found (export.rig_dir)")
        rig = load_ict_rig(rig_dir, hide=cfg["hide"])
        if rig_binding is not None:
            saved = RigBinding.load(rig_binding)
            pos = {n: i for i, n in enumerate(saved.names)}
            missing = [n for n in names if n not in pos]
            if missing:
                raise InputError(rig_binding, f"does not place markers {missing[:5]}")
            if saved.vertex_ids.max() >= rig.mesh.n_vertices:
                raise InputError(rig_binding, "names vertices outside the rig mesh (another rig?)")
            k = [pos[n] for n in names]
            binding = RigBinding(
                names=list(names), vertex_ids=saved.vertex_ids[k], bary=saved.bary[k], scale=saved.scale,
                rotation=saved.rotation, fit_error_mm=saved.fit_error_mm, rigid=np.isin(list(names), rigid),
            )  # fmt: skip
            return rig, binding, rest
        binding = bind_to_rig(
            rig=rig,
            names=names,
            rest=rest,
            landmarks=cfg["landmarks"],
            surface=bind_surface(rig, cfg["bind_materials"]),
            warp=cfg["warp"],
            rigid=rigid,
        )
        return rig, binding, rest
    from animepipe.database.decompose import MotionModel
    from animepipe.render import load_face

    if not (mesh_path and binding_path and pca_path):
        raise InputError(None, "the PCA rig needs the face mesh, its binding and the PCA model")
    face = load_face(
        mesh_path=mesh_path, binding_path=binding_path, rest_path=rest_path, names=names, cfg=render_cfg
    )
    rig = pca_rig(
        model=MotionModel.load(pca_path),
        face=face,
        n_modes=cfg["pca_modes"],
        sigma=cfg["pca_sigma"],
        cfg=render_cfg,
    )
    b = face.binding
    fixed = np.isin(list(b.names), rigid)
    return rig, RigBinding(names=list(b.names), vertex_ids=b.vertex_ids, bary=b.bary, rigid=fixed), face.rest


def calibrated_rig(cfg: dict, *, rest_path, names, tracks, render_cfg: dict | None = None):
    """The ict rig with the binding calibrated on training ``tracks`` (:func:`calibrate_binding`).

    Returns ``rig, binding, rest, info`` (``info``: the calibration's figures; ``{}`` when
    ``export.calibrate_mm`` is 0, which leaves the geometric binding).
    """
    rig, binding, rest = load_rig(
        dict(cfg, rig="ict"), rest_path=rest_path, names=names, render_cfg=render_cfg
    )
    radius = float(cfg.get("calibrate_mm", ExportParams.calibrate_mm) or 0.0)
    if radius <= 0:
        return rig, binding, rest, {}
    disp = training_displacements(
        tracks,
        rest_path=rest_path,
        names=binding.names,
        rest=rest,
        fps=cfg["fps"],
        max_frames=int(cfg.get("calibrate_frames", 4000)),
    )
    binding, info = calibrate_binding(
        rig=rig,
        binding=binding,
        disp=disp,
        radius_mm=radius,
        surface=bind_surface(rig, cfg["bind_materials"]),
        solver_args={"smoothness": cfg["smoothness"], "ridge": cfg["ridge"], "max_iter": cfg["max_iter"]},
    )
    return rig, binding, rest, info
