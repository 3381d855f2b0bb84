"""Ingest checks of the clean stage: one test per bad input of issue 3, through the CLI.

Each bad capture must give exit status 2, one line ``error: <file>: <problem>`` naming the file,
and leave none of the four outputs behind. Captures are real files: C3D written by ezc3d
(through ``animepipe.io.c3d`` or directly, for coordinates the writer would never produce),
16-bit WAV, a session sheet.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
import yaml

from animepipe.audio import Audio, read_audio
from animepipe.capture.ingest import IngestParams, audio_offset, check_audio
from animepipe.capture.sheet import sheet_row
from animepipe.cli import main
from animepipe.errors import InputError
from animepipe.io.c3d import write_c3d
from animepipe.track import Track

ROOT = Path(__file__).resolve().parents[2]
RATE = 120.0
SR = 48000
N = 240  # 2 s
NAMES = [f"HEAD_{c}" for c in "ABCDE"] + [f"BROW_{i}" for i in range(6)] + [f"LIP_{i}" for i in range(10)]
SHEET_HEAD = "utterance\tsentence\ttranscript\temotion\ttake\tsplit\tc3d\twav\n"


def markers(n: int = N, rate: float = RATE, seed: int = 0) -> np.ndarray:
    """A small face in world coordinates: rigid head markers, smoothly moving brows and lips, head motion."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    head = np.array([[0, 90, 60], [35, 85, 50], [-35, 85, 50], [70, 40, 30], [-70, 40, 30]], float)
    brow = np.column_stack([np.linspace(-40, 40, 6), np.full(6, 45.0), np.full(6, 85.0)])
    ang = np.linspace(0, 2 * np.pi, 10, endpoint=False)
    lips = np.column_stack([25 * np.cos(ang), -45 + 8 * np.sin(ang), 95 + 2 * np.cos(ang)])
    local = np.broadcast_to(np.concatenate([head, brow, lips]), (n, len(NAMES), 3)).copy()
    local[:, 5:11, 1] += 3 * np.sin(2 * np.pi * 1.3 * t)[:, None]
    local[:, 11:, 1] += (4 * np.sin(2 * np.pi * 3.1 * t)[:, None]) * np.sin(ang)[None]
    yaw = np.radians(5 * np.sin(2 * np.pi * 0.4 * t))
    rot = np.zeros((n, 3, 3))
    rot[:, 0, 0] = rot[:, 2, 2] = np.cos(yaw)
    rot[:, 0, 2], rot[:, 2, 0] = np.sin(yaw), -np.sin(yaw)
    rot[:, 1, 1] = 1.0
    world = np.einsum("fij,fmj->fmi", rot, local) + np.array([100.0, -300.0, 1600.0])
    return world + rng.normal(scale=0.3, size=world.shape)


def speech(seconds: float, seed: int = 0, level: float = 0.25) -> np.ndarray:
    """Voiced, syllable-modulated audio (harmonics of a gliding pitch, with breath noise), mono float."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(seconds * SR))) / SR
    f0 = 120 + 20 * np.sin(2 * np.pi * 0.7 * t)
    phase = 2 * np.pi * np.cumsum(f0) / SR
    x = sum(np.sin(k * phase) / k for k in range(1, 12))
    env = 0.5 * (1 + np.sin(2 * np.pi * 4.0 * t + rng.uniform(0, 6)))
    x = env * x + 0.05 * rng.normal(size=t.size)
    return (level * x / np.abs(x).max()).astype(np.float32)


def make_capture(
    folder: Path,
    utt: str = "u1",
    *,
    x: np.ndarray | None = None,
    rate: float = RATE,
    wav: np.ndarray | None = None,
    analog: np.ndarray | None | bool = True,
    emotion: str = "happy",
    c3d_name: str = "",
    wav_name: str = "",
    extra_rows: str = "",
) -> dict:
    """Write {utt}.c3d (markers + AUDIO analog channel), {utt}.wav and sessions.tsv into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    x = markers(rate=rate) if x is None else x
    audio = speech(x.shape[0] / rate) if wav is None else wav
    track = Track(x, rate, NAMES)
    if analog is True:
        analog = speech(x.shape[0] / rate)
    write_c3d(
        folder / f"{utt}.c3d", track, audio=None if analog is None or analog is False else Audio(analog, SR)
    )
    sf.write(folder / f"{utt}.wav", audio, SR, subtype="PCM_16")
    (folder / "sessions.tsv").write_text(
        SHEET_HEAD + f"{utt}\ts1\tBob ate a plum.\t{emotion}\t1\ttrain\t{c3d_name}\t{wav_name}\n" + extra_rows
    )
    return {
        "sheet": folder / "sessions.tsv",
        "c3d": folder / f"{utt}.c3d",
        "wav": folder / f"{utt}.wav",
        "utt": utt,
    }


