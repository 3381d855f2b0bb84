"""Rendering (paper section 7): motion mapped onto a face mesh, drawn headless with OpenGL.

:func:`render_clip` takes a cleaned or synthesized :class:`~animepipe.track.Track` (markers
in head coordinates, mm, plus the rigid head motion), a face mesh with its marker binding,
and writes numbered PNG/EXR frames, an H.264 MP4 with the clip's audio, and a contact sheet.

Modules: :mod:`.mesh` (OBJ), :mod:`.bind` (markers on the mesh, region weights),
:mod:`.deform` (region-wise RBF), :mod:`.gl` (moderngl/EGL), :mod:`.frames` (OpenImageIO),
:mod:`.video` (PyAV, contact sheet).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from animepipe.errors import InputError
from animepipe.progress import progress

log = logging.getLogger(__name__)

__all__ = ["Face", "Mapping", "load_face", "make_rbf", "make_renderer", "map_motion", "prepare_motion",
           "render_clip"]


@dataclass
class Face:
    """A mesh ready for mapping: the mesh, its binding to the markers and the rest pose.

    Attributes
    ----------
    mesh : Mesh
    binding : Binding
    rest : ndarray, shape (n_markers, 3)
        Rest positions of ``binding.names``, mm, head coordinates.
    """

    mesh: object
    binding: object
    rest: np.ndarray


def load_face(
    *,
    mesh_path: str | os.PathLike,
    binding_path: str | os.PathLike,
    names: list[str],
    rest_path: str | os.PathLike | None = None,
    regions_path: str | os.PathLike | None = None,
    cfg: dict,
) -> Face:
    """Read a face mesh, bind the motion's markers to it and find their rest positions.

    Parameters
    ----------
    mesh_path, binding_path : path-like
        OBJ and binding JSON (:mod:`animepipe.render.bind`).
    names : list of str
        Marker labels of the motion.
    rest_path : path-like, optional
        One-frame :class:`~animepipe.track.Track` of rest positions; without it the rest pose
        is the mesh itself at the bound points (right for a mesh modelled on the markers).
    regions_path : path-like, optional
    cfg : dict
        The config's ``render`` section.
    """
    from animepipe.render.bind import read_binding
    from animepipe.render.mesh import read_obj
    from animepipe.track import Track

    mesh = read_obj(mesh_path)
    rest_all = None
    if rest_path is not None:
        rest_track = Track.load(rest_path)
        pos = {n: i for i, n in enumerate(rest_track.names)}
        missing = [n for n in names if n not in pos]
        if missing:
            log.info("markers without a rest position in %s are not used: %s", rest_path, missing)
        names = [n for n in names if n in pos]
        if not names:
            raise InputError(rest_path, "no marker of the motion has a rest position here")
        r = rest_track.markers[:, [pos[n] for n in names]]
        rest_all = np.nanmean(r, axis=0) if len(r) > 1 else r[0]
    binding = read_binding(
        binding_path,
        mesh=mesh,
        names=names,
        rest=rest_all,
        regions_path=regions_path,
        blend_mm=float(cfg["rbf"]["blend_mm"]),
        units=cfg.get("units"),
    )
    if rest_all is None:
        rest = binding.points(mesh.vertices) * binding.mm_per_unit
    else:
        pos = {n: i for i, n in enumerate(names)}
        rest = rest_all[[pos[n] for n in binding.names]]
        if not np.isfinite(rest).all():
            raise InputError(rest_path, "rest positions contain NaN")
    return Face(mesh=mesh, binding=binding, rest=np.asarray(rest, dtype=np.float64))


def prepare_motion(
    motion, face: Face, *, fps: float, head_motion: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Marker displacements and head transforms at the video rate.

    Parameters
    ----------
    motion : Track
        Markers in head coordinates (mm) and ``head`` (head -> world), any rate.
    face : Face
    fps : float
    head_motion : bool
        False: every frame uses the clip's mean head pose.

    Returns
    -------
    disp : ndarray, shape (n_video, n_markers, 3), float32
        Displacements from the rest frame, mm.
    model : ndarray, shape (n_video, 4, 4)
        Head-to-world transforms in mesh units (translation divided by mm per unit).
    times : ndarray, shape (n_video,)
        Seconds.
    """
    from scipy.spatial.transform import Rotation

    from animepipe.render.deform import rest_displacements

    if motion.n_frames == 0:
        raise InputError(None, "the motion has no frames")
    if motion.units != "mm":
        raise InputError(None, f"motion units must be mm, got {motion.units!r}")
    m, head, times = rest_displacements(motion, face.binding.names, face.rest, fps=fps)
    if not head_motion:
        mean = np.eye(4)
        mean[:3, :3] = Rotation.from_matrix(head[:, :3, :3]).mean().as_matrix()
        mean[:3, 3] = head[:, :3, 3].mean(axis=0)
        head = np.repeat(mean[None], len(head), axis=0)
    model = head.copy()
    model[:, :3, 3] /= face.binding.mm_per_unit
    return np.ascontiguousarray(m, dtype=np.float32), model, times


