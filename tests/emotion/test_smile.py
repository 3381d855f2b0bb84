"""openSMILE ComParE functionals of the speech region, and the classifier's fit in the row space."""

from __future__ import annotations

import numpy as np
import pytest

from animepipe.emotion.real import REAL_CLASSES, RealSpeechClassifier, _row_basis
from animepipe.emotion.smile import COMPARE_PITCH, N_COMPARE, compare_features, compare_names, speech_region

SR = 16000


def voice(f0: float, *, seconds: float = 1.0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * SR)) / SR
    ph = 2 * np.pi * np.cumsum(f0 * (1 + 0.08 * np.sin(2 * np.pi * 0.9 * t))) / SR
    x = sum(np.sin(h * ph) / h for h in range(1, 20))
    env = np.clip(np.sin(2 * np.pi * 3.0 * t), 0, None) ** 0.5
    return 0.3 * env * x / np.abs(x).max() + 1e-3 * rng.standard_normal(t.size)


def test_compare_features_are_the_named_functionals_and_deterministic():
    x = voice(150.0)
    f = compare_features(x)
    assert f.shape == (N_COMPARE,) and f.dtype == np.float64 and np.all(np.isfinite(f))
    assert np.array_equal(f, compare_features(x.copy()))
    names = compare_names()
    assert len(names) == N_COMPARE and names[COMPARE_PITCH] == "F0final_sma_posamean"
    # the pitch column follows the voice: about 150 Hz (the glide is +-8 %)
    assert 130.0 < f[COMPARE_PITCH] < 175.0, f[COMPARE_PITCH]
    assert compare_features(voice(250.0))[COMPARE_PITCH] > 200.0


def test_silence_around_the_speech_changes_little():
    """RAVDESS clips carry a second of silence, conversation cuts none: the region is the same."""
    x = voice(150.0, seconds=1.2)
    rng = np.random.default_rng(1)
    pad = np.concatenate([1e-4 * rng.standard_normal(SR), x, 1e-4 * rng.standard_normal(SR)])
    assert abs(speech_region(pad).size - speech_region(x).size) < 0.05 * SR
    names = compare_names()
    col = names.index("pcm_RMSenergy_sma_percentile1.0")
    a, b = compare_features(x), compare_features(pad)
    assert abs(b[col] - a[col]) <= 0.05 * abs(a[col]) + 1e-6, (a[col], b[col])
    # the whole padded clip (what openSMILE alone measures) puts the 1st energy percentile in the
    # silence: what the region avoids
    import opensmile

    whole = opensmile.Smile(feature_set=opensmile.FeatureSet.ComParE_2016,
                            feature_level=opensmile.FeatureLevel.Functionals).process_signal(
        pad.astype(np.float32), SR).to_numpy()[0]
    assert whole[col] < 0.2 * a[col]


def _smile_reference(seg: np.ndarray) -> np.ndarray:
    import opensmile

    return opensmile.Smile(feature_set=opensmile.FeatureSet.ComParE_2016,
                           feature_level=opensmile.FeatureLevel.Functionals).process_signal(
        np.ascontiguousarray(seg, dtype=np.float32), SR).to_numpy(dtype=np.float64)[0]


def test_the_direct_driver_equals_opensmile_smile():
    """``compare_features`` drives openSMILE's library without ``import opensmile`` (a second of
    pandas/audinterface): bit-identical to ``opensmile.Smile`` on a synthetic and a real clip."""
    import sys

    from helpers import SHARED

    from animepipe.audio import read_audio

    clips = [voice(180.0, seconds=1.5)]
    ravdess = SHARED / "real" / "ravdess16k" / "Actor_03"  # also the real clip when it is here
    if ravdess.is_dir():
        clips.append(read_audio(sorted(ravdess.glob("*.flac"))[7]).mono().samples)
    for x in clips:
        seg = speech_region(np.asarray(x, dtype=np.float64))
        ref = np.nan_to_num(_smile_reference(seg), nan=0.0, posinf=0.0, neginf=0.0)
        assert np.array_equal(compare_features(x), ref)
    import opensmile

    assert compare_names() == list(opensmile.Smile(feature_set=opensmile.FeatureSet.ComParE_2016,
                                                   feature_level=opensmile.FeatureLevel.Functionals)
                                   .feature_names)
    assert "animepipe._opensmile_lib" in sys.modules


def test_short_clip_still_describes():
    f = compare_features(voice(200.0, seconds=0.15))
    assert f.shape == (N_COMPARE,) and np.all(np.isfinite(f))


def wide_corpus(n_speakers=4, n_per=5, d=800, seed=0):
    rng = np.random.default_rng(seed)
    pattern = rng.standard_normal((len(REAL_CLASSES), d))
    x, y, s = [], [], []
    for k in range(n_speakers):
        off = rng.standard_normal(d)
        for c, name in enumerate(REAL_CLASSES):
            for _ in range(n_per):
                x.append(pattern[c] + off + rng.standard_normal(d))
                y.append(name)
                s.append(f"spk{k}")
    return np.array(x), np.array(y, dtype=object), np.array(s, dtype=object)


