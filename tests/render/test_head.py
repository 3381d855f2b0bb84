"""The default head (issue 21): the ICT-FaceKit head shipped with the package, driven by solved
blendshape weights; its mouth (cavity, teeth, tongue), eyes and eyelids; the FXAA pass."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, SHARED

from animepipe.config import load_config
from animepipe.export import load_ict_rig
from animepipe.render import map_motion, render_clip
from animepipe.render.gl import GLUnavailable, create_context
from animepipe.render.head import load_rig_head
from animepipe.render.ict import VERTICES, asset_path, build_asset, load_asset
from animepipe.render.measure import eye_pixels, mouth_holes
from animepipe.track import Track

ICT = SHARED / "meshes" / "ict_facekit"


def _gl():
    try:
        create_context().release()
    except GLUnavailable as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def full() -> dict:
    c = json.loads(json.dumps(load_config(ROOT / "config" / "config.yaml")))
    c["render"].update(width=320, height=240, formats=["png"])
    return c


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The demo face at rest (face/rest.h5) and a motion of its own controls: the jaw opening to
    14 degrees over 1 s and back, one full blink at 0.5 s, a slight smile; no head motion."""
    from animepipe.capture.simulate.face import build_face
    from animepipe.capture.simulate.session import write_face
    from animepipe.layout import capture_layout

    where = tmp_path_factory.mktemp("demo_face")
    model = build_face()
    write_face(where, model)
    rate = 120.0
    t = np.arange(int(2.0 * rate)) / rate
    controls = {
        "jaw": 14.0 * np.sin(np.pi * np.clip(t - 0.5, 0, 1)) ** 2,
        "blink": np.exp(-(((t - 0.5) / 0.05) ** 2)),
        "smile": 0.3 * np.ones_like(t),
    }
    motion = Track(model.deform(controls), rate, model.marker_names, groups=model.groups)
    return capture_layout(where), motion, controls, t


@pytest.fixture(scope="module")
def head(demo, full):
    made, motion, _, _ = demo
    return load_rig_head(export_cfg=full["export"], rest_path=made.face("rest.h5"), names=motion.names)


def test_shipped_asset_is_compact_and_loads_without_shared():
    path = asset_path()
    assert path.is_file() and path.stat().st_size < 6_000_000
    assert (path.parent / "ICT-FaceKit-LICENSE").read_text().startswith("MIT License")
    mesh, names, deltas = load_asset()
    assert mesh.n_vertices == 26719 and deltas.dtype == np.float16 and deltas.shape == (57, 26719, 3)
    assert {"jawOpen", "eyeBlink_L", "eyeBlink_R", "mouthFunnel"} <= set(names)
    assert not any(n.startswith("identity") for n in names)
    for mat in ("M_MouthSocket", "M_PupilLeft", "M_EyeWhiteRight", "M_Teeth", "M_GumsTongue"):
        assert (mesh.tri_material == mesh.materials.index(mat)).any(), mat
    rig = load_ict_rig(None, hide=["*EyeLashes*"])
    assert rig.meta["source"].startswith("shipped") and len(rig.names) >= 51 and rig.units == "cm"
    # the jaw carries the lower teeth and the tongue: jawOpen moves them centimetres
    jaw = rig.deltas[rig.names.index("jawOpen")]
    full_mesh, _, _ = load_asset()
    lo, hi = VERTICES["teeth"]
    teeth = full_mesh.vertices[lo:hi]
    lower = np.arange(lo, hi)[teeth[:, 1] < np.median(teeth[:, 1])]
    raw = deltas[names.index("jawOpen")].astype(np.float32)
    assert np.abs(raw[lower, 1]).mean() > 1.0  # cm
    assert jaw.shape == (rig.mesh.n_vertices, 3)


@pytest.mark.skipif(not (ICT / "generic_neutral_mesh.obj").is_file(),
                    reason=f"ICT-FaceKit not found at {ICT}")
def test_shipped_asset_matches_the_ict_facekit_source(tmp_path):
    info = build_asset(ICT, tmp_path / "ict_head.npz")
    assert info["max_error_mm"] < 0.02 and (tmp_path / "ICT-FaceKit-LICENSE").is_file()
    with np.load(tmp_path / "ict_head.npz") as new, np.load(asset_path()) as shipped:
        assert sorted(new.files) == sorted(shipped.files)
        for k in new.files:
            assert np.array_equal(new[k], shipped[k]), f"{k}: the shipped asset is stale (ict-asset)"
    src = load_ict_rig(ICT)
    ship = load_ict_rig(None)
    assert src.names == ship.names and src.mesh.materials == ship.mesh.materials
    assert np.array_equal(src.mesh.triangles, ship.mesh.triangles)
    assert np.abs(src.mesh.vertices - ship.mesh.vertices).max() < 1e-5
    assert np.abs(src.deltas - ship.deltas).max() * 10 < 0.02  # mm


def test_an_open_mouth_shows_no_background(demo, head, full):
    _gl()
    _, motion, controls, t = demo
    cfg = full["render"]
    res = mouth_holes(motion=motion, face=head, cfg=cfg)
    assert abs(res["frame"] / cfg["fps"] - t[np.argmax(controls["jaw"])]) < 0.1  # the widest opening
    assert res["mouth_pixels"] > 300 and res["holes"] == 0
    # the measure sees holes where there are some: without the mouth cavity, teeth and tongue
    bare = json.loads(json.dumps(cfg))
    bare["material"]["hide"] = list(cfg["material"]["hide"]) + ["*MouthSocket*", "*Teeth*", "*Gums*"]
    assert mouth_holes(motion=motion, face=head, cfg=bare, frame=res["frame"])["holes"] > 50


