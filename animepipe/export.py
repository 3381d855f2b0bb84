"""Export for animation tools: ARKit-52 blendshape weights (Live Link Face CSV), glTF, marker CSV.

Not in the paper. A *rig* is a neutral mesh plus named expression shapes (per-vertex offsets).
Given the markers' places on the rig (a binding, as for rendering), every frame of a motion is
solved for shape weights in [0, 1] that best reproduce the marker displacements from the rest
frame: bounded least squares with a small temporal smoothness term and a small ridge,

    min_W  sum_t |B w_t - d_t|^2 + smooth * sum_t |w_t - w_(t-1)|^2 + ridge * sum_t |w_t|^2,
    0 <= W <= 1,

solved for all frames at once by accelerated projected gradient (FISTA, warm-started from
the unconstrained per-frame solution), which vectorises over frames.

Rigs: the ICT-FaceKit head (its ARKit-named shapes; ``_L``/``_R`` become ``Left``/``Right``,
the split ``browInnerUp`` and ``cheekPuff`` halves are joined), whose face differs from the
performer's, so the markers are carried onto it by a similarity transform fitted to a few
landmark correspondences and then bound to the nearest surface point; or, without a rig, the
demo face with shapes derived from the database's PCA modes (each mode at +/- ``sigma``
standard deviations, extended from the markers to the mesh by the render mapping).

Three things decide how well a motion is reproduced on the ICT head: the motion must be in the
rest pose's head frame (:func:`in_rest_frame`; synthesized clips live in the database's), the
head markers are rigid (no shape moves them, :attr:`RigBinding.rigid`), and, since two faces of
different build move differently at corresponding points, the markers' places are refined on
training motion within a few millimetres of the geometric binding (:func:`calibrate_binding`).

Outputs: a CSV in the layout of Unreal's Live Link Face captures (``Timecode``,
``BlendShapeCount``, the 52 ARKit names in ``EARFaceBlendShape`` order, head and eye angles),
a binary glTF 2.0 (``.glb``: the mesh in metres, its morph targets as sparse accessors, one
animation of the weights at the export frame rate, plus the head's rotation), and the
marker trajectories as CSV.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from animepipe.atomic import atomic_path
from animepipe.errors import InputError
from animepipe.params import Params, section
from animepipe.progress import progress
from animepipe.render.mesh import Mesh

log = logging.getLogger(__name__)

_ICT_LANDMARKS = {"NOSE_TIP": 4857, "HEAD_NOSE": 978, "NOSE_BASE": 1147, "NOSE_AL_L": 3360, "NOSE_AL_R": 1140,
                  "LIP_U0": 0, "LIP_L0": 5518, "LIP_CORNER_L": 6213, "LIP_CORNER_R": 5708, "LIP_U1_L": 4275,
                  "LIP_U1_R": 2081, "LIP_L2_L": 6461, "LIP_L2_R": 5957, "CHIN_C": 966, "BROW_L1": 3615,
                  "BROW_R1": 1401, "BROW_L3": 4114, "BROW_R3": 1914, "BROW_L4": 2509, "BROW_R4": 268,
                  "LID_UP_L": 3751, "LID_UP_R": 1537, "LID_LO_L": 3732, "LID_LO_R": 1518}


@section("export")
@dataclass(frozen=True)
class ExportParams(Params):
    """Config section ``export`` (see ``data_schemas/config.schema.yaml`` for each key): the rig,
    the weight solve (rate in Hz, smoothness in mm^2), the marker-to-rig similarity
    (``landmarks``: marker label -> rig vertex) and the binding's calibration radius (mm)."""

    rig: str = "auto"
    rig_dir: str | None = "../shared/data/meshes/ict_facekit"
    fps: float | None = 60
    smoothness: float = 1.0
    ridge: float = 0.001
    max_iter: int = 3000
    head_motion: bool = True
    markers_world: bool = True
    pca_modes: int = 6
    pca_sigma: float = 2.5
    bind_materials: tuple[str, ...] = ("M_Face",)
    hide: tuple[str, ...] = ("*Lacrimal*", "*EyeBlend*", "*EyeOcclusion*", "*EyeLashes*")
    landmarks: dict[str, int] = field(default_factory=lambda: dict(_ICT_LANDMARKS))
    warp: bool = True
    rigid_groups: tuple[str, ...] = ("head",)
    calibrate_mm: float = 5.0
    calibrate_frames: int = 4000

#: The 52 ARKit blendshapes in Unreal's ``EARFaceBlendShape`` order (Live Link Face CSV columns).
ARKIT_52 = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft", "eyeSquintLeft",
    "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight", "jawForward", "jawLeft", "jawRight", "jawOpen", "mouthClose",
    "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight", "mouthSmileLeft", "mouthSmileRight",
    "mouthFrownLeft", "mouthFrownRight", "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft",
    "mouthStretchRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft",
    "mouthUpperUpRight", "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft",
    "browOuterUpRight", "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft", "noseSneerRight",
    "tongueOut",
)  # fmt: skip

