"""Measures of a rendered head: holes in the mouth, eyes a blink leaves visible, the mouth
opening of two mappings onto the rig (solved blendshapes, region-wise RBF), rigid parts bending.

Used by ``animepipe bench render`` and the tests; each draws or maps with the renderer itself.
"""

from __future__ import annotations

import numpy as np

from animepipe.render.head import LIP_PAIR, RigHead

#: The outer lip contour markers of the demo face: their hull on the image is the mouth region.
LIP_CONTOUR = ("LIP_CORNER_R", "LIP_U3_R", "LIP_U2_R", "LIP_U1_R", "LIP_U0", "LIP_U1_L", "LIP_U2_L",
               "LIP_U3_L", "LIP_CORNER_L", "LIP_L3_L", "LIP_L2_L", "LIP_L1_L", "LIP_L0", "LIP_L1_R",
               "LIP_L2_R", "LIP_L3_R")

#: A backdrop colour no part of a face is painted (sRGB), for finding holes.
HOLE_BACKGROUND = (1.0, 0.0, 1.0)


def mapped_lip_gaps(mapping) -> np.ndarray:
    """The mouth opening on the mapped mesh: distance of the lip-centre markers' places, mm.

    Parameters
    ----------
    mapping : animepipe.render.Mapping

    Returns
    -------
    ndarray, shape (n_video,)
    """
    pos = {n: i for i, n in enumerate(mapping.names)}
    if not all(n in pos for n in LIP_PAIR):
        raise ValueError(f"the motion lacks the lip-centre markers {LIP_PAIR}")
    a, b = pos[LIP_PAIR[0]], pos[LIP_PAIR[1]]
    verts = np.empty((mapping.n_vertices, 3), dtype=np.float32)
    out = np.empty(len(mapping.times))
    for j in range(len(out)):
        p = mapping.points(mapping.deform(j, verts))
        out[j] = np.linalg.norm(p[a] - p[b]) * mapping.mm_per_unit
    return out


def mouth_holes(*, motion, face, cfg: dict, frame: int | None = None, ctx=None) -> dict:
    """Pixels of the mouth region where the backdrop shows through, at the widest mouth opening.

    The frame is drawn on a backdrop of a colour no part of the face has
    (:data:`HOLE_BACKGROUND`); the mouth region is the convex hull of the outer lip contour
    markers' places (:data:`LIP_CONTOUR`) projected into the image; a hole is a pixel inside it
    within 24/255 of the backdrop in every channel (anti-aliased border pixels that are mostly
    face do not count).

    Parameters
    ----------
    motion : Track
    face : Face or RigHead
    cfg : dict
        The config's ``render`` section.
    frame : int, optional
        Video frame to test (default: the one with the widest lip gap on the mapped mesh).
    ctx : moderngl.Context, optional

    Returns
    -------
    dict
        ``frame``, ``lip_gap_mm`` (mapped mesh), ``mouth_pixels`` (inside the region),
        ``holes`` (backdrop pixels inside it), and ``image`` (the frame, (h, w, 3) uint8) and
        ``mask`` (the region, (h, w) bool) for pictures.
    """
    from matplotlib.path import Path as MplPath
    from scipy.spatial import ConvexHull

    from animepipe.render import make_renderer, map_motion

    mapping = map_motion(motion, face, cfg)
    n_v = mapping.n_vertices
    gaps = mapped_lip_gaps(mapping)
    j = int(np.argmax(gaps)) if frame is None else int(frame)
    verts = mapping.deform(j, np.empty((n_v, 3), dtype=np.float32))
    pos = {n: i for i, n in enumerate(mapping.names)}
    idx = [pos[n] for n in LIP_CONTOUR if n in pos]
    if len(idx) < 3:
        raise ValueError("the motion lacks the outer lip contour markers")
    c = dict(cfg, background=list(HOLE_BACKGROUND))
    r = make_renderer(face, mapping.model, c, linear=False, ctx=ctx)
    try:
        h, w = int(c["height"]), int(c["width"])
        img = np.empty((h, w, 3), dtype=np.uint8)
        r.draw(verts, mapping.model[j])
        r.read_srgb(img)
        vp = r.camera.projection(w / h) @ r.camera.view() @ mapping.model[j]
    finally:
        r.release()
    pts = mapping.points(verts)[idx]
    clip = np.c_[pts, np.ones(len(pts))] @ vp.T
    ndc = clip[:, :2] / clip[:, 3:4]
    xy = np.c_[(ndc[:, 0] + 1) / 2 * w, (ndc[:, 1] + 1) / 2 * h]  # pixel units, rows top-down
    hull = xy[ConvexHull(xy).vertices]
    yy, xx = np.mgrid[0:h, 0:w]
    centres = np.c_[xx.ravel() + 0.5, yy.ravel() + 0.5]
    mask = MplPath(hull).contains_points(centres).reshape(h, w)
    bg = np.round(np.asarray(HOLE_BACKGROUND) * 255).astype(int)
    is_bg = (np.abs(img.astype(int) - bg) <= 24).all(axis=-1)
    return {
        "frame": j,
        "lip_gap_mm": round(float(gaps[j]), 3),
        "mouth_pixels": int(mask.sum()),
        "holes": int((mask & is_bg).sum()),
        "image": img,
        "mask": mask,
    }


