"""The real-speech emotion classifier: features, heads, calibration, persistence, shipped model."""

from __future__ import annotations

import numpy as np
import pytest

from animepipe.audio import Audio
from animepipe.emotion.augment import perturb, perturbed_copies
from animepipe.emotion.evaluate_real import Pooled, leave_one_speaker_out_both, paired_bootstrap
from animepipe.emotion.features import (
    N_BEST,
    N_RELATIVE,
    N_VOICE,
    PITCH_MEDIAN,
    formants,
    real_features,
    relative_features,
    voice_features,
)
from animepipe.emotion.real import (
    REAL_CLASSES,
    RealSpeechClassifier,
    describe_perturbed,
    describe_real,
    expected_calibration_error,
    fit_ravdess,
    load_real_speech_classifier,
    pitch_groups,
    speaker_zscores,
)
from animepipe.emotion.smile import N_COMPARE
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
    assert full.shape == (N_BEST + N_RELATIVE + N_VOICE,)
    assert np.allclose(full[N_BEST:N_BEST + N_RELATIVE], a)
    # the pitch percentiles re the median: a glide of +-10 % spans about +-1.7 semitones
    pitch_rel = a[40 + 35: 40 + 35 + 6]
    assert -2.2 < pitch_rel[0] < -1.0 and 1.0 < pitch_rel[-1] < 2.2


def vowel(f0: float, formant_hz=(700.0, 1200.0, 2600.0), *, seconds: float = 0.6) -> np.ndarray:
    """An impulse train at ``f0`` through second-order resonators at ``formant_hz`` (80 Hz bandwidths)."""
    from scipy.signal import lfilter

    n = int(seconds * SR)
    x = np.zeros(n)
    x[::int(SR / f0)] = 1.0
    for f in formant_hz:
        r = np.exp(-np.pi * 80.0 / SR)
        x = lfilter([1.0 - r], [1.0, -2 * r * np.cos(2 * np.pi * f / SR), r * r], x)
    return 0.3 * x / np.abs(x).max()


def test_formants_of_a_synthetic_vowel():
    x = vowel(120.0)
    frames = np.arange(10, 50)
    freq, bw = formants(x, frames)
    assert freq.shape == bw.shape == (40, 3)
    med = np.nanmedian(freq, axis=0)
    assert np.allclose(med, [700.0, 1200.0, 2600.0], rtol=0.06), med
    assert np.all(np.nanmedian(bw, axis=0) < 300.0)


def test_voice_features_are_level_free_and_follow_the_voice():
    x = voice(140.0)
    a, b = voice_features(x), voice_features(10.0 * x)
    assert a.shape == (N_VOICE,) and np.all(np.isfinite(a))
    assert np.allclose(a, b, atol=1e-3 * (1 + np.abs(a)).max())
    # a breathier (noisier) voice has a lower harmonics-to-noise ratio (column 6: HNR mean)
    noisy = x + 0.05 * np.random.default_rng(1).standard_normal(x.size)
    assert voice_features(noisy)[6] < a[6] - 3.0
    # a rising glide: positive trend (column 38, semitones/s), a falling one negative
    t = np.arange(int(1.2 * SR)) / SR
    for sign in (1, -1):
        f = 150.0 * 2 ** (sign * t / 1.2 / 2)  # half an octave over the clip: 5 semitones/s
        glide = 0.3 * np.sin(2 * np.pi * np.cumsum(f) / SR) * np.clip(np.sin(2 * np.pi * 2 * t), 0.2, None)
        trend = voice_features(glide)[38]
        assert 3.0 < sign * trend < 7.0, trend


def test_pitch_groups_split_low_and_high_voices():
    assert pitch_groups(np.array([5.0, 15.0, 6.0, 16.0, 7.0, 14.0])).tolist() == [0, 1, 0, 1, 0, 1]
    assert pitch_groups(np.array([5.0, 6.0, 7.0, 30.0])).tolist() == [0, 0, 0, 0]  # one high voice