def _camera(face, model: np.ndarray, cfg: dict):
    """A fixed camera in front of the face's mean pose over the clip (a Face or a RigHead)."""
    from scipy.spatial.transform import Rotation

    from animepipe.render.gl import frame_camera
    from animepipe.render.head import RigHead

    cam = cfg["camera"]
    rot = Rotation.from_matrix(model[:, :3, :3]).mean().as_matrix()
    trans = model[:, :3, 3].mean(axis=0)
    forward, up = np.asarray(cam["forward"], float), np.asarray(cam["up"], float)
    if isinstance(face, RigHead):
        # the config's axes are the motion's head axes; the rig's differ by the binding's rotation
        axes, mm_per_unit = face.binding.rotation, face.rig.mm_per_unit
        forward, up = axes @ forward, axes @ up
        markers = face.marker_points(face.mesh.vertices)
    else:
        mm_per_unit = face.binding.mm_per_unit
        markers = face.binding.points(face.mesh.vertices)
    pts = markers if cam["frame"] == "markers" else face.mesh.vertices[face.mesh.used_vertices()]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = (lo + hi) / 2
    radius = float(np.linalg.norm(pts - centre, axis=1).max())
    dist = cam.get("distance_mm")
    return frame_camera(
        center=rot @ centre + trans,
        radius=radius,
        forward=rot @ forward,
        up=rot @ up,
        fov_deg=float(cam["fov_deg"]),
        aspect=cfg["width"] / cfg["height"],
        azimuth_deg=float(cam["azimuth_deg"]),
        elevation_deg=float(cam["elevation_deg"]),
        margin=float(cam["margin"]),
        distance=None if dist is None else dist / mm_per_unit,
    )


def make_rbf(face: Face, cfg: dict):
    """The fitted :class:`~animepipe.render.deform.RegionRBF` of a face, from the ``render.rbf`` config."""
    from animepipe.render.deform import RegionRBF

    r = cfg["rbf"]
    fo = r.get("falloff_mm")
    scale = 1.0 / face.binding.mm_per_unit
    eps = r.get("epsilon")
    rbf = RegionRBF(
        kernel=r["kernel"],
        degree=r["degree"],
        smoothing=r["smoothing"],
        epsilon=None if eps is None else eps * scale,
        falloff=None if fo is None else (fo[0] * scale, fo[1] * scale),
    )
    return rbf.fit(face.mesh.vertices, face.binding)


def make_renderer(face, model: np.ndarray, cfg: dict, *, linear: bool, ctx=None):
    """A :class:`~animepipe.render.gl.Renderer` set up from the config's ``render`` section
    (``face``: a :class:`Face` or a :class:`~animepipe.render.head.RigHead`)."""
    from animepipe.render.frames import read_image
    from animepipe.render.gl import Renderer

    texture = None
    if cfg.get("texture"):
        try:
            img = read_image(cfg["texture"])
        except OSError as exc:
            raise InputError(cfg["texture"], str(exc)) from None
        texture = np.clip(np.round(img[..., :3] * 255), 0, 255).astype(np.uint8)
        if not face.mesh.has_uvs:
            raise InputError(cfg["texture"], "the mesh has no texture coordinates for this texture")
    return Renderer(
        mesh=face.mesh,
        width=cfg["width"],
        height=cfg["height"],
        camera=_camera(face, model, cfg),
        lights=cfg["lights"],
        ambient=cfg["ambient"],
        material=cfg["material"],
        background=cfg["background"],
        texture=texture,
        samples=cfg["samples"],
        fxaa=cfg.get("fxaa", False),
        linear=linear,
        shading=cfg["shading"],
        cull=cfg["cull"],
        ctx=ctx,
    )