#: Lip markers left out of the mapping when comparing mappings (:func:`compare_mappings`).
HELD_OUT = ("LIP_U0", "LIP_L0", "LIP_UI_0", "LIP_LI_0")


def _subset(head: RigHead, drop) -> RigHead:
    from dataclasses import replace

    keep = [i for i, n in enumerate(head.binding.names) if n not in set(drop)]
    b = head.binding
    sub = replace(
        b, names=[b.names[i] for i in keep], vertex_ids=b.vertex_ids[keep], bary=b.bary[keep],
        rigid=None if b.rigid is None else np.asarray(b.rigid)[keep],
    )  # fmt: skip
    return RigHead(rig=head.rig, binding=sub, rest=head.rest[keep], export_cfg=head.export_cfg)


def compare_mappings(*, motion, head: RigHead, cfg: dict, marker_regions: dict, held_out=HELD_OUT) -> dict:
    """Which mapping onto the rig follows the markers' mouth opening: blendshapes or RBF.

    The lip-centre markers (``held_out``) are left out of both mappings (a mapping that
    interpolates its markers reproduces them exactly, which says nothing); each then maps the
    motion of the other markers onto the rig mesh, and the mesh's gap between the held-out
    upper and lower lip-centre places (their bound points) is compared with the markers' gap:
    opening = gap minus rest gap, in the markers' millimetres.

    - ``blendshape``: weights solved from the remaining markers (:func:`solve_frames`);
    - ``rbf``: the paper's region-wise RBF on the rig's mesh from the same binding
      (:func:`rbf_face_on_rig`).

    Parameters
    ----------
    motion : Track
        In the rest pose's head frame, mm.
    head : RigHead
    cfg : dict
        The config's ``render`` section.
    marker_regions : dict of str to list of str
        Region -> marker labels for the RBF.
    held_out : sequence of str
        The first two are the gap's upper and lower markers.

    Returns
    -------
    dict
        Per mapping (``blendshape``, ``rbf``): ``r`` (correlation of the openings),
        ``rms_mm``, ``gain`` (least-squares slope of the mesh's opening on the markers'),
        ``mesh_max_mm``; and ``marker_max_mm``.
    """
    from animepipe.render import map_motion
    from animepipe.render.deform import rest_displacements

    fps = float(cfg["fps"])
    full = head.binding
    pos = {n: i for i, n in enumerate(full.names)}
    up, lo = pos[held_out[0]], pos[held_out[1]]
    disp, _, _ = rest_displacements(motion, [held_out[0], held_out[1]], head.rest[[up, lo]], fps=fps)
    gap = np.linalg.norm((head.rest[up] + disp[:, 0]) - (head.rest[lo] + disp[:, 1]), axis=1)
    marker = gap - np.linalg.norm(head.rest[up] - head.rest[lo])
    probe_ids, probe_w = full.vertex_ids[[up, lo]], full.bary[[up, lo]]

    def mesh_opening(mapping) -> np.ndarray:
        verts = np.empty((mapping.n_vertices, 3), dtype=np.float32)
        rest = np.einsum("mj,mjd->md", probe_w, head.rig.mesh.vertices[probe_ids])
        g0 = np.linalg.norm(rest[0] - rest[1])
        out = np.empty(len(mapping.times))
        for j in range(len(out)):
            v = mapping.deform(j, verts)
            p = np.einsum("mj,mjd->md", probe_w, v[probe_ids])
            out[j] = np.linalg.norm(p[0] - p[1]) - g0
        return out * head.rig.mm_per_unit / full.scale

    sub = _subset(head, held_out)
    rbf_face = rbf_face_on_rig(sub, marker_regions={
        r: [n for n in names if n not in set(held_out)] for r, names in marker_regions.items()}, cfg=cfg)
    openings = {
        "blendshape": mesh_opening(map_motion(motion, sub, cfg)),
        "rbf": mesh_opening(map_motion(motion_on_rig(motion, sub, rbf_face), rbf_face, cfg)),
    }
    out: dict = {"marker_max_mm": round(float(marker.max()), 3)}
    for name, y in openings.items():
        n = min(len(marker), len(y))
        x, y = marker[:n], y[:n]
        r = float(np.corrcoef(x, y)[0, 1]) if x.std() > 0 and y.std() > 0 else float("nan")
        out[name] = {
            "r": round(r, 4),
            "rms_mm": round(float(np.sqrt(np.mean((x - y) ** 2))), 3),
            "gain": round(float(np.dot(x, y) / np.dot(x, x)), 3) if np.dot(x, x) > 0 else float("nan"),
            "mesh_max_mm": round(float(y.max()), 3),
        }
    return out


