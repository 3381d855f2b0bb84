"""C3D reading and writing (ezc3d): exact round trips, real vendor files, broken files."""

from __future__ import annotations

import hashlib
import logging
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from helpers import ROOT, SHARED

from animepipe.audio import Audio
from animepipe.errors import InputError
from animepipe.io.c3d import analog_rate_for, read_c3d, write_c3d
from animepipe.track import Track

VENDOR = SHARED / "c3d" / "vendor"


def _track(n_frames=240, n_markers=12, seed=0, units="mm"):
    rng = np.random.default_rng(seed)
    m = rng.normal(size=(n_frames, n_markers, 3)) * 100 + 500
    m[10:25, 3] = np.nan
    m[100:101, 7] = np.nan
    return Track(m, 120.0, [f"M{i:02d}" for i in range(n_markers)], units=units)


def test_round_trip_is_exact(tmp_path):
    t = _track()
    rng = np.random.default_rng(1)
    pcm = rng.integers(-20000, 20000, size=t.n_frames * 400 - 1234).astype(np.int16)
    audio = Audio(pcm.astype(np.float32) / 32768.0, 48000)
    write_c3d(tmp_path / "a.c3d", t, audio=audio)
    cap = read_c3d(tmp_path / "a.c3d")
    expected = t.markers.astype(np.float32).astype(np.float64)  # C3D stores float32
    assert np.array_equal(cap.track.markers, expected, equal_nan=True)
    assert np.array_equal(np.isnan(cap.track.markers), np.isnan(t.markers))
    assert cap.track.names == t.names and cap.track.rate == 120.0
    assert cap.analog.rate == 48000
    assert np.array_equal(cap.analog.samples, audio.samples)
    assert cap.meta["audio_channel"] == "AUDIO" and not cap.meta["truncated"]
    # a second write of what was read gives the same bytes
    write_c3d(tmp_path / "b.c3d", cap.track, audio=cap.analog)
    assert (tmp_path / "a.c3d").read_bytes() == (tmp_path / "b.c3d").read_bytes()


