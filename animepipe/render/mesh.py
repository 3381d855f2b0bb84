"""Triangle meshes: Wavefront OBJ reading and writing, vertex normals, sub-meshes.

Vertex numbering is the OBJ file's (0-based), so a marker binding that names vertex indices
of the file keeps its meaning. Texture coordinates are kept per triangle corner, as in OBJ,
because a vertex on a UV seam has several; the renderer splits such vertices itself.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from animepipe.atomic import atomic_path
from animepipe.errors import InputError


@dataclass
class Mesh:
    """A triangle mesh.

    Parameters
    ----------
    vertices : ndarray, shape (n_vertices, 3)
        Positions, float64, in the file's units.
    triangles : ndarray, shape (n_triangles, 3)
        Vertex indices (int64), counter-clockwise seen from outside. Polygons are fanned.
    uvs : ndarray, shape (n_uvs, 2), optional
        Texture coordinates (OBJ ``vt``).
    tri_uvs : ndarray, shape (n_triangles, 3), optional
        Index into ``uvs`` of each triangle corner; -1 where a corner has none.
    normals : ndarray, shape (n_vertices, 3), optional
        Per-vertex normals read from the file (``vn`` of each vertex's first corner); the
        renderer recomputes normals of the deformed mesh every frame.
    materials : list of str
        Material (``usemtl``) names; ``[""]`` when the file names none.
    tri_material : ndarray, shape (n_triangles,)
        Index into ``materials`` of each triangle.
    tri_polygon : ndarray, shape (n_triangles,)
        Index of the file's polygon (``f`` line) each triangle came from.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    uvs: np.ndarray | None = None
    tri_uvs: np.ndarray | None = None
    normals: np.ndarray | None = None
    materials: list[str] = field(default_factory=lambda: [""])
    tri_material: np.ndarray | None = None
    tri_polygon: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=np.float64)
        self.triangles = np.asarray(self.triangles, dtype=np.int64).reshape(-1, 3)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"vertices must be (n, 3), got {self.vertices.shape}")
        if self.triangles.size and (self.triangles.min() < 0 or self.triangles.max() >= len(self.vertices)):
            raise ValueError("triangle indices out of range")
        m = len(self.triangles)
        if self.tri_material is None:
            self.tri_material = np.zeros(m, dtype=np.int64)
        if self.tri_polygon is None:
            self.tri_polygon = np.arange(m, dtype=np.int64)
        if (self.uvs is None) != (self.tri_uvs is None):
            raise ValueError("uvs and tri_uvs go together")
        if self.tri_uvs is not None:
            self.tri_uvs = np.asarray(self.tri_uvs, dtype=np.int64).reshape(m, 3)
            self.uvs = np.asarray(self.uvs, dtype=np.float64).reshape(-1, 2)

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    @property
    def has_uvs(self) -> bool:
        return self.tri_uvs is not None and bool((self.tri_uvs >= 0).all())

    def used_vertices(self) -> np.ndarray:
        """Sorted indices of the vertices some triangle uses, shape (k,)."""
        return np.unique(self.triangles)

    def submesh(self, triangles: np.ndarray) -> tuple[Mesh, np.ndarray]:
        """The mesh made of the chosen triangles, with unused vertices dropped.

        Parameters
        ----------
        triangles : ndarray of bool, shape (n_triangles,), or of int
            Which triangles to keep.

        Returns
        -------
        mesh : Mesh
        old_index : ndarray, shape (n_kept_vertices,)
            The original index of each kept vertex.
        """
        keep = np.asarray(triangles)
        tris = self.triangles[keep]
        old = np.unique(tris)
        new = np.full(self.n_vertices, -1, dtype=np.int64)
        new[old] = np.arange(len(old))
        normals = None if self.normals is None else self.normals[old]
        tri_uvs = None if self.tri_uvs is None else self.tri_uvs[keep]
        return (
            replace(
                self,
                vertices=self.vertices[old],
                triangles=new[tris],
                normals=normals,
                tri_uvs=tri_uvs,
                uvs=self.uvs if tri_uvs is not None else None,
                tri_material=self.tri_material[keep],
                tri_polygon=self.tri_polygon[keep],
                materials=list(self.materials),
            ),
            old,
        )

    def with_vertices(self, vertices: np.ndarray) -> Mesh:
        """A copy with new positions (same topology); file normals are dropped."""
        return replace(self, vertices=np.asarray(vertices, dtype=np.float64), normals=None)