def grouped_corpus(n_speakers=8, n_per=6, seed=0):
    """Features laid out like real_features: a pitch column, and five informative columns that
    each pitch group shifts by its own offset (a low and a high voice)."""
    rng = np.random.default_rng(seed)
    d = PITCH_MEDIAN + 6
    pattern, group_off = np.zeros((len(REAL_CLASSES), d)), np.zeros((2, d))
    pattern[:, :5] = 3.0 * rng.standard_normal((len(REAL_CLASSES), 5))
    group_off[:, :5] = 5.0 * rng.standard_normal((2, 5))
    x, y, s = [], [], []
    for k in range(n_speakers):
        g = k % 2
        for c, name in enumerate(REAL_CLASSES):
            for _ in range(n_per):
                v = pattern[c] + group_off[g] + rng.standard_normal(d)
                v[PITCH_MEDIAN] = (6.0 if g == 0 else 15.0) + rng.standard_normal()
                x.append(v)
                y.append(name)
                s.append(f"spk{k}")
    return np.array(x), np.array(y, dtype=object), np.array(s, dtype=object)


def test_pitch_groups_remove_the_offsets_of_low_and_high_voices():
    x, y, s = grouped_corpus()
    make = {g: (lambda g=g: RealSpeechClassifier(features="hand", C=0.1, pitch_groups=g))
            for g in (False, True)}
    plain = leave_one_speaker_out_both(make[False], x, y, s, classes=list(REAL_CLASSES))[0]
    grouped = leave_one_speaker_out_both(make[True], x, y, s, classes=list(REAL_CLASSES))[0]
    assert grouped.accuracy() > 0.6 and grouped.accuracy() > plain.accuracy() + 0.08
    with pytest.raises(ValueError, match="pitch_groups"):
        RealSpeechClassifier(features="hand").fit(*features_corpus(n_speakers=3, n_per=2))
    with pytest.raises(ValueError, match="column 3660"):  # the ComParE pitch column
        RealSpeechClassifier().fit(*features_corpus(n_speakers=3, n_per=2))


def test_C_is_chosen_on_training_speakers_only():
    x, y, s = features_corpus(n_speakers=4, n_per=6)
    keep = (y != "neutral") | (np.arange(len(y)) % 6 == 0)  # few neutral clips
    m = RealSpeechClassifier(C=[1e-4, 0.1], class_weight=None, pitch_groups=False).fit(
        x[keep], y[keep], s[keep], classes=list(REAL_CLASSES))
    # 1e-4 leaves only the intercepts: every clip the commonest class, a third right out of fold
    assert m.C_ == {"one_file": 0.1, "speaker": 0.1}
    assert RealSpeechClassifier(C=0.02, pitch_groups=False).fit(x, y, s).C_["one_file"] == 0.02
    with pytest.raises(ValueError, match="augmented"):
        RealSpeechClassifier(pitch_groups=False).fit(x, y, s, augmented=[x[:3]])


def test_perturbed_copies_are_reproducible_other_voices():
    x = voice(140.0, seconds=1.0)
    a, b = perturbed_copies(x, seed=0, index=7, copies=2), perturbed_copies(x, seed=0, index=7, copies=2)
    assert all(np.array_equal(u, v) for u, v in zip(a, b))
    assert not np.array_equal(a[0], perturb(x, speed=1.1, seed=0, index=8, copy=0))
    # index 7: copy 0 at speed 1.1 (shorter, higher), copy 1 at 0.9
    assert abs(a[0].size - x.size / 1.1) < 20 and abs(a[1].size - x.size / 0.9) < 20
    f = describe_perturbed([Audio(x.astype(np.float32), SR)] * 2, ["c.wav", "c.wav"], copies=1,
                           features="hand")
    assert len(f) == 1 and f[0].shape == (2, N_BEST + N_RELATIVE + N_VOICE)
    assert np.array_equal(f[0][0], f[0][1])  # the same key, the same copy
    # the speed-1.1 copy speaks about 1.65 semitones higher (the median pitch column)
    rows = describe_perturbed([Audio(x.astype(np.float32), SR)], ["k"], copies=2, features="hand")
    shift = [r[0, PITCH_MEDIAN] - real_features(x)[PITCH_MEDIAN] for r in rows]
    assert min(shift) < -1.0 and max(shift) > 1.0, shift  # 0.9: -1.8 semitones, 1.1: +1.65


