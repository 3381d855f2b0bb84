"""RASTA-PLP prosody features: shape, timing, determinism, RASTA's channel invariance, HDF5 files."""

from __future__ import annotations

import numpy as np
import pytest

from animepipe.audio import Audio, read_audio
from animepipe.errors import InputError
from animepipe.speech.prosody import _levinson, load_prosody, prosody_features, rasta_plp, save_prosody


def _burst(rate: int = 16000, *, start: float = 0.5, stop: float = 1.0, total: float = 1.5) -> Audio:
    """A harmonic vowel-like burst between start and stop, silence around it."""
    t = np.arange(int(total * rate)) / rate
    x = sum(np.sin(2 * np.pi * 120 * k * t) / k for k in range(1, 20))
    x = 0.3 * x * ((t >= start) & (t < stop))
    return Audio(x.astype(np.float32), rate)


def test_shape_rate_and_determinism():
    a = _burst()
    f = prosody_features(a, frame_rate=120.0)
    assert f.shape == (int(round(1.5 * 120)), 9)
    assert np.isfinite(f).all()
    np.testing.assert_array_equal(f, prosody_features(a, frame_rate=120.0))
    assert prosody_features(a, frame_rate=120.0, n_frames=200).shape == (200, 9)
    assert prosody_features(a, frame_rate=60.0, n_coeffs=5).shape == (90, 5)


def test_frames_follow_the_audio_in_time():
    f = prosody_features(_burst(start=0.5, stop=1.0), frame_rate=120.0)
    c0 = f[:, 0]
    inside, outside = c0[66:114].mean(), np.r_[c0[:54], c0[126:]].mean()
    assert inside > outside + 1.0  # c0 (log gain) is high during the sound
    # the rise happens at 0.5 s = frame 60, within two analysis hops
    rise = int(np.argmax(np.diff(c0))) + 1
    assert abs(rise - 60) <= 3, rise


def test_other_rates_and_stereo_are_converted():
    a16 = _burst(16000)
    a48 = _burst(48000)
    stereo = Audio(np.stack([a48.samples, a48.samples], axis=1), 48000)
    f16 = prosody_features(a16, frame_rate=120.0)
    f48 = prosody_features(stereo, frame_rate=120.0)
    assert f48.shape == f16.shape
    assert np.corrcoef(f16[:, 0], f48[:, 0])[0, 1] > 0.99


def test_rasta_removes_a_fixed_channel_gain():
    # RASTA band-passes log critical-band trajectories: a constant gain (a constant in the
    # log domain) dies out, so cepstra of a loud and a soft copy agree after the transient.
    rng = np.random.default_rng(3)
    t = np.arange(3 * 16000) / 16000
    x = (1.0 + 0.8 * np.sin(2 * np.pi * 3 * t)) * rng.standard_normal(t.size) * 0.1
    loud, _ = rasta_plp(x, rate=16000)
    soft, _ = rasta_plp(0.1 * x, rate=16000)
    late = slice(150, None)
    assert np.abs(loud[late, :9] - soft[late, :9]).max() < 0.05 * np.abs(loud[late, :9]).max()
    plain_loud, _ = rasta_plp(x, rate=16000, rasta=False)
    plain_soft, _ = rasta_plp(0.1 * x, rate=16000, rasta=False)
    assert np.abs(plain_loud[:, 0] - plain_soft[:, 0]).mean() > 1.0  # without RASTA c0 moves


def test_levinson_matches_a_toeplitz_solve():
    from scipy.linalg import solve_toeplitz

    rng = np.random.default_rng(0)
    sig = rng.standard_normal((4, 400))
    r = np.array([np.correlate(s, s, "full")[399:412] for s in sig])
    a, err = _levinson(r, 12)
    for i in range(4):
        ref = solve_toeplitz(r[i, :-1], -r[i, 1:])
        np.testing.assert_allclose(a[i, 1:], ref, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(err[i], r[i, 0] + r[i, 1:] @ ref, rtol=1e-8)


def test_digital_silence_is_finite():
    f = prosody_features(Audio(np.zeros(16000, np.float32), 16000), frame_rate=120.0)
    assert np.isfinite(f).all()


def test_real_speech_coefficients_vary(shared_data):
    a = read_audio(shared_data / "alignment" / "praatio" / "mary.wav")
    f = prosody_features(a, frame_rate=120.0)
    assert f.shape == (int(round(a.duration * 120)), 9)
    assert (f.std(axis=0) > 0.05).all()  # every trajectory moves with the speech


def test_save_load_roundtrip(tmp_path):
    f = prosody_features(_burst(), frame_rate=120.0)
    p = tmp_path / "sub" / "p.h5"
    save_prosody(p, f, 120.0)
    g, rate = load_prosody(p)
    np.testing.assert_array_equal(f, g)
    assert rate == 120.0
    assert [q.name for q in p.parent.iterdir()] == ["p.h5"]  # no temporary file left
    bad = tmp_path / "bad.h5"
    bad.write_text("not hdf5")
    with pytest.raises(InputError, match="bad.h5"):
        load_prosody(bad)
    with pytest.raises(ValueError):
        save_prosody(tmp_path / "x.h5", f[:, 0], 120.0)
    assert not (tmp_path / "x.h5").exists()


def test_phone_curves_partition_the_frames():
    import pandas as pd

    from animepipe.speech.prosody import phone_curves

    feats = np.arange(120 * 2, dtype=float)[:, None] * np.ones((1, 9))
    table = pd.DataFrame({"start": [0.0, 0.5, 0.502, 0.505, 1.2], "end": [0.5, 0.502, 0.505, 1.2, 2.0]})
    curves = phone_curves(feats, 120.0, table)
    assert [c.shape[0] for c in curves] == [60, 1, 1, 83, 96]
    assert curves[0][0, 0] == 0 and curves[0][-1, 0] == 59 and curves[3][0, 0] == 61
    assert curves[1][0, 0] == 60
    assert curves[2][0, 0] == 60  # no frame inside: the nearest one
    assert sum(c.shape[0] for c in curves) == 241  # only that phone repeats a frame


def test_filter_bank_and_rasta_filter_are_spafes_bit_for_bit():
    """The NumPy filter bank and RASTA filter (no scipy.signal at start-up) equal spafe 0.3.3's."""
    pytest.importorskip("spafe")
    from spafe.fbanks.bark_fbanks import bark_filter_banks
    from spafe.utils.filters import rasta_filter as spafe_rasta

    from animepipe.speech.prosody import bark_filter_bank, rasta_filter

    for n_filters, nfft, rate in [(21, 512, 16000), (17, 256, 8000)]:
        want, centres = bark_filter_banks(nfilts=n_filters, nfft=nfft, fs=rate, low_freq=0,
                                          high_freq=rate / 2,
                                          scale="constant", conversion_approach="Wang")
        got, got_centres = bark_filter_bank(n_filters=n_filters, nfft=nfft, rate=rate)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(got_centres, centres)
    rng = np.random.default_rng(3)
    for n in (2, 4, 5, 9, 700):
        x = rng.standard_normal((21, n)) * 3.0 - 8.0
        np.testing.assert_array_equal(rasta_filter(x), spafe_rasta(x))
