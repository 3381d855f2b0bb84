"""The preview page (issue 21): a clip's glTF and audio in one self-contained HTML page, checked
in a real headless Chromium; the exported glTF passes the Khronos validator; the committed
viewer bundle is what web/ builds."""

from __future__ import annotations

import base64
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import ROOT

from animepipe.audio import read_audio
from animepipe.errors import InputError
from animepipe.export import read_glb
from animepipe.export.clip import to_duration
from animepipe.preview import glb_animation, write_preview
from animepipe.preview.browser import check_preview, find_chromium
from animepipe.preview.validator import validate_gltf, validator_missing

CFG = str(ROOT / "config" / "config.yaml")


def _cli(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "animepipe", *args], capture_output=True, text=True, cwd=ROOT,
                       timeout=300)  # fmt: skip
    if check:
        assert r.returncode == 0, r.stderr[-3000:]
    return r


@pytest.fixture(scope="module")
def clip(simulated_session, tmp_path_factory) -> dict:
    """One small clip exported as the workflow does (demo face, PCA-mode shapes) and its preview."""
    from animepipe.database.decompose import MotionModel
    from animepipe.track import Track

    corpus = simulated_session(seed=3, limit=2)
    out = tmp_path_factory.mktemp("preview")
    tracks = [Track.load(p) for p in sorted((corpus / "truth").glob("*.head.h5"))]
    MotionModel(variance=0.95, seed=0).fit(tracks).save(out / "pca_ica.npz")
    motion = next((corpus / "truth").glob("*neutral*.head.h5"))
    audio = corpus / motion.name.replace(".head.h5", ".wav")
    face = corpus / "face"
    _cli("export", "--config", CFG, str(motion), "--rest", str(face / "rest.h5"), "--rig", "pca",
         "--mesh", str(face / "face.obj"), "--binding", str(face / "face_markers.json"),
         "--pca", str(out / "pca_ica.npz"), "--audio", str(audio), "--arkit-csv", str(out / "arkit.csv"),
         "--glb", str(out / "clip.glb"))  # fmt: skip
    _cli("preview", str(out / "clip.glb"), "--audio", str(audio), "--out", str(out / "preview.html"),
         "--title", "t01 neutral", "--stats", str(out / "preview.json"))  # fmt: skip
    return {"dir": out, "audio": audio, "glb": out / "clip.glb", "csv": out / "arkit.csv",
            "page": out / "preview.html"}  # fmt: skip


def test_export_spans_the_audio_at_the_frame_rate(clip):
    dur = read_audio(clip["audio"]).duration
    g = read_glb(clip["glb"])
    anim = glb_animation(clip["glb"])
    fps = anim["fps"]
    assert fps == 60.0
    n = int(np.floor(dur * fps + 1e-9)) + 1
    assert len(g["times"]) == n == anim["frames"]
    np.testing.assert_allclose(g["times"], np.arange(n) / fps, atol=1e-6)
    assert 0 <= dur - g["times"][-1] < 1 / fps  # the animation lasts the audio, within one frame
    csv = pd.read_csv(clip["csv"])
    assert len(csv) == n
    # the last pose is held where the motion ends before the audio; frames past the audio are cut
    w = np.arange(10.0)[:, None] * np.ones((1, 2))
    h = np.tile(np.eye(4), (10, 1, 1))
    w2, h2 = to_duration(w, h, fps=10.0, duration_s=1.25)
    assert len(w2) == 13 and (w2[9:] == 9).all() and len(h2) == 13
    w3, _ = to_duration(w, h, fps=10.0, duration_s=0.5)
    assert w3[:, 0].tolist() == [0, 1, 2, 3, 4, 5]


def test_exported_glb_passes_the_khronos_validator(clip):
    why = validator_missing()
    if why:
        pytest.skip(why)
    report = validate_gltf(clip["glb"])
    assert report["errors"] == 0 and report["warnings"] == 0, report["messages"][:5]
    assert report["info"]["animationCount"] == 1 and report["info"]["hasMorphTargets"]
    # the validator does find errors: one that the export once had (byteOffset on an accessor
    # without a bufferView) is reported
    import pygltflib

    bad = pygltflib.GLTF2.load_binary(str(clip["glb"]))
    sparse = next(a for a in bad.accessors if a.sparse is not None)
    sparse.byteOffset = 0
    bad.save_binary(str(clip["dir"] / "bad.glb"))
    broken = validate_gltf(clip["dir"] / "bad.glb")
    assert broken["errors"] >= 1 and any(m["code"] == "UNSATISFIED_DEPENDENCY" for m in broken["messages"])


def test_page_is_self_contained_and_deterministic(clip, tmp_path):
    text = clip["page"].read_text(encoding="utf-8")
    # nothing to fetch: no external script, style, image or media reference
    assert not re.search(r"""<(script|link|img|source|iframe)\b[^>]*\b(src|href)=["']?(?!data:)""", text)
    assert 'src="data:audio/wav;base64,' in text
    glb = re.search(r'<script type="application/octet-stream" id="animepipe-glb">([^<]*)</script>', text)
    assert base64.b64decode(glb.group(1)) == clip["glb"].read_bytes()
    assert "<title>t01 neutral</title>" in text
    # the same inputs give the same bytes
    write_preview(tmp_path / "again.html", glb=clip["glb"], audio=clip["audio"], title="t01 neutral")
    assert (tmp_path / "again.html").read_bytes() == clip["page"].read_bytes()


