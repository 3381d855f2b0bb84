"""Rigs: a neutral mesh plus named expression shapes (per-vertex offsets).

The ICT-FaceKit head (:func:`load_ict_rig`: its ARKit-named shapes; ``_L``/``_R`` become
``Left``/``Right``, the split ``browInnerUp`` and ``cheekPuff`` halves are joined), or, without a
rig, the demo face with shapes derived from the database's PCA modes (:func:`pca_rig`: each mode
at +/- ``sigma`` standard deviations, extended from the markers to the mesh by the render
mapping).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from animepipe.errors import InputError
from animepipe.export.arkit import ARKIT_52
from animepipe.render.mesh import Mesh
from animepipe.track import kabsch

#: Length units in metres (glTF is in metres).
METRES_PER_UNIT = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "in": 0.0254}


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
        return METRES_PER_UNIT[self.units] * 1000.0


def arkit_name(ict: str) -> str:
    """ICT-FaceKit shape name to ARKit (``eyeBlink_L`` -> ``eyeBlinkLeft``)."""
    if ict.endswith("_L"):
        return ict[:-2] + "Left"
    if ict.endswith("_R"):
        return ict[:-2] + "Right"
    return ict


def load_ict_rig(folder: str | os.PathLike | None = None, *, hide: list[str] | None = None) -> Rig:
    """The ICT-FaceKit head with its ARKit-named expression shapes (cm).

    Parameters
    ----------
    folder : path-like, optional
        Holding ``generic_neutral_mesh.obj`` and ``expression_deltas.npz``; None: the head
        shipped with the package (:mod:`animepipe.render.ict`, float16 offsets).
    hide : list of str, optional
        Material name patterns whose triangles are left out (e.g. the transparent eye overlays).

    Notes
    -----
    Either way the mouth cavity, eye sockets, pupils, irises and eye whites are materials of
    their own (:func:`animepipe.render.ict.split_materials`).
    """
    import fnmatch

    from animepipe.render.ict import asset_path, load_asset, read_source

    if folder is None:
        mesh, keys, all_deltas = load_asset()
        source = f"shipped ({asset_path().name})"
    else:
        folder = Path(folder)
        if not (folder / "generic_neutral_mesh.obj").is_file():
            raise InputError(folder, "no generic_neutral_mesh.obj: not an ICT-FaceKit folder")
        mesh, keys, all_deltas = read_source(folder)
        source = str(folder)
    shapes: dict[str, np.ndarray] = {}
    for i, key in enumerate(keys):
        name = arkit_name(key)
        if name in ("browInnerUpLeft", "browInnerUpRight", "cheekPuffLeft", "cheekPuffRight"):
            name = name.replace("Left", "").replace("Right", "")  # ARKit has one shape for both sides
        if name not in ARKIT_52:
            continue
        d = np.asarray(all_deltas[i], dtype=np.float32)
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
        meta={"source": source, "rig": "ICT-FaceKit"},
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
    rot, trans, _ = kabsch(np.array(src), np.array(dst)) if len(src) >= 3 else (np.eye(3), np.zeros(3), 1.0)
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


def bind_surface(rig: Rig, patterns: list[str]) -> np.ndarray | None:
    """Triangles of the rig's materials matching ``patterns`` (None when none match)."""
    import fnmatch

    surface = np.zeros(rig.mesh.n_triangles, dtype=bool)
    for i, mat in enumerate(rig.mesh.materials):
        if any(fnmatch.fnmatch(mat, p) for p in patterns):
            surface[rig.mesh.tri_material == i] = True
    return surface if surface.any() else None