@pytest.fixture()
def config(tmp_path) -> Path:
    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    cfg["markers"]["groups"] = {"head": ["HEAD_*"], "upper": ["BROW_*"], "lips": ["LIP_*"]}
    p = tmp_path / "config.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def run_clean(cap: dict, config: Path, out: Path, capsys, *, plot: bool = False) -> tuple[int, str, dict]:
    outs = {
        "track": out / "tracks" / "u1.h5",
        "audio": out / "audio" / "u1.wav",
        "qc": out / "qc" / "u1.tsv",
        "plot": out / "qc" / "u1.png",
    }
    if not plot:
        del outs["plot"]
    argv = [
        "clean",
        "--config",
        str(config),
        "--sheet",
        str(cap["sheet"]),
        "--utterance",
        cap["utt"],
        str(cap["c3d"]),
        str(cap["wav"]),
    ] + [a for k, v in outs.items() for a in (f"--{k}", str(v))]
    capsys.readouterr()
    rc = main(argv)
    return rc, capsys.readouterr().err, outs


def assert_rejected(cap, config, tmp_path, capsys, *, names: Path, says: str) -> None:
    out = tmp_path / "out"
    rc, err, outs = run_clean(cap, config, out, capsys, plot=True)
    assert rc == 2, err
    line = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(line) == 1, err
    assert str(names) in line[0] and says in line[0], line[0]
    left = [p for p in out.rglob("*") if p.is_file()] if out.exists() else []
    assert left == [], left


