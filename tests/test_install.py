"""The package installed from a wheel, outside the checkout, works on its own (issue 18, part 3).

A wheel is built from a copy of the package's sources, installed with ``pip --target`` into a
scratch site, and run as ``python -m animepipe`` from a scratch working directory with only that
site on ``PYTHONPATH``: the venv's site-packages supply the dependencies, and the checkout's
editable install comes after ``PYTHONPATH``, so the wheel's copy is the one imported. Nothing may
be read from the checkout: the schemas are package data, the default config is the schema's.
A small database is built here (with the checkout's code, as the workflow would) from the shared
synthetic corpus; the installed package validates a config and a sheet, synthesizes a clip from
it, exports and renders the clip on a face bound to the markers, and classifies speech with a
fitted SVM.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from synthetic import synth_corpus

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]


def _pip(*args: str, cwd: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "pip", *args], cwd=cwd, capture_output=True, text=True,
                       timeout=300)
    if "invalid command 'bdist_wheel'" in r.stdout + r.stderr:
        pytest.fail("this environment's setuptools cannot build wheels: pip install 'setuptools>=70.1' "
                    "(make install does)")
    assert r.returncode == 0, f"pip {' '.join(args)} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """A scratch site-packages holding the installed wheel of this checkout."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"  # a copy, so the build leaves nothing (build/, *.egg-info) in the checkout
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "animepipe", src / "animepipe",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    _pip("wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp / "wheel"), str(src), cwd=tmp)
    (wheel,) = (tmp / "wheel").glob("animepipe-*.whl")
    _pip("install", "--no-deps", "-q", "--target", str(tmp / "site"), str(wheel), cwd=tmp)
    return tmp / "site"


def _installed(site: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    """``python -m animepipe ARGS`` of the installed wheel, run in ``cwd`` (outside the checkout)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(PYTHONPATH=str(site), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=180)


@pytest.fixture(scope="module")
def database(tmp_path_factory) -> Path:
    """A built database (models/pca_ica.npz, graph/, config.yaml) from the synthetic corpus."""
    from animepipe.config import load_config
    from animepipe.database.decompose import MotionModel
    from animepipe.database.graph import build_graph
    from animepipe.layout import Layout

    r = tmp_path_factory.mktemp("db")
    layout = Layout(r)
    tracks, phones, prosody, sheet = synth_corpus(8, seed=3)
    model = MotionModel(seed=0).fit(list(tracks.values()))
    Path(layout.db("model")).parent.mkdir(parents=True)
    model.save(layout.db("model"))
    build_graph(tracks=tracks, phones=phones, prosody=prosody, sheet=sheet, model=model, prosody_rate=100.0,
                min_candidates=1).save(Path(layout.db("nodes")).parent)
    sheet.to_csv(r / "sessions.tsv", sep="\t", index=False)
    # the effective config a run writes: here the package's default one
    Path(layout.config).write_text(yaml.safe_dump(load_config()))
    _face(layout, next(iter(tracks.values())))
    return r


def _face(layout, track) -> None:
    """A face for render and export: a mesh through the markers' mean positions, bound to them."""
    from scipy.spatial import Delaunay

    from animepipe.track import Track

    rest = np.nanmean(track.markers, axis=0)  # (n_markers, 3) mm, head coordinates
    lo, hi = rest.min(axis=0) - 20, rest.max(axis=0) + 20
    corners = np.array([[lo[0], lo[1], rest[:, 2].mean()], [hi[0], lo[1], rest[:, 2].mean()],
                        [lo[0], hi[1], rest[:, 2].mean()], [hi[0], hi[1], rest[:, 2].mean()]])
    verts = np.vstack([rest, corners])
    tris = Delaunay(verts[:, :2]).simplices
    obj = "".join(f"v {x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in verts)
    obj += "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in tris)
    Path(layout.face("face.obj")).parent.mkdir(parents=True)
    Path(layout.face("face.obj")).write_text(obj)
    g = track.groups
    binding = {"units": "mm", "markers": {n: i for i, n in enumerate(track.names)}, "groups": g,
               "marker_regions": {"lower_jaw": g["lips"], "upper_face": g["upper"] + g["head"]}}
    Path(layout.face("face_markers.json")).write_text(json.dumps(binding))
    Track(rest[None], track.rate, track.names, groups=track.groups).save(layout.face("rest.h5"))


def _speech(seconds: float, *, pitch: float, seed: int):
    """A voiced, buzzy tone with syllable-rate loudness (16 kHz)."""
    from animepipe.audio import Audio

    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * 16000)) / 16000
    f0 = pitch * (1 + 0.05 * np.sin(2 * np.pi * 0.5 * t))
    phase = 2 * np.pi * np.cumsum(f0) / 16000
    x = sum(np.sin(k * phase) / k for k in range(1, 8)) * (0.6 + 0.4 * np.sin(2 * np.pi * 4 * t) ** 2)
    x = 0.3 * x / np.abs(x).max() + 0.003 * rng.normal(size=t.size)
    return Audio(x.astype(np.float32), 16000)


def test_installed_package_runs_outside_the_checkout(site, database, tmp_path):
    from animepipe.audio import write_wav
    from animepipe.layout import Layout
    from animepipe.speech.align import save_phones
    from animepipe.track import Track

    work = tmp_path / "work"
    work.mkdir()

    # the wheel's copy is imported, and it carries its schemas
    r = _installed(site, work, "-c", "import animepipe, animepipe.config as c; print(animepipe.__file__); "
                   "import json; print(json.dumps(sorted(p.name for p in c.SCHEMAS.iterdir())))")
    assert r.returncode == 0, r.stderr
    where, schemas = r.stdout.splitlines()[-2:]
    assert Path(where).resolve().is_relative_to(site.resolve())
    assert {"config.schema.yaml", "sessions.schema.yaml", "nodes.schema.json"} <= set(json.loads(schemas))
    assert not (site / "data_schemas").exists() and not (site / "config").exists()

    # validate: a config (schema defaults filled) and a sheet, both against the packaged schemas
    (work / "config.yaml").write_text("seed: 7\n")
    r = _installed(site, work, "-m", "animepipe", "validate", "config.yaml", "--sheet",
                   str(database / "sessions.tsv"))
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ok: config.yaml") and "(8 rows)" in r.stdout
    (work / "bad.yaml").write_text("seed: -1\n")
    r = _installed(site, work, "-m", "animepipe", "validate", "bad.yaml")
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].startswith("error: bad.yaml: seed")

    # synthesize a new utterance from the database: its audio and its phoneme timing
    utt = "u001"
    tracks, phones, _, _ = synth_corpus(8, seed=3)
    table = phones[utt].copy()
    table["utterance"] = "novel"
    duration = float(table["end"].iloc[-1])
    write_wav(work / "novel.wav", _speech(duration, pitch=140.0, seed=1))
    save_phones(work / "novel.parquet", table)
    r = _installed(site, work, "-m", "animepipe", "synthesize", "novel.wav", "--phones", "novel.parquet",
                   "--emotion", "neutral", "--db", str(database), "--config", Layout(database).config,
                   "-o", "clip")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    motion = Track.load(work / "clip" / "motion.h5")
    assert motion.names == tracks[utt].names and abs(motion.duration - duration) < 0.1
    assert np.isfinite(motion.markers).all()
    meta = json.loads((work / "clip" / "meta.json").read_text())
    assert meta["emotion"] == "neutral" and len(meta["path"]) == len(table)

    # render it onto the face, and export it on the PCA rig (the package's default config)
    face = Layout(database)
    mesh = ["--mesh", face.face("face.obj"), "--binding", face.face("face_markers.json"),
            "--rest", face.face("rest.h5")]
    r = _installed(site, work, "-m", "animepipe", "export", "clip/motion.h5", "--rig", "pca", *mesh,
                   "--pca", face.db("model"), "--arkit-csv", "arkit.csv", "--glb", "clip.glb",
                   "--markers-csv", "markers.csv")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    arkit = (work / "arkit.csv").read_text().splitlines()
    assert len(arkit) > 10 and arkit[0].startswith("Timecode,") and "lips_pc01_pos" in arkit[0]
    assert (work / "clip.glb").stat().st_size > 0
    # its preview page: the viewer bundle is package data (no web/ or Node needed)
    r = _installed(site, work, "-m", "animepipe", "preview", "clip.glb", "--audio", "novel.wav",
                   "--out", "preview.html")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    page = (work / "preview.html").read_text()
    assert "window.animepipePreview" in page and "data:audio/wav;base64," in page
    r = _installed(site, work, "-m", "animepipe", "render", "clip/motion.h5", *mesh,
                   "--contact", "contact.png")
    if r.returncode == 3:  # no OpenGL here: the renderer says so in one line (tests/render skips too)
        assert r.stderr.strip().splitlines()[-1].startswith("error:")
    else:
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
        assert (work / "contact.png").stat().st_size > 0
        # and onto the ICT-FaceKit head the wheel carries (the default head, no ../shared): a
        # motion of the demo face (whose markers the rig's landmarks name), its jaw opening
        from animepipe.capture.simulate.face import build_face
        from animepipe.capture.simulate.session import write_face
        from animepipe.track import Track

        demo = build_face()
        write_face(work / "demo", demo)
        jaw = 12.0 * np.sin(np.linspace(0, np.pi, 60)) ** 2
        Track(demo.deform({"jaw": jaw}), 120.0, demo.marker_names, groups=demo.groups).save(work / "jaw.h5")
        r = _installed(site, work, "-m", "animepipe", "render", "jaw.h5", "--rest", "demo/face/rest.h5",
                       "--contact", "contact_ict.png")
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
        assert json.loads(r.stdout.strip().splitlines()[-1])["rig"] == "ICT-FaceKit"
        assert (work / "contact_ict.png").stat().st_size > 0

    # classify: an SVM fitted here, applied by the installed package
    from animepipe.config import load_config
    from animepipe.emotion.classify import EmotionClassifier

    cfg = load_config()
    audios = [_speech(1.2, pitch=p, seed=k) for k, p in enumerate([100, 105, 110, 220, 230, 240])]
    labels = ["sad"] * 3 + ["happy"] * 3
    clf = EmotionClassifier.from_config(cfg["classify"], seed=cfg["seed"])
    clf.fit_descriptors(clf.describe(audios), labels)
    clf.save(work / "svm.h5")
    write_wav(work / "high.wav", _speech(1.2, pitch=235.0, seed=9))
    r = _installed(site, work, "-m", "animepipe", "classify", "--model", "svm.h5", "high.wav", "-o", "p.tsv")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "happy" in (work / "p.tsv").read_text()
