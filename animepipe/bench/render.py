"""``animepipe bench render``: mapping and rendering speed at 640x480 with a ~20k-triangle face.

The mesh is the ICT-FaceKit head (face, head and neck: 22,288 triangles) from
``SHARED/meshes`` (``--shared``), its 68 landmark vertices acting as markers; without the shared
data, the demo corpus's procedural face (17,706 triangles). The motion is 10 s of the ICT
rig's own expressions (jawOpen at a syllable rate, blinks, smiles) with head motion, sampled
at 120 Hz and rendered at 30 fps.

Figures: ``render_fps`` (deform, draw, read back; median of three runs, ``render_fps_best``
the fastest), ``frames_to_disk_fps`` (the same plus PNG and EXR writes on the writer pool),
``clip_fps`` (frames, H.264 video and contact sheet), ``mapping_ms_per_frame`` (the RBF
product per frame), ``mapping_fit_s`` (precomputing it), and the GL renderer string; and the
preview's (:mod:`animepipe.bench._preview`): ``preview_loads_ok``, ``gltf_validator_errors``, ...

The default head (issue 21): the demo face's markers, moved by its own controls (speech-like
jaw up to 14 degrees, blinks, smile, head motion), rendered on the ICT-FaceKit head shipped
with the package through solved blendshape weights, as ``animepipe render`` does by default:
``frames_to_disk_fps_default_head`` (PNG + EXR to disk, the config's anti-aliasing),
``holes_in_mouth_region`` (backdrop pixels inside the projected outer lip contour at the
widest mouth opening, :func:`animepipe.render.measure.mouth_holes`; ``_procedural``: the same on
today's procedural head), and the mouth-opening agreement of the two mappings onto the ICT
head, solved blendshape weights (``lip_gap_*_blendshape``, the default) and the paper's
region-wise RBF from the same binding (``lip_gap_*_rbf``): correlation, RMS difference (mm)
and gain of the mesh's opening against the markers', the lip-centre markers held out of both
(:func:`animepipe.render.measure.compare_mappings`); and, per mapping, the share of the open eyes
still visible at a full blink (``eye_visible_at_blink_*``), how far the lower teeth drop and
bend at the widest opening (``lower_teeth_drop_mm_*``, ``lower_teeth_bend_mm_*``: RMS from
their best rigid motion; the lower teeth: those the rig's jawOpen moves) and the mouth's holes
there.
"""

from __future__ import annotations

import json
import statistics
import time

import numpy as np

from animepipe.bench._preview import preview_figures
from animepipe.bench._util import shared_data, workdir
from animepipe.layout import capture_layout

#: Landmark groups of the 68-point (Multi-PIE) layout driving each region.
_REGIONS = {
    "lower_jaw": list(range(3, 14)) + list(range(55, 60)) + list(range(65, 68)) + [48, 54],
    "upper_jaw": list(range(27, 36)) + list(range(48, 55)) + list(range(60, 65)),
    "right_eyelid": list(range(36, 42)),
    "left_eyelid": list(range(42, 48)),
    "upper_face": list(range(17, 27)) + [0, 1, 2, 14, 15, 16],
}


def _ict_face(root, cfg):
    from animepipe.render import Face
    from animepipe.render.bind import make_binding
    from animepipe.render.mesh import read_obj

    ict = root / "meshes" / "ict_facekit"
    m = read_obj(ict / "generic_neutral_mesh.obj")
    mesh, old = m.submesh(m.tri_polygon < 11144)  # face + head and neck (README polygon ranges)
    block = (
        (ict / "README.md").read_text().split("Multi-PIE 68 point facial landmarks indices:")[1].split("!")[0]
    )
    lm = np.array([int(x) for x in block.replace(",", " ").split()])
    new = np.full(m.n_vertices, -1)
    new[old] = np.arange(len(old))
    names = [f"LM{i:02d}" for i in range(68)]
    binding = make_binding(
        mesh=mesh,
        names=names,
        vertex_markers={n: int(new[lm[i]]) for i, n in enumerate(names)},
        marker_regions={r: [names[i] for i in ids] for r, ids in _REGIONS.items()},
        units="cm",
        blend_mm=float(cfg["rbf"]["blend_mm"]),
    )
    rest = 10.0 * mesh.vertices[new[lm]]
    deltas = np.load(ict / "expression_deltas.npz")
    shapes = {
        k: 10.0 * deltas[k][old][new[lm]].astype(np.float64)
        for k in (
            "jawOpen",
            "eyeBlink_L",
            "eyeBlink_R",
            "mouthSmile_L",
            "mouthSmile_R",
            "browInnerUp_L",
            "browInnerUp_R",
        )
    }
    return Face(mesh=mesh, binding=binding, rest=rest), shapes, "ICT-FaceKit face+head+neck"