#: Columns after the blendshapes in a Live Link Face CSV (radians).
LIVELINK_POSE = (
    "HeadYaw",
    "HeadPitch",
    "HeadRoll",
    "LeftEyeYaw",
    "LeftEyePitch",
    "LeftEyeRoll",
    "RightEyeYaw",
    "RightEyePitch",
    "RightEyeRoll",
)

#: Morph-target offsets below this (metres) are left out of the sparse accessors: 10 um, far
#: below what any renderer shows, and it halves the ICT head's file.
SPARSE_EPS_M = 1e-5

#: Length units in metres (glTF is in metres).
_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "in": 0.0254}


# ------------------------------------------------------------------------------- rigs
@dataclass
class Rig:
    """A neutral mesh and named expression shapes.

    Attributes
    ----------
    mesh : Mesh
        Neutral pose, in ``units``.
    names : list of str, length n_shapes
    deltas : ndarray, shape (n_shapes, n_vertices, 3), float32
        Offsets of each shape at full weight, ``units``.
    units : str
        Length unit of the mesh (mm, cm, m, in).
    meta : dict
    """

    mesh: Mesh
    names: list[str]
    deltas: np.ndarray
    units: str = "mm"
    meta: dict = field(default_factory=dict)

    @property
    def mm_per_unit(self) -> float:
        return _M[self.units] * 1000.0


def arkit_name(ict: str) -> str:
    """ICT-FaceKit shape name to ARKit (``eyeBlink_L`` -> ``eyeBlinkLeft``)."""
    if ict.endswith("_L"):
        return ict[:-2] + "Left"
    if ict.endswith("_R"):
        return ict[:-2] + "Right"
    return ict


def load_ict_rig(folder: str | os.PathLike, *, hide: list[str] | None = None) -> Rig:
    """The ICT-FaceKit head with its ARKit-named expression shapes (cm).

    Parameters
    ----------
    folder : path-like
        Holding ``generic_neutral_mesh.obj`` and ``expression_deltas.npz``.
    hide : list of str, optional
        Material name patterns whose triangles are left out (e.g. the transparent eye overlays).
    """
    import fnmatch

    from animepipe.render.mesh import read_obj

    folder = Path(folder)
    mesh = read_obj(folder / "generic_neutral_mesh.obj")
    try:
        z = np.load(folder / "expression_deltas.npz", allow_pickle=False)
    except OSError as exc:
        raise InputError(folder / "expression_deltas.npz", f"cannot read shapes: {exc}") from None
    shapes: dict[str, np.ndarray] = {}
    with z:
        for key in z.files:
            name = arkit_name(key)
            if key.startswith("identity"):
                continue
            if name in ("browInnerUpLeft", "browInnerUpRight", "cheekPuffLeft", "cheekPuffRight"):
                name = name.replace("Left", "").replace("Right", "")  # ARKit has one shape for both sides
            if name not in ARKIT_52:
                continue
            d = np.asarray(z[key], dtype=np.float32)
            if d.shape != mesh.vertices.shape:
                raise InputError(
                    folder / "expression_deltas.npz", f"shape {key} is {d.shape}, mesh {mesh.vertices.shape}"
                )
            shapes[name] = shapes[name] + d if name in shapes else d
    names = [n for n in ARKIT_52 if n in shapes]
    if hide:
        keep = np.ones(mesh.n_triangles, dtype=bool)
        for i, mat in enumerate(mesh.materials):
            if any(fnmatch.fnmatch(mat, p) for p in hide):
                keep[mesh.tri_material == i] = False
        mesh, old = mesh.submesh(keep)
        shapes = {k: v[old] for k, v in shapes.items()}
    return Rig(
        mesh=mesh,
        names=names,
        deltas=np.stack([shapes[n] for n in names]),
        units="cm",
        meta={"source": str(folder), "rig": "ICT-FaceKit"},
    )