def test_preview_bad_input_is_one_line_and_writes_nothing(clip, tmp_path):
    (tmp_path / "not.glb").write_bytes(b"PK\x03\x04 a zip, not a glb")
    r = _cli("preview", str(tmp_path / "not.glb"), "--audio", str(clip["audio"]), "--out",
             str(tmp_path / "p.html"), check=False)  # fmt: skip
    assert r.returncode == 2 and "not.glb" in r.stderr and "not a binary glTF" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "p.html").exists()
    (tmp_path / "bad.wav").write_bytes(b"RIFF....WAVEfmt not really audio")
    r = _cli("preview", str(clip["glb"]), "--audio", str(tmp_path / "bad.wav"), "--out",
             str(tmp_path / "p.html"), check=False)  # fmt: skip
    assert r.returncode == 2 and "bad.wav" in r.stderr and not (tmp_path / "p.html").exists()
    with pytest.raises(InputError, match="no such preview page"):
        check_preview(tmp_path / "missing.html")


def test_preview_plays_in_headless_chromium_with_the_csv_weights(clip, tmp_path):
    if find_chromium() is None:
        pytest.skip("Chromium not installed (apt-get install chromium; make install does)")
    csv = pd.read_csv(clip["csv"])
    names = [c for c in csv.columns[2:] if c.startswith("lips")]  # the mouth's shapes
    assert names
    jaw = csv[names].to_numpy()
    fps = 60.0
    k = int(np.argmax(np.abs(jaw).sum(1)))  # the frame where the mouth moves most
    k = min(max(k, 1), len(csv) - 3)
    times = [k / fps, (k + 0.5) / fps, (len(csv) - 1) / fps]
    r = check_preview(clip["page"], times=times, play_s=1.0, screenshot=tmp_path / "page.png")
    assert r["console_errors"] == [] and r["page_errors"] == [] and r["requests"] == []
    assert r["ok"], r
    # three.js loads the glTF without a warning (the GL driver's own performance notes aside)
    assert not [w for w in r["console_warnings"] if "GL Driver Message" not in w], r["console_warnings"]
    info = r["info"]
    assert info["fps"] == fps and info["frames"] == len(csv)
    assert info["audioDuration"] == pytest.approx(read_audio(clip["audio"]).duration, abs=1e-3)
    # it played: time went on, frames were drawn, the face moved
    assert r["played_s"] > 0.1 and r["frames_drawn"] >= 2 and r["weights_moved"]
    assert r["clock"] == "audio"  # the animation followed the audio's playback time
    # the mouth's morph weights in the browser are the CSV's, at a frame and between two
    at = [np.array([w[n] for n in names]) for w in r["weights"]]
    np.testing.assert_allclose(at[0], jaw[k], atol=1e-4)
    np.testing.assert_allclose(at[1], 0.5 * (jaw[k] + jaw[k + 1]), atol=1e-4)
    np.testing.assert_allclose(at[2], jaw[-1], atol=1e-4)
    assert np.abs(jaw[k]).max() > 0.05  # a moving mouth, not zeros matching zeros
    png = (tmp_path / "page.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_a_page_that_cannot_play_is_reported(clip, tmp_path):
    """The browser check fails where it should: a glTF without morph targets stops the viewer."""
    if find_chromium() is None:
        pytest.skip("Chromium not installed (apt-get install chromium; make install does)")
    import pygltflib

    g = pygltflib.GLTF2.load_binary(str(clip["glb"]))
    g.meshes[0].primitives[0].targets = []
    g.meshes[0].weights = None
    g.meshes[0].extras = {}
    g.save_binary(str(tmp_path / "flat.glb"))
    write_preview(tmp_path / "flat.html", glb=tmp_path / "flat.glb", audio=clip["audio"])
    r = check_preview(tmp_path / "flat.html", times=[0.1], play_s=0.2)
    assert not r["ok"] and r["info"] is None
    assert any("no mesh with morph targets" in e for e in r["page_errors"]), r


def test_committed_viewer_bundle_matches_a_fresh_build():
    if shutil.which("node") is None:
        pytest.skip("node not found (Debian package nodejs)")
    if not (ROOT / "web" / "node_modules" / "esbuild").is_dir():
        pytest.skip("web/node_modules missing (make web)")
    r = subprocess.run(
        ["node", "web/build.mjs", "--check"], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert (ROOT / "animepipe" / "preview" / "viewer.min.js").stat().st_size < 800_000


def test_package_ships_the_viewer():
    from animepipe.preview import viewer_script

    js = viewer_script()
    assert "animepipePreview" in js and "</script" not in js.lower()
    assert "Three.js Authors" in js and "SPDX-License-Identifier: MIT" in js  # its licence notice
    assert Path(ROOT / "web" / "package-lock.json").is_file()
