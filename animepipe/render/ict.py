"""The ICT-FaceKit generic head shipped with the package (``data/ict_head.npz``, MIT licence).

The asset holds the neutral mesh (vertices in cm, the triangles of the OBJ's quads with their
materials, polygons and texture coordinates) and the 57 expression shapes of
``expression_deltas.npz`` (the ARKit-named ones plus ``cheekRaiser`` and ``PupilDilate``;
not the 100 identity shapes) as float16 offsets (cm; largest rounding error 0.01 mm), in a
compressed npz of about 3 MB. :func:`build_asset` makes it from the ICT-FaceKit folder
(``animepipe ict-asset``); :func:`load_asset` reads it. The licence and credits of ICT-FaceKit
lie beside it (``data/ICT-FaceKit-LICENSE``, ``data/ICT-FaceKit-CREDITS.md``).

Both ways of reading the head (:func:`read_source`, :func:`load_asset`) give the mouth cavity,
the eye sockets, the pupils, irises and eye whites materials of their own
(:func:`split_materials`), so that the untextured render can paint them.
"""

from __future__ import annotations

import os
import shutil
from importlib.resources import files
from pathlib import Path

import numpy as np

from animepipe.errors import InputError
from animepipe.render.mesh import Mesh

#: Format of the asset file (bumped when its arrays change).
FORMAT = 1

#: Polygon index ranges (OBJ ``f`` lines, [start, stop)) of the ICT-FaceKit parts (its README).
POLYGONS = {
    "face": (0, 9230),
    "head_neck": (9230, 11144),
    "mouth_socket": (11144, 13226),
    "eye_socket_left": (13226, 13630),
    "eye_socket_right": (13630, 14034),
    "gums_tongue": (14034, 17006),
    "teeth": (17006, 21496),
    "eyeball_left": (21496, 23094),
    "eyeball_right": (23094, 24692),
}
#: Vertex index ranges ([start, stop)) of the same parts.
VERTICES = {
    "face": (0, 9409),
    "head_neck": (9409, 11248),
    "mouth_socket": (11248, 13294),
    "eye_socket_left": (13294, 13678),
    "eye_socket_right": (13678, 14062),
    "gums_tongue": (14062, 17039),
    "teeth": (17039, 21451),
    "eyeball_left": (21451, 23021),
    "eyeball_right": (23021, 24591),
}
#: Radii of the iris and the pupil about the eye's axis, cm (the eyeball's is about 1.5).
IRIS_CM = 0.62
PUPIL_CM = 0.27
#: Vertices of the ICT-FaceKit mesh.
N_VERTICES = 26719

SOURCE_FILES = ("generic_neutral_mesh.obj", "expression_deltas.npz")
NOTICES = {"LICENSE": "ICT-FaceKit-LICENSE", "CREDITS.md": "ICT-FaceKit-CREDITS.md"}


def asset_path() -> Path:
    """Where the shipped asset lies (inside the installed package)."""
    return Path(str(files("animepipe.render") / "data" / "ict_head.npz"))


def split_materials(mesh: Mesh) -> Mesh:
    """The ICT-FaceKit mesh with materials for the parts an untextured render must tell apart.

    The OBJ puts the mouth and eye sockets in the back-of-head material, and its eyeballs are
    two shells (the clear cornea-and-sclera ``M_Sclera*`` over the textured ``M_Iris*``): without
    textures the outer shell hides the iris. So, from the README's polygon ranges and the
    neutral geometry (the eyes look down +z):

    - ``M_MouthSocket``, ``M_EyeSocket``: the sockets;
    - ``M_CorneaLeft/Right``: the outer shell's front cap over the iris (hidden by default);
    - ``M_PupilLeft/Right``: the inner shell's centre (radius :data:`PUPIL_CM`), ``M_Iris*``
      the ring around it (out to :data:`IRIS_CM`), ``M_EyeWhiteLeft/Right`` the rest of it;
    - ``M_EyeBack``: both shells' halves inside the head (hidden by default: never seen).

    Parameters
    ----------
    mesh : Mesh
        As read from ``generic_neutral_mesh.obj`` (the file's polygon numbering), cm.

    Returns
    -------
    Mesh
        The same triangles, materials appended (unchanged when already split).
    """
    from dataclasses import replace

    if "M_MouthSocket" in mesh.materials:
        return mesh
    materials = list(mesh.materials)
    tm = mesh.tri_material.copy()
    p = mesh.tri_polygon

    def material(name: str) -> int:
        materials.append(name)
        return len(materials) - 1

    lo, hi = POLYGONS["mouth_socket"]
    tm[(p >= lo) & (p < hi)] = material("M_MouthSocket")
    lo, hi = POLYGONS["eye_socket_left"][0], POLYGONS["eye_socket_right"][1]
    tm[(p >= lo) & (p < hi)] = material("M_EyeSocket")
    centroid = mesh.vertices[mesh.triangles].mean(axis=1)
    back = material("M_EyeBack")
    for side in ("Left", "Right"):
        if f"M_Sclera{side}" not in mesh.materials or f"M_Iris{side}" not in mesh.materials:
            continue
        outer = mesh.tri_material == mesh.materials.index(f"M_Sclera{side}")
        inner = mesh.tri_material == mesh.materials.index(f"M_Iris{side}")
        pts = mesh.vertices[np.unique(mesh.triangles[outer])]
        centre = (pts.min(axis=0) + pts.max(axis=0)) / 2
        r = np.hypot(centroid[:, 0] - centre[0], centroid[:, 1] - centre[1])
        front = centroid[:, 2] > centre[2]
        tm[outer & front & (r < IRIS_CM)] = material(f"M_Cornea{side}")
        tm[inner & front & (r < PUPIL_CM)] = material(f"M_Pupil{side}")
        tm[inner & ~(front & (r < IRIS_CM))] = material(f"M_EyeWhite{side}")
        tm[(outer | inner) & ~front] = back
    return replace(mesh, materials=materials, tri_material=tm)


