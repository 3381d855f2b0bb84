"""Export: ARKit-52 blendshape solve on the ICT-FaceKit rig, Live Link Face CSV, glTF with morph
targets, PCA-mode shapes for the demo face, marker CSV and the ``animepipe export`` command."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, SHARED

from animepipe.config import load_config
from animepipe.errors import InputError
from animepipe.export import (
    ARKIT_52,
    LIVELINK_POSE,
    BlendshapeSolver,
    RigBinding,
    arkit_name,
    bind_to_rig,
    calibrate_binding,
    export_clip,
    group_residuals,
    in_rest_frame,
    load_ict_rig,
    load_rig,
    read_glb,
    read_livelink_csv,
    timecode,
    training_displacements,
    write_markers_csv,
)
from animepipe.track import Track

ICT = SHARED / "meshes" / "ict_facekit"


@pytest.fixture(scope="session")
def cfgs() -> tuple[dict, dict]:
    full = json.loads(json.dumps(load_config(ROOT / "config" / "config.yaml")))
    full["export"]["rig_dir"] = str(ICT)
    return full["export"], full["render"]


@pytest.fixture(scope="session")
def rig():
    if not (ICT / "expression_deltas.npz").is_file():
        pytest.skip(f"ICT-FaceKit rig not found at {ICT}")
    return load_ict_rig(ICT, hide=["*Lacrimal*", "*EyeBlend*", "*EyeOcclusion*", "*EyeLashes*"])


@pytest.fixture(scope="session")
def corpus(simulated_session) -> Path:
    return simulated_session(seed=3, limit=2)


@pytest.fixture(scope="session")
def motion(corpus) -> Track:
    return Track.load(next((corpus / "truth").glob("*neutral*.head.h5")))


def test_arkit_names_and_the_ict_rig(rig):
    assert len(ARKIT_52) == 52 == len(set(ARKIT_52))
    assert arkit_name("eyeBlink_L") == "eyeBlinkLeft" and arkit_name("jawOpen") == "jawOpen"
    # every ARKit shape but tongueOut exists on ICT; the split halves are joined
    assert set(rig.names) == set(ARKIT_52) - {"tongueOut"}
    z = np.load(ICT / "expression_deltas.npz")
    i = rig.names.index("browInnerUp")
    mesh_full_n = z["browInnerUp_L"].shape[0]
    assert rig.mesh.n_vertices < mesh_full_n  # the transparent overlays are left out
    assert rig.deltas.shape == (len(rig.names), rig.mesh.n_vertices, 3)
    assert np.abs(rig.deltas[i]).max() >= np.abs(z["browInnerUp_L"]).max() * 0.99
    assert rig.mm_per_unit == 10.0


def test_solver_recovers_known_weights_and_respects_bounds():
    rng = np.random.default_rng(0)
    basis = rng.normal(size=(40, 3, 12))
    t = np.linspace(0, 1, 80)
    w_true = np.clip(np.stack([0.5 + 0.5 * np.sin(2 * np.pi * (k + 1) * t / 3) for k in range(12)], 1), 0, 1)
    w_true[:, 3] = 0.0
    disp = np.einsum("mdk,tk->tmd", basis, w_true)
    solver = BlendshapeSolver(smoothness=0.0, ridge=0.0, max_iter=5000, tol=1e-9).fit(basis)
    w = solver.transform(disp)
    assert np.abs(w - w_true).max() < 1e-3 and solver.residual_mm_.max() < 1e-2
    # a target beyond full weight is clipped to 1, and nothing goes negative
    w2 = solver.transform(disp * 3)
    assert w2.max() <= 1.0 and w2.min() >= 0.0 and (w2 == 1.0).any()
    # smoothness calms frame-to-frame jitter of noisy markers
    noisy = disp + rng.normal(scale=0.5, size=disp.shape)
    rough = BlendshapeSolver(smoothness=0.0).fit(basis).transform(noisy)
    calm = BlendshapeSolver(smoothness=20.0).fit(basis).transform(noisy)
    assert np.abs(np.diff(calm, axis=0)).mean() < 0.9 * np.abs(np.diff(rough, axis=0)).mean()
    assert np.abs(calm - w_true).mean() < 0.9 * np.abs(rough - w_true).mean()  # and nearer the truth
    with pytest.raises(InputError, match="NaN"):
        solver.transform(np.full_like(disp, np.nan))


def test_ict_rig_solve_recovers_its_own_expressions(rig):
    """Markers on ICT vertices moved by known ARKit weights: the solve gives those weights back."""
    rng = np.random.default_rng(2)
    vid = rng.choice(np.nonzero(np.isin(rig.mesh.tri_material, [rig.mesh.materials.index("M_Face")]))[0], 80)
    verts = np.unique(rig.mesh.triangles[vid, 0])
    names = [f"V{v}" for v in verts]
    b = RigBinding(
        names=names, vertex_ids=np.repeat(verts[:, None], 3, 1), bary=np.tile([1.0, 0, 0], (len(verts), 1))
    )
    w_true = np.zeros((30, len(rig.names)))
    for k in ("jawOpen", "mouthSmileLeft", "eyeBlinkRight", "browDownLeft"):
        w_true[:, rig.names.index(k)] = 0.5 + 0.4 * np.sin(np.linspace(0, 3, 30) + len(k))
    basis = b.basis(rig)
    disp = np.einsum("mdk,tk->tmd", basis, w_true)
    solver = BlendshapeSolver(smoothness=0.1, ridge=1e-4).fit(basis)
    w = solver.transform(disp)
    assert solver.residual_mm_.mean() < 0.05
    for k in ("jawOpen", "mouthSmileLeft", "eyeBlinkRight", "browDownLeft"):
        j = rig.names.index(k)
        assert np.abs(w[:, j] - w_true[:, j]).mean() < 0.05, k


def test_demo_clip_on_the_ict_rig_csv_and_glb(rig, corpus, motion, cfgs, tmp_path):
    cfg, rcfg = cfgs
    r, b, rest = load_rig(
        dict(cfg, rig="ict"), rest_path=corpus / "face" / "rest.h5", names=motion.names, render_cfg=rcfg
    )
    assert len(b.names) == len(motion.names)
    assert 0.7 < b.scale < 1.4 and b.fit_error_mm < 20
    stats = export_clip(
        motion=motion,
        rig=r,
        binding=b,
        rest=rest,
        cfg=cfg,
        arkit_csv=tmp_path / "a.csv",
        glb=tmp_path / "c.glb",
        markers_csv=tmp_path / "m.csv",
    )
    n = int(np.floor((motion.n_frames - 1) / motion.rate * 60 + 1e-9)) + 1
    assert stats["frames"] == n
    # the goal is 1 mm (measured here: 0.70 mm on this neutral clip; a happy clip of the
    # same corpus gives 1.16 mm, its smile's jaw-side motion lies outside the rig's shapes)
    assert stats["solve_residual_mm"] < 1.0
    # Live Link Face layout
    header = (tmp_path / "a.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["Timecode", "BlendShapeCount"] and header[2] == "EyeBlinkLeft"
    assert header[2:54] == [a[0].upper() + a[1:] for a in ARKIT_52] and header[54:] == list(LIVELINK_POSE)
    tc, w = read_livelink_csv(tmp_path / "a.csv")
    assert len(tc) == n and all(re.fullmatch(r"\d\d:\d\d:\d\d:\d\d\.\d\d\d", t) for t in tc)
    assert tc[0] == "00:00:00:00.000" and tc[61] == "00:00:01:01.000"
    assert (
        w.shape == (n, 52)
        and w.min() >= 0
        and w.max() <= 1
        and (w[:, ARKIT_52.index("tongueOut")] == 0).all()
    )
    assert w[:, ARKIT_52.index("jawOpen")].max() > 0.05  # speech opens the jaw
    # glTF reads back with the same weights, names, frame times and morph targets
    g = read_glb(tmp_path / "c.glb")
    assert g["names"] == r.names and g["weights"].shape == (n, len(r.names))
    j = [ARKIT_52.index(x) for x in r.names]
    np.testing.assert_allclose(g["weights"], w[:, j], atol=1e-5)
    np.testing.assert_allclose(g["times"], np.arange(n) / 60.0, atol=1e-6)
    np.testing.assert_allclose(g["positions"], r.mesh.vertices * 0.01, atol=1e-6)
    k = r.names.index("jawOpen")
    np.testing.assert_allclose(g["targets"][k], r.deltas[k] * 0.01, atol=1.1e-5)
    assert len(g["triangles"]) == r.mesh.n_triangles
    # marker CSV: world coordinates, a row per frame
    lines = (tmp_path / "m.csv").read_text().splitlines()
    assert lines[0].split(",")[:5] == [
        "frame",
        "time_s",
        f"{motion.names[0]}_x",
        f"{motion.names[0]}_y",
        f"{motion.names[0]}_z",
    ]
    assert len(lines) == motion.n_frames + 1
    row = np.array([float(x) for x in lines[11].split(",")[2:5]])
    np.testing.assert_allclose(row, motion.world()[10, 0], atol=1e-3)


def _moved_head_frame(motion: Track) -> Track:
    """The motion in another head frame (as a synthesized clip is: the database's, not the face's)."""
    from dataclasses import replace

    from scipy.spatial.transform import Rotation

    rot = Rotation.from_euler("xyz", [12, -7, 4], degrees=True).as_matrix()
    trans = np.array([3.0, -120.0, 40.0])
    inv = np.eye(4)
    inv[:3, :3], inv[:3, 3] = rot.T, -rot.T @ trans
    return replace(motion, markers=motion.markers @ rot.T + trans, head=motion.head @ inv)


def test_motion_in_another_head_frame_is_carried_onto_the_rest_pose(rig, corpus, motion, cfgs):
    """The bench's 160 mm residual: synthesized clips were solved in the database's head frame."""
    cfg, rcfg = cfgs
    rest_path = corpus / "face" / "rest.h5"
    r, b, rest = load_rig(dict(cfg, rig="ict"), rest_path=rest_path, names=motion.names, render_cfg=rcfg)
    moved = _moved_head_frame(motion)
    same = export_clip(motion=motion, rig=r, binding=b, rest=rest, cfg=cfg)
    lost = export_clip(motion=moved, rig=r, binding=b, rest=rest, cfg=cfg)
    back = in_rest_frame(moved, rest_path)
    found = export_clip(motion=back, rig=r, binding=b, rest=rest, cfg=cfg)
    assert lost["solve_residual_mm"] > 20  # the frame offset, not expression
    assert found["solve_residual_mm"] == pytest.approx(same["solve_residual_mm"], abs=1e-3)
    np.testing.assert_allclose(back.world(), motion.world(), atol=1e-6)  # head motion kept


def test_head_markers_are_rigid_and_residuals_per_group(rig, corpus, motion, cfgs):
    cfg, rcfg = cfgs
    rest_path = corpus / "face" / "rest.h5"
    r, b, rest = load_rig(dict(cfg, rig="ict"), rest_path=rest_path, names=motion.names, render_cfg=rcfg)
    head = [b.names.index(n) for n in motion.groups["head"]]
    assert b.rigid is not None and b.rigid[head].all() and b.rigid.sum() == len(head)
    basis = b.basis(r)
    assert (basis[head] == 0).all() and np.abs(basis[~b.rigid]).max() > 1
    # the rig's skin under a head marker does move (forehead, nose bridge): that is what rigid undoes
    loose = RigBinding(
        names=b.names, vertex_ids=b.vertex_ids, bary=b.bary, scale=b.scale, rotation=b.rotation
    )
    assert np.abs(loose.basis(r)[head]).max() > 1
    stats = export_clip(motion=motion, rig=r, binding=b, rest=rest, cfg=cfg)
    assert stats["solve_residual_mm_head"] < 0.01  # truth head markers do not move in head coordinates
    n = {g: len(v) for g, v in motion.groups.items()}
    mean = sum(stats[f"solve_residual_mm_{g}"] * n[g] for g in n) / sum(n.values())
    assert mean == pytest.approx(stats["solve_residual_mm"], abs=2e-4)  # groups split the metric
    e = np.array([[1.0, 2.0, 4.0], [3.0, 2.0, 0.0]])
    assert group_residuals(e, ["A", "B", "C"], {"x": ["A", "C"], "y": ["B"], "z": ["Q"]}) == {
        "x": 2.0,
        "y": 2.0,
    }


def test_binding_calibrated_on_training_motion(rig, corpus, cfgs, tmp_path):
    """Markers move (a few mm at most) to where the rig's shapes reproduce training motion; the
    fit improves on a take the calibration did not see."""
    cfg, rcfg = cfgs
    rest_path = corpus / "face" / "rest.h5"
    takes = sorted((corpus / "truth").glob("*.head.h5"))
    assert len(takes) >= 2
    train, test = Track.load(takes[0]), Track.load(takes[1])
    r, b, rest = load_rig(dict(cfg, rig="ict"), rest_path=rest_path, names=train.names, render_cfg=rcfg)
    disp = training_displacements(
        [_moved_head_frame(train)], rest_path=rest_path, names=b.names, rest=rest, fps=60, max_frames=80
    )
    assert disp.shape == (80, len(b.names), 3) and np.abs(disp).max() < 40  # carried into the rest frame
    from animepipe.export import bind_surface

    surface = bind_surface(r, cfg["bind_materials"])
    cal, info = calibrate_binding(rig=r, binding=b, disp=disp, radius_mm=4.0, surface=surface)
    assert info["train_residual_mm"][-1] < info["train_residual_mm"][0]
    v = r.mesh.vertices * r.mm_per_unit
    move = np.linalg.norm(
        np.einsum("mj,mjd->md", cal.bary, v[cal.vertex_ids])
        - np.einsum("mj,mjd->md", b.bary, v[b.vertex_ids]),
        axis=1,
    )
    assert move.max() <= 4.0 + 1e-9 and (move[b.rigid] == 0).all() and info["moved"] > 0
    face_vertices = np.unique(r.mesh.triangles[surface])
    assert np.isin(cal.vertex_ids[move > 0], face_vertices).all()  # still on the skin
    geo = export_clip(motion=test, rig=r, binding=b, rest=rest, cfg=cfg)
    better = export_clip(motion=test, rig=r, binding=cal, rest=rest, cfg=cfg)
    assert better["solve_residual_mm"] < geo["solve_residual_mm"]
    # saved and loaded by the export (the workflow's rig_binding.json)
    cal.save(tmp_path / "b.json", meta=info)
    r2, b2, _ = load_rig(
        dict(cfg, rig="ict"),
        rest_path=rest_path,
        names=test.names,
        render_cfg=rcfg,
        rig_binding=tmp_path / "b.json",
    )
    assert (
        (b2.vertex_ids == cal.vertex_ids).all() and np.allclose(b2.bary, cal.bary) and b2.scale == cal.scale
    )
    assert (b2.rigid == cal.rigid).all()
    (tmp_path / "bad.json").write_text('{"names": ["A"]}')
    with pytest.raises(InputError, match="not a rig binding"):
        load_rig(
            dict(cfg, rig="ict"), rest_path=rest_path, names=test.names, rig_binding=tmp_path / "bad.json"
        )
    with pytest.raises(InputError, match="finite"):
        calibrate_binding(rig=r, binding=b, disp=np.full_like(disp, np.nan), radius_mm=4.0)


def test_pca_rig_for_the_demo_face(corpus, motion, cfgs, tmp_path):
    from animepipe.database.decompose import MotionModel

    cfg, rcfg = cfgs
    tracks = [Track.load(p) for p in sorted((corpus / "truth").glob("*.head.h5"))]
    MotionModel(variance=0.95, seed=0).fit(tracks).save(tmp_path / "pca_ica.npz")
    face = corpus / "face"
    r, b, rest = load_rig(
        dict(cfg, rig="pca", pca_modes=4),
        mesh_path=face / "face.obj",
        binding_path=face / "face_markers.json",
        pca_path=tmp_path / "pca_ica.npz",
        rest_path=face / "rest.h5",
        names=motion.names,
        render_cfg=rcfg,
    )
    assert r.names[0] == "lips_mean" and "upper_pc01_neg" in r.names and len(r.names) <= 2 * (1 + 2 * 4)
    stats = export_clip(
        motion=motion,
        rig=r,
        binding=b,
        rest=rest,
        cfg=cfg,
        arkit_csv=tmp_path / "w.csv",
        glb=tmp_path / "d.glb",
    )
    assert stats["solve_residual_mm"] < 0.6  # the modes were fitted on this speech
    g = read_glb(tmp_path / "d.glb")
    assert g["names"] == r.names and g["weights"].shape[0] == stats["frames"]
    head = (tmp_path / "w.csv").read_text().splitlines()[0].split(",")
    assert head[:3] == ["Timecode", "BlendShapeCount", "lips_mean"]


def test_binding_needs_landmarks_and_timecode(rig):
    with pytest.raises(InputError, match="at least 4 landmark"):
        bind_to_rig(rig=rig, names=["A", "B"], rest=np.zeros((2, 3)), landmarks={"A": 1, "B": 2})
    assert timecode(0.0, 60) == "00:00:00:00.000"
    assert timecode(3661.5, 60) == "01:01:01:30.000"
    assert timecode(1 / 120, 60) == "00:00:00:00.500"


def test_marker_csv_gaps_are_empty(tmp_path):
    m = np.zeros((3, 1, 3))
    m[1, 0] = np.nan
    write_markers_csv(tmp_path / "m.csv", Track(m, 120.0, ["A"]), world=False)
    lines = (tmp_path / "m.csv").read_text().splitlines()
    assert lines[2] == "1,0.008333,,,"


def test_cli_export(corpus, motion, tmp_path):
    if not (ICT / "expression_deltas.npz").is_file():
        pytest.skip(f"ICT-FaceKit rig not found at {ICT}")
    mfile = next((corpus / "truth").glob("*neutral*.head.h5"))
    bind = [
        sys.executable, "-m", "animepipe", "export-bind", "--config", str(ROOT / "config" / "config.yaml"),
        "--rest", str(corpus / "face" / "rest.h5"), "--rig-dir", str(ICT), "--out", str(tmp_path / "b.json"),
        *map(str, sorted((corpus / "truth").glob("*happy*.head.h5"))),
    ]  # fmt: skip
    r = subprocess.run(bind, capture_output=True, text=True, cwd=ROOT, timeout=180)
    assert r.returncode == 0, r.stderr
    saved = json.loads((tmp_path / "b.json").read_text())
    assert saved["meta"]["moved"] > 0 and saved["meta"]["max_move_mm"] <= saved["meta"]["radius_mm"] + 1e-9
    cmd = [
        sys.executable,
        "-m",
        "animepipe",
        "export",
        "--config",
        str(ROOT / "config" / "config.yaml"),
        str(mfile),
        "--rest",
        str(corpus / "face" / "rest.h5"),
        "--rig",
        "ict",
        "--rig-dir",
        str(ICT),
        "--rig-binding",
        str(tmp_path / "b.json"),
        "--arkit-csv",
        str(tmp_path / "a.csv"),
        "--glb",
        str(tmp_path / "c.glb"),
        "--markers-csv",
        str(tmp_path / "m.csv"),
        "--stats",
        str(tmp_path / "s.json"),
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=180)
    assert r.returncode == 0, r.stderr
    stats = json.loads((tmp_path / "s.json").read_text())
    assert stats["rig"] == "ICT-FaceKit" and stats["solve_residual_mm"] < 1.0
    assert all((tmp_path / f).is_file() for f in ("a.csv", "c.glb", "m.csv"))
    out = tmp_path / "bad"
    bad_cmd = [
        str(tmp_path / "missing.h5") if x == str(mfile) else x.replace(str(tmp_path), str(out)) for x in cmd
    ]
    bad = subprocess.run(bad_cmd, capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert bad.returncode == 2 and "missing.h5" in bad.stderr and not out.exists()
