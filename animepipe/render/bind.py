"""Binding markers to a face mesh at the rest frame, and per-vertex region weights.

Paper section 7: each marker is associated with a location on the mesh in the rest frame
(the neutral pose the mesh was modelled in); the face is segmented into regions with
independent controls (lower jaw, upper jaw, left and right eyelid, upper face), each driven
only by its own markers, and the regions are blended smoothly at their borders.

Binding file (JSON)::

    {"units": "mm",                               # the mesh's length unit
     "markers": {"LIP_U": 1234, ...},             # label -> vertex index, or
                                                  # label -> {"vertices": [i, j, k], "weights": [a, b, c]}
     "vertex_regions": {"lower_jaw": [...], ...}, # region -> vertex indices (optional)
     "marker_regions": {"lower_jaw": ["LIP_L", ...], ...}}   # optional override

A marker the file does not place (or every marker, when ``markers`` is absent) is bound to
the nearest surface point of its rest position. Without ``marker_regions`` each marker
drives the regions its bound vertices belong to. Without ``vertex_regions`` (and no separate
region file) each vertex takes the region of the nearest marker that drives a region.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from animepipe.errors import InputError
from animepipe.render.mesh import Mesh

log = logging.getLogger(__name__)

#: The paper's regions (section 7), in a fixed order.
REGIONS = ("lower_jaw", "upper_jaw", "left_eyelid", "right_eyelid", "upper_face")

#: Length units a binding may name, in millimetres.
UNITS_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}


@dataclass
class Binding:
    """Markers placed on a mesh, the regions they drive, and the vertices' region weights.

    Parameters
    ----------
    names : list of str, length n_markers
        Marker labels.
    vertex_ids : ndarray, shape (n_markers, 3)
        Mesh vertices spanning each marker's surface point.
    bary : ndarray, shape (n_markers, 3)
        Barycentric weights of those vertices (rows sum to 1).
    drives : ndarray of bool, shape (n_markers, n_regions)
        ``drives[k, r]``: marker k drives region r.
    weights : ndarray, shape (n_vertices, n_regions + 1)
        Region weights of each vertex (rows sum to 1); the last column is the static part
        (vertices outside every region only follow the rigid head motion).
    regions : tuple of str
        Region names, the columns of ``drives`` and ``weights`` (without the static one).
    units : str
        Length unit of the mesh (a key of :data:`UNITS_MM`).
    """

    names: list[str]
    vertex_ids: np.ndarray
    bary: np.ndarray
    drives: np.ndarray
    weights: np.ndarray
    regions: tuple[str, ...] = REGIONS
    units: str = "mm"

    @property
    def n_markers(self) -> int:
        return len(self.names)

    @property
    def mm_per_unit(self) -> float:
        return UNITS_MM[self.units]

    def points(self, vertices: np.ndarray) -> np.ndarray:
        """The markers' surface points on a mesh with these vertices, shape (n_markers, 3)."""
        return np.einsum("kj,kjd->kd", self.bary, np.asarray(vertices)[self.vertex_ids])

    def region_markers(self, region: str) -> list[str]:
        """Labels of the markers driving one region."""
        r = self.regions.index(region)
        return [n for n, d in zip(self.names, self.drives[:, r]) if d]


