"""The procedural face: a triangle mesh in head coordinates, its markers, and its controls.

Head coordinates (mm): origin at the centre of the head, x towards the subject's left, y up,
z forward (out of the face). The face is an ellipsoidal shell with nose, brow ridge, eye
sockets, cheeks, lips and chin added as smooth bumps along the normal. The mouth is a slit:
the vertices on the mouth line are doubled inside the mouth span (upper and lower lip copies,
at the same rest position), so the lips part when the jaw opens. A dark mouth-cavity patch
sits behind the lips.

Motion comes from a small set of controls (jaw rotation about the temporomandibular axis,
lip closure, rounding, spreading, pressing, smile, brow raise/lower, blink, ...), each a
displacement field over the vertices. Markers are mesh vertices, so the same controls move
markers and mesh alike, and the marker rest pose is the neutral face.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

# geometry constants (mm)
A, B, C = 78.0, 110.0, 95.0        # ellipsoid semi-axes x, y, z
Y_MOUTH = -42.0                    # mouth line
MOUTH_HW = 24.0                    # half-width of the slit (corners at +-MOUTH_HW)
Y_EYE = 24.0                       # eye centre height
X_EYE = 32.0                       # eye centre |x|
PIVOT = np.array([0.0, -8.0, 5.0])  # jaw rotation axis (parallel to x) passes here
N_COLS, N_ROWS_LO, N_ROWS_HI = 105, 26, 60

#: Controls the articulation model drives; each is a displacement field (mm per unit), except
#: ``jaw`` (rotation in degrees) and ``closure`` (0..1: how far the lower lip stops
#: following the jaw, 1 = lips sealed).
CONTROLS = ("jaw", "closure", "round", "spread", "press", "labiodental", "upper_lip_raise", "smile",
            "corner_down", "brow_raise", "brow_lower", "brow_inner_up", "blink")

REGIONS = ("lower_jaw", "upper_jaw", "left_eyelid", "right_eyelid", "upper_face")


@dataclass
class FaceModel:
    """Mesh, markers and deformation fields of the procedural face.

    Attributes
    ----------
    vertices : ndarray, shape (n_vertices, 3)
        Neutral positions, mm, head coordinates.
    faces : ndarray, shape (n_faces, 3)
        Triangles (counter-clockwise seen from outside), 0-based vertex indices.
    regions : dict of str to ndarray of int
        The paper's five regions (lower_jaw, upper_jaw, left/right_eyelid, upper_face); every
        vertex in exactly one.
    marker_names : list of str
    marker_vertex : ndarray of int, shape (n_markers,)
        The vertex each marker sits on.
    groups : dict of str to list of str
        head / upper / lips marker labels.
    jaw_weight : ndarray, shape (n_vertices,)
        How much each vertex follows the jaw rotation.
    lip_seal : ndarray, shape (n_vertices,)
        How much ``closure`` cancels the jaw for each vertex (1 on the lower lip's edge).
    fields : dict of str to ndarray, shape (n_vertices, 3)
        Displacement per unit of each linear control.
    """

    vertices: np.ndarray
    faces: np.ndarray
    regions: dict[str, np.ndarray]
    marker_names: list[str]
    marker_vertex: np.ndarray
    groups: dict[str, list[str]]
    jaw_weight: np.ndarray
    lip_seal: np.ndarray
    fields: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def marker_rest(self) -> np.ndarray:
        """Marker rest positions, shape (n_markers, 3), mm."""
        return self.vertices[self.marker_vertex]

    def deform(self, controls: dict[str, np.ndarray], *, vertices: np.ndarray | None = None) -> np.ndarray:
        """Positions of the given vertices under per-frame control values.

        Parameters
        ----------
        controls : dict of str to ndarray, shape (n_frames,)
            Values of any of :data:`CONTROLS` (missing ones are 0); ``jaw`` in degrees.
        vertices : ndarray of int, optional
            Which vertices (default: the markers).

        Returns
        -------
        ndarray, shape (n_frames, n_selected, 3)
            Positions in head coordinates, mm.
        """
        idx = self.marker_vertex if vertices is None else np.asarray(vertices)
        n = len(next(iter(controls.values()))) if controls else 1
        rest = self.vertices[idx]
        out = np.broadcast_to(rest, (n,) + rest.shape).copy()
        for name, values in controls.items():
            if name in self.fields:
                out += np.asarray(values, float)[:, None, None] * self.fields[name][idx][None]
        jaw = np.radians(np.asarray(controls.get("jaw", np.zeros(n)), float))
        closure = np.asarray(controls.get("closure", np.zeros(n)), float)
        rel = rest - PIVOT
        cos, sin = np.cos(jaw)[:, None], np.sin(jaw)[:, None]
        # rotation about the x axis, opening the jaw for positive angles (chin down and back)
        dy = rel[None, :, 1] * cos - rel[None, :, 2] * sin - rel[None, :, 1]
        dz = rel[None, :, 1] * sin + rel[None, :, 2] * cos - rel[None, :, 2]
        w = self.jaw_weight[idx][None, :] * (1.0 - closure[:, None] * self.lip_seal[idx][None, :])
        out[:, :, 1] += w * dy
        out[:, :, 2] += w * dz
        return out


def _smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _g(x: np.ndarray, y: np.ndarray, cx: float, cy: float, sx: float, sy: float) -> np.ndarray:
    return np.exp(-(((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))


def _relief(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Height of the facial features above the ellipsoid (mm), on frontal coordinates."""
    ax = np.abs(x)
    h = np.zeros_like(x)
    # nose: a ridge from the bridge to the tip, widening downwards, plus tip and alae
    t = np.clip((22.0 - y) / 40.0, 0.0, 1.0)
    ridge = (3.0 + 15.0 * t) * np.exp(-(x / (5.0 + 6.0 * t)) ** 2)
    h += ridge * _smoothstep(-26.0, -16.0, y) * (1 - _smoothstep(24.0, 34.0, y))
    h += 5.0 * _g(x, y, 0.0, -14.0, 8.0, 6.0)
    h += 4.0 * _g(ax, y, 12.0, -19.0, 5.0, 4.5)
    # eye sockets with the eyeball bulge, brow ridge, cheeks
    h += -12.0 * _g(ax, y, X_EYE, Y_EYE, 16.0, 11.0) + 8.0 * _g(ax, y, X_EYE, Y_EYE, 10.0, 6.0)
    h += -1.5 * _g(ax, y, X_EYE, Y_EYE + 7.5, 11.0, 1.5)  # upper-lid crease
    h += 4.5 * _g(ax, y, 28.0, 40.0, 22.0, 5.0)
    h += 5.0 * _g(ax, y, 40.0, -6.0, 16.0, 16.0)
    # muzzle, lips (a groove at the slit), chin
    h += 7.0 * _g(x, y, 0.0, Y_MOUTH, 30.0, 22.0)
    h += 5.0 * _g(x, y, 0.0, Y_MOUTH + 4.5, 20.0, 3.5) + 5.5 * _g(x, y, 0.0, Y_MOUTH - 5.5, 19.0, 4.0)
    h += -1.5 * np.exp(-((y - Y_MOUTH) / 1.2) ** 2) * np.exp(-(x / MOUTH_HW) ** 4)
    h += 6.0 * _g(x, y, 0.0, -84.0, 18.0, 10.0)
    return h


def _marker_targets() -> list[tuple[str, float, float]]:
    """(label, x, y) frontal targets; L = subject's left = +x."""
    ym = Y_MOUTH
    out: list[tuple[str, float, float]] = [
        ("HEAD_FORE_C", 0, 86), ("HEAD_FORE_L", 30, 83), ("HEAD_FORE_R", -30, 83),
        ("HEAD_TEMPLE_L", 68, 40), ("HEAD_TEMPLE_R", -68, 40), ("HEAD_NOSE", 0, 31),
        ("BROW_C", 0, 41), ("FORE_C", 0, 62),
        ("NOSE_TIP", 0, -13), ("NOSE_MID", 0, 6), ("NOSE_BASE", 0, -23),
        ("LIP_U0", 0, ym + 4.5), ("LIP_L0", 0, ym - 5.5),
        ("LIP_UI_0", 0, ym + 2.0), ("LIP_LI_0", 0, ym - 2.0),
        ("MOUTH_U_C", 0, ym + 12), ("MOUTH_D_C", 0, ym - 13),
        ("CHIN_C", 0, -82), ("CHIN_LOW", 0, -96),
    ]
    sided = [
        ("BROW_{}1", 10, 43), ("BROW_{}2", 22, 46), ("BROW_{}3", 34, 46), ("BROW_{}4", 46, 42),
        ("FORE_{}1", 14, 60), ("FORE_{}2", 36, 58), ("FORE_{}3", 52, 52),
        ("LID_UP_{}", X_EYE, Y_EYE + 5), ("LID_LO_{}", X_EYE, Y_EYE - 6),
        ("CHEEK_{}1", 27, 8), ("CHEEK_{}2", 45, 6), ("CHEEK_{}3", 56, -14), ("CHEEK_{}4", 40, -18),
        ("CHEEK_{}5", 24, -14), ("CHEEK_{}6", 50, -36), ("CHEEK_{}7", 36, -30),
        ("NOSE_AL_{}", 13, -20), ("NOSE_SIDE_{}", 9, 8),
        ("LIP_U1_{}", 6, ym + 4.5), ("LIP_U2_{}", 12, ym + 4.0), ("LIP_U3_{}", 18, ym + 3.0),
        ("LIP_L1_{}", 6, ym - 5.5), ("LIP_L2_{}", 12, ym - 5.0), ("LIP_L3_{}", 18, ym - 3.5),
        ("LIP_CORNER_{}", MOUTH_HW + 2.5, ym), ("LIP_UI_{}", 10, ym + 2.0), ("LIP_LI_{}", 10, ym - 2.0),
        ("MOUTH_U_{}1", 10, ym + 11), ("MOUTH_U_{}2", 22, ym + 9), ("MOUTH_D_{}1", 10, ym - 13),
        ("MOUTH_D_{}2", 22, ym - 11), ("MOUTH_NL_{}", 32, ym + 12), ("MOUTH_SIDE_{}", 36, ym - 2),
        ("JAW_{}1", 40, ym - 26), ("JAW_{}2", 52, ym - 12), ("JAW_{}3", 60, ym + 6),
        ("JAW_{}4", 28, ym - 38), ("JAW_{}5", 64, ym + 22),
        ("CHIN_{}", 14, -78),
    ]
    for name, x, y in sided:
        out.append((name.format("L"), x, y))
        out.append((name.format("R"), -x, y))
    return out


def _group_of(label: str) -> str:
    if label.startswith("HEAD_"):
        return "head"
    if label.startswith(("BROW_", "FORE_", "LID_", "CHEEK_", "NOSE_")):
        return "upper"
    return "lips"


@functools.lru_cache(maxsize=1)
def build_face() -> FaceModel:
    """The procedural face (deterministic; cached per process)."""
    # rows: exact mouth line; columns: azimuth around the vertical axis
    ys = np.concatenate([np.linspace(-100.0, Y_MOUTH, N_ROWS_LO), np.linspace(Y_MOUTH, 96.0, N_ROWS_HI)[1:]])
    j_mouth = N_ROWS_LO - 1
    th = np.radians(np.linspace(-108.0, 108.0, N_COLS))
    yy, tt = np.meshgrid(ys, th, indexing="ij")  # (rows, cols)
    r = np.sqrt(np.clip(1.0 - (yy / B) ** 2, 0.0, None))
    base = np.stack([A * r * np.sin(tt), yy, C * r * np.cos(tt)], axis=-1)
    normal = base / np.array([A * A, B * B, C * C])
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    xb, yb = base[..., 0], base[..., 1]
    front = 1.0 - _smoothstep(np.radians(70), np.radians(95), np.abs(tt))
    verts = (base + (_relief(xb, yb) * front)[..., None] * normal).reshape(-1, 3)
    fx, fy = xb.reshape(-1), yb.reshape(-1)
    n_rows = len(ys)
    vid = np.arange(n_rows * N_COLS).reshape(n_rows, N_COLS)

    # the mouth slit: lower-lip copies of the mouth-line vertices inside the span
    slit_cols = np.nonzero(np.abs(xb[j_mouth]) < MOUTH_HW - 0.5)[0]
    n_grid = verts.shape[0]
    lower_copy = np.full(N_COLS, -1)
    lower_copy[slit_cols] = n_grid + np.arange(len(slit_cols))
    verts = np.vstack([verts, verts[vid[j_mouth, slit_cols]]])
    fx = np.concatenate([fx, fx[vid[j_mouth, slit_cols]]])
    fy = np.concatenate([fy, fy[vid[j_mouth, slit_cols]]])
    side = np.sign(fy - Y_MOUTH)  # +1 above the mouth line, -1 below, 0 on it
    side[vid[j_mouth]] = 1.0       # mouth-line originals belong to the upper lip...
    side = np.concatenate([side[:n_grid], -np.ones(len(slit_cols))])  # ...their copies to the lower
    corner_cols = np.setdiff1d(np.arange(N_COLS), slit_cols)
    side[vid[j_mouth, corner_cols]] = 0.0

    faces = []
    for j in range(n_rows - 1):
        for i in range(N_COLS - 1):
            a, b, c, d = vid[j, i], vid[j, i + 1], vid[j + 1, i + 1], vid[j + 1, i]
            if j + 1 == j_mouth:  # quad just below the slit: its top edge is the lower lip
                if lower_copy[i + 1] >= 0:
                    c = lower_copy[i + 1]
                if lower_copy[i] >= 0:
                    d = lower_copy[i]
            faces.append((a, b, c))
            faces.append((a, c, d))

    # mouth cavity: a dark curved patch behind the lips (rigid, upper jaw)
    z_lips = float(verts[vid[j_mouth, N_COLS // 2], 2])
    cx = np.linspace(-MOUTH_HW - 6, MOUTH_HW + 6, 18)
    cy = np.linspace(Y_MOUTH - 24, Y_MOUTH + 8, 12)
    gy, gx = np.meshgrid(cy, cx, indexing="ij")
    cav = np.stack([gx, gy, z_lips - 16.0 - 0.012 * gx ** 2 - 0.02 * (gy - Y_MOUTH + 6) ** 2],
                   axis=-1).reshape(-1, 3)
    c0 = verts.shape[0]
    cid = c0 + np.arange(cav.shape[0]).reshape(len(cy), len(cx))
    for j in range(len(cy) - 1):
        for i in range(len(cx) - 1):
            a, b, c, d = cid[j, i], cid[j, i + 1], cid[j + 1, i + 1], cid[j + 1, i]
            faces.append((a, b, c))
            faces.append((a, c, d))
    verts = np.vstack([verts, cav])
    n_cav = cav.shape[0]
    fx = np.concatenate([fx, cav[:, 0]])
    fy = np.concatenate([fy, cav[:, 1]])
    side = np.concatenate([side, np.ones(n_cav)])
    is_cav = np.zeros(verts.shape[0], bool)
    is_cav[c0:] = True
    faces = np.asarray(faces, dtype=np.int64)

    # ------------------------------------------------------------ markers
    targets = _marker_targets()
    lateral = np.abs(np.concatenate([tt.reshape(-1), np.zeros(len(slit_cols)), np.zeros(n_cav)]))
    eligible = ~is_cav & (verts[:, 2] > 0) & (lateral < np.radians(80))
    eligible[vid[j_mouth]] = False
    eligible[n_grid:c0] = False
    names, mv = [], []
    taken: set[int] = set()
    for label, x, y in targets:
        d = (fx - x) ** 2 + (fy - y) ** 2
        d[~eligible] = np.inf
        d[list(taken)] = np.inf
        k = int(np.argmin(d))
        taken.add(k)
        names.append(label)
        mv.append(k)
    rank = {"head": 0, "upper": 1, "lips": 2}
    order = sorted(range(len(names)), key=lambda i: (rank[_group_of(names[i])], i))
    names = [names[i] for i in order]
    mv = np.asarray([mv[i] for i in order], dtype=np.int64)
    groups = {g: [n for n in names if _group_of(n) == g] for g in ("head", "upper", "lips")}

    # ------------------------------------------------------------ weights and fields
    ax = np.abs(fx)
    sx = np.sign(fx)
    dm = fy - Y_MOUTH
    # jaw: boundary along the mouth line, rising towards the jaw joint in front of the ear
    yb_line = Y_MOUTH + 38.0 * _smoothstep(MOUTH_HW - 2.0, 72.0, ax)
    soft = 0.5 + 0.3 * np.clip(ax - MOUTH_HW + 2.0, 0.0, None)
    jaw_w = 1.0 / (1.0 + np.exp(-(yb_line - fy) / soft))
    jaw_w[n_grid:n_grid + len(slit_cols)] = 1.0      # lower-lip copies follow the jaw...
    jaw_w[vid[j_mouth, slit_cols]] = 0.0              # ...their upper-lip twins do not
    jaw_w *= _smoothstep(0.0, 30.0, verts[:, 2])     # nothing behind the jaw joint moves
    jaw_w *= 1.0 - _smoothstep(-12.0, 4.0, fy)         # nor above it
    jaw_w[is_cav] = 0.0
    mouth_x = 1.0 / (1.0 + np.exp((ax - MOUTH_HW - 1.0) / 2.5))
    below = (side < 0) | ((side == 0) & (dm < 0)) | (dm < -0.5)
    above = ~below
    wll = mouth_x * np.exp(-(np.clip(-dm, 0, None) / 9.0) ** 2) * below
    wul = mouth_x * np.exp(-(np.clip(dm, 0, None) / 8.0) ** 2) * above
    lip_seal = mouth_x * np.exp(-(np.clip(-dm, 0, None) / 14.0) ** 2) * below
    lip_seal *= 1.0 - 0.5 * _smoothstep(MOUTH_HW - 6, MOUTH_HW + 2, ax)
    wc = _g(ax, dm, MOUTH_HW, 0.0, 10.0, 9.0)
    band = np.exp(-(dm / 10.0) ** 2) * np.exp(-(fx / 34.0) ** 4)
    lipx = np.clip(fx / MOUTH_HW, -1.3, 1.3)
    wch = _g(ax, fy, 40.0, -8.0, 15.0, 15.0)
    wb = _g(ax, fy, 30.0, 43.0, 20.0, 8.0)
    wbi = _g(ax, fy, 13.0, 41.0, 9.0, 7.0)
    wf = np.exp(-((fy - 56.0) / 13.0) ** 2) * (1 - _smoothstep(66.0, 78.0, fy)) * np.exp(-(fx / 60.0) ** 4)
    wlu = _g(ax, fy, X_EYE, Y_EYE + 5.0, 12.0, 5.0)
    wld = _g(ax, fy, X_EYE, Y_EYE - 6.0, 12.0, 4.0)
    wchin = _g(fx, fy, 0.0, -80.0, 18.0, 12.0)

    def vec(dx=0.0, dy=0.0, dz=0.0):
        z = np.zeros(verts.shape[0])
        return np.stack([z + dx, z + dy, z + dz], axis=1)

    fields = {
        "round": vec(dx=-6.0 * lipx * band, dy=1.2 * wul - 1.2 * wll,
                     dz=5.0 * (wul + wll) * mouth_x + 1.5 * band),
        "spread": vec(dx=5.0 * lipx * band, dz=-1.5 * wc),
        "press": vec(dy=-1.2 * wul + 1.2 * wll, dz=-2.0 * (wul + wll)),
        "labiodental": vec(dy=3.0 * wll * np.exp(-(dm / 5.0) ** 2), dz=-4.0 * wll),
        "upper_lip_raise": vec(dy=2.5 * wul),
        "smile": vec(dx=4.0 * sx * wc, dy=4.0 * wc + 2.0 * wch + 1.5 * wld, dz=-2.0 * wc + 1.0 * wch),
        "corner_down": vec(dx=1.0 * sx * wc, dy=-3.5 * wc + 1.5 * wchin, dz=1.0 * wchin),
        "brow_raise": vec(dy=6.0 * wb + 4.0 * wf + 1.5 * wlu),
        "brow_lower": vec(dx=-3.0 * sx * wbi, dy=-4.0 * wbi - 2.0 * wb - 1.0 * wlu, dz=1.0 * wbi),
        "brow_inner_up": vec(dx=-1.0 * sx * wbi, dy=4.5 * wbi + 1.0 * wf),
        "blink": vec(dy=-7.0 * wlu + 1.0 * wld, dz=0.8 * wlu),
    }
    # rigid points stay rigid: the head markers' neighbourhoods do not deform
    rigid = np.ones(verts.shape[0])
    for label, k in zip(names, mv):
        if label.startswith("HEAD_"):
            rigid *= 1.0 - np.exp(-np.sum((verts - verts[k]) ** 2, axis=1) / 36.0)
    rigid[is_cav] = 0.0
    for k in fields:
        fields[k] *= rigid[:, None]
    jaw_w *= rigid

    # ------------------------------------------------------------ regions
    region = np.full(verts.shape[0], "upper_jaw", dtype=object)
    region[fy > 34.0] = "upper_face"
    eyelid = (((ax - X_EYE) / 15.0) ** 2 + ((fy - Y_EYE - 1.0) / 10.0) ** 2 < 1.0) & ~is_cav
    region[eyelid & (fx > 0)] = "left_eyelid"
    region[eyelid & (fx < 0)] = "right_eyelid"
    region[(jaw_w >= 0.5) & ~is_cav] = "lower_jaw"
    regions = {name: np.nonzero(region == name)[0] for name in REGIONS}
    return FaceModel(vertices=verts, faces=faces, regions=regions, marker_names=names, marker_vertex=mv,
                     groups=groups, jaw_weight=jaw_w, lip_seal=lip_seal, fields=fields)


def obj_text(face: FaceModel) -> str:
    """The mesh as Wavefront OBJ text (mm, head coordinates, 1-based faces)."""
    lines = ["# animepipe procedural face: mm, head coordinates (x left of subject, y up, z forward)",
             f"# {face.vertices.shape[0]} vertices, {face.faces.shape[0]} triangles"]
    lines += [f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in face.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in face.faces]
    return "\n".join(lines) + "\n"