class NormalCalculator:
    """Area-weighted vertex normals of a fixed topology, fast enough to run every frame.

    The vertex-from-corner sum is a precomputed sparse matrix, so one call is a cross product
    per triangle and one sparse product, with no per-call index bookkeeping.

    Parameters
    ----------
    triangles : ndarray, shape (n_triangles, 3)
    n_vertices : int
    """

    def __init__(self, triangles: np.ndarray, n_vertices: int):
        import scipy.sparse as sp

        self.triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        m = len(self.triangles)
        rows = self.triangles.T.ravel()
        cols = np.tile(np.arange(m), 3)
        self._gather = sp.csr_matrix((np.ones(3 * m, dtype=np.float32), (rows, cols)), shape=(n_vertices, m))
        self._t0, self._t1, self._t2 = (np.ascontiguousarray(self.triangles[:, k]) for k in range(3))

    def __call__(self, vertices: np.ndarray) -> np.ndarray:
        """Unit normals, shape (n_vertices, 3), float32 (zero for unused vertices).

        Parameters
        ----------
        vertices : ndarray, shape (n_vertices, 3)
        """
        v = np.asarray(vertices, dtype=np.float32)
        a = v[self._t0]
        e1 = v[self._t1] - a
        e2 = v[self._t2] - a
        # the cross product written out: np.cross makes several temporaries per call
        face = np.empty_like(e1)
        face[:, 0] = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
        face[:, 1] = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
        face[:, 2] = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]  # length = twice the area: the weighting
        n = self._gather @ face
        length = np.sqrt(np.einsum("ij,ij->i", n, n))
        length[length == 0] = 1.0
        n /= length[:, None]
        return n


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals, shape (n_vertices, 3), float32."""
    return NormalCalculator(triangles, len(vertices))(vertices)


def read_obj(path: str | os.PathLike) -> Mesh:
    """Read a Wavefront OBJ file (``v``, ``vt``, ``vn``, ``f``, ``usemtl``; polygons fanned).

    Raises
    ------
    InputError
        When the file cannot be read, holds no faces, or a face names a missing vertex.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise InputError(path, f"cannot read OBJ: {exc}") from None
    verts: list[str] = []
    uvs: list[str] = []
    norms: list[str] = []
    faces: list[list[str]] = []
    face_mtl: list[int] = []
    materials: list[str] = []
    current = 0
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line or line[0] == "#":
            continue
        tag, _, rest = line.partition(" ")
        if tag == "v":
            verts.append(rest)
        elif tag == "vt":
            uvs.append(rest)
        elif tag == "vn":
            norms.append(rest)
        elif tag == "f":
            corners = rest.split()
            if len(corners) < 3:
                raise InputError(path, f"line {lineno}: face with {len(corners)} corners")
            faces.append(corners)
            face_mtl.append(current)
        elif tag == "usemtl":
            name = rest.strip()
            if name not in materials:
                materials.append(name)
            current = materials.index(name)
    if not verts or not faces:
        raise InputError(path, f"no {'vertices' if not verts else 'faces'} in OBJ file")
    try:
        v = np.array([r.split()[:3] for r in verts], dtype=np.float64)
        vt = np.array([r.split()[:2] for r in uvs], dtype=np.float64) if uvs else None
        vn = np.array([r.split()[:3] for r in norms], dtype=np.float64) if norms else None
    except ValueError as exc:
        raise InputError(path, f"bad number in OBJ file: {exc}") from None
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(path, "every vertex needs x y z")

    tri_v: list[tuple[int, int, int]] = []
    tri_t: list[tuple[int, int, int]] = []
    tri_n: list[tuple[int, int, int]] = []
    tri_m: list[int] = []
    tri_p: list[int] = []
    counts = (len(v), len(uvs), len(norms))

    def index(tok: str, k: int) -> int:
        if not tok:
            return -1
        i = int(tok)
        return i - 1 if i > 0 else counts[k] + i  # OBJ is 1-based; negative is relative

    try:
        for p, corners in enumerate(faces):
            ids = []
            for c in corners:
                parts = c.split("/")
                ids.append(tuple(index(parts[k], k) if k < len(parts) else -1 for k in range(3)))
            for j in range(1, len(ids) - 1):  # fan: fine for the convex quads of face meshes
                a, b, c = ids[0], ids[j], ids[j + 1]
                tri_v.append((a[0], b[0], c[0]))
                tri_t.append((a[1], b[1], c[1]))
                tri_n.append((a[2], b[2], c[2]))
                tri_m.append(face_mtl[p])
                tri_p.append(p)
    except ValueError as exc:
        raise InputError(path, f"bad face index: {exc}") from None
    tv = np.array(tri_v, dtype=np.int64)
    if tv.min() < 0 or tv.max() >= len(v):
        raise InputError(path, "a face names a vertex that does not exist")
    tt = np.array(tri_t, dtype=np.int64)
    tri_uvs = None
    if vt is not None and (tt >= 0).any():
        if tt.max() >= len(vt):
            raise InputError(path, "a face names a texture coordinate that does not exist")
        tri_uvs = tt
    normals = None
    tn = np.array(tri_n, dtype=np.int64)
    if vn is not None and (tn >= 0).all() and tn.max() < len(vn):
        normals = np.zeros_like(v)
        normals[tv.ravel()] = vn[tn.ravel()]
    return Mesh(
        vertices=v,
        triangles=tv,
        uvs=vt if tri_uvs is not None else None,
        tri_uvs=tri_uvs,
        normals=normals,
        materials=materials or [""],
        tri_material=np.array(tri_m, dtype=np.int64),
        tri_polygon=np.array(tri_p, dtype=np.int64),
    )


