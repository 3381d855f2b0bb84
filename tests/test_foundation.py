"""The shared data model, atomic writes, config and session-sheet validation, and the CLI."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml

from animepipe.atomic import atomic_dir, atomic_path
from animepipe.audio import Audio, read_audio, write_wav
from animepipe.capture.sheet import read_sheet
from animepipe.config import load_config, marker_groups
from animepipe.errors import InputError
from animepipe.track import Track
from animepipe.vocab import normalize_phone, viseme_of


def _track(n=50, m=4):
    rng = np.random.default_rng(0)
    markers = rng.normal(size=(n, m, 3)) * 10
    markers[5:9, 1] = np.nan
    head = np.tile(np.eye(4), (n, 1, 1))
    head[:, :3, 3] = rng.normal(size=(n, 3))
    return Track(markers, 120.0, [f"M{i}" for i in range(m)], {"lips": ["M0", "M1"], "head": ["M2", "M3"]},
                 head=head, meta={"utterance": "u1", "emotion": "sad"})


def test_track_roundtrip_keeps_everything(tmp_path):
    t = _track()
    t.save(tmp_path / "t.h5")
    u = Track.load(tmp_path / "t.h5")
    np.testing.assert_array_equal(u.markers, t.markers)  # NaN gaps included
    np.testing.assert_array_equal(u.head, t.head)
    assert (u.rate, u.names, u.groups, u.units, u.meta) == (t.rate, t.names, t.groups, t.units, t.meta)
    assert not list(tmp_path.glob(".*tmp*"))


def test_track_select_world_and_checks():
    t = _track()
    lips = t.select("lips")
    assert lips.names == ["M0", "M1"] and lips.groups == {"lips": ["M0", "M1"]}
    assert t.flat("lips").shape == (50, 6)
    w = t.world()
    np.testing.assert_allclose(w[0, 0], t.markers[0, 0] + t.head[0, :3, 3])
    with pytest.raises(ValueError, match="names"):
        Track(np.zeros((3, 2, 3)), 120, ["a"])
    with pytest.raises(ValueError, match="unknown markers"):
        Track(np.zeros((3, 1, 3)), 120, ["a"], {"lips": ["b"]})


def test_track_load_rejects_other_files(tmp_path):
    p = tmp_path / "x.h5"
    p.write_bytes(b"not hdf5")
    with pytest.raises(InputError, match="x.h5"):
        Track.load(p)


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.txt"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("partial")
        raise RuntimeError("boom")
    assert not target.exists() and list(tmp_path.iterdir()) == []
    with atomic_dir(tmp_path / "d") as d:
        (d / "f").write_text("x")
    assert (tmp_path / "d" / "f").read_text() == "x"


def test_audio_roundtrip_and_resample(tmp_path):
    t = np.arange(48000) / 48000
    a = Audio(0.5 * np.sin(2 * np.pi * 440 * t), 48000)
    write_wav(tmp_path / "a.wav", a)
    b = read_audio(tmp_path / "a.wav")
    assert b.rate == 48000 and abs(b.duration - 1.0) < 1e-9
    c = b.resample(16000)
    assert c.rate == 16000 and c.samples.shape == (16000,)
    spec = np.abs(np.fft.rfft(c.samples))
    assert abs(np.argmax(spec) - 440) <= 1  # 1 Hz bins


def test_default_config_validates_and_fills_defaults(root):
    cfg = load_config(root / "config" / "config.yaml")
    assert cfg["seed"] >= 0 and cfg["capture"]["preset"] in {"tiny", "demo", "paper"}


def test_bad_config_field_is_named(tmp_path, root):
    cfg = yaml.safe_load((root / "config" / "config.yaml").read_text())
    cfg["capture"]["preset"] = "huge"
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(cfg))
    with pytest.raises(InputError, match=r"capture/preset"):
        load_config(p)


def test_marker_groups_patterns_and_missing():
    cfg = {"markers": {"groups": {"head": ["HEAD_*"], "upper": ["BROW_L"], "lips": ["LIP_*"]}}}
    labels = ["LIP_1", "HEAD_A", "BROW_L", "HEAD_B", "LIP_0"]
    g = marker_groups(cfg, labels)
    assert g == {"head": ["HEAD_A", "HEAD_B"], "upper": ["BROW_L"], "lips": ["LIP_1", "LIP_0"]}
    with pytest.raises(KeyError, match="BROW_L"):
        marker_groups(cfg, ["LIP_1", "HEAD_A"])


def _sheet(tmp_path, rows):
    head = "utterance\tsentence\ttranscript\temotion\ttake\tsplit\n"
    p = tmp_path / "sessions.tsv"
    p.write_text(head + "".join("\t".join(map(str, r)) + "\n" for r in rows))
    return p


def test_sheet_validation(tmp_path):
    p = _sheet(tmp_path, [("u1", "s1", "hello there", "happy", 1, "train")])
    df = read_sheet(p)
    assert list(df["c3d"]) == ["u1.c3d"]
    bad = _sheet(tmp_path, [("u1", "s1", "hello", "bored", 1, "train")])
    with pytest.raises(InputError, match=r"row 1 \(u1\).*emotion"):
        read_sheet(bad)
    bad = _sheet(tmp_path, [("u1", "s1", "hello", "sad", 1, "train")])
    with pytest.raises(InputError, match="does not exist"):
        read_sheet(bad, check_files=True)
    bad = _sheet(tmp_path, [("u1", "s1", "hello", "sad", 1, "train", "../x.c3d", "u1.wav")])
    bad.write_text(bad.read_text().replace("split\n", "split\tc3d\twav\n"))
    with pytest.raises(InputError, match="outside the data folder"):
        read_sheet(bad, check_files=True)


def test_vocab():
    assert normalize_phone("ah0") == "AH" and normalize_phone("sp") == "sil"
    assert viseme_of("M") == viseme_of("p") == "bilabial"


def test_cli_prints_one_line_error(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("markers: 3\n")
    r = subprocess.run([sys.executable, "-m", "animepipe", "validate", str(p)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "c.yaml" in lines[0]


def test_in_head_frame_of_maps_one_head_frame_onto_another():
    from scipy.spatial.transform import Rotation

    t = _track()
    t.markers[:, 2:] = [[10.0, 0, 0], [0, 20.0, 5]]  # head markers fixed in head coordinates
    t.markers[:, 0, 2] = 7.0
    t.groups["head"] = ["M0", "M2", "M3"]
    t.markers[:, 0] = [0.0, 0.0, 7.0]
    rot = Rotation.from_rotvec([0.2, -0.4, 0.1]).as_matrix()
    ref_markers = t.markers[:1] @ rot.T + [5.0, -3.0, 2.0]
    ref = Track(ref_markers, 120.0, t.names, t.groups)
    u = t.in_head_frame_of(ref)
    np.testing.assert_allclose(u.markers[3, [0, 2, 3]], ref.markers[0, [0, 2, 3]], atol=1e-9)
    np.testing.assert_allclose(u.world()[:, [0, 2, 3]], t.world()[:, [0, 2, 3]], atol=1e-9)


def test_input_error_survives_pickling():
    import pickle

    e = pickle.loads(pickle.dumps(InputError("a.c3d", "truncated")))
    assert (e.path, e.message, str(e)) == ("a.c3d", "truncated", "a.c3d: truncated")


def test_interp_gaps_fills_entries_frames_and_empty_columns():
    from animepipe.track import interp_gaps

    x = np.array([[np.nan, 1.0, np.nan], [2.0, np.inf, np.nan], [np.nan, 5.0, np.nan], [8.0, 7.0, np.nan]])
    y = interp_gaps(x, empty=-1.0)
    assert np.array_equal(y, [[2.0, 1, -1], [2.0, 3, -1], [5.0, 5, -1], [8.0, 7, -1]])
    assert np.isnan(x[0, 0])  # a copy
    frames = np.arange(12.0).reshape(4, 3)  # whole frames: a (n_frames,) mask
    z = interp_gaps(frames, np.array([False, True, True, False]))
    assert np.allclose(z, [[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11]])
    m = np.arange(24.0).reshape(4, 2, 3)  # markers: the shape comes back
    m[2, 1] = np.nan
    assert np.array_equal(interp_gaps(m), np.arange(24.0).reshape(4, 2, 3))


def test_the_batched_weighted_fit_agrees_with_the_single_fit():
    from animepipe.capture.clean.rigid import kabsch as batched
    from animepipe.track import kabsch

    rng = np.random.default_rng(3)
    src = rng.normal(size=(5, 3)) * 40
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rot = q * np.sign(np.linalg.det(q))
    dst = src @ rot.T + [1.0, 2.0, 3.0] + rng.normal(scale=0.3, size=src.shape)
    r1, t1, s1 = kabsch(src, dst)
    r2, t2 = batched(src, dst[None], np.ones((1, 5)))
    assert s1 == 1.0 and np.allclose(r1, r2[0], atol=1e-12) and np.allclose(t1, t2[0], atol=1e-9)
    mirrored, _, _ = kabsch(src, src * [1.0, 1.0, -1.0])  # a reflection: still a proper rotation
    assert np.isclose(np.linalg.det(mirrored), 1.0)