def read_source(folder: str | os.PathLike) -> tuple[Mesh, list[str], np.ndarray]:
    """The ICT-FaceKit head from its folder: mesh (sockets split), shape names, offsets.

    Returns
    -------
    mesh : Mesh
        cm.
    names : list of str
        ICT-FaceKit shape names (``jawOpen``, ``eyeBlink_L``, ...), identity shapes left out.
    deltas : ndarray, shape (n_shapes, n_vertices, 3), float32
        Offsets from neutral at full weight, cm.
    """
    from animepipe.render.mesh import read_obj

    folder = Path(folder)
    mesh = split_materials(read_obj(folder / "generic_neutral_mesh.obj"))
    path = folder / "expression_deltas.npz"
    try:
        z = np.load(path, allow_pickle=False)
    except OSError as exc:
        raise InputError(path, f"cannot read shapes: {exc}") from None
    with z:
        names = [k for k in z.files if not k.startswith("identity")]
        deltas = np.empty((len(names), mesh.n_vertices, 3), dtype=np.float32)
        for i, k in enumerate(names):
            d = z[k]
            if d.shape != mesh.vertices.shape:
                raise InputError(path, f"shape {k} is {d.shape}, mesh {mesh.vertices.shape}")
            deltas[i] = d
    return mesh, names, deltas


def build_asset(folder: str | os.PathLike, out: str | os.PathLike | None = None) -> dict:
    """Write the compact head asset from an ICT-FaceKit folder (and its notices beside it).

    Parameters
    ----------
    folder : path-like
        Holding ``generic_neutral_mesh.obj``, ``expression_deltas.npz``, ``LICENSE``.
    out : path-like, optional
        The npz to write (default: the package's :func:`asset_path`).

    Returns
    -------
    dict
        ``path``, ``bytes``, ``vertices``, ``triangles``, ``shapes``, ``max_error_mm`` (largest
        float16 rounding error of an offset).
    """
    from animepipe.atomic import atomic_path

    folder = Path(folder)
    for name in SOURCE_FILES + ("LICENSE",):
        if not (folder / name).is_file():
            raise InputError(folder / name, "missing: not an ICT-FaceKit folder")
    mesh, names, deltas = read_source(folder)
    half = deltas.astype(np.float16)
    out = Path(out) if out is not None else asset_path()
    out.parent.mkdir(parents=True, exist_ok=True)
    arrays = {
        "format": np.array(FORMAT),
        "vertices": mesh.vertices.astype(np.float32),
        "triangles": mesh.triangles.astype(np.int32),
        "tri_material": mesh.tri_material.astype(np.int8),
        "tri_polygon": mesh.tri_polygon.astype(np.int32),
        "materials": np.array(mesh.materials),
        "uvs": mesh.uvs.astype(np.float32),
        "tri_uvs": mesh.tri_uvs.astype(np.int32),
        "names": np.array(names),
        "deltas": half,
    }
    with atomic_path(out, suffix=".npz") as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
    for src, dst in NOTICES.items():
        if (folder / src).is_file():
            with atomic_path(out.parent / dst) as tmp:
                shutil.copyfile(folder / src, tmp)
    err = float(np.abs(half.astype(np.float32) - deltas).max()) * 10.0
    return {
        "path": str(out),
        "bytes": out.stat().st_size,
        "vertices": mesh.n_vertices,
        "triangles": mesh.n_triangles,
        "shapes": len(names),
        "max_error_mm": round(err, 5),
    }


def load_asset(path: str | os.PathLike | None = None) -> tuple[Mesh, list[str], np.ndarray]:
    """The shipped ICT-FaceKit head: mesh (cm, sockets split), shape names, float16 offsets.

    Parameters
    ----------
    path : path-like, optional
        Default: :func:`asset_path`.

    Returns
    -------
    mesh : Mesh
    names : list of str
        ICT-FaceKit shape names.
    deltas : ndarray, shape (n_shapes, n_vertices, 3), float16
        cm.
    """
    path = Path(path) if path is not None else asset_path()
    try:
        with np.load(path, allow_pickle=False) as z:
            if int(z["format"]) != FORMAT:
                raise InputError(path, f"head asset format {int(z['format'])}, expected {FORMAT}")
            mesh = Mesh(
                vertices=z["vertices"].astype(np.float64),
                triangles=z["triangles"],
                uvs=z["uvs"].astype(np.float64),
                tri_uvs=z["tri_uvs"],
                materials=[str(m) for m in z["materials"]],
                tri_material=z["tri_material"].astype(np.int64),
                tri_polygon=z["tri_polygon"].astype(np.int64),
            )
            names = [str(n) for n in z["names"]]
            deltas = z["deltas"]
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(path, f"not an animepipe head asset: {exc}") from None
    if deltas.shape != (len(names), mesh.n_vertices, 3):
        raise InputError(path, f"offsets {deltas.shape} do not fit {len(names)} shapes x {mesh.n_vertices}")
    return mesh, names, deltas