def pca_rig(*, model, face, n_modes: int, sigma: float, cfg: dict) -> Rig:
    """Expression shapes of the demo face from the database's PCA modes.

    Each group's (``lips``, ``upper``) first ``n_modes`` PCA axes give two shapes, the axis at
    +``sigma`` and at -``sigma`` standard deviations (the FastICA sources have unit variance,
    so a PCA axis's variance is the diagonal of ``mixing_ mixing_^T``), plus one shape for the
    group's mean offset from the rest pose; their marker displacements are carried to every
    vertex by the render mapping (:func:`animepipe.render.make_rbf`).

    Parameters
    ----------
    model : animepipe.database.decompose.MotionModel
    face : animepipe.render.Face
        The demo face with its binding and rest pose (mm).
    n_modes : int
    sigma : float
    cfg : dict
        The config's ``render`` section (RBF settings).
    """
    from animepipe.render import make_rbf
    from animepipe.track import rigid_fit

    rbf = make_rbf(face, cfg)
    pos = {n: i for i, n in enumerate(face.binding.names)}
    names, deltas = [], []
    # The model lives in the cleaning stage's head frame, the face in its own: a rigid fit of
    # the model's mean face markers onto the rest pose carries the modes over.
    src, dst = [], []
    for group in ("lips", "upper"):
        g = model.groups_.get(group)
        if g is not None:
            for j, n in enumerate(g.names_):
                if n in pos:
                    src.append(g.mean_.reshape(-1, 3)[j])
                    dst.append(face.rest[pos[n]])
    rot, trans = rigid_fit(np.array(src), np.array(dst)) if len(src) >= 3 else (np.eye(3), np.zeros(3))
    for group in ("lips", "upper"):
        g = model.groups_.get(group)
        if g is None or g.n_components_ == 0:
            continue
        idx = [pos.get(n, -1) for n in g.names_]
        mean = g.mean_.reshape(-1, 3) @ rot.T + trans
        std = np.sqrt(np.clip(np.diag(g.mixing_ @ g.mixing_.T), 0, None))
        rows = []
        offset = np.zeros((face.binding.n_markers, 3))
        for j, i in enumerate(idx):
            if i >= 0:
                offset[i] = mean[j] - face.rest[i]
        rows.append((f"{group}_mean", offset))
        for k in range(min(n_modes, g.n_components_)):
            axis = g.components_[k].reshape(-1, 3) @ rot.T * std[k] * sigma
            d = np.zeros((face.binding.n_markers, 3))
            for j, i in enumerate(idx):
                if i >= 0:
                    d[i] = axis[j]
            rows.append((f"{group}_pc{k + 1:02d}_pos", d))
            rows.append((f"{group}_pc{k + 1:02d}_neg", -d))
        for name, d in rows:
            names.append(name)
            deltas.append(rbf.displacements(d))
    if not names:
        raise InputError(None, "the PCA model has no lips/upper modes")
    return Rig(
        mesh=face.mesh,
        names=names,
        deltas=np.stack(deltas).astype(np.float32),
        units=face.binding.units,
        meta={"rig": "demo face, PCA modes", "n_modes": n_modes, "sigma": sigma},
    )


# ----------------------------------------------------------------------- the markers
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