def _demo_face(tmp, cfg):
    from animepipe.capture.simulate.face import build_face
    from animepipe.capture.simulate.session import write_face
    from animepipe.render import load_face

    model = build_face()
    write_face(tmp, model)
    made = capture_layout(tmp)  # write_face lays the face out as in a capture folder
    face = load_face(
        mesh_path=made.face("face.obj"),
        binding_path=made.face("face_markers.json"),
        rest_path=made.face("rest.h5"),
        names=model.marker_names,
        cfg=cfg,
    )
    pos = {n: i for i, n in enumerate(model.marker_names)}
    idx = [pos[n] for n in face.binding.names]
    shapes = {}
    for ctrl, scale in (("jaw", 12.0), ("blink", 1.0), ("smile", 1.0), ("brow_raise", 1.0)):
        one = model.deform({ctrl: np.array([scale])})[0]
        shapes[ctrl] = one[idx] - face.rest
    return face, shapes, "animepipe demo face"


def _motion(face, shapes, *, seconds: float):
    """Expression weights over time (speech-like jaw, blinks, slow smile) and head motion."""
    from scipy.spatial.transform import Rotation

    from animepipe.track import Track

    rate = 120.0
    t = np.arange(int(seconds * rate)) / rate
    w = {}
    for k in shapes:
        if k.lower().startswith("jaw"):
            w[k] = 0.5 * (1 - np.cos(2 * np.pi * 4.0 * t)) * (0.4 + 0.3 * np.sin(2 * np.pi * 0.3 * t))
        elif "link" in k:
            w[k] = np.exp(-((((t % 3.1) - 1.5) / 0.06) ** 2))
        elif "mile" in k:
            w[k] = 0.5 + 0.5 * np.sin(2 * np.pi * 0.2 * t)
        else:
            w[k] = 0.3 + 0.3 * np.sin(2 * np.pi * 0.45 * t)
    markers = face.rest[None] + sum(w[k][:, None, None] * shapes[k][None] for k in shapes)
    head = np.tile(np.eye(4), (len(t), 1, 1))
    ang = np.stack(
        [4 * np.sin(2 * np.pi * 0.4 * t), 7 * np.sin(2 * np.pi * 0.25 * t), 2 * np.sin(2 * np.pi * 0.6 * t)],
        axis=1,
    )
    head[:, :3, :3] = Rotation.from_euler("xyz", ang, degrees=True).as_matrix()
    head[:, :3, 3] = np.stack(
        [3 * np.sin(2 * np.pi * 0.2 * t), 1600 + 2 * np.sin(2 * np.pi * 0.3 * t), np.zeros_like(t)], axis=1
    )
    return Track(markers, rate, face.binding.names, head=head)


def _controls(seconds: float, rate: float) -> dict:
    """Demo-face control curves: speech-like jaw (degrees), blinks, smile, brow."""
    t = np.arange(int(seconds * rate)) / rate
    syllables = 0.5 * (1 - np.cos(2 * np.pi * 3.7 * t))
    jaw = 14.0 * syllables * (0.45 + 0.55 * np.abs(np.sin(2 * np.pi * 0.23 * t)))
    blink = np.exp(-((((t % 2.7) - 1.3) / 0.06) ** 2))
    return {"jaw": jaw, "blink": blink, "smile": 0.4 + 0.4 * np.sin(2 * np.pi * 0.2 * t),
            "brow_raise": 0.3 + 0.3 * np.sin(2 * np.pi * 0.45 * t)}  # fmt: skip