def test_row_space_fit_equals_the_plain_fit():
    """More features than clips: the fit in the span of the rows is the plain L2 logistic regression."""
    from sklearn.linear_model import LogisticRegression

    x, y, s = wide_corpus()
    z = (x - x.mean(0)) / x.std(0)
    assert _row_basis(z).shape == (len(z) - 1, z.shape[1])  # centred: rank n - 1
    assert _row_basis(z[:, :10]) is None
    m = RealSpeechClassifier(C=0.01, class_weight=None, pitch_groups=False, z_clip=None)
    m.classes_ = list(REAL_CLASSES)
    yi = np.array([m.classes_.index(v) for v in y])
    (w, b), = m._fit_head(z, yi, 0.01, None, basis=_row_basis(z))
    ref = LogisticRegression(C=0.01, max_iter=5000, tol=1e-10).fit(z, yi)
    # equal to the solver tolerance (the head uses the default tol 1e-4)
    assert np.allclose(w, ref.coef_.T, atol=2e-3 * np.abs(ref.coef_).max())
    assert np.allclose(b, ref.intercept_, atol=1e-3)


def test_z_clip_bounds_what_a_near_constant_feature_does():
    x, y, s = wide_corpus(d=40)
    x[:, 0] = 1.0 + 1e-9 * np.arange(len(x))  # nearly constant in training
    new = x[:3].copy()
    new[:, 0] = 2.0  # a new clip: z about 1e8 unclipped
    for clip in (None, 5.0):
        m = RealSpeechClassifier(C=0.1, pitch_groups=False, z_clip=clip).fit(x, y, s,
                                                                             classes=list(REAL_CLASSES))
        z = m._clip(m.norm_(new))
        assert (np.abs(z[:, 0]).max() > 1e6) if clip is None else (np.abs(z).max() <= 5.0)
    assert m.get_params()["z_clip"] == 5.0
    with pytest.raises(ValueError, match="features"):
        RealSpeechClassifier(features="mfcc")


def test_heads_read_their_own_part_of_compare_plus_hand():
    from animepipe.emotion.features import N_BEST, N_RELATIVE, N_VOICE
    from animepipe.emotion.real import feature_columns, shipped_params

    n_hand = N_BEST + N_RELATIVE + N_VOICE
    assert feature_columns("compare+hand", "hand") == slice(N_COMPARE, N_COMPARE + n_hand)
    assert feature_columns("compare+hand", None) == slice(None)
    with pytest.raises(ValueError, match="cannot read"):
        feature_columns("hand", "compare")
    x, y, s = wide_corpus(n_speakers=4, n_per=3, d=N_COMPARE + n_hand)
    x[:, COMPARE_PITCH] = np.repeat([120.0, 220.0, 125.0, 230.0], 12) + np.arange(48) % 3
    m = RealSpeechClassifier(**shipped_params("compare"), C=0.1, min_speaker_clips=4).fit(
        x, y, s, classes=list(REAL_CLASSES))
    assert m.layers_["one_file"][0][0].shape == (N_COMPARE, 4)
    assert m.layers_["speaker"][0][0].shape == (n_hand, 4)
    assert m.norm_.gw is not None  # pitch groups on the ComParE pitch column
    other = x.copy()
    other[:, N_COMPARE:] = 0.0  # the hand part: the one-file answer does not read it
    assert np.array_equal(m.predict_proba_features(other), m.predict_proba_features(x))
    batch = m.predict_proba_features(x, speakers=s)
    assert not np.allclose(m.predict_proba_features(other, speakers=s), batch)
    with pytest.raises(ValueError, match="columns"):
        RealSpeechClassifier(**shipped_params("compare")).fit(x[:, :100], y, s)


def test_compare_plus_hand_shares_one_analysis_and_equals_the_two_apart():
    from animepipe.audio import Audio
    from animepipe.emotion.real import describe_real

    clips = [Audio(voice(f0, seed=i).astype(np.float32), SR) for i, f0 in enumerate((120.0, 210.0))]
    both = describe_real(clips, features="compare+hand")
    assert np.array_equal(both, np.hstack([describe_real(clips, features="compare"),
                                           describe_real(clips, features="hand")]))


def test_a_model_of_another_feature_version_refuses_in_one_line(tmp_path, capsys):
    import json

    from animepipe.audio import Audio, write_wav
    from animepipe.cli import main
    from animepipe.errors import InputError

    x, y, s = wide_corpus(d=20)
    RealSpeechClassifier(features="hand", pitch_groups=False).fit(x, y, s).save(tmp_path / "m.npz")
    with np.load(tmp_path / "m.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    info = json.loads(str(arrays["info"]))
    info["feature_version"] = 2  # the hand-written features alone, before openSMILE
    arrays["info"] = np.array(json.dumps(info))
    np.savez(tmp_path / "old.npz", **arrays)
    with pytest.raises(InputError, match="feature version 2.*refit it"):
        RealSpeechClassifier.load(tmp_path / "old.npz")
    write_wav(tmp_path / "c.wav", Audio(voice(150.0).astype(np.float32), SR))
    assert main(["emotion-real", "--model", str(tmp_path / "old.npz"), str(tmp_path / "c.wav")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "old.npz" in err[0] and "refit it" in err[0]