def similarity(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity dst ~ s R src + t (Umeyama 1991), points (n, 3); returns s, R, t."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    u, sv, vt = np.linalg.svd(b.T @ a / len(src))
    e = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        e[2, 2] = -1.0
    r = u @ e @ vt
    s = float(np.trace(np.diag(sv) @ e) / (a**2).sum(1).mean())
    return s, r, mu_d - s * r @ mu_s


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
        s, r, t = similarity(src, dst)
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


# ----------------------------------------------------------------------- the solver
class BlendshapeSolver:
    """Per-frame shape weights in [0, 1] from marker displacements (estimator: fit, transform).

    Parameters
    ----------
    smoothness : float
        Weight of the squared weight change between frames (mm^2 per unit^2).
    ridge : float
        Weight of the squared weights (keeps shapes the markers do not see at 0).
    max_iter : int
        FISTA iterations at most.
    tol : float
        Stop when no shape moves any marker by more than this (mm) in one iteration: the
        weight change scaled by the shape's largest marker displacement, so shapes the
        markers hardly see (eyeball turns) do not hold the solve up.

    Attributes
    ----------
    basis_ : ndarray, shape (n_markers * 3, n_shapes)
        Marker displacements per unit weight, mm.
    lipschitz_ : float
    residual_mm_ : ndarray, shape (n_frames,)
        After :meth:`transform`: mean marker distance of the solved weights, mm, per frame.
    marker_error_mm_ : ndarray, shape (n_frames, n_markers)
        After :meth:`transform`: distance of each marker from its solved place, mm.
    n_iter_ : int
    """

    def __init__(
        self, *, smoothness: float = 1.0, ridge: float = 1e-3, max_iter: int = 3000, tol: float = 1e-4
    ):
        self.smoothness, self.ridge, self.max_iter, self.tol = smoothness, ridge, max_iter, tol

    def fit(self, basis: np.ndarray) -> BlendshapeSolver:
        """Precompute for a basis of shape (n_markers, 3, n_shapes) (mm per unit weight)."""
        b = np.asarray(basis, dtype=np.float64)
        self.n_markers_ = b.shape[0]
        self.basis_ = b.reshape(-1, b.shape[-1])
        k = self.basis_.shape[1]
        self.gram_ = self.basis_.T @ self.basis_ + self.ridge * np.eye(k)
        # Lipschitz constant of the gradient: data term + ridge + the temporal chain (at most 4 smooth)
        self.lipschitz_ = float(np.linalg.eigvalsh(self.gram_)[-1] + 4.0 * self.smoothness)
        self.reach_ = np.abs(self.basis_).max(axis=0)  # mm per unit weight, per shape
        self._plain = np.linalg.solve(self.gram_ + 1e-9 * np.eye(k), self.basis_.T)
        return self

    def transform(self, disp: np.ndarray) -> np.ndarray:
        """Weights for displacements (n_frames, n_markers, 3), mm; returns (n_frames, n_shapes)."""
        d = np.asarray(disp, dtype=np.float64).reshape(len(disp), -1)
        if not np.isfinite(d).all():
            raise InputError(None, "marker displacements contain NaN (fill gaps first)")
        c = d @ self.basis_  # (T, K): B^T d_t per frame
        g = self.gram_
        lam = self.smoothness
        step = 1.0 / self.lipschitz_
        w = np.clip(d @ self._plain.T, 0.0, 1.0)  # warm start: clipped unconstrained solution
        y, w_old, t = w.copy(), w.copy(), 1.0
        it = 0
        while it < self.max_iter:
            it += 1
            grad = y @ g - c
            if lam > 0 and len(y) > 1:
                lap = np.zeros_like(y)
                lap[1:] += y[1:] - y[:-1]
                lap[:-1] += y[:-1] - y[1:]
                grad += lam * lap
            w = np.clip(y - step * grad, 0.0, 1.0)
            change = (np.abs(w - w_old).max(axis=0) * self.reach_).max()
            t_new = 0.5 * (1 + np.sqrt(1 + 4 * t * t))
            y = w + ((t - 1) / t_new) * (w - w_old)
            # adaptive restart (O'Donoghue & Candes): drop the momentum when it points uphill
            if np.sum(grad * (w - w_old)) > 0:
                y, t_new = w.copy(), 1.0
            w_old, t = w, t_new
            if change < self.tol:
                break
        self.n_iter_ = it
        fit = (w @ self.basis_.T).reshape(len(w), self.n_markers_, 3)
        self.marker_error_mm_ = np.linalg.norm(fit - d.reshape(len(d), self.n_markers_, 3), axis=2)
        self.residual_mm_ = self.marker_error_mm_.mean(axis=1)
        return w

    def save(self, path: str | os.PathLike) -> None:
        with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as f:
            np.savez(
                f, basis=self.basis_, n_markers=self.n_markers_, smoothness=self.smoothness, ridge=self.ridge
            )

    @classmethod
    def load(cls, path: str | os.PathLike) -> BlendshapeSolver:
        with np.load(path, allow_pickle=False) as z:
            s = cls(smoothness=float(z["smoothness"]), ridge=float(z["ridge"]))
            return s.fit(z["basis"].reshape(int(z["n_markers"]), 3, -1))


# -------------------------------------------------------------------------- writers
def timecode(seconds: float, fps: float) -> str:
    """Live Link Face timecode ``HH:MM:SS:FF.mmm`` (frames at ``fps``, then the sub-frame)."""
    total_frames = seconds * fps
    whole = int(np.floor(total_frames + 1e-9))
    sub = total_frames - whole
    f = whole % int(round(fps))
    s = int(whole // int(round(fps)))
    return f"{s // 3600:02d}:{s // 60 % 60:02d}:{s % 60:02d}:{f:02d}.{int(round(sub * 1000)) % 1000:03d}"


def head_angles(head: np.ndarray) -> np.ndarray:
    """Head yaw, pitch, roll (radians) relative to the clip's mean pose, shape (n_frames, 3).

    Yaw about the head's up axis (y), pitch about its left axis (x), roll about forward (z).
    """
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_matrix(head[:, :3, :3])
    rel = rot.mean().inv() * rot
    return rel.as_euler("YXZ")  # yaw, pitch, roll


def write_livelink_csv(
    path: str | os.PathLike,
    *,
    weights: np.ndarray,
    names: list[str],
    fps: float,
    head: np.ndarray | None = None,
    start_s: float = 0.0,
) -> None:
    """Write weights in the layout of a Live Link Face capture CSV (atomically).

    Parameters
    ----------
    weights : ndarray, shape (n_frames, n_shapes)
    names : list of str
        ARKit names of the weight columns; the 52 ARKit columns not given are written as 0.
    fps : float
    head : ndarray, shape (n_frames, 4, 4), optional
        Head transforms: HeadYaw/Pitch/Roll (radians, relative to the mean pose).
    start_s : float
        Timecode of the first frame.
    """
    pos = {n: i for i, n in enumerate(names)}
    unknown = [n for n in names if n not in ARKIT_52]
    if unknown:
        raise ValueError(f"not ARKit blendshapes: {unknown[:5]}")
    n = len(weights)
    table = np.zeros((n, len(ARKIT_52) + len(LIVELINK_POSE)))
    for j, name in enumerate(ARKIT_52):
        if name in pos:
            table[:, j] = weights[:, pos[name]]
    if head is not None:
        table[:, len(ARKIT_52) : len(ARKIT_52) + 3] = head_angles(head)
    header = ["Timecode", "BlendShapeCount"] + [a[0].upper() + a[1:] for a in ARKIT_52] + list(LIVELINK_POSE)
    lines = [",".join(header)]
    count = len(ARKIT_52) + len(LIVELINK_POSE)
    for i in range(n):
        lines.append(
            ",".join([timecode(start_s + i / fps, fps), str(count)] + [f"{v:.6g}" for v in table[i]])
        )
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")


def read_livelink_csv(path: str | os.PathLike) -> tuple[list[str], np.ndarray]:
    """Timecodes and the (n_frames, 52) ARKit weights of a Live Link Face CSV."""
    import pandas as pd

    try:
        df = pd.read_csv(path)
    except (OSError, pd.errors.ParserError) as exc:
        raise InputError(path, f"cannot read CSV: {exc}") from None
    cols = [a[0].upper() + a[1:] for a in ARKIT_52]
    missing = [c for c in ["Timecode", "BlendShapeCount", *cols] if c not in df.columns]
    if missing:
        raise InputError(path, f"not a Live Link Face CSV: missing {missing[:5]}")
    return list(df["Timecode"]), df[cols].to_numpy(dtype=np.float64)


def write_markers_csv(path: str | os.PathLike, track, *, world: bool = True) -> None:
    """Marker trajectories as CSV: ``frame, time_s`` then ``{label}_x/_y/_z`` (mm; empty = gap)."""
    m = track.world() if world else track.markers
    header = ["frame", "time_s"] + [f"{n}_{a}" for n in track.names for a in "xyz"]
    flat = m.reshape(len(m), -1)
    lines = [",".join(header)]
    for i, row in enumerate(flat):
        vals = ["" if not np.isfinite(v) else f"{v:.4f}" for v in row]
        lines.append(",".join([str(i), f"{i / track.rate:.6f}", *vals]))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_glb(
    path: str | os.PathLike,
    *,
    rig: Rig,
    weights: np.ndarray,
    fps: float,
    head: np.ndarray | None = None,
    name: str = "face",
) -> dict:
    """Write the rig and the weight animation as a binary glTF 2.0 file (atomically).

    The mesh is in metres; each shape is a sparse morph target (only the vertices it moves);
    ``mesh.extras.targetNames`` names them; one animation drives the node's ``weights``
    (LINEAR, at ``fps``) and, with ``head``, its rotation relative to the clip's mean pose.

    Returns
    -------
    dict
        ``bytes``, ``targets``, ``frames``.
    """
    import pygltflib as g
    from scipy.spatial.transform import Rotation

    from animepipe.render.mesh import vertex_normals

    scale = _M[rig.units]
    blob = bytearray()
    views: list = []
    accessors: list = []

    def view(data: np.ndarray, target: int | None = None) -> int:
        while len(blob) % 4:
            blob.append(0)
        raw = np.ascontiguousarray(data).tobytes()
        views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(raw), target=target))
        blob.extend(raw)
        return len(views) - 1

    def accessor(
        data: np.ndarray, kind: str, *, ctype: int = g.FLOAT, target: int | None = None, minmax: bool = False
    ) -> int:
        a = g.Accessor(bufferView=view(data, target), componentType=ctype, count=len(data), type=kind)
        if minmax:
            a.min = np.atleast_1d(data.min(axis=0)).astype(float).tolist()
            a.max = np.atleast_1d(data.max(axis=0)).astype(float).tolist()
        accessors.append(a)
        return len(accessors) - 1

    pos = (rig.mesh.vertices * scale).astype(np.float32)
    nrm = vertex_normals(rig.mesh.vertices, rig.mesh.triangles).astype(np.float32)
    attrs = g.Attributes(
        POSITION=accessor(pos, g.VEC3, target=g.ARRAY_BUFFER, minmax=True),
        NORMAL=accessor(nrm, g.VEC3, target=g.ARRAY_BUFFER),
    )
    idx = accessor(
        rig.mesh.triangles.astype(np.uint32).ravel(),
        g.SCALAR,
        ctype=g.UNSIGNED_INT,
        target=g.ELEMENT_ARRAY_BUFFER,
    )
    targets = []
    for k in range(len(rig.names)):
        d = (rig.deltas[k] * scale).astype(np.float32)
        moved = np.nonzero(np.abs(d).max(axis=1) > SPARSE_EPS_M)[0].astype(np.uint32)
        d[np.setdiff1d(np.arange(len(d)), moved)] = 0.0
        if not len(moved):
            moved = np.array([0], dtype=np.uint32)
        a = g.Accessor(
            componentType=g.FLOAT,
            count=rig.mesh.n_vertices,
            type=g.VEC3,
            min=np.minimum(d.min(0), 0).astype(float).tolist(),
            max=np.maximum(d.max(0), 0).astype(float).tolist(),
            sparse=g.Sparse(
                count=len(moved),
                indices=g.AccessorSparseIndices(bufferView=view(moved), componentType=g.UNSIGNED_INT),
                values=g.AccessorSparseValues(bufferView=view(d[moved])),
            ),
        )
        accessors.append(a)
        targets.append({"POSITION": len(accessors) - 1})
    prim = g.Primitive(attributes=attrs, indices=idx, targets=targets, mode=g.TRIANGLES)
    mesh = g.Mesh(
        name=name, primitives=[prim], weights=[0.0] * len(rig.names), extras={"targetNames": list(rig.names)}
    )
    n = len(weights)
    times = (np.arange(n) / fps).astype(np.float32)
    t_acc = accessor(times, g.SCALAR, minmax=True)
    w_acc = accessor(np.asarray(weights, dtype=np.float32).ravel(), g.SCALAR)
    samplers = [g.AnimationSampler(input=t_acc, output=w_acc, interpolation="LINEAR")]
    channels = [g.AnimationChannel(sampler=0, target=g.AnimationChannelTarget(node=0, path="weights"))]
    if head is not None:
        rot = Rotation.from_matrix(head[:, :3, :3])
        q = (rot.mean().inv() * rot).as_quat().astype(np.float32)  # x, y, z, w as glTF wants
        samplers.append(g.AnimationSampler(input=t_acc, output=accessor(q, g.VEC4), interpolation="LINEAR"))
        channels.append(
            g.AnimationChannel(sampler=1, target=g.AnimationChannelTarget(node=0, path="rotation"))
        )
    gltf = g.GLTF2(
        asset=g.Asset(version="2.0", generator="animepipe export"),
        scene=0,
        scenes=[g.Scene(nodes=[0])],
        nodes=[g.Node(mesh=0, name=name)],
        meshes=[mesh],
        accessors=accessors,
        bufferViews=views,
        buffers=[g.Buffer(byteLength=len(blob))],
        animations=[g.Animation(name="speech", samplers=samplers, channels=channels)],
    )
    gltf.set_binary_blob(bytes(blob))
    with atomic_path(path, suffix=".glb") as tmp:
        gltf.save_binary(os.fspath(tmp))
    return {"bytes": os.path.getsize(path), "targets": len(rig.names), "frames": n}