# ----------------------------------------------------------------------------- geometry
def closest_points_on_mesh(
    points: np.ndarray, mesh: Mesh, *, candidates: int = 24
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest surface point of each query point.

    Parameters
    ----------
    points : ndarray, shape (k, 3)
        Query points, mesh units.
    mesh : Mesh
    candidates : int
        Triangles examined per point (those with the nearest centroids, a KD-tree query); the
        exact point-triangle distance decides among them.

    Returns
    -------
    triangle : ndarray, shape (k,)
    bary : ndarray, shape (k, 3)
        Barycentric coordinates of the nearest point in that triangle.
    distance : ndarray, shape (k,)
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tri = mesh.vertices[mesh.triangles]  # (m, 3, 3)
    tree = cKDTree(tri.mean(axis=1))
    n_cand = min(candidates, mesh.n_triangles)
    _, cand = tree.query(points, k=n_cand)
    cand = np.asarray(cand).reshape(len(points), n_cand)
    best_t = np.empty(len(points), dtype=np.int64)
    best_b = np.empty((len(points), 3))
    best_d = np.empty(len(points))
    for i, p in enumerate(points):
        t = tri[cand[i]]
        q, b = _closest_on_triangles(p, t[:, 0], t[:, 1], t[:, 2])
        d = np.linalg.norm(q - p, axis=1)
        j = int(np.argmin(d))
        best_t[i], best_b[i], best_d[i] = cand[i, j], b[j], d[j]
    return best_t, best_b, best_d


def _closest_on_triangles(
    p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closest point to p on each triangle (a, b, c), vectorised (Ericson, Real-Time Collision
    Detection, 5.1.5). Returns points (n, 3) and barycentric coordinates (n, 3)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    n = len(a)
    bary = np.zeros((n, 3))
    done = np.zeros(n, dtype=bool)

    def take(mask: np.ndarray, w: np.ndarray) -> None:
        m = mask & ~done
        bary[m] = w[m]
        done[m] = True

    one = np.ones(n)
    zero = np.zeros(n)
    with np.errstate(divide="ignore", invalid="ignore"):
        take((d1 <= 0) & (d2 <= 0), np.stack([one, zero, zero], 1))
        take((d3 >= 0) & (d4 <= d3), np.stack([zero, one, zero], 1))
        v = d1 / (d1 - d3)
        take((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.stack([1 - v, v, zero], 1))
        take((d6 >= 0) & (d5 <= d6), np.stack([zero, zero, one], 1))
        w = d2 / (d2 - d6)
        take((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.stack([1 - w, zero, w], 1))
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        take((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), np.stack([zero, 1 - w, w], 1))
        denom = va + vb + vc
        v, w = vb / denom, vc / denom
        take(np.ones(n, dtype=bool), np.stack([1 - v - w, v, w], 1))
    bary = np.nan_to_num(bary, nan=1.0 / 3.0)  # degenerate triangles: use the centroid
    q = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    return q, bary


def edge_graph(mesh: Mesh):
    """Mesh edges weighted by their length (scipy CSR, n_vertices x n_vertices, symmetric)."""
    import scipy.sparse as sp

    t = mesh.triangles
    i = np.concatenate([t[:, 0], t[:, 1], t[:, 2]])
    j = np.concatenate([t[:, 1], t[:, 2], t[:, 0]])
    i, j = np.minimum(i, j), np.maximum(i, j)
    key = np.unique(i * mesh.n_vertices + j)
    i, j = key // mesh.n_vertices, key % mesh.n_vertices
    length = np.linalg.norm(mesh.vertices[i] - mesh.vertices[j], axis=1)
    length = np.maximum(length, 1e-12)  # a zero-length edge would vanish from the sparse graph
    n = mesh.n_vertices
    return sp.csr_matrix(
        (np.concatenate([length, length]), (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(n, n)
    )


def region_weights(mesh: Mesh, labels: np.ndarray, *, band: float) -> np.ndarray:
    """Smooth per-vertex region weights from hard region memberships.

    Each region's weight falls from 1 at its border to 0 at distance ``band`` outside it,
    with the distance measured along mesh edges (Dijkstra), then the weights are normalised.
    So two regions share a vertex half and half on their border and blend over a band
    ``2 * band`` wide. Measuring over the surface, not through space, is what keeps the upper
    and lower lips (and the two eyelids) apart: they touch only at the mouth and eye corners.

    Parameters
    ----------
    mesh : Mesh
    labels : ndarray, shape (n_vertices, n_regions + 1)
        Membership (0 or 1) of each vertex in each region, last column the static part.
        A vertex in several regions is split evenly; a vertex in none is static.
    band : float
        Half-width of the blend band, mesh units (0: hard borders).

    Returns
    -------
    ndarray, shape (n_vertices, n_regions + 1), rows summing to 1.
    """
    from scipy.sparse.csgraph import dijkstra

    w = np.asarray(labels, dtype=np.float64).copy()
    s = w.sum(axis=1)
    w[s == 0, -1] = 1.0
    if band > 0:
        graph = edge_graph(mesh)
        used = np.zeros(mesh.n_vertices, dtype=bool)
        used[mesh.triangles.ravel()] = True
        hard = w > 0
        for r in range(w.shape[1]):
            src = np.where(hard[:, r] & used)[0]
            if not len(src) or hard[:, r][used].all():
                continue
            d = dijkstra(graph, directed=False, indices=src, min_only=True, limit=band * 1.0001)
            x = np.clip(d / band, 0.0, 1.0)
            ramp = 1.0 - x * x * (3.0 - 2.0 * x)  # 1 - smoothstep: 1 on the region, 0 at `band`
            w[:, r] = np.where(hard[:, r], w[:, r], np.where(np.isfinite(d), ramp, 0.0))
    w /= w.sum(axis=1, keepdims=True)
    return w


# -------------------------------------------------------------------------- building
def make_binding(
    *,
    mesh: Mesh,
    names: list[str],
    rest: np.ndarray | None = None,
    vertex_markers: dict | None = None,
    vertex_regions: dict | None = None,
    marker_regions: dict | None = None,
    units: str = "mm",
    blend_mm: float = 10.0,
    source: str | os.PathLike | None = None,
) -> Binding:
    """Bind markers to a mesh and compute region weights.

    Parameters
    ----------
    mesh : Mesh
        The face at rest (the neutral pose), in ``units``.
    names : list of str
        Labels of the markers to bind (those of the motion).
    rest : ndarray, shape (n_markers, 3), optional
        Rest positions of the markers, mm, in the mesh's frame; needed for every marker that
        ``vertex_markers`` does not place (nearest surface point).
    vertex_markers : dict, optional
        Label -> vertex index, or label -> ``{"vertices": [...], "weights": [...]}``.
    vertex_regions : dict, optional
        Region -> vertex indices. Regions not in :data:`REGIONS` are rejected.
    marker_regions : dict, optional
        Region -> marker labels; overrides the regions derived from the bound vertices.
    units : str
        Mesh length unit.
    blend_mm : float
        Half-width of the region blend band, mm along the surface.
    source : path, optional
        File named in errors.
    """
    if units not in UNITS_MM:
        raise InputError(source, f"unknown units {units!r}; use one of {sorted(UNITS_MM)}")
    vertex_markers = vertex_markers or {}
    n = mesh.n_vertices
    k = len(names)
    vids = np.zeros((k, 3), dtype=np.int64)
    bary = np.zeros((k, 3))
    bary[:, 0] = 1.0
    unplaced = []
    for i, name in enumerate(names):
        spec = vertex_markers.get(name)
        if spec is None:
            unplaced.append(i)
            continue
        if isinstance(spec, dict):
            vv = [int(x) for x in spec.get("vertices", [])]
            ww = [float(x) for x in spec.get("weights", [1.0] * len(vv))]
            if not 1 <= len(vv) <= 3 or len(ww) != len(vv) or sum(ww) <= 0:
                raise InputError(source, f"marker {name!r}: need 1-3 vertices with matching weights")
            vv += [vv[0]] * (3 - len(vv))
            ww += [0.0] * (3 - len(ww))
            vids[i], bary[i] = vv, np.array(ww) / sum(ww)
        else:
            try:
                vids[i] = int(spec)
            except (TypeError, ValueError):
                raise InputError(
                    source, f"marker {name!r}: vertex index must be an integer, got {spec!r}"
                ) from None
    if (vids < 0).any() or (vids >= n).any():
        bad = names[int(np.where(((vids < 0) | (vids >= n)).any(axis=1))[0][0])]
        raise InputError(source, f"marker {bad!r} names a vertex outside the mesh ({n} vertices)")
    if unplaced:
        if rest is None:
            raise InputError(
                source,
                f"markers {[names[i] for i in unplaced][:5]} have no vertex in the binding "
                "and no rest positions were given to find the nearest surface point",
            )
        pts = np.asarray(rest, dtype=np.float64)[unplaced] / UNITS_MM[units]
        if not np.isfinite(pts).all():
            bad = [names[unplaced[j]] for j in np.where(~np.isfinite(pts).all(axis=1))[0]]
            raise InputError(source, f"rest positions missing (NaN) for markers {bad[:5]}")
        t, b, d = closest_points_on_mesh(pts, mesh)
        vids[unplaced] = mesh.triangles[t]
        bary[unplaced] = b
        log.info(
            "bound %d markers to their nearest surface points (median distance %.3g %s, max %.3g)",
            len(unplaced),
            float(np.median(d)),
            units,
            float(d.max()),
        )

    regions = REGIONS
    labels = np.zeros((n, len(regions) + 1))
    if vertex_regions:
        unknown = sorted(set(vertex_regions) - set(regions))
        if unknown:
            raise InputError(source, f"unknown regions {unknown}; the regions are {list(regions)}")
        for r, region in enumerate(regions):
            idx = np.asarray(vertex_regions.get(region, []), dtype=np.int64)
            if idx.size and (idx.min() < 0 or idx.max() >= n):
                raise InputError(source, f"region {region!r} names a vertex outside the mesh ({n} vertices)")
            labels[idx, r] = 1.0

    drives = np.zeros((k, len(regions)), dtype=bool)
    if marker_regions:
        unknown = sorted(set(marker_regions) - set(regions))
        if unknown:
            raise InputError(source, f"unknown regions {unknown} in marker_regions")
        pos = {nm: i for i, nm in enumerate(names)}
        for r, region in enumerate(regions):
            for label in marker_regions.get(region, []):
                if label in pos:
                    drives[pos[label], r] = True
    elif vertex_regions:
        # A marker drives the regions of the vertex carrying most of its weight.
        main = vids[np.arange(k), np.argmax(bary, axis=1)]
        drives = labels[main, :-1] > 0
    else:
        raise InputError(
            source,
            "the binding names neither vertex_regions nor marker_regions: "
            "cannot tell which markers drive which region",
        )

    if not vertex_regions:
        labels = _regions_from_markers(mesh, Binding(names, vids, bary, drives, labels), units=units)
    weights = region_weights(mesh, labels, band=blend_mm / UNITS_MM[units])
    for r, region in enumerate(regions):
        if labels[:, r].any() and not drives[:, r].any():
            log.warning("region %s has vertices but no marker drives it: it stays at rest", region)
    return Binding(
        names=list(names),
        vertex_ids=vids,
        bary=bary,
        drives=drives,
        weights=weights,
        regions=regions,
        units=units,
    )


def _regions_from_markers(mesh: Mesh, binding: Binding, *, units: str) -> np.ndarray:
    """Hard regions when no region file exists: each vertex joins the region of the nearest
    region-driving marker along the surface (so a lip's vertices pick the lip's markers, not
    the other lip's), within twice the largest marker spacing; farther vertices, and parts of
    the mesh no marker sits on, are static."""
    from scipy.sparse.csgraph import dijkstra
    from scipy.spatial import cKDTree

    driving = np.where(binding.drives.any(axis=1))[0]
    labels = np.zeros((mesh.n_vertices, len(binding.regions) + 1))
    if not len(driving):
        labels[:, -1] = 1.0
        return labels
    p = binding.points(mesh.vertices)[driving]
    spacing = cKDTree(p).query(p, k=2)[0][:, 1].max() if len(p) > 1 else np.ptp(mesh.vertices, axis=0).max()
    seed = binding.vertex_ids[driving, np.argmax(binding.bary[driving], axis=1)]
    d, _, src = dijkstra(edge_graph(mesh), directed=False, indices=seed, min_only=True,
                         return_predecessors=True, limit=2.0 * spacing)
    near = np.isfinite(d) & (src >= 0)
    owner = {int(v): k for k, v in zip(driving, seed)}  # a vertex seeding two markers: the last
    marker = np.array([owner.get(int(v), -1) for v in src[near]])
    labels[np.where(near)[0], :-1] = binding.drives[marker]
    labels[~near, -1] = 1.0
    log.info("no vertex regions given: assigned %d of %d vertices to regions by their nearest marker",
             int(near.sum()), mesh.n_vertices)
    return labels


def read_binding(
    path: str | os.PathLike,
    *,
    mesh: Mesh,
    names: list[str],
    rest: np.ndarray | None = None,
    regions_path: str | os.PathLike | None = None,
    blend_mm: float = 10.0,
    units: str | None = None,
) -> Binding:
    """Read a binding JSON (format in the module docstring) and bind ``names`` to ``mesh``.

    Parameters
    ----------
    path : path-like
        The binding file.
    mesh : Mesh
    names : list of str
        Labels of the motion's markers; those the file leaves out are bound to the nearest
        surface point of ``rest``, or dropped when ``rest`` is None (with a log line).
    rest : ndarray, shape (n_markers, 3), optional
        Marker rest positions, mm, mesh frame.
    regions_path : path-like, optional
        A separate region file ``{"vertex_regions": {...}}`` or ``{region: [...]}``; it
        replaces the binding's own ``vertex_regions``.
    blend_mm : float
        Half-width of the region blend band, mm.
    units : str, optional
        Overrides the file's ``units``.
    """
    data = _read_json(path)
    if not isinstance(data, dict):
        raise InputError(path, "binding must be a JSON object")
    markers = data.get("markers") or {}
    vregions = data.get("vertex_regions")
    if regions_path is not None:
        r = _read_json(regions_path)
        vregions = r.get("vertex_regions", r) if isinstance(r, dict) else None
        if not isinstance(vregions, dict):
            raise InputError(regions_path, "region file must map region names to vertex lists")
    names = list(names)
    if rest is None and markers:
        dropped = [n for n in names if n not in markers]
        if dropped:
            log.info("markers without a vertex in %s are not used: %s", path, dropped)
        keep = [n for n in names if n in markers]
        names = keep
    if not names:
        raise InputError(path, "no marker of the motion is named in the binding")
    return make_binding(
        mesh=mesh,
        names=names,
        rest=rest,
        vertex_markers=markers,
        vertex_regions=vregions,
        marker_regions=data.get("marker_regions"),
        units=units or data.get("units", "mm"),
        blend_mm=blend_mm,
        source=path,
    )


def _read_json(path: str | os.PathLike):
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:  # JSONDecodeError, UnicodeDecodeError
        raise InputError(path, f"cannot read JSON: {exc}") from None
