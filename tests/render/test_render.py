"""Rendering (paper section 7): OBJ meshes, marker binding, region-wise RBF mapping, headless
OpenGL frames, PNG/EXR/MP4 outputs and the ``animepipe render`` command."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, SHARED

from animepipe.config import load_config
from animepipe.errors import InputError
from animepipe.render import Face, load_face, make_rbf, make_renderer, prepare_motion, render_clip
from animepipe.render.bind import closest_points_on_mesh, make_binding, read_binding, region_weights
from animepipe.render.deform import RegionRBF, resample
from animepipe.render.frames import frame_name, read_image, write_exr, write_png
from animepipe.render.gl import GLUnavailable, create_context, srgb_to_linear
from animepipe.render.mesh import Mesh, NormalCalculator, read_obj, write_obj
from animepipe.render.video import probe_video
from animepipe.track import Track, interp_gaps

ICT = SHARED / "meshes" / "ict_facekit"
MEDIAPIPE = SHARED / "meshes" / "mediapipe" / "canonical_face_model.obj"


@pytest.fixture(scope="session")
def cfg() -> dict:
    c = load_config(ROOT / "config" / "config.yaml")["render"]
    c = json.loads(json.dumps(c))
    c.update(width=320, height=240, threads=2)
    c["contact"].update(columns=3, rows=2, width=96)
    return c


@pytest.fixture(scope="session")
def corpus(simulated_session) -> Path:
    """One simulated utterance: the demo face files, a real (truth) motion and its audio."""
    return simulated_session(seed=1, limit=1)


@pytest.fixture(scope="session")
def demo(corpus, cfg):
    motion = Track.load(next((corpus / "truth").glob("*.head.h5")))
    face = load_face(
        mesh_path=corpus / "face" / "face.obj",
        binding_path=corpus / "face" / "face_markers.json",
        rest_path=corpus / "face" / "rest.h5",
        names=motion.names,
        cfg=cfg,
    )
    return face, motion


def _sphere(n_lat=24, n_lon=48, r=50.0) -> Mesh:
    th = np.linspace(0, np.pi, n_lat)
    ph = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    t, p = np.meshgrid(th, ph, indexing="ij")
    v = r * np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], -1).reshape(-1, 3)
    idx = np.arange(n_lat * n_lon).reshape(n_lat, n_lon)
    tris = []
    for i in range(n_lat - 1):
        for j in range(n_lon):
            a, b, c, d = idx[i, j], idx[i, (j + 1) % n_lon], idx[i + 1, (j + 1) % n_lon], idx[i + 1, j]
            tris += [(a, b, c), (a, c, d)]
    return Mesh(vertices=v, triangles=np.array(tris))


# ------------------------------------------------------------------------------ mesh
def test_obj_quads_materials_uvs_and_roundtrip(tmp_path):
    if not ICT.is_dir():
        pytest.skip(f"ICT-FaceKit mesh not found at {ICT}")
    m = read_obj(ICT / "generic_neutral_mesh.obj")
    assert m.n_vertices == 26719
    # 26,384 polygons, almost all quads, fanned into triangles
    assert m.tri_polygon.max() == 26383 and 2 * 26384 - 1000 < m.n_triangles <= 2 * 26384
    assert m.has_uvs and "M_Teeth" in m.materials
    sub, old = m.submesh(m.tri_polygon < 9230)  # the README's face area
    assert sub.n_vertices == 9409 and old.max() == 9408
    write_obj(tmp_path / "face.obj", sub)
    back = read_obj(tmp_path / "face.obj")
    np.testing.assert_allclose(back.vertices, sub.vertices, atol=1e-4)
    np.testing.assert_array_equal(back.triangles, sub.triangles)
    np.testing.assert_allclose(back.uvs[back.tri_uvs], sub.uvs[sub.tri_uvs], atol=1e-5)
    assert back.normals is not None


def test_obj_errors(tmp_path):
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nf 1 2 3\n")
    with pytest.raises(InputError, match="does not exist"):
        read_obj(bad)
    bad.write_text("v 0 0 0\n")
    with pytest.raises(InputError, match="no faces"):
        read_obj(bad)
    with pytest.raises(InputError):
        read_obj(tmp_path / "missing.obj")


def test_normals_point_out_of_a_sphere():
    m = _sphere()
    n = NormalCalculator(m.triangles, m.n_vertices)(m.vertices)
    radial = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", n, radial)
    assert np.median(cos) > 0.999 and cos.min() > 0.9


def test_closest_points_on_mesh_matches_brute_force():
    m = _sphere()
    rng = np.random.default_rng(0)
    t = rng.integers(0, m.n_triangles, 20)
    b = rng.dirichlet(np.ones(3), 20)
    surf = np.einsum("kj,kjd->kd", b, m.vertices[m.triangles[t]])
    q = surf * 1.02  # a little outside
    tri, bary, dist = closest_points_on_mesh(q, m)
    found = np.einsum("kj,kjd->kd", bary, m.vertices[m.triangles[tri]])
    assert np.allclose(bary.sum(1), 1) and (bary >= -1e-9).all()
    np.testing.assert_allclose(np.linalg.norm(found - q, axis=1), dist, atol=1e-9)
    # no vertex of the mesh is nearer than the point found
    assert (dist <= np.linalg.norm(m.vertices[None] - q[:, None], axis=2).min(1) + 1e-9).all()
    assert dist.max() < 0.03 * 50 + 0.5


# ------------------------------------------------------------------------------ binding
def test_demo_binding_regions_follow_the_vertex_regions(demo, corpus):
    face, _ = demo
    b = face.binding
    data = json.loads((corpus / "face" / "face_markers.json").read_text())
    assert b.n_markers == len(data["markers"])
    assert b.region_markers("left_eyelid") and all(
        n.startswith("LID_") for n in b.region_markers("left_eyelid")
    )
    assert "LIP_L0" in b.region_markers("lower_jaw") and "LIP_U0" in b.region_markers("upper_jaw")
    assert "LIP_L0" not in b.region_markers("upper_jaw")
    np.testing.assert_allclose(b.weights.sum(1), 1.0)
    # rest positions from rest.h5 coincide with the bound vertices of the demo face
    np.testing.assert_allclose(b.points(face.mesh.vertices), face.rest, atol=1e-3)
    # the lips' doubled vertices: same place, opposite regions, no blending across the slit
    lower = np.array(data["vertex_regions"]["lower_jaw"])
    upper = np.array(data["vertex_regions"]["upper_jaw"])
    v = face.mesh.vertices
    d = np.linalg.norm(v[lower][:, None] - v[upper][None], axis=2)
    li, ui = np.nonzero(d < 1e-6)
    assert len(li) > 5
    lj, uj = b.regions.index("lower_jaw"), b.regions.index("upper_jaw")
    inner = np.abs(v[lower[li], 0]) < 12  # away from the mouth corners
    assert (b.weights[lower[li[inner]], lj] > 0.95).all()
    assert (b.weights[upper[ui[inner]], uj] > 0.95).all()


def test_binding_errors_and_nearest_point_binding(tmp_path):
    m = _sphere()
    with pytest.raises(InputError, match="outside the mesh"):
        make_binding(mesh=m, names=["A"], vertex_markers={"A": 10**6}, marker_regions={"upper_face": ["A"]})
    with pytest.raises(InputError, match="no rest positions"):
        make_binding(mesh=m, names=["A"], marker_regions={"upper_face": ["A"]})
    with pytest.raises(InputError, match="unknown regions"):
        make_binding(mesh=m, names=["A"], vertex_markers={"A": 1}, vertex_regions={"nose": [1]})
    # markers without vertices are bound to the nearest surface point of their rest position
    rest = m.vertices[[100, 400]] * 1.01
    b = make_binding(mesh=m, names=["A", "B"], rest=rest, marker_regions={"upper_face": ["A", "B"]})
    np.testing.assert_allclose(b.points(m.vertices), m.vertices[[100, 400]], atol=0.6)
    p = tmp_path / "b.json"
    p.write_text("{not json")
    with pytest.raises(InputError, match="cannot read JSON"):
        read_binding(p, mesh=m, names=["A"])


def test_region_weights_blend_over_the_band():
    m = _sphere()
    labels = np.zeros((m.n_vertices, 6))
    top = m.vertices[:, 1] > 0
    labels[top, 4] = 1
    labels[~top, 0] = 1
    w = region_weights(m, labels, band=10.0)
    np.testing.assert_allclose(w.sum(1), 1)
    y = m.vertices[:, 1]
    assert (w[y > 15, 4] == 1).all() and (w[y < -15, 0] == 1).all()  # beyond the band: hard
    mid = np.abs(y) < 3
    assert (w[mid, 4] > 0.2).all() and (w[mid, 4] < 0.8).all()  # at the border: shared
    hard = region_weights(m, labels, band=0.0)
    assert set(np.unique(hard)) <= {0.0, 1.0}


# ------------------------------------------------------------------------------ mapping
def test_rbf_reproduces_marker_motion_and_parts_the_lips(demo, corpus, cfg):
    """The simulator's own deformation is the truth: the region RBF from the markers alone
    must rebuild it closely, the lips must part, and one global RBF does worse at the lips."""
    from animepipe.capture.simulate.face import build_face

    face, _ = demo
    model = build_face()
    ctrl = {"jaw": np.array([0.0, 12.0, 0.0]), "blink": np.array([0.0, 0.0, 1.0])}
    every = np.arange(model.vertices.shape[0])
    truth = model.deform(ctrl, vertices=every)
    markers = model.deform(ctrl)
    pos = {n: i for i, n in enumerate(model.marker_names)}
    disp = markers[:, [pos[n] for n in face.binding.names]] - face.rest
    rbf = make_rbf(face, cfg)
    est = rbf.transform(disp)
    err = np.linalg.norm(est - truth, axis=2)
    assert err[0].max() < 1e-4  # rest frame: rest mesh
    front = model.vertices[:, 2] > 40
    assert err[1][front].mean() < 1.0 and err[2][front].mean() < 0.5
    # the markers themselves are interpolated (exactly where one region owns the vertex)
    own = face.binding.weights[face.binding.vertex_ids[:, 0], :-1].max(1) > 0.999
    np.testing.assert_allclose(
        rbf.transform(disp[1])[face.binding.vertex_ids[own, 0]], markers[1][own], atol=0.05
    )
    # lips part: the two copies of the mouth-line vertices separate as the jaw opens
    data = json.loads((corpus / "face" / "face_markers.json").read_text())
    lo, up = np.array(data["vertex_regions"]["lower_jaw"]), np.array(data["vertex_regions"]["upper_jaw"])
    d = np.linalg.norm(model.vertices[lo][:, None] - model.vertices[up][None], axis=2)
    li, ui = np.nonzero(d < 1e-6)
    gap = np.linalg.norm(est[1][lo[li]] - est[1][up[ui]], axis=1)
    true_gap = np.linalg.norm(truth[1][lo[li]] - truth[1][up[ui]], axis=1)
    centre = np.abs(model.vertices[lo[li], 0]) < 10
    assert gap[centre].min() > 0.8 * true_gap[centre].min() > 5.0
    # the eyelid closes: the upper lid marker's vertex comes down with the blink
    lid = face.binding.vertex_ids[face.binding.names.index("LID_UP_L"), 0]
    assert est[2][lid, 1] - model.vertices[lid, 1] < -4.0
    # one RBF over the whole face blurs the lips together
    glob = make_binding(
        mesh=face.mesh,
        names=face.binding.names,
        vertex_markers=data["markers"],
        vertex_regions={"upper_face": list(range(face.mesh.n_vertices))},
        marker_regions={"upper_face": face.binding.names},
        blend_mm=0,
    )
    g_est = RegionRBF(falloff=(30.0, 80.0)).fit(face.mesh.vertices, glob).transform(disp[1])
    g_gap = np.linalg.norm(g_est[lo[li]] - g_est[up[ui]], axis=1)
    assert g_gap[centre].max() < 1e-6 < gap[centre].min()


def test_rbf_on_the_ict_rig_rebuilds_jaw_open_from_68_landmarks(cfg):
    """A real rig as ground truth: the ICT-FaceKit jawOpen shape sampled at its 68 landmarks."""
    if not ICT.is_dir():
        pytest.skip(f"ICT-FaceKit mesh not found at {ICT}")
    m = read_obj(ICT / "generic_neutral_mesh.obj")
    face, old = m.submesh(m.tri_polygon < 9230)
    readme = (ICT / "README.md").read_text()
    block = readme.split("Multi-PIE 68 point facial landmarks indices:")[1].split("!")[0]
    lm = np.array([int(x) for x in block.replace(",", " ").split()])
    assert len(lm) == 68
    new = np.full(m.n_vertices, -1)
    new[old] = np.arange(len(old))
    names = [f"L{i:02d}" for i in range(68)]
    groups = {
        "lower_jaw": list(range(3, 14)) + list(range(55, 60)) + list(range(65, 68)) + [48, 54],
        "upper_jaw": list(range(27, 36)) + list(range(48, 55)) + list(range(60, 65)),
        "right_eyelid": list(range(36, 42)),
        "left_eyelid": list(range(42, 48)),
        "upper_face": list(range(17, 27)) + [0, 1, 2, 14, 15, 16],
    }
    b = make_binding(
        mesh=face,
        names=names,
        vertex_markers={n: int(new[lm[i]]) for i, n in enumerate(names)},
        marker_regions={r: [names[i] for i in ids] for r, ids in groups.items()},
        units="cm",
        blend_mm=10.0,
    )
    assert b.mm_per_unit == 10.0
    delta = np.load(ICT / "expression_deltas.npz")["jawOpen"][old].astype(np.float64)  # cm
    disp_mm = 10.0 * delta[new[lm]][None]
    rbf = RegionRBF(falloff=(3.0, 8.0)).fit(face.vertices, b)
    est = rbf.displacements(disp_mm)[0]
    moving = np.linalg.norm(delta, axis=1) > 0.2  # vertices that move over 2 mm
    err = np.linalg.norm(est - delta, axis=1)[moving]
    still = np.linalg.norm(rbf.displacements(np.zeros_like(disp_mm))[0], axis=1)
    assert still.max() == 0
    # the jaw opens by up to 3.5 cm; from 68 points (regions found along the surface, no region
    # file) the reconstruction errs by about a third of the motion (measured: 0.33)
    mag = np.linalg.norm(delta, axis=1)[moving]
    assert mag.max() > 3.0
    assert np.median(err) < 0.4 and err.mean() < 0.4 * mag.mean()


def test_mediapipe_mesh_in_cm_scales_displacements(cfg):
    if not MEDIAPIPE.is_file():
        pytest.skip(f"MediaPipe mesh not found at {MEDIAPIPE}")
    m = read_obj(MEDIAPIPE)
    assert (m.n_vertices, m.n_triangles) == (468, 898)
    ids = [1, 13, 14, 33, 61, 152, 159, 263, 291, 386, 10, 105, 334]
    names = [f"M{i}" for i in ids]
    b = make_binding(
        mesh=m,
        names=names,
        vertex_markers={n: i for n, i in zip(names, ids)},
        marker_regions={"upper_face": names},
        units="cm",
        blend_mm=0,
    )
    rbf = RegionRBF().fit(m.vertices, b)
    d = np.zeros((len(ids), 3))
    d[:, 0] = 10.0  # every marker 10 mm to the right: the mesh moves 1 cm (polynomial part)
    out = rbf.transform(d)
    np.testing.assert_allclose(out - m.vertices, np.tile([1.0, 0, 0], (468, 1)), atol=1e-6)


def test_resample_and_gaps():
    t = np.arange(241) / 120.0
    m = np.stack([t, 2 * t, np.sin(t)], -1)[:, None, :].repeat(2, 1)
    m[10:20, 1] = np.nan
    filled = interp_gaps(m)
    assert np.isfinite(filled).all()
    np.testing.assert_allclose(filled[15, 1, :2], [15 / 120, 30 / 120])
    from scipy.spatial.transform import Rotation

    head = np.tile(np.eye(4), (241, 1, 1))
    head[:, :3, :3] = Rotation.from_euler("y", np.linspace(0, 40, 241)[:, None], degrees=True).as_matrix()
    head[:, :3, 3] = t[:, None] * [100, 0, 0]
    out, h, times = resample(filled, head, rate=120.0, fps=30.0)
    assert len(out) == 61 and times[-1] == pytest.approx(2.0)
    np.testing.assert_allclose(out[::1, 0], filled[::4, 0])
    ang = Rotation.from_matrix(h[:, :3, :3]).magnitude()
    np.testing.assert_allclose(np.degrees(ang), np.linspace(0, 40, 61), atol=1e-6)
    np.testing.assert_allclose(h[:, 0, 3], times * 100)
    # the one preparation of render and export: bound markers, gaps filled, minus rest, resampled
    from animepipe.render.deform import rest_displacements

    track = Track(m, 120.0, ["A", "B"], {"lips": ["A", "B"]}, head=head)
    rest = np.array([[1.0, 2.0, 3.0]])
    d, h2, _ = rest_displacements(track, ["B"], rest, fps=30.0)
    np.testing.assert_array_equal(d, out[:, 1:] - rest[None])
    np.testing.assert_array_equal(h2, h)
    with pytest.raises(InputError, match="a take lacks bound markers"):
        rest_displacements(track, ["C"], rest, fps=30.0, what="a take")


# ------------------------------------------------------------------------------ drawing
def test_gl_frame_is_a_lit_face_and_exr_matches_png(demo, cfg, tmp_path):
    face, motion = demo
    disp, model, _ = prepare_motion(motion, face, fps=30.0)
    h, w = cfg["height"], cfg["width"]
    srgb = np.empty((h, w, 3), np.uint8)
    lin = np.empty((h, w, 3), np.float16)
    verts = make_rbf(face, cfg).transform(disp[5])
    images = {}
    for shading in ("gouraud", "phong"):
        r = make_renderer(face, model, dict(cfg, shading=shading), linear=True)
        try:
            assert "llvmpipe" in r.gl_renderer() or r.gl_renderer()
            r.draw(verts, model[5])
            images[shading] = r.read_srgb(srgb).copy()
            r.read_linear(lin)
        finally:
            r.release()
    img = images["gouraud"]
    bg = np.round(255 * np.asarray(cfg["background"])).astype(int)
    face_px = np.abs(img.astype(int) - bg).sum(2) > 12
    assert 0.08 < face_px.mean() < 0.8  # the face fills a good part of the frame
    ys, xs = np.nonzero(face_px)
    assert abs(xs.mean() - w / 2) < w * 0.15 and abs(ys.mean() - h / 2) < h * 0.2  # centred
    lum = img[face_px].mean(1)
    assert lum.std() > 12 and lum.max() > 150  # shaded, with light and shadow
    assert img[face_px][:, 0].mean() > img[face_px][:, 2].mean() + 20  # skin: red over blue
    # both shading modes draw the same face
    assert np.abs(images["phong"].astype(int) - img).mean() < 8
    # the EXR holds the same picture in linear light
    write_png(tmp_path / "f.png", images["phong"])
    write_exr(tmp_path / "f.exr", lin)
    p, e = read_image(tmp_path / "f.png"), read_image(tmp_path / "f.exr")
    assert p.shape == e.shape == (h, w, 3)
    np.testing.assert_allclose(
        srgb_to_linear(p)[face_px], np.minimum(e, 1.0)[face_px], atol=0.02
    )  # PNG clips


def test_gl_unavailable_says_what_to_install(monkeypatch):
    import moderngl

    def boom(**kw):
        raise Exception("libEGL.so: cannot open shared object file")

    monkeypatch.setattr(moderngl, "create_standalone_context", boom)
    with pytest.raises(GLUnavailable, match="libegl1 libegl-mesa0 libgl1-mesa-dri"):
        create_context()


def test_render_clip_writes_frames_video_and_contact(demo, corpus, cfg, tmp_path):
    from animepipe.audio import read_audio

    face, motion = demo
    audio = read_audio(next(corpus.glob("*.wav")))
    stats = render_clip(
        motion=motion,
        face=face,
        cfg=cfg,
        audio=audio,
        frames_dir=tmp_path / "frames",
        video=tmp_path / "clip.mp4",
        contact=tmp_path / "contact.png",
    )
    n = int(np.floor((motion.n_frames - 1) / motion.rate * 30 + 1e-9)) + 1
    assert stats["frames"] == n
    files = sorted(p.name for p in (tmp_path / "frames").iterdir())
    assert files == sorted([frame_name(i, e) for i in range(n) for e in ("png", "exr")])
    info = probe_video(tmp_path / "clip.mp4")
    assert info["codec"] == "h264" and (info["width"], info["height"]) == (cfg["width"], cfg["height"])
    assert info["frames"] == n and info["fps"] == pytest.approx(30.0)
    assert info["audio_codec"] == "aac" and info["audio_rate"] == audio.rate
    sheet = read_image(tmp_path / "contact.png")
    assert sheet.shape[1] > 3 * 96 and sheet.shape[0] > 2 * 70
    # the mouth moves during speech: frames differ, and the same input gives the same frame bytes
    a = read_image(tmp_path / "frames" / frame_name(0, "png"))
    mid = read_image(tmp_path / "frames" / frame_name(n // 2, "png"))
    assert np.abs(a - mid).max() > 0.1
    stats2 = render_clip(
        motion=motion, face=face, cfg=dict(cfg, formats=["png"]), frames_dir=tmp_path / "again"
    )
    assert stats2["frames"] == n
    assert (tmp_path / "again" / frame_name(3, "png")).read_bytes() == (
        tmp_path / "frames" / frame_name(3, "png")
    ).read_bytes()
    assert not list((tmp_path / "again").glob("*.exr"))


def test_failed_render_leaves_no_partial_output(demo, cfg, tmp_path, monkeypatch):
    import animepipe.render.frames as frames

    face, motion = demo

    def fail(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(frames, "write_exr", fail)
    with pytest.raises(OSError, match="disk full"):
        render_clip(
            motion=motion, face=face, cfg=cfg, frames_dir=tmp_path / "frames", video=tmp_path / "c.mp4"
        )
    assert not (tmp_path / "frames").exists() and not (tmp_path / "c.mp4").exists()
    assert not list(tmp_path.iterdir())


def test_cli_render_and_bad_input(corpus, tmp_path):
    motion = next((corpus / "truth").glob("*.head.h5"))
    wav = next(corpus.glob("*.wav"))
    cfg_path = tmp_path / "cfg.yaml"
    text = (ROOT / "config" / "config.yaml").read_text()
    cfg_path.write_text(text.replace("  width: 640\n  height: 480\n", "  width: 160\n  height: 120\n"))
    face = corpus / "face"
    cmd = [
        sys.executable,
        "-m",
        "animepipe",
        "render",
        "--config",
        str(cfg_path),
        str(motion),
        "--audio",
        str(wav),
        "--mesh",
        str(face / "face.obj"),
        "--binding",
        str(face / "face_markers.json"),
        "--rest",
        str(face / "rest.h5"),
    ]
    r = subprocess.run(
        cmd + ["--video", str(tmp_path / "c.mp4"), "--contact", str(tmp_path / "s.png")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    stats = json.loads(r.stdout.strip().splitlines()[-1])
    assert stats["frames"] > 10 and (tmp_path / "c.mp4").is_file() and (tmp_path / "s.png").is_file()
    assert probe_video(tmp_path / "c.mp4")["width"] == 160
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\n")
    cmd[cmd.index(str(face / "face.obj"))] = str(bad)
    r = subprocess.run(
        cmd + ["--video", str(tmp_path / "d.mp4")], capture_output=True, text=True, cwd=ROOT, timeout=60
    )
    assert r.returncode == 2 and "bad.obj" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "d.mp4").exists()


def test_face_without_rest_uses_the_mesh(corpus, cfg):
    motion = Track.load(next((corpus / "truth").glob("*.head.h5")))
    f = load_face(
        mesh_path=corpus / "face" / "face.obj",
        binding_path=corpus / "face" / "face_markers.json",
        names=motion.names,
        cfg=cfg,
    )
    assert isinstance(f, Face)
    np.testing.assert_allclose(f.rest, f.binding.points(f.mesh.vertices))


def test_textured_mesh_with_uv_seams(cfg, tmp_path):
    """The MediaPipe face (cm, UVs): a checker texture shows on the drawn surface."""
    if not MEDIAPIPE.is_file():
        pytest.skip(f"MediaPipe mesh not found at {MEDIAPIPE}")
    from animepipe.render.bind import make_binding

    m = read_obj(MEDIAPIPE)
    ids = [1, 13, 14, 33, 61, 152, 159, 263, 291, 386]
    names = [f"M{i}" for i in ids]
    b = make_binding(
        mesh=m,
        names=names,
        vertex_markers=dict(zip(names, ids)),
        marker_regions={"upper_face": names},
        units="cm",
        blend_mm=0,
    )
    face = Face(mesh=m, binding=b, rest=b.points(m.vertices) * 10.0)
    yy, xx = np.mgrid[0:256, 0:256]
    checker = np.where(((yy // 16) + (xx // 16)) % 2 == 0, 230, 40).astype(np.uint8)
    tex = np.repeat(checker[..., None], 3, axis=2)
    write_png(tmp_path / "tex.png", tex)
    model = np.eye(4)[None]
    h, w = cfg["height"], cfg["width"]
    out = {}
    for t in (None, str(tmp_path / "tex.png")):
        r = make_renderer(face, model, dict(cfg, texture=t, cull=False), linear=False)
        try:
            r.draw(m.vertices.astype(np.float32), model[0])
            out[t is None] = r.read_srgb(np.empty((h, w, 3), np.uint8)).astype(float)
        finally:
            r.release()
    plain, textured = out[True], out[False]
    bg = np.round(255 * np.asarray(cfg["background"]))
    mask = np.abs(plain - bg).sum(2) > 12
    assert mask.mean() > 0.05
    # neighbouring pixels differ far more on the checkered face than on the plain one
    grad = lambda img: np.abs(np.diff(img.mean(2), axis=1))[mask[:, 1:] & mask[:, :-1]].mean()  # noqa: E731
    assert grad(textured) > 3 * grad(plain)
    assert textured[mask].mean(1).std() > 2 * plain[mask].mean(1).std()