def read_glb(path: str | os.PathLike) -> dict:
    """Read back what :func:`write_glb` wrote.

    Returns
    -------
    dict
        ``names`` (target names), ``times`` (n_frames,), ``weights`` (n_frames, n_targets),
        ``positions`` (n_vertices, 3) m, ``targets`` (n_targets, n_vertices, 3) m (sparse
        accessors expanded), ``triangles`` (n_triangles, 3).
    """
    import pygltflib as g

    try:
        gltf = g.GLTF2.load_binary(os.fspath(path))
    except Exception as exc:  # pygltflib raises several types for bad files
        raise InputError(path, f"cannot read glTF: {exc}") from None
    blob = gltf.binary_blob()
    ncomp = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
    dtypes = {g.FLOAT: np.float32, g.UNSIGNED_INT: np.uint32, g.UNSIGNED_SHORT: np.uint16}

    def raw(view_index: int, dtype, count: int, comps: int) -> np.ndarray:
        v = gltf.bufferViews[view_index]
        a = np.frombuffer(blob, dtype=dtype, count=count * comps, offset=v.byteOffset or 0)
        return a.reshape(count, comps) if comps > 1 else a

    def data(i: int) -> np.ndarray:
        a = gltf.accessors[i]
        comps = ncomp[a.type]
        if a.bufferView is not None:
            out = raw(a.bufferView, dtypes[a.componentType], a.count, comps).astype(np.float64)
        else:
            out = np.zeros((a.count, comps) if comps > 1 else a.count)
        if a.sparse is not None:
            ix = raw(a.sparse.indices.bufferView, dtypes[a.sparse.indices.componentType], a.sparse.count, 1)
            out[ix] = raw(a.sparse.values.bufferView, dtypes[a.componentType], a.sparse.count, comps)
        return out

    prim = gltf.meshes[0].primitives[0]
    names = list((gltf.meshes[0].extras or {}).get("targetNames", []))
    anim = gltf.animations[0]
    ch = next(c for c in anim.channels if c.target.path == "weights")
    smp = anim.samplers[ch.sampler]
    times = data(smp.input)
    weights = data(smp.output).reshape(len(times), -1)
    targets = (
        np.stack([data(t["POSITION"] if isinstance(t, dict) else t.POSITION) for t in prim.targets])
        if prim.targets
        else np.zeros((0, 0, 3))
    )
    return {
        "names": names,
        "times": times,
        "weights": weights,
        "positions": data(prim.attributes.POSITION),
        "targets": targets,
        "triangles": data(prim.indices).astype(np.int64).reshape(-1, 3),
    }