def write_obj(
    path: str | os.PathLike, mesh: Mesh, *, normals: bool = True, comment: str | None = None
) -> None:
    """Write a mesh as OBJ atomically: ``v``, ``vt`` (when present), ``vn`` (recomputed), ``f``.

    Triangles are written as they are (quads read earlier stay fanned); materials are kept
    as ``usemtl`` lines, without a material library.
    """
    lines = [f"# {line}" for line in (comment or "written by animepipe").splitlines()]
    lines += [f"v {x:.6g} {y:.6g} {z:.6g}" for x, y, z in mesh.vertices]
    has_t = mesh.tri_uvs is not None
    if has_t:
        lines += [f"vt {u:.6g} {w:.6g}" for u, w in mesh.uvs]
    if normals:
        lines += [f"vn {x:.5f} {y:.5f} {z:.5f}" for x, y, z in vertex_normals(mesh.vertices, mesh.triangles)]
    current = None
    for i, tri in enumerate(mesh.triangles + 1):
        mat = mesh.materials[mesh.tri_material[i]]
        if mat and mat != current:
            lines.append(f"usemtl {mat}")
            current = mat
        if has_t and (mesh.tri_uvs[i] >= 0).all():
            t = mesh.tri_uvs[i] + 1
            corners = [f"{a}/{b}/{a}" if normals else f"{a}/{b}" for a, b in zip(tri, t)]
        else:
            corners = [f"{a}//{a}" if normals else f"{a}" for a in tri]
        lines.append("f " + " ".join(corners))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