def test_bootstrap_intervals_and_paired_differences():
    rng = np.random.default_rng(0)
    y = rng.integers(0, 4, 400)
    good = np.eye(4)[np.where(rng.random(400) < 0.8, y, (y + 1) % 4)]
    bad = np.eye(4)[np.where(rng.random(400) < 0.5, y, (y + 1) % 4)]
    a, b = Pooled(good, y, list(REAL_CLASSES)), Pooled(bad, y, list(REAL_CLASSES))
    lo, hi = a.bootstrap("accuracy")
    assert lo < a.accuracy() < hi and hi - lo < 0.1
    d = paired_bootstrap(a, b)
    assert d["mean"] == pytest.approx(a.accuracy() - b.accuracy(), abs=1e-4)
    assert 0.2 < d["ci95"][0] < d["mean"] < d["ci95"][1]
    assert set(a.figures("k", ci=True)) == {"k", "k_uar", "k_ci95", "k_uar_ci95"}
    # the same clips with the classes in another order pair up; other clips do not
    order = [2, 0, 3, 1]
    c = Pooled(bad[:, order], np.argsort(order)[y], [list(REAL_CLASSES)[i] for i in order])
    assert paired_bootstrap(a, c)["mean"] == d["mean"]
    with pytest.raises(ValueError, match="same clips"):
        paired_bootstrap(a, Pooled(bad[::-1], y[::-1], list(REAL_CLASSES)))


def test_speaker_zscores_only_for_large_groups():
    x = np.arange(12.0).reshape(6, 2)
    z, adapted = speaker_zscores(x, np.array(["a", "a", "a", "b", "b", "c"]), min_clips=2)
    assert adapted.tolist() == [True] * 5 + [False]
    assert np.isnan(z[5]).all() and np.allclose(z[:3].mean(0), 0) and np.allclose(z[:3].std(0), 1)


def test_speaker_head_removes_speaker_offsets_one_file_still_works():
    x, y, s = features_corpus()
    make = lambda: RealSpeechClassifier(C=0.1, pitch_groups=False)  # noqa: E731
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


@pytest.mark.parametrize("model, groups", [("mlp", False), ("logistic", False), ("logistic", True)])
def test_save_load_roundtrip_without_pickle(tmp_path, model, groups):
    if groups:
        x, y, s = grouped_corpus(n_speakers=4, n_per=4)
    else:
        x, y, s = features_corpus(n_speakers=3, n_per=6)
    m = RealSpeechClassifier(features="hand", model=model, C=[0.03, 0.3], hidden=8, pitch_groups=groups,
                             seed=2).fit(x, y, s, classes=list(REAL_CLASSES))
    assert (m.norm_.gw is not None) == groups
    m.save(tmp_path / "m.npz", meta={"files": ["a", "b"]})
    with np.load(tmp_path / "m.npz", allow_pickle=False) as z:
        assert all(z[k].dtype.kind in "fiU" for k in z.files)
    back = RealSpeechClassifier.load(tmp_path / "m.npz")
    assert back.get_params() == m.get_params() and back.classes_ == m.classes_ and back.C_ == m.C_
    assert back.class_weight_ == m.class_weight_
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
        RealSpeechClassifier(pitch_groups=False).fit(x, y, s)


def test_shipped_model_loads_and_classifies_one_file():
    model = load_real_speech_classifier()
    assert model.classes_ == list(REAL_CLASSES)
    assert model.get_params()["features"] == "compare+hand" and model.one_file_features == "compare"
    assert model.mean_.shape == (N_COMPARE,)
    assert model.n_features_ == N_COMPARE + N_BEST + N_RELATIVE + N_VOICE
    assert model.meta_["corpus"] == "RAVDESS" and len(model.meta_["files"]) == 12 * 28
    assert model.norm_.gw is not None  # the pitch groups of the RAVDESS actors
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
    refit = fit_ravdess(root, actors=range(1, 13), augment=shipped.meta_["augment"], **shipped.get_params())
    assert refit.meta_["files"] == shipped.meta_["files"]
    assert refit.C_ == shipped.C_ and refit.class_weight_ == shipped.class_weight_
    for k, v in shipped.norm_.arrays().items():
        assert np.allclose(refit.norm_.arrays()[k], v, atol=1e-8), k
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