# ---------------------------------------------------------------------------- a clip
def solve_clip(
    *, motion, rig: Rig, binding: RigBinding, rest: np.ndarray, cfg: dict
) -> tuple[np.ndarray, np.ndarray, np.ndarray, BlendshapeSolver]:
    """Shape weights of a motion at the export frame rate.

    Parameters
    ----------
    motion : Track
        Markers in head coordinates, mm.
    rig : Rig
    binding : RigBinding
        For ``binding.names`` (all in the motion).
    rest : ndarray, shape (n_markers, 3)
        Rest positions of ``binding.names``, mm.
    cfg : dict
        The config's ``export`` section.

    Returns
    -------
    weights : ndarray, shape (n_out, n_shapes)
    head : ndarray, shape (n_out, 4, 4)
    times : ndarray, shape (n_out,)
    solver : BlendshapeSolver
        Fitted; ``residual_mm_`` per output frame and ``marker_error_mm_`` per frame and marker
        are in motion millimetres.
    """
    from animepipe.render.deform import fill_gaps, resample

    pos = {n: i for i, n in enumerate(motion.names)}
    missing = [n for n in binding.names if n not in pos]
    if missing:
        raise InputError(None, f"the motion lacks bound markers {missing[:5]}")
    disp = fill_gaps(motion.markers[:, [pos[n] for n in binding.names]]) - rest[None]
    fps = float(cfg["fps"] or motion.rate)
    disp, head, times = resample(disp, motion.head, rate=motion.rate, fps=fps)
    solver = BlendshapeSolver(smoothness=cfg["smoothness"], ridge=cfg["ridge"], max_iter=cfg["max_iter"])
    solver.fit(binding.basis(rig))
    weights = solver.transform(binding.to_rig(disp))
    solver.residual_mm_ = solver.residual_mm_ / binding.scale
    solver.marker_error_mm_ = solver.marker_error_mm_ / binding.scale
    return weights, head, times, solver


