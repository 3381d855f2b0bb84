"""The default rendered head: the shipped ICT-FaceKit head driven by solved blendshape weights.

The demo corpus keeps its own face for the capture simulation; the clip is rendered on the
ICT-FaceKit head (:mod:`animepipe.render.ict`) through the export's rig binding (the markers
carried onto the rig by the landmark similarity, optionally calibrated on the training motion
by ``animepipe export-bind``): each video frame's marker displacements are solved for the rig's
ARKit shape weights (:func:`animepipe.export.solve_clip`), and the mesh is the neutral plus
the weighted offsets. Because the offsets are the rig's own, everything a shape moves moves
with it: the jaw carries the lower teeth, gums, tongue and the mouth socket (``jawOpen``),
``eyeBlink`` closes the eyelids over the eyeballs; the region-wise RBF of the paper, by
contrast, moves only the skin near the markers (:mod:`animepipe.render.measure` compares the
two on the rig).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

#: Upper and lower lip-centre markers of the demo face (their gap is the mouth opening).
LIP_PAIR = ("LIP_U0", "LIP_L0")


@dataclass
class RigHead:
    """A rig ready for rendering: the rig, the markers' places on it and their rest positions.

    Attributes
    ----------
    rig : animepipe.export.Rig
        cm (the ICT-FaceKit head).
    binding : animepipe.export.RigBinding
    rest : ndarray, shape (n_markers, 3)
        Rest positions of ``binding.names``, mm, the rest pose's head frame.
    export_cfg : dict
        The config's ``export`` section (solver settings).
    """

    rig: object
    binding: object
    rest: np.ndarray
    export_cfg: dict

    @property
    def mesh(self):
        return self.rig.mesh

    def marker_points(self, vertices: np.ndarray) -> np.ndarray:
        """Bound marker points on a (deformed) rig mesh, shape (n_markers, 3), rig units."""
        b = self.binding
        return np.einsum("mj,mjd->md", b.bary, vertices[b.vertex_ids])


def load_rig_head(
    *, export_cfg: dict, rest_path: str | os.PathLike, names: list[str], rig_binding=None
) -> RigHead:
    """The ICT-FaceKit rig (``export.rig_dir``, else the shipped head) bound to the motion's markers.

    Parameters
    ----------
    export_cfg : dict
        The config's ``export`` section (rig folder, hidden materials, landmarks).
    rest_path : path-like
        One-frame track of the marker rest positions (``face/rest.h5``).
    names : list of str
        Marker labels of the motion.
    rig_binding : path-like, optional
        A calibrated binding from ``animepipe export-bind``; else the geometric one.
    """
    from animepipe.export.bind import load_rig

    rig, binding, rest = load_rig(
        dict(export_cfg, rig="ict"), rest_path=rest_path, names=names, rig_binding=rig_binding
    )
    return RigHead(rig=rig, binding=binding, rest=np.asarray(rest, dtype=np.float64), export_cfg=export_cfg)


#: Upper and lower eyelid markers per side, and the rig shape that closes that eye.
LIDS = {"Left": ("LID_UP_L", "LID_LO_L", "eyeBlinkLeft"), "Right": ("LID_UP_R", "LID_LO_R", "eyeBlinkRight")}


def lid_closure_weights(head: RigHead, disp: np.ndarray) -> dict[str, np.ndarray]:
    """Blink weights from the eyelid markers' gap: the share of the rig's full blink it closes.

    The markers sit on the lids' surface, so their gap does not reach 0 on a closed eye (the
    demo face's full blink closes 7.7 of its 11 mm), and a least-squares solve, which also
    weighs the directions the two faces' lids move in differently, leaves the eye partly open.
    The gap is scale-free across faces: a lid gap that closes by ``c`` motion mm gives the
    blink weight ``c * scale / C`` with ``C`` the closure of the bound points under the rig's
    blink shape at full weight (rig mm, the mean of both sides), clipped to [0, 1].

    Parameters
    ----------
    head : RigHead
    disp : ndarray, shape (n_frames, n_markers, 3)
        Displacements of ``head.binding.names`` from the rest pose, motion mm.

    Returns
    -------
    dict
        Blink shape name -> weights, shape (n_frames,), for each side whose markers and shape exist.
    """
    b, rig = head.binding, head.rig
    pos = {n: i for i, n in enumerate(b.names)}
    pts = np.einsum("mj,mjd->md", b.bary, rig.mesh.vertices[b.vertex_ids]) * rig.mm_per_unit
    sides = {}
    for up, lo, shape in LIDS.values():
        if up not in pos or lo not in pos or shape not in rig.names:
            continue
        i, k = pos[up], pos[lo]
        d = rig.deltas[rig.names.index(shape)]
        moved = np.einsum("mj,mjd->md", b.bary[[i, k]], d[b.vertex_ids[[i, k]]]) * rig.mm_per_unit
        full = np.linalg.norm(pts[i] - pts[k]) - np.linalg.norm(pts[i] + moved[0] - pts[k] - moved[1])
        if full > 0:
            rest = np.linalg.norm(head.rest[i] - head.rest[k])
            gap = np.linalg.norm((head.rest[i] + disp[:, i]) - (head.rest[k] + disp[:, k]), axis=1)
            sides[shape] = (rest - gap, full)
    if not sides:
        return {}
    # one full closure for both eyes: a calibrated binding places the two sides' lid markers
    # differently, which must not make one eye blink harder than the other
    full = float(np.mean([f for _, f in sides.values()]))
    return {shape: np.clip(closing * b.scale / full, 0.0, 1.0) for shape, (closing, _) in sides.items()}


#: Shapes that turn the eyeballs: face markers do not see the gaze (the solve would turn the eyes
#: to fit the lids' motion), so by default the rendered eyes look straight ahead.
GAZE_SHAPES = ("eyeLookDownLeft", "eyeLookDownRight", "eyeLookInLeft", "eyeLookInRight", "eyeLookOutLeft",
               "eyeLookOutRight", "eyeLookUpLeft", "eyeLookUpRight")


def solve_frames(
    head: RigHead, motion, *, fps: float, head_motion: bool = True, lid_blinks: bool = True,
    fixed_gaze: bool = True,
):  # fmt: skip
    """Shape weights and head transforms of a motion at the video rate.

    Parameters
    ----------
    head : RigHead
    motion : Track
        Markers in the rest pose's head coordinates, mm (:func:`animepipe.export.in_rest_frame`).
    fps : float
    head_motion : bool
        False: every frame uses the clip's mean head pose.
    lid_blinks : bool
        The blink weights from the eyelid markers' gap (:func:`lid_closure_weights`) instead of
        the solve's.
    fixed_gaze : bool
        Leave the eyeball shapes (:data:`GAZE_SHAPES`) out of the solve (their weights 0).

    Returns
    -------
    weights : ndarray, shape (n_video, n_shapes), float32
    model : ndarray, shape (n_video, 4, 4)
        Rig-to-world transforms in rig units: the motion's head pose after the rig-to-motion
        rotation (the rig turns about its own origin).
    times : ndarray, shape (n_video,)
    residual_mm : float
        Mean marker distance of the solved weights, motion mm.
    """
    from dataclasses import replace

    from scipy.spatial.transform import Rotation

    from animepipe.errors import InputError
    from animepipe.export.clip import solve_clip
    from animepipe.render.deform import rest_displacements

    if motion.n_frames == 0:
        raise InputError(None, "the motion has no frames")
    cfg = dict(head.export_cfg, fps=fps)
    rig = head.rig
    keep = [i for i, n in enumerate(rig.names) if not (fixed_gaze and n in GAZE_SHAPES)]
    sub = replace(rig, names=[rig.names[i] for i in keep], deltas=rig.deltas[keep])
    solved, hm, times, solver = solve_clip(
        motion=motion, rig=sub, binding=head.binding, rest=head.rest, cfg=cfg
    )
    weights = np.zeros((len(solved), len(rig.names)), dtype=solved.dtype)
    weights[:, keep] = solved
    if lid_blinks:
        disp, _, _ = rest_displacements(motion, head.binding.names, head.rest, fps=fps)
        for shape, w in lid_closure_weights(head, disp).items():
            weights[:, head.rig.names.index(shape)] = w[: len(weights)]
    if not head_motion:
        mean = np.eye(4)
        mean[:3, :3] = Rotation.from_matrix(hm[:, :3, :3]).mean().as_matrix()
        mean[:3, 3] = hm[:, :3, 3].mean(axis=0)
        hm = np.repeat(mean[None], len(hm), axis=0)
    model = np.repeat(np.eye(4)[None], len(hm), axis=0)
    model[:, :3, :3] = hm[:, :3, :3] @ head.binding.rotation.T
    model[:, :3, 3] = hm[:, :3, 3] / head.rig.mm_per_unit
    return weights.astype(np.float32), model, times, float(solver.residual_mm_.mean())


class ShapeBlender:
    """Vertices of a rig from shape weights, frame after frame, into a caller's buffer.

    Parameters
    ----------
    rig : animepipe.export.Rig
    used : ndarray of bool, shape (n_shapes,), optional
        Shapes to keep (the others' weights are ignored; default all).
    """

    def __init__(self, rig, used: np.ndarray | None = None):
        keep = np.ones(len(rig.names), bool) if used is None else np.asarray(used, bool)
        self.keep = np.nonzero(keep)[0]
        self.neutral = np.ascontiguousarray(rig.mesh.vertices, dtype=np.float32).reshape(-1)
        d = np.ascontiguousarray(rig.deltas[self.keep], dtype=np.float32)
        self.deltas = d.reshape(len(self.keep), len(self.neutral))

    def __call__(self, weights: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Write neutral + weights . offsets into ``out`` (shape (n_vertices, 3), float32)."""
        flat = out.reshape(-1)
        np.dot(np.asarray(weights, dtype=np.float32)[self.keep], self.deltas, out=flat)
        flat += self.neutral
        return out