@dataclass
class Mapping:
    """A motion mapped onto a face, ready to draw frame after frame.

    Attributes
    ----------
    deform : callable
        ``deform(j, out)`` writes frame j's vertices (shape (n_vertices, 3), float32, mesh units,
        head coordinates) into ``out`` and returns it.
    model : ndarray, shape (n_video, 4, 4)
        Head-to-world transforms, mesh units.
    times : ndarray, shape (n_video,)
        Seconds.
    names : list of str
        The bound markers.
    points : callable
        ``points(vertices)``: the bound markers' places on a deformed mesh, shape (n_markers, 3),
        mesh units.
    mm_per_unit : float
    n_vertices : int
    stats : dict
        ``head`` (``mesh`` or ``rig``), and for a rig ``rig`` and ``solve_residual_mm``.
    """

    deform: object
    model: np.ndarray
    times: np.ndarray
    names: list
    points: object
    mm_per_unit: float
    n_vertices: int
    stats: dict


def map_motion(motion, face, cfg: dict) -> Mapping:
    """Prepare a motion for drawing on a :class:`Face` (region-wise RBF) or a
    :class:`~animepipe.render.head.RigHead` (solved blendshape weights), at ``cfg["fps"]``."""
    from animepipe.render.head import RigHead, ShapeBlender, solve_frames

    fps = float(cfg["fps"])
    if isinstance(face, RigHead):
        weights, model, times, resid = solve_frames(
            face, motion, fps=fps, head_motion=cfg["head_motion"], lid_blinks=cfg.get("lid_blinks", True),
            fixed_gaze=cfg.get("fixed_gaze", True),
        )
        blend = ShapeBlender(face.rig, used=weights.max(axis=0) > 0)

        def deform(j, out):
            return blend(weights[j], out)

        return Mapping(
            deform=deform, model=model, times=times, names=list(face.binding.names),
            points=face.marker_points, mm_per_unit=face.rig.mm_per_unit, n_vertices=face.mesh.n_vertices,
            stats={"head": "rig", "rig": face.rig.meta.get("rig"), "solve_residual_mm": round(resid, 4)},
        )  # fmt: skip
    disp, model, times = prepare_motion(motion, face, fps=fps, head_motion=cfg["head_motion"])
    rbf = make_rbf(face, cfg)
    scratch = np.empty((len(rbf.active_), 3), dtype=np.float32)

    def deform(j, out):
        return rbf.deform_into(disp[j], out, scratch)

    return Mapping(
        deform=deform, model=model, times=times, names=list(face.binding.names),
        points=face.binding.points, mm_per_unit=face.binding.mm_per_unit, n_vertices=face.mesh.n_vertices,
        stats={"head": "mesh"},
    )  # fmt: skip


def render_clip(
    *,
    motion,
    face: Face,
    cfg: dict,
    audio=None,
    frames_dir: str | os.PathLike | None = None,
    video: str | os.PathLike | None = None,
    contact: str | os.PathLike | None = None,
) -> dict:
    """Map a motion onto a face and write frames, video and contact sheet.

    Parameters
    ----------
    motion : Track
        Markers in head coordinates, mm, with ``head`` (identity when absent).
    face : Face or RigHead
        From :func:`load_face` (region-wise RBF mapping, paper section 7), or a rig from
        :func:`animepipe.render.head.load_rig_head` (solved blendshape weights; the motion
        must then be in the rest pose's head frame, :func:`animepipe.export.in_rest_frame`).
    cfg : dict
        The config's ``render`` section (defaults filled).
    audio : Audio, optional
        Muxed into the video.
    frames_dir : path-like, optional
        Folder of numbered frames (``cfg["formats"]``), replaced atomically.
    video, contact : path-like, optional
        MP4 and contact-sheet PNG paths.

    Returns
    -------
    dict
        ``frames``, ``fps``, ``duration_s``, ``seconds``, ``render_fps`` (frames per second of
        the whole loop), ``mapping_ms_per_frame``, ``gl_renderer``, ``markers``, ``head``
        (``mesh`` or ``rig``), and for a rig ``solve_residual_mm``.
    """
    from threadpoolctl import threadpool_limits

    # One BLAS thread: the per-frame products are small, and idle-spinning BLAS threads steal
    # the cores that llvmpipe and the frame writers need.
    with threadpool_limits(limits=1, user_api="blas"):
        return _render_clip(
            motion=motion,
            face=face,
            cfg=cfg,
            audio=audio,
            frames_dir=frames_dir,
            video=video,
            contact=contact,
        )