def rig_summary(rig: Rig) -> dict:
    return {
        "rig": rig.meta.get("rig"),
        "shapes": len(rig.names),
        "vertices": rig.mesh.n_vertices,
        "units": rig.units,
    }


def write_stats(path: str | os.PathLike, stats: dict) -> None:
    from animepipe.atomic import write_text

    write_text(path, json.dumps(stats, indent=1, sort_keys=True) + "\n")


def bind_surface(rig: Rig, patterns: list[str]) -> np.ndarray | None:
    """Triangles of the rig's materials matching ``patterns`` (None when none match)."""
    import fnmatch

    surface = np.zeros(rig.mesh.n_triangles, dtype=bool)
    for i, mat in enumerate(rig.mesh.materials):
        if any(fnmatch.fnmatch(mat, p) for p in patterns):
            surface[rig.mesh.tri_material == i] = True
    return surface if surface.any() else None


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
    from animepipe.render.deform import fill_gaps, resample

    parts = []
    for track in tracks:
        m = in_rest_frame(track, rest_path)
        pos = {n: i for i, n in enumerate(m.names)}
        missing = [n for n in names if n not in pos]
        if missing:
            raise InputError(None, f"a training track lacks bound markers {missing[:5]}")
        d = fill_gaps(m.markers[:, [pos[n] for n in names]]) - rest[None]
        d, _, _ = resample(d, m.head, rate=m.rate, fps=float(fps or m.rate))
        parts.append(d[np.isfinite(d).all(axis=(1, 2))])
    if not parts:
        raise InputError(None, "no training motion to calibrate the binding on")
    disp = np.concatenate(parts)
    if len(disp) > max_frames:
        disp = disp[np.linspace(0, len(disp) - 1, max_frames).round().astype(int)]
    return disp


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

    ``export.rig``: ``ict`` (``export.rig_dir``), ``pca`` (the demo face ``mesh_path`` +
    ``binding_path`` with shapes from the PCA model ``pca_path``) or ``auto`` (ict when the
    rig folder exists, else pca).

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
    from animepipe.config import ROOT

    rig_dir = Path(cfg["rig_dir"]) if cfg.get("rig_dir") else None
    if rig_dir is not None and not rig_dir.is_absolute():
        rig_dir = ROOT / rig_dir  # relative to the project, like the rest of the config
    if kind == "auto":
        kind = "ict" if rig_dir is not None and (rig_dir / "expression_deltas.npz").is_file() else "pca"
    if rest_path is None:
        raise InputError(None, "the marker rest positions (--rest) are needed")
    rest_track = Track.load(rest_path)
    names = [n for n in (names or rest_track.names) if n in rest_track.names]
    rpos = {n: i for i, n in enumerate(rest_track.names)}
    rest = rest_track.markers[0, [rpos[n] for n in names]]
    rigid = [n for g in cfg.get("rigid_groups", ["head"]) for n in rest_track.groups.get(g, [])]
    if kind == "ict":
        if rig_dir is None or not rig_dir.is_dir():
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