def rbf_face_on_rig(head: RigHead, *, marker_regions: dict, cfg: dict):
    """The paper's mapping on the rig's mesh: markers at their rig binding, region-wise RBF.

    For comparing with the blendshape route (:func:`lip_gap_agreement`): a
    :class:`animepipe.render.Face` on ``head.rig.mesh`` whose markers sit where the rig binding
    puts them and drive the regions ``marker_regions`` names (each vertex joins the region of
    its nearest marker). Its rest pose is in rig millimetres; :func:`motion_on_rig` carries a
    motion there.

    Parameters
    ----------
    head : RigHead
    marker_regions : dict of str to list of str
        Region -> marker labels (e.g. the demo face's binding, :meth:`Binding.region_markers`).
    cfg : dict
        The config's ``render`` section (RBF blend band).
    """
    from animepipe.render import Face
    from animepipe.render.bind import make_binding

    b = head.binding
    vm = {n: {"vertices": [int(v) for v in b.vertex_ids[i]], "weights": [float(w) for w in b.bary[i]]}
          for i, n in enumerate(b.names)}
    binding = make_binding(
        mesh=head.rig.mesh, names=list(b.names), vertex_markers=vm, marker_regions=marker_regions,
        units=head.rig.units, blend_mm=float(cfg["rbf"]["blend_mm"]),
    )  # fmt: skip
    rest = binding.points(head.rig.mesh.vertices) * head.rig.mm_per_unit
    return Face(mesh=head.rig.mesh, binding=binding, rest=rest)


def motion_on_rig(motion, head: RigHead, face):
    """A motion's marker displacements carried onto a :func:`rbf_face_on_rig` face (rig mm).

    Parameters
    ----------
    motion : Track
        In the rest pose's head frame, mm.
    head : RigHead
    face : Face
        From :func:`rbf_face_on_rig`.
    """
    from animepipe.track import Track, interp_gaps

    pos = {n: i for i, n in enumerate(motion.names)}
    names = list(face.binding.names)
    m = interp_gaps(motion.markers[:, [pos[n] for n in names]])
    hpos = {n: i for i, n in enumerate(head.binding.names)}
    rest = head.rest[[hpos[n] for n in names]]
    markers = face.rest[None] + head.binding.to_rig(m - rest[None])
    hm = None
    if motion.head is not None:
        hm = motion.head.copy()
        hm[:, :3, :3] = hm[:, :3, :3] @ head.binding.rotation.T
    return Track(markers, motion.rate, names, head=hm)


#: Material patterns of the visible eye (what a closed lid hides).
EYE_MATERIALS = ("*EyeWhite*", "*Iris*", "*Pupil*", "*Sclera*")


def eye_pixels(*, motion, face, cfg: dict, frames, ctx=None) -> list[int]:
    """Pixels of the eyes visible in given video frames (flat colours, no lighting).

    The eyes' materials (:data:`EYE_MATERIALS`) are drawn pure green, the rest black, on a
    black backdrop; a pixel counts when it is green. On a closed eye the lid hides them.

    Parameters
    ----------
    motion : Track
    face : Face or RigHead
    cfg : dict
        The config's ``render`` section.
    frames : sequence of int
        Video frames.
    ctx : moderngl.Context, optional

    Returns
    -------
    list of int, one per frame
    """
    import json

    from animepipe.render import make_renderer, map_motion

    c = json.loads(json.dumps(cfg))
    c.update(lights=[], ambient=1.0, background=[0, 0, 0], fxaa=False, samples=0)
    colours = {"*": [0.0, 0.0, 0.0], **{p: [0.0, 1.0, 0.0] for p in EYE_MATERIALS}}
    c["material"].update(color=[0, 0, 0], colors=colours, specular=0.0)
    mapping = map_motion(motion, face, c)
    r = make_renderer(face, mapping.model, c, linear=False, ctx=ctx)
    img = np.empty((c["height"], c["width"], 3), np.uint8)
    verts = np.empty((mapping.n_vertices, 3), np.float32)
    out = []
    try:
        for j in frames:
            r.draw(mapping.deform(int(j), verts), mapping.model[int(j)])
            r.read_srgb(img)
            out.append(int(((img[..., 1] > 200) & (img[..., 0] < 50)).sum()))
    finally:
        r.release()
    return out


def rigid_distortion_mm(mapping, vertices: np.ndarray, rest: np.ndarray, frame: int) -> float:
    """How far a part that should move rigidly (the lower teeth) bends: RMS distance, mm, of its
    mapped vertices from the best rigid motion of its rest shape (Kabsch).

    Parameters
    ----------
    mapping : animepipe.render.Mapping
    vertices : ndarray of int
        The part's vertex indices.
    rest : ndarray, shape (n_vertices, 3)
        Rest positions, mesh units.
    frame : int
    """
    from animepipe.track import kabsch

    v = mapping.deform(int(frame), np.empty((mapping.n_vertices, 3), np.float32))[vertices].astype(np.float64)
    src = rest[vertices]
    rot, trans, _ = kabsch(src, v)
    return float(np.sqrt(((src @ rot.T + trans - v) ** 2).sum(axis=1).mean()) * mapping.mm_per_unit)
