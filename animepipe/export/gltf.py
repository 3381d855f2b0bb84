"""A rig and its weight animation as binary glTF 2.0 (``.glb``).

The mesh in metres, its morph targets as sparse accessors, one animation of the weights at the
export frame rate, plus the head's rotation. The file passes the Khronos glTF validator with no
errors and no warnings (``web/validate.mjs``; tests/preview checks it).
"""

from __future__ import annotations

import os

import numpy as np

from animepipe.atomic import atomic_path
from animepipe.errors import InputError
from animepipe.export.rig import METRES_PER_UNIT, Rig

#: The one material: a matte skin tone (glTF's default material is fully metallic, which
#: renders black without an environment map), double-sided so that the inside of an open
#: mouth or a cut-off neck is not see-through.
SKIN_RGBA = [0.80, 0.62, 0.55, 1.0]

#: Morph-target offsets below this (metres) are left out of the sparse accessors: 10 um, far
#: below what any renderer shows, and it halves the ICT head's file.
SPARSE_EPS_M = 1e-5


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
    (LINEAR, keys at ``k / fps``; ``animations[0].extras.fps`` gives the rate) and, with
    ``head``, its rotation relative to the clip's mean pose.

    Returns
    -------
    dict
        ``bytes``, ``targets``, ``frames``.
    """
    import pygltflib as g
    from scipy.spatial.transform import Rotation

    from animepipe.render.mesh import vertex_normals

    scale = METRES_PER_UNIT[rig.units]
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
            byteOffset=None,  # no bufferView: the validator rejects a byteOffset without one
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
    prim = g.Primitive(attributes=attrs, indices=idx, targets=targets, mode=g.TRIANGLES, material=0)
    skin = g.Material(
        name="skin",
        pbrMetallicRoughness=g.PbrMetallicRoughness(
            baseColorFactor=SKIN_RGBA, metallicFactor=0.0, roughnessFactor=0.6
        ),
        doubleSided=True,
    )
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
        materials=[skin],
        accessors=accessors,
        bufferViews=views,
        buffers=[g.Buffer(byteLength=len(blob))],
        animations=[
            g.Animation(name="speech", samplers=samplers, channels=channels, extras={"fps": float(fps)})
        ],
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