def _default_head(tmp, cfg: dict, full: dict, *, seconds: float) -> dict:
    """Frames to disk, mouth holes and lip-gap agreement of the shipped ICT head (module doc)."""
    from scipy.spatial.transform import Rotation

    from animepipe.capture.simulate.face import build_face
    from animepipe.capture.simulate.session import write_face
    from animepipe.render import load_face, map_motion, render_clip
    from animepipe.render.head import load_rig_head
    from animepipe.render.ict import VERTICES
    from animepipe.render.measure import (
        compare_mappings,
        eye_pixels,
        motion_on_rig,
        mouth_holes,
        rbf_face_on_rig,
        rigid_distortion_mm,
    )
    from animepipe.track import Track

    model = build_face()
    where = tmp / "default_head"
    write_face(where, model)
    made = capture_layout(where)
    rate = 120.0
    ctrl = _controls(seconds, rate)
    markers = model.deform(ctrl)
    n = len(markers)
    t = np.arange(n) / rate
    head = np.tile(np.eye(4), (n, 1, 1))
    ang = np.stack([3 * np.sin(2 * np.pi * 0.4 * t), 6 * np.sin(2 * np.pi * 0.25 * t),
                    2 * np.sin(2 * np.pi * 0.6 * t)], axis=1)  # fmt: skip
    head[:, :3, :3] = Rotation.from_euler("xyz", ang, degrees=True).as_matrix()
    head[:, :3, 3] = np.stack(
        [3 * np.sin(2 * np.pi * 0.2 * t), 1600 + 2 * np.sin(2 * np.pi * 0.3 * t), 0 * t], axis=1
    )
    motion = Track(markers, rate, model.marker_names, head=head, groups=model.groups)
    rig_head = load_rig_head(export_cfg=full["export"], rest_path=made.face("rest.h5"), names=motion.names)
    c0 = time.process_time()
    disk = render_clip(motion=motion, face=rig_head, cfg=cfg, frames_dir=where / "frames")
    disk_cpu = time.process_time() - c0
    holes = mouth_holes(motion=motion, face=rig_head, cfg=cfg)
    procedural = load_face(
        mesh_path=made.face("face.obj"), binding_path=made.face("face_markers.json"),
        rest_path=made.face("rest.h5"), names=motion.names, cfg=cfg,
    )  # fmt: skip
    holes_proc = mouth_holes(motion=motion, face=procedural, cfg=cfg)
    regions = {r: procedural.binding.region_markers(r) for r in procedural.binding.regions}
    cmp = compare_mappings(motion=motion, head=rig_head, cfg=cfg, marker_regions=regions)
    # what else each mapping does to the head: the eyes a full blink leaves visible, the lower
    # teeth's bending at the widest opening, holes there
    rbf_face = rbf_face_on_rig(rig_head, marker_regions=regions, cfg=cfg)
    rbf_motion = motion_on_rig(motion, rig_head, rbf_face)
    fps = float(cfg["fps"])
    blink = np.interp(np.arange(int(seconds * fps)) / fps, t, ctrl["blink"])
    closed = int(np.argmax(blink))
    opened = int(np.argmin(np.abs(np.arange(len(blink)) - closed + 0.6 * fps)))  # 0.6 s before
    wide = holes["frame"]
    lo, hi = VERTICES["teeth"]
    teeth = np.arange(lo, hi)
    rest = rig_head.mesh.vertices
    jaw = np.linalg.norm(rig_head.rig.deltas[rig_head.rig.names.index("jawOpen")][teeth], axis=1)
    lower_teeth = teeth[jaw > 0.5]  # the teeth the rig's jaw carries (cm at full opening)
    routes = {}
    for name, (f, m) in {"blendshape": (rig_head, motion), "rbf": (rbf_face, rbf_motion)}.items():
        eyes = eye_pixels(motion=m, face=f, cfg=cfg, frames=[opened, closed])
        mapping = map_motion(m, f, cfg)
        verts = mapping.deform(wide, np.empty((mapping.n_vertices, 3), np.float32))
        moved = verts[lower_teeth] - rest[lower_teeth]
        routes[name] = {
            "eye_visible_at_blink": round(eyes[1] / max(eyes[0], 1), 3),
            "lower_teeth_drop_mm": round(float(-moved[:, 1].mean() * mapping.mm_per_unit), 3),
            "lower_teeth_bend_mm": round(rigid_distortion_mm(mapping, lower_teeth, rest, wide), 3),
            "holes_in_mouth_region": mouth_holes(motion=m, face=f, cfg=cfg, frame=wide)["holes"],
        }
    return {
        "default_head": f"ICT-FaceKit (shipped), {rig_head.rig.mesh.n_triangles} triangles, "
        "solved blendshape weights",
        "frames_to_disk_fps_default_head": disk["render_fps"],
        "frames_to_disk_cpu_ms_per_frame_default_head": round(1000 * disk_cpu / disk["frames"], 2),
        "default_head_frames": disk["frames"],
        "holes_in_mouth_region": holes["holes"],
        "mouth_region_pixels": holes["mouth_pixels"],
        "mouth_test_frame": holes["frame"],
        "mouth_test_lip_gap_mm": holes["lip_gap_mm"],
        "holes_in_mouth_region_procedural": holes_proc["holes"],
        "default_head_solve_residual_mm": disk.get("solve_residual_mm"),
        "lip_gap_marker_max_mm": cmp["marker_max_mm"],
        **{f"lip_gap_{k}_{m}": v for m in ("blendshape", "rbf") for k, v in cmp[m].items()},
        "lip_gap_closer": "blendshape" if cmp["blendshape"]["rms_mm"] <= cmp["rbf"]["rms_mm"] else "rbf",
        **{f"{k}_{m}": v for m, figs in routes.items() for k, v in figs.items()},
        "goal_frames_to_disk_fps_default_head": 30,
        "goal_holes_in_mouth_region": 0,
    }