def test_eyelids_close_on_a_blink(demo, head, full):
    _gl()
    _, motion, controls, t = demo
    closed = int(round(t[np.argmax(controls["blink"])] * full["render"]["fps"]))
    open_px, closed_px = eye_pixels(motion=motion, face=head, cfg=full["render"], frames=[4, closed])
    assert open_px > 100 and closed_px < 0.05 * open_px, (open_px, closed_px)
    # the solve alone leaves the lids part open (the markers' gap never reaches 0)
    cfg = dict(full["render"], lid_blinks=False)
    _, solved_px = eye_pixels(motion=motion, face=head, cfg=cfg, frames=[4, closed])
    assert solved_px > closed_px


def test_render_clip_on_the_default_head(demo, head, full, tmp_path):
    _gl()
    _, motion, _, _ = demo
    stats = render_clip(motion=motion, face=head, cfg=full["render"], frames_dir=tmp_path / "frames",
                        contact=tmp_path / "contact.png")
    assert stats["head"] == "rig" and stats["frames"] == 60 and stats["solve_residual_mm"] < 2.0
    from animepipe.render.frames import read_image

    a = read_image(tmp_path / "frames" / "frame_000000.png")[..., :3]
    b = read_image(tmp_path / "frames" / "frame_000030.png")[..., :3]
    assert (np.abs(a - b).max(axis=-1) > 0.2).sum() > 200  # the jaw wide open at 1 s, closed at 0
    bg = np.asarray(full["render"]["background"])
    face = np.abs(a - bg).sum(axis=-1) > 0.1
    assert 0.15 < face.mean() < 0.9


def test_cli_renders_the_shipped_head_by_default_without_shared(demo, tmp_path):
    _gl()
    made, motion, _, _ = demo
    motion.save(tmp_path / "m.h5")
    work = tmp_path / "work"  # no ../shared beside it; the package's default config
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "ANIMEPIPE_SHARED_DATA": str(tmp_path / "none")}
    r = subprocess.run(
        [sys.executable, "-m", "animepipe", "render", str(tmp_path / "m.h5"),
         "--rest", str(made.face("rest.h5")), "--contact", "c.png"],
        capture_output=True, text=True, cwd=work, timeout=300, env=env,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    stats = json.loads(r.stdout.strip().splitlines()[-1])
    assert stats["head"] == "rig" and stats["rig"] == "ICT-FaceKit"
    assert Path(work / "c.png").stat().st_size > 0
    r = subprocess.run(
        [sys.executable, "-m", "animepipe", "render", str(tmp_path / "m.h5"), "--contact", "d.png"],
        capture_output=True, text=True, cwd=work, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2 and "--rest" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (work / "d.png").exists()


def test_fxaa_softens_edges_and_keeps_png_and_exr_twins(demo, head, full):
    _gl()
    from animepipe.render import make_renderer
    from animepipe.render.gl import srgb_to_linear

    _, motion, _, _ = demo
    out = {}
    for fxaa in (False, True):
        cfg = dict(full["render"], fxaa=fxaa, shading="phong")  # per pixel: PNG and EXR from one value
        mapping = map_motion(motion, head, cfg)
        r = make_renderer(head, mapping.model, cfg, linear=True)
        verts = mapping.deform(0, np.empty((mapping.n_vertices, 3), np.float32))
        r.draw(verts, mapping.model[0])
        srgb = r.read_srgb(np.empty((cfg["height"], cfg["width"], 3), np.uint8))
        lin = r.read_linear(np.empty((cfg["height"], cfg["width"], 3), np.float16))
        r.release()
        out[fxaa] = srgb.astype(float)
        diff = np.abs(srgb_to_linear(srgb / 255.0) - np.minimum(lin.astype(float), 1.0)).max(axis=-1)
        # FXAA mixes both images alike, in linear light clipped to 1 as the PNG's
        assert diff.max() < 0.015
    a, b = out[False], out[True]
    changed = np.abs(a - b).max(axis=-1) > 2
    assert 0 < changed.mean() < 0.1  # only edge pixels move
    # along the edges the steps between neighbours are smaller
    step = lambda x: np.abs(np.diff(x, axis=1)).max(axis=-1)[changed[:, 1:]].mean()  # noqa: E731
    assert step(b) < step(a)


def test_teeth_tongue_and_cavity_follow_the_jaw(demo, head, full):
    _, motion, controls, t = demo
    mapping = map_motion(motion, head, full["render"])
    j = int(round(t[np.argmax(controls["jaw"])] * full["render"]["fps"]))
    rest = head.mesh.vertices
    moved = mapping.deform(j, np.empty((mapping.n_vertices, 3), np.float32)) - rest
    dy = {}
    for part in ("teeth", "gums_tongue", "mouth_socket"):
        lo, hi = VERTICES[part]
        idx = np.arange(lo, hi)
        low = idx[rest[idx, 1] < np.median(rest[idx, 1])]
        high = idx[rest[idx, 1] >= np.median(rest[idx, 1])]
        dy[part] = (10 * moved[low, 1].mean(), 10 * moved[high, 1].mean())  # mm
    # the lower half of each part drops with the jaw (14 degrees: ~2 cm at the chin), the upper stays
    for part, (low, high) in dy.items():
        assert low < -4.0 and abs(high) < 0.5 * abs(low), (part, dy)
    # and every vertex stays finite and near its place (no vertex flies off)
    assert np.isfinite(moved).all() and np.abs(moved).max() < 5.0  # cm