def group_residuals(error: np.ndarray, names: list[str], groups: dict[str, list[str]]) -> dict[str, float]:
    """Mean marker error per marker group.

    Parameters
    ----------
    error : ndarray, shape (n_frames, n_markers)
        Marker distances, mm (``BlendshapeSolver.marker_error_mm_``).
    names : list of str, length n_markers
    groups : dict of str to list of str
        Group -> marker labels (``Track.groups``).

    Returns
    -------
    dict
        ``{group: mean error, mm}`` for every group with a marker among ``names``.
    """
    out = {}
    for g, labels in groups.items():
        cols = [i for i, n in enumerate(names) if n in set(labels)]
        if cols:
            out[g] = float(error[:, cols].mean())
    return out


def calibrated_rig(cfg: dict, *, rest_path, names, tracks, render_cfg: dict | None = None):
    """The ict rig with the binding calibrated on training ``tracks`` (:func:`calibrate_binding`).

    Returns ``rig, binding, rest, info`` (``info``: the calibration's figures; ``{}`` when
    ``export.calibrate_mm`` is 0, which leaves the geometric binding).
    """
    rig, binding, rest = load_rig(
        dict(cfg, rig="ict"), rest_path=rest_path, names=names, render_cfg=render_cfg
    )
    radius = float(cfg.get("calibrate_mm", 0.0) or 0.0)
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


def export_clip(
    *,
    motion,
    rig: Rig,
    binding: RigBinding,
    rest: np.ndarray,
    cfg: dict,
    arkit_csv=None,
    glb=None,
    markers_csv=None,
) -> dict:
    """Solve a clip's weights and write the requested files; returns the figures.

    ``arkit_csv`` holds the ARKit columns for an ARKit rig, or the rig's own shape names in
    the same layout otherwise.
    """
    import time

    t0 = time.perf_counter()
    weights, head, times, solver = solve_clip(motion=motion, rig=rig, binding=binding, rest=rest, cfg=cfg)
    solve_s = time.perf_counter() - t0
    fps = float(cfg["fps"] or motion.rate)
    use_head = head if cfg["head_motion"] and motion.head is not None else None
    if arkit_csv is not None:
        if all(n in ARKIT_52 for n in rig.names):
            write_livelink_csv(arkit_csv, weights=weights, names=rig.names, fps=fps, head=use_head)
        else:
            _write_named_csv(arkit_csv, weights=weights, names=rig.names, fps=fps)
    glb_info = None
    if glb is not None:
        glb_info = write_glb(
            glb,
            rig=rig,
            weights=weights,
            fps=fps,
            head=use_head,
            name=str(motion.meta.get("utterance") or motion.meta.get("clip") or "face"),
        )
    if markers_csv is not None:
        write_markers_csv(markers_csv, motion, world=cfg["markers_world"])
    res = solver.residual_mm_
    out = {
        "frames": int(len(weights)),
        "fps": fps,
        "shapes": len(rig.names),
        "rig": rig.meta.get("rig"),
        "markers": len(binding.names),
        "solve_residual_mm": round(float(res.mean()), 4),
        "solve_residual_p95_mm": round(float(np.percentile(res, 95)), 4),
        **{
            f"solve_residual_mm_{g}": round(v, 4)
            for g, v in group_residuals(solver.marker_error_mm_, binding.names, motion.groups).items()
        },
        "solve_ms_per_frame": round(1000 * solve_s / max(len(weights), 1), 3),
        "solve_iterations": solver.n_iter_,
        "landmark_fit_mm": round(binding.fit_error_mm, 3),
        "scale": round(binding.scale, 4),
    }
    if glb_info:
        out["glb_bytes"] = glb_info["bytes"]
    return out


def _write_named_csv(path, *, weights: np.ndarray, names: list[str], fps: float) -> None:
    lines = [",".join(["Timecode", "BlendShapeCount", *names])]
    for i, row in enumerate(weights):
        lines.append(",".join([timecode(i / fps, fps), str(len(names))] + [f"{v:.6g}" for v in row]))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