def _render_clip(*, motion, face: Face, cfg: dict, audio, frames_dir, video, contact) -> dict:
    from animepipe.atomic import atomic_dir
    from animepipe.render.video import VideoWriter, contact_indices, contact_sheet, thumbnail

    t0 = time.perf_counter()
    fps = float(cfg["fps"])
    mapping = map_motion(motion, face, cfg)
    deform, model, times = mapping.deform, mapping.model, mapping.times
    png = frames_dir is not None and "png" in cfg["formats"]
    exr = frames_dir is not None and "exr" in cfg["formats"]
    renderer = make_renderer(face, model, cfg, linear=exr)
    n = len(times)
    cells = (
        set(contact_indices(n, cfg["contact"]["columns"] * cfg["contact"]["rows"]).tolist())
        if contact
        else set()
    )
    thumbs, labels = [], []
    h, w = cfg["height"], cfg["width"]
    n_slots = int(cfg["threads"]) + 3
    srgb = np.empty((n_slots, h, w, 3), dtype=np.uint8)
    lin = np.empty((n_slots, h, w, 3), dtype=np.float16) if exr else None
    verts = np.empty((mapping.n_vertices, 3), dtype=np.float32)
    pending: list[list] = [[] for _ in range(n_slots)]
    map_s = 0.0
    vw = None
    try:
        with _maybe_dir(frames_dir, atomic_dir) as folder:
            writer = _writer(folder, cfg, png=png, exr=exr)
            if video is not None:
                vw = VideoWriter(
                    video,
                    fps=fps,
                    width=w,
                    height=h,
                    audio=audio,
                    crf=cfg["video"]["crf"],
                    preset=cfg["video"]["preset"],
                    threads=cfg["video"]["threads"],
                )
            try:
                t_loop = time.perf_counter()
                for j in progress(range(n), desc="render", unit="frames"):
                    s = j % n_slots
                    for p in pending[s]:
                        _wait(p)
                    pending[s] = []
                    tm = time.perf_counter()
                    deform(j, verts)
                    map_s += time.perf_counter() - tm
                    renderer.draw(verts, model[j])
                    renderer.read_srgb(srgb[s])
                    if exr:
                        renderer.read_linear(lin[s])
                    if writer is not None:
                        pending[s].append(writer.submit(j, srgb[s] if png else None, lin[s] if exr else None))
                    if vw is not None:
                        ev = threading.Event()
                        vw.add(srgb[s], done=ev)
                        pending[s].append(ev)
                    if j in cells:
                        thumbs.append(thumbnail(srgb[s], width=cfg["contact"]["width"]))
                        labels.append(f"{j}  {times[j]:.2f} s")
                for slot in pending:
                    for p in slot:
                        _wait(p)
                loop_s = time.perf_counter() - t_loop
            finally:
                if writer is not None:
                    writer.close()
            if vw is not None:
                vw.close()
                vw = None
    except BaseException:
        if vw is not None:
            vw.abort()
        raise
    finally:
        gl_name = renderer.gl_renderer()
        renderer.release()
    if contact is not None:
        contact_sheet(contact, thumbs, columns=cfg["contact"]["columns"], labels=labels)
    return {
        "frames": n,
        "fps": fps,
        "duration_s": round(n / fps, 4),
        "seconds": round(time.perf_counter() - t0, 3),
        "render_fps": round(n / loop_s, 2) if loop_s > 0 else None,
        "mapping_ms_per_frame": round(1000 * map_s / max(n, 1), 3),
        "gl_renderer": gl_name,
        "markers": len(mapping.names),
        **mapping.stats,
    }


def _wait(p) -> None:
    if isinstance(p, Future):
        p.result()
    else:
        p.wait()


def _writer(folder: Path | None, cfg: dict, *, png: bool, exr: bool):
    from animepipe.render.frames import FrameWriter

    if folder is None or not (png or exr):
        return None
    return FrameWriter(
        folder,
        png=png,
        exr=exr,
        threads=cfg["threads"],
        png_compression=cfg["png_compression"],
        exr_dtype=cfg["exr_dtype"],
        exr_compression=cfg["exr_compression"],
    )


class _maybe_dir:
    """``atomic_dir(path)`` when a path is given, else a context yielding None."""

    def __init__(self, path, atomic_dir):
        self._cm = atomic_dir(path) if path is not None else None

    def __enter__(self):
        return self._cm.__enter__() if self._cm is not None else None

    def __exit__(self, *exc):
        return self._cm.__exit__(*exc) if self._cm is not None else False
