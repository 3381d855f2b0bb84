"""The real-speech emotion classifier: features, heads, calibration, persistence, shipped model."""

from __future__ import annotations

import numpy as np
import pytest

from animepipe.audio import Audio
from animepipe.emotion.evaluate_real import leave_one_speaker_out_both
from animepipe.emotion.features import N_BEST, N_RELATIVE, real_features, relative_features
from animepipe.emotion.real import (
    REAL_CLASSES,
    RealSpeechClassifier,
    describe_real,
    expected_calibration_error,
    fit_ravdess,
    load_real_speech_classifier,
    speaker_zscores,
)
from animepipe.errors import InputError

SR = 16000


def voice(f0: float, *, seconds: float = 1.2, gain: float = 0.3, seed: int = 0) -> np.ndarray:
    """A harmonic 'utterance' with a slow pitch glide and syllable-like bursts."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * SR)) / SR
    f = f0 * (1 + 0.1 * np.sin(2 * np.pi * 0.8 * t))
    ph = 2 * np.pi * np.cumsum(f) / SR
    x = sum(np.sin(h * ph) / h for h in range(1, 25))
    env = np.clip(np.sin(2 * np.pi * 3.5 * t), 0, None) ** 0.5
    return gain * env * x / np.abs(x).max() + 1e-3 * rng.standard_normal(t.size)


def features_corpus(n_speakers=6, n_per=10, d=30, seed=0, offset=3.0):
    """Feature vectors: a class pattern plus a large per-speaker offset plus noise."""
    rng = np.random.default_rng(seed)
    pattern = rng.standard_normal((len(REAL_CLASSES), d))
    x, y, s = [], [], []
    for k in range(n_speakers):
        off = offset * rng.standard_normal(d)
        for c, name in enumerate(REAL_CLASSES):
            for _ in range(n_per):
                x.append(pattern[c] + off + 0.7 * rng.standard_normal(d))
                y.append(name)
                s.append(f"spk{k}")
    return np.array(x), np.array(y, dtype=object), np.array(s, dtype=object)


def test_relative_features_ignore_the_recording_level():
    x = voice(140.0)
    a, b = relative_features(x), relative_features(10.0 * x)
    assert a.shape == (N_RELATIVE,) and np.all(np.isfinite(a))
    # spectral shape, relative pitch / energy, rhythm, voice quality: all level-free
    assert np.allclose(a, b, atol=1e-3 * (1 + np.abs(a)).max())
    full = real_features(x)
    assert full.shape == (N_BEST + N_RELATIVE,)
    # the pitch percentiles re the median: a glide of +-10 % spans about +-1.7 semitones
    pitch_rel = a[40 + 35: 40 + 35 + 6]
    assert -2.2 < pitch_rel[0] < -1.0 and 1.0 < pitch_rel[-1] < 2.2


def test_speaker_zscores_only_for_large_groups():
    x = np.arange(12.0).reshape(6, 2)
    z, adapted = speaker_zscores(x, np.array(["a", "a", "a", "b", "b", "c"]), min_clips=2)
    assert adapted.tolist() == [True] * 5 + [False]
    assert np.isnan(z[5]).all() and np.allclose(z[:3].mean(0), 0) and np.allclose(z[:3].std(0), 1)


def test_speaker_head_removes_speaker_offsets_one_file_still_works():
    x, y, s = features_corpus()
    make = lambda: RealSpeechClassifier(C=0.1)  # noqa: E731
    one, ada = leave_one_speaker_out_both(make, x, y, s, classes=list(REAL_CLASSES))
    assert one.proba.shape == (len(y), 4) and np.allclose(one.proba.sum(1), 1)
    assert one.accuracy() > 0.4  # chance 0.25; the offsets of unseen speakers blur it
    assert ada.accuracy() > 0.9 and ada.accuracy() > one.accuracy() + 0.1
    # the temperatures are fitted on unseen speakers' logits: calibrated within a few points
    assert one.ece() < 0.15 and ada.ece() < 0.1


def test_expected_calibration_error():
    y = np.array([0, 0, 1, 1])
    right = np.array([[0.9, 0.1], [0.9, 0.1], [0.1, 0.9], [0.1, 0.9]])
    assert expected_calibration_error(right, y) == pytest.approx(0.1)
    wrong = right[::-1]
    assert expected_calibration_error(wrong, y) == pytest.approx(0.9)
    half = np.full((4, 2), 0.5)
    assert expected_calibration_error(half, y) == pytest.approx(0.0)


def test_neutral_when_no_class_is_confident():
    m = RealSpeechClassifier(neutral_threshold=0.5)
    m.classes_ = list(REAL_CLASSES)
    p = np.array([[0.1, 0.45, 0.25, 0.2], [0.05, 0.8, 0.1, 0.05], [0.2, 0.2, 0.2, 0.4]])
    assert m.decide(p) == ["neutral", "happy", "neutral"]


@pytest.mark.parametrize("model", ["mlp", "logistic"])
def test_save_load_roundtrip_without_pickle(tmp_path, model):
    x, y, s = features_corpus(n_speakers=3, n_per=6)
    m = RealSpeechClassifier(model=model, C=0.3, hidden=8, seed=2).fit(x, y, s, classes=list(REAL_CLASSES))
    m.save(tmp_path / "m.npz", meta={"files": ["a", "b"]})
    with np.load(tmp_path / "m.npz", allow_pickle=False) as z:
        assert all(z[k].dtype.kind in "fiU" for k in z.files)
    back = RealSpeechClassifier.load(tmp_path / "m.npz")
    assert back.get_params() == m.get_params() and back.classes_ == m.classes_
    assert back.meta_ == {"files": ["a", "b"]}
    for spk in (None, s):
        assert np.array_equal(back.predict_proba_features(x, speakers=spk),
                              m.predict_proba_features(x, speakers=spk))
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    (tmp_path / "junk.npz").write_text("not a model")
    for bad in ("other.npz", "junk.npz"):
        with pytest.raises(InputError):
            RealSpeechClassifier.load(tmp_path / bad)


def test_fit_needs_two_speakers():
    x, y, s = features_corpus(n_speakers=1, n_per=4)
    with pytest.raises(InputError):
        RealSpeechClassifier().fit(x, y, s)


def test_shipped_model_loads_and_classifies_one_file():
    model = load_real_speech_classifier()
    assert model.classes_ == list(REAL_CLASSES)
    assert model.mean_.shape == (N_BEST + N_RELATIVE,)
    assert model.meta_["corpus"] == "RAVDESS" and len(model.meta_["files"]) == 12 * 28
    audio = Audio(voice(180.0, seconds=1.5).astype(np.float32), 22050)  # resampled to 16 kHz inside
    p = model.predict_proba([audio])
    assert p.shape == (1, 4) and np.isclose(p.sum(), 1.0)
    assert model.predict([audio])[0] in REAL_CLASSES
    with pytest.raises(InputError):
        describe_real([Audio(np.zeros(100, np.float32), SR)])


@pytest.mark.slow
def test_shipped_model_equals_a_refit_on_ravdess(shared_data):
    root = shared_data / "real" / "ravdess16k"
    if not root.is_dir():
        pytest.skip(f"RAVDESS not found at {root}")
    shipped = load_real_speech_classifier()
    refit = fit_ravdess(root, actors=range(1, 13), **shipped.get_params())
    assert refit.meta_["files"] == shipped.meta_["files"]
    assert np.allclose(refit.mean_, shipped.mean_) and np.allclose(refit.std_, shipped.std_)
    for h in ("one_file", "speaker"):
        for (w, b), (w0, b0) in zip(refit.layers_[h], shipped.layers_[h], strict=True):
            assert np.allclose(w, w0, atol=1e-6) and np.allclose(b, b0, atol=1e-6)
        assert refit.beta_[h] == pytest.approx(shipped.beta_[h], rel=1e-6)


def test_cli_emotion_real_prints_probabilities(tmp_path, capsys):
    from animepipe.audio import write_wav
    from animepipe.cli import main

    paths = []
    for i, f0 in enumerate((110.0, 220.0)):
        paths.append(str(tmp_path / f"c{i}.wav"))
        write_wav(paths[-1], Audio(voice(f0, seed=i).astype(np.float32), SR))
    assert main(["emotion-real", *paths]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split("\t") == ["file", "emotion", *(f"p_{c}" for c in REAL_CLASSES)]
    for line, path in zip(lines[1:], paths):
        cells = line.split("\t")
        assert cells[0] == path and cells[1] in REAL_CLASSES
        assert abs(sum(float(v) for v in cells[2:]) - 1.0) < 1e-3
    assert main(["emotion-real", str(tmp_path / "missing.wav")]) == 2