def run(args) -> dict:
    from animepipe.audio import Audio
    from animepipe.config import load_config
    from animepipe.render import make_rbf, render_clip

    full = json.loads(json.dumps(load_config(args.config)))
    cfg = full["render"]
    cfg.update(width=640, height=480)
    seconds = 2.0 if args.quick else 10.0
    root = shared_data(args.shared)
    with workdir(args.workdir) as tmp:
        if root is not None and (root / "meshes" / "ict_facekit" / "generic_neutral_mesh.obj").is_file():
            face, shapes, mesh_name = _ict_face(root, cfg)
        else:
            face, shapes, mesh_name = _demo_face(tmp, cfg)
        motion = _motion(face, shapes, seconds=seconds)
        t0 = time.perf_counter()
        make_rbf(face, cfg)
        fit_s = time.perf_counter() - t0
        runs, cpu = [], []
        for _ in range(3):
            c0 = time.process_time()
            runs.append(render_clip(motion=motion, face=face, cfg=cfg))
            cpu.append(time.process_time() - c0)
        fps = [r["render_fps"] for r in runs]
        c0 = time.process_time()
        disk = render_clip(motion=motion, face=face, cfg=cfg, frames_dir=tmp / "frames")
        disk_cpu = time.process_time() - c0
        n_files = len(list((tmp / "frames").iterdir()))
        audio = Audio(0.05 * np.sin(2 * np.pi * 220 * np.arange(int(seconds * 16000)) / 16000), 16000)
        clip = render_clip(
            motion=motion,
            face=face,
            cfg=cfg,
            audio=audio,
            frames_dir=tmp / "frames",
            video=tmp / "clip.mp4",
            contact=tmp / "contact.png",
        )
        preview = preview_figures(
            face=face, shapes=shapes, motion=motion, audio=audio, cfg=cfg, tmp=tmp, root=root
        )
        default = _default_head(tmp, cfg, full, seconds=seconds)
    n = runs[0]["frames"]
    return {
        "mesh": mesh_name,
        "triangles": int(face.mesh.n_triangles),
        "vertices": int(face.mesh.n_vertices),
        "markers": int(face.binding.n_markers),
        "width": 640,
        "height": 480,
        "frames": n,
        "shading": cfg["shading"],
        "formats": cfg["formats"],
        "render_fps": statistics.median(fps),
        "render_fps_best": max(fps),
        "frames_to_disk_fps": disk["render_fps"],
        # CPU time of this process (all its threads) per frame: less sensitive than the
        # rates to other jobs on a shared machine
        "render_cpu_ms_per_frame": round(1000 * statistics.median(cpu) / n, 2),
        "frames_to_disk_cpu_ms_per_frame": round(1000 * disk_cpu / n, 2),
        "files_written": n_files,
        "clip_fps": clip["render_fps"],
        "mapping_ms_per_frame": statistics.median(r["mapping_ms_per_frame"] for r in runs),
        "mapping_fit_s": round(fit_s, 3),
        "gl_renderer": runs[0]["gl_renderer"],
        "goal_render_fps": 100,
        "goal_frames_to_disk_fps": 30,
        **preview,
        **default,
    }