def test_gaps_are_written_as_invalid_residuals(tmp_path):
    import ezc3d

    t = _track()
    write_c3d(tmp_path / "g.c3d", t)
    c = ezc3d.c3d(str(tmp_path / "g.c3d"))
    resid = c["data"]["meta_points"]["residuals"][0]  # (n_markers, n_frames)
    assert np.all(resid[3, 10:25] < 0) and resid[3, 9] >= 0 and resid[7, 100] < 0
    assert c["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]


def test_units_head_and_rates(tmp_path):
    t = _track(units="m")
    t = t.with_markers(t.markers / 1000.0)
    write_c3d(tmp_path / "m.c3d", t)
    cap = read_c3d(tmp_path / "m.c3d")
    assert cap.analog is None
    assert np.nanmax(np.abs(cap.track.markers - t.markers * 1000)) < 1e-3
    # head-coordinate tracks are written in world coordinates
    head = np.tile(np.eye(4), (t.n_frames, 1, 1))
    head[:, :3, 3] = [10.0, -20.0, 30.0]
    th = _track().with_markers(_track().markers, head=head)
    write_c3d(tmp_path / "h.c3d", th)
    assert np.allclose(read_c3d(tmp_path / "h.c3d").track.markers, th.world(), equal_nan=True, atol=1e-3)
    # audio at a rate that is no multiple of the frame rate is resampled to one that is
    assert analog_rate_for(120.0, 48000) == 48000 and analog_rate_for(120.0, 16000) == 48000
    assert analog_rate_for(100.0, 44100) == 44100 and analog_rate_for(120.0, 96000) == 96000
    write_c3d(tmp_path / "r.c3d", _track(), audio=Audio(np.zeros(16000, np.float32), 16000))
    cap = read_c3d(tmp_path / "r.c3d")
    assert cap.analog.rate == 48000 and abs(cap.analog.duration - 1.0) < 1e-3


def test_writes_are_deterministic_and_atomic(tmp_path):
    t = _track(seed=4)
    write_c3d(tmp_path / "x.c3d", t)
    write_c3d(tmp_path / "y.c3d", t)
    assert hashlib.sha256((tmp_path / "x.c3d").read_bytes()).digest() == \
        hashlib.sha256((tmp_path / "y.c3d").read_bytes()).digest()
    with pytest.raises(ValueError):
        write_c3d(tmp_path / "bad.c3d", Track(t.markers, 120.0, t.names, units="furlong"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.c3d", "y.c3d"]


@pytest.mark.parametrize("name,n_markers,rate,n_frames", [
    ("Vicon", 51, 100.0, 580), ("Qualisys", 55, 200.0, 340), ("BTS", 22, 100.0, 675)])
def test_vendor_files_read(name, n_markers, rate, n_frames):
    path = VENDOR / f"{name}.c3d"
    if not path.exists():
        pytest.skip(f"vendor C3D files not found at {VENDOR}")
    cap = read_c3d(path)
    assert cap.track.markers.shape == (n_frames, n_markers, 3)
    assert cap.track.rate == rate and cap.track.units == "mm"
    assert len(set(cap.track.names)) == n_markers
    finite = np.isfinite(cap.track.markers)
    assert finite.mean() > 0.4
    assert np.nanmax(np.abs(cap.track.markers)) < 1e5
    assert cap.analog is None  # force plates and EMG, no microphone
    assert cap.meta["analog_rate"] > 0 and len(cap.meta["analog_labels"]) > 10
    assert not cap.meta["truncated"]


def test_truncated_optotrak_warns_with_frame_count(caplog):
    path = VENDOR / "Optotrak.c3d"
    if not path.exists():
        pytest.skip(f"vendor C3D files not found at {VENDOR}")
    with caplog.at_level(logging.WARNING, logger="animepipe.io.c3d"):
        cap = read_c3d(path)
    assert cap.meta["truncated"] and cap.meta["header_frames"] == 1149
    assert cap.track.n_frames == cap.meta["n_frames"] == 29
    assert any("read 29 of the 1149 frames" in r.getMessage() for r in caplog.records)
    assert np.isfinite(cap.track.markers).mean() > 0.9


def test_broken_files_never_crash_or_hang(tmp_path):
    """Cut and corrupted copies give InputError; run in a child so a crash cannot take pytest down."""
    good = tmp_path / "good.c3d"
    write_c3d(good, _track(), audio=Audio(np.zeros(240 * 400, np.float32), 48000))
    data = good.read_bytes()
    cases = {
        "empty": b"", "header_only": data[:300], "no_params": data[:512],
        "half_params": data[:512 + 256], "params_only": data[:3 * 512], "mid_data": data[: len(data) // 2],
        "garbage": np.random.default_rng(0).integers(0, 256, 4096).astype(np.uint8).tobytes(),
        "bad_key": data[:1] + b"\x00" + data[2:],
    }
    rng = np.random.default_rng(2)
    for k in range(40):  # random bytes in the parameter section: ezc3d segfaults or allocates GBs on some
        blob = bytearray(data)
        for i in rng.integers(512, 3 * 512, size=rng.integers(1, 6)):
            blob[int(i)] = int(rng.integers(0, 256))
        cases[f"fuzz{k:02d}"] = bytes(blob)
    for name, blob in cases.items():
        (tmp_path / f"{name}.c3d").write_bytes(blob)
    script = textwrap.dedent(f"""
        import logging, sys
        from pathlib import Path
        from animepipe.errors import InputError
        from animepipe.io.c3d import read_c3d
        for name in {sorted(cases)!r}:
            try:
                cap = read_c3d(Path({str(tmp_path)!r}) / (name + ".c3d"))
                print(name, "read", cap.meta["n_frames"], cap.meta["header_frames"], flush=True)
            except InputError as exc:
                print(name, "error", exc.message.replace(" ", "_"), flush=True)
    """)
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                         cwd=ROOT)
    assert res.returncode == 0, res.stderr
    out = {line.split()[0]: line for line in res.stdout.splitlines()}
    assert set(out) == set(cases), res.stdout + res.stderr
    for name in ("empty", "header_only", "no_params", "half_params", "garbage", "bad_key"):
        assert " error " in out[name], out[name]
    assert " error " in out["params_only"] and "holds_none" in out["params_only"], out["params_only"]
    # cut inside the frame data: what is there is read, and flagged
    kind, n, total = out["mid_data"].split()[1:4]
    assert kind == "read" and 0 < int(n) < int(total) == 240
    with pytest.raises(InputError):
        read_c3d(tmp_path / "missing.c3d")