# --------------------------------------------------------------------- good input
def test_good_capture_writes_every_output(tmp_path, config, capsys):
    cap = make_capture(tmp_path / "data")
    rc, err, outs = run_clean(cap, config, tmp_path / "out", capsys, plot=True)
    assert rc == 0, err
    t = Track.load(outs["track"])
    assert t.names == NAMES and t.head.shape == (N, 4, 4) and not np.isnan(t.markers).any()
    assert set(t.groups) == {"head", "upper", "lips"} and t.groups["head"] == NAMES[:5]
    for key, want in (
        ("utterance", "u1"),
        ("emotion", "happy"),
        ("take", 1),
        ("sentence", "s1"),
        ("split", "train"),
    ):
        assert t.meta[key] == want
    assert t.meta["source_c3d"].endswith("u1.c3d") and t.meta["source_wav"].endswith("u1.wav")
    # markers were cleaned into head coordinates: head markers stand still there
    assert np.std(t.markers[:, :5], axis=0).max() < 0.3
    np.testing.assert_allclose(t.world(), markers(), atol=1.5)
    a = read_audio(outs["audio"])
    assert a.rate == 16000 and a.n_channels == 1 and a.samples.shape[0] == 16000 * N / RATE
    qc = outs["qc"].read_text().splitlines()
    assert len(qc) == 2
    row = dict(zip(qc[0].split("\t"), qc[1].split("\t")))
    assert row["utterance"] == "u1" and float(row["gap_percent"]) == 0.0
    assert abs(float(row["audio_offset_ms"])) < 0.1 and float(row["audio_corr"]) > 0.99
    for col in ("frames_filled", "swaps_repaired", "rigid_rms_mm"):
        assert col in row
    assert outs["plot"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # qc-table gathers rows
    assert main(["qc-table", str(outs["qc"]), str(outs["qc"]), "-o", str(tmp_path / "qc.tsv")]) == 0
    assert len((tmp_path / "qc.tsv").read_text().splitlines()) == 3


# ---------------------------------------------------------------------- bad input
def test_truncated_c3d(tmp_path, config, capsys):
    cap = make_capture(tmp_path / "data")
    data = cap["c3d"].read_bytes()
    cap["c3d"].write_bytes(data[: len(data) // 2])
    assert_rejected(cap, config, tmp_path, capsys, names=cap["c3d"], says="truncated")


def test_truncated_real_vendor_c3d(tmp_path, config, capsys, shared_data):
    cap = make_capture(tmp_path / "data")
    shutil.copy(shared_data / "c3d" / "vendor" / "Optotrak.c3d", cap["c3d"])
    assert_rejected(cap, config, tmp_path, capsys, names=cap["c3d"], says="truncated")


def test_corrupt_c3d(tmp_path, config, capsys):
    cap = make_capture(tmp_path / "data")
    cap["c3d"].write_bytes(np.random.default_rng(0).bytes(4096))
    assert_rejected(cap, config, tmp_path, capsys, names=cap["c3d"], says="C3D")


def test_config_marker_missing_from_file(tmp_path, config, capsys):
    cfg = yaml.safe_load(config.read_text())
    cfg["markers"]["groups"]["head"] = ["HEAD_*", "HEAD_NOSE"]
    config.write_text(yaml.safe_dump(cfg))
    cap = make_capture(tmp_path / "data")
    assert_rejected(cap, config, tmp_path, capsys, names=cap["c3d"], says="HEAD_NOSE")


def test_marker_missing_in_too_many_frames(tmp_path, config, capsys):
    x = markers()
    x[: int(0.8 * N), 13] = np.nan
    cap = make_capture(tmp_path / "data", x=x)
    assert_rejected(
        cap, config, tmp_path, capsys, names=cap["c3d"], says=f"marker {NAMES[13]} is missing in 80.0%"
    )


def test_frame_rate_differs_from_session(tmp_path, config, capsys):
    cap = make_capture(tmp_path / "data", x=markers(n=200, rate=100.0), rate=100.0)
    assert_rejected(cap, config, tmp_path, capsys, names=cap["c3d"], says="frame rate 100 Hz differs")


def test_audio_shorter_than_motion(tmp_path, config, capsys):
    wav = speech(N / RATE - 0.25)
    cap = make_capture(tmp_path / "data", wav=wav, analog=False)
    assert_rejected(cap, config, tmp_path, capsys, names=cap["wav"], says="shorter than the motion")


def test_audio_longer_than_motion(tmp_path, config, capsys):
    wav = speech(N / RATE + 0.2)
    cap = make_capture(tmp_path / "data", wav=wav, analog=False)
    assert_rejected(cap, config, tmp_path, capsys, names=cap["wav"], says="longer than the motion")


def test_audio_within_tolerance_is_cut_to_the_motion(tmp_path, config, capsys):
    wav = speech(N / RATE + 0.06)
    cap = make_capture(tmp_path / "data", wav=wav, analog=False)
    rc, err, outs = run_clean(cap, config, tmp_path / "out", capsys)
    assert rc == 0, err
    assert read_audio(outs["audio"]).samples.shape[0] == 16000 * N / RATE
    row = dict(zip(*[ln.split("\t") for ln in outs["qc"].read_text().splitlines()]))
    assert abs(float(row["av_mismatch_s"]) - 0.06) < 1e-3


def test_silent_audio(tmp_path, config, capsys):
    cap = make_capture(tmp_path / "data", wav=np.zeros(int(N / RATE * SR), np.float32), analog=False)
    assert_rejected(cap, config, tmp_path, capsys, names=cap["wav"], says="silent audio")


def test_clipped_audio(tmp_path, config, capsys):
    wav = np.clip(speech(N / RATE) * 8, -1, 1)
    cap = make_capture(tmp_path / "data", wav=wav, analog=False)
    assert_rejected(cap, config, tmp_path, capsys, names=cap["wav"], says="clipped audio")


def test_a_few_full_scale_peaks_warn_but_are_accepted(tmp_path, config, capsys, caplog):
    """Real broadcast speech (GRID brbk7n: 0.3 % of samples at full scale) is not rejected."""
    wav = speech(N / RATE).astype(np.float32)
    wav = 0.5 * wav / np.abs(wav).max()
    peaks = np.linspace(0, len(wav) - 1, int(0.003 * len(wav))).astype(int)
    wav[peaks] = 1.0
    cap = make_capture(tmp_path / "data", wav=wav, analog=False)
    with caplog.at_level("WARNING"):
        rc, err, outs = run_clean(cap, config, tmp_path / "out", capsys)
    assert rc == 0, err
    assert "full scale" in caplog.text


def test_stereo_audio_is_mixed_down_with_a_warning(tmp_path, config, capsys, caplog):
    mono = speech(N / RATE)
    stereo = np.stack([mono, 0.5 * mono], axis=1)
    cap = make_capture(tmp_path / "data", wav=stereo, analog=mono)
    with caplog.at_level("WARNING"):
        rc, err, outs = run_clean(cap, config, tmp_path / "out", capsys)
    assert rc == 0, err
    assert any("mixed down to mono" in r.getMessage() for r in caplog.records)
    a = read_audio(outs["audio"])
    assert a.n_channels == 1 and a.rate == 16000
    assert "mixed down" in outs["qc"].read_text()


def test_sheet_names_a_missing_file(tmp_path, config, capsys):
    cap = make_capture(tmp_path / "data", c3d_name="elsewhere.c3d")
    assert_rejected(cap, config, tmp_path, capsys, names=cap["sheet"], says="'elsewhere.c3d' does not exist")


def test_sheet_names_a_file_outside_the_data_folder(tmp_path, config, capsys):
    cap = make_capture(tmp_path / "data", wav_name="../outside.wav")
    sf.write(tmp_path / "outside.wav", speech(N / RATE), SR)
    assert_rejected(cap, config, tmp_path, capsys, names=cap["sheet"], says="outside the data folder")


def test_unknown_emotion_label(tmp_path, config, capsys):
    cap = make_capture(tmp_path / "data", emotion="bored")
    assert_rejected(cap, config, tmp_path, capsys, names=cap["sheet"], says="unknown emotion 'bored'")


def test_bad_row_of_another_utterance_does_not_stop_this_one(tmp_path, config, capsys):
    cap = make_capture(tmp_path / "data", extra_rows="u2\ts2\tHi.\tbored\t1\ttrain\t\t\n")
    rc, err, _ = run_clean(cap, config, tmp_path / "out", capsys)
    assert rc == 0, err
    with pytest.raises(InputError, match="unknown emotion"):
        sheet_row(cap["sheet"], "u2")


@pytest.mark.parametrize("what", ["inf", "partial-nan"])
def test_nonfinite_coordinates_outside_gaps(tmp_path, config, capsys, what):
    import ezc3d

    cap = make_capture(tmp_path / "data")
    x = markers()
    x[40:45, 7] = np.nan  # a real gap (all three coordinates): fine
    if what == "inf":
        x[100, 12, 0] = np.inf
    else:
        x[100, 12, 1] = np.nan
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [RATE]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(NAMES)
    pts = np.ones((4, len(NAMES), N))
    pts[:3] = x.transpose(2, 1, 0)
    c["data"]["points"] = pts
    c.write(str(cap["c3d"]))
    assert_rejected(
        cap,
        config,
        tmp_path,
        capsys,
        names=cap["c3d"],
        says=f"marker {NAMES[12]}: NaN or infinite coordinate outside a gap at frame 100",
    )


def test_wav_that_does_not_match_the_c3d_audio(tmp_path, config, capsys):
    cap = make_capture(
        tmp_path / "data",
        wav=speech(N / RATE, seed=1),
        analog=np.random.default_rng(5).normal(scale=0.1, size=int(N / RATE * SR)).astype(np.float32),
    )
    assert_rejected(
        cap, config, tmp_path, capsys, names=cap["wav"], says="does not match the C3D's audio channel"
    )


# ------------------------------------------------------------------ audio details
def test_audio_offset_is_measured_and_corrected(tmp_path, config, capsys):
    ref = speech(N / RATE)
    lag = int(0.025 * SR)
    wav = np.concatenate([np.zeros(lag, np.float32), ref[:-lag]])  # the WAV starts 25 ms late
    cap = make_capture(tmp_path / "data", wav=wav, analog=ref)
    rc, err, outs = run_clean(cap, config, tmp_path / "out", capsys)
    assert rc == 0, err
    row = dict(zip(*[ln.split("\t") for ln in outs["qc"].read_text().splitlines()]))
    assert abs(float(row["audio_offset_ms"]) - 25.0) < 0.2
    out = read_audio(outs["audio"])
    off, corr = audio_offset(out, Audio(ref, SR).resample(16000), max_lag_s=0.1)
    assert abs(off) < 1e-3 and corr > 0.95


def test_check_audio_levels_directly():
    p = IngestParams()
    ok, warns = check_audio(Audio(speech(1.0), SR), params=p, path="a.wav")
    assert ok.n_channels == 1 and warns == []
    with pytest.raises(InputError, match="silent"):
        check_audio(Audio(speech(1.0) * 1e-4, SR), params=p, path="a.wav")
