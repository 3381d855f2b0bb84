"""Emotion classification from speech: features, the numpy SVM, persistence, Table I, the CLI."""

from __future__ import annotations

import h5py
import numpy as np
import pandas as pd
import pytest
from helpers import ROOT, SHARED

from animepipe.audio import Audio, write_wav
from animepipe.cli import main
from animepipe.config import load_config
from animepipe.emotion.classify import (
    EmotionClassifier,
    best_descriptors,
    calibrated_proba,
    describe,
    fisher_vector,
    paper_features,
    pitch_track,
    svc_decision,
)
from animepipe.emotion.table1 import (
    confusion_matrix,
    half_split,
    leave_one_speaker_out,
    parse_ravdess,
    ravdess_table,
    speaker_dependent,
    table1,
)
from animepipe.errors import InputError
from animepipe.vocab import EMOTIONS

RAVDESS = SHARED / "real" / "ravdess16k"
SR = 16000

# Synthetic "emotions": a voiced source whose pitch, level, spectral tilt and jitter differ by
# class, as acted emotions differ in prosody and voice quality.
_STYLE = {
    "neutral": dict(f0=120.0, gain=0.20, tilt=1.0, vib=0.00),
    "happy": dict(f0=190.0, gain=0.35, tilt=0.6, vib=0.06),
    "sad": dict(f0=100.0, gain=0.08, tilt=1.6, vib=0.01),
    "angry": dict(f0=160.0, gain=0.60, tilt=0.3, vib=0.03),
    "frustrated": dict(f0=140.0, gain=0.30, tilt=0.9, vib=0.10),
}


def synth_clip(emotion: str, rng: np.random.Generator, *, rate: int = SR,
               seconds: float | None = None) -> Audio:
    """A harmonic 'utterance' with syllable-like amplitude bursts and a little noise."""
    st = _STYLE[emotion]
    dur = seconds if seconds is not None else rng.uniform(1.2, 1.8)
    t = np.arange(int(dur * rate)) / rate
    f0 = st["f0"] * (1 + 0.04 * rng.standard_normal()) * (1 + st["vib"] * np.sin(2 * np.pi * 5.5 * t))
    phase = 2 * np.pi * np.cumsum(f0) / rate
    x = sum(np.sin(h * phase) / h ** (st["tilt"] + 0.5) for h in range(1, 30) if h * st["f0"] < rate / 2.2)
    env = np.clip(np.sin(2 * np.pi * rng.uniform(3.0, 4.0) * t + rng.uniform(0, np.pi)), 0, None) ** 0.5
    x = st["gain"] * (1 + 0.1 * rng.standard_normal()) * env * x / np.abs(x).max()
    x = x + 0.003 * rng.standard_normal(t.size)
    return Audio(x.astype(np.float32), rate)


def synth_corpus(n_per_class: int, *, seed: int = 0, emotions=EMOTIONS):
    rng = np.random.default_rng(seed)
    labels = [e for e in emotions for _ in range(n_per_class)]
    return [synth_clip(e, rng) for e in labels], labels


# ---------------------------------------------------------------------------------------------
# features


def test_paper_features_match_the_closed_form_cepstrum_of_an_echo():
    # x = d[n] + a d[n - D]: log|X| = log|1 + a e^{-jwD}|, whose real cepstrum is
    # (-1)^(k+1) a^k / (2k) at quefrency kD and zero elsewhere.
    a, delay = 0.5, 100
    x = np.zeros(4000)
    x[0], x[delay] = 1.0, a
    f = paper_features(x, n_cepstrum=500)
    assert f.shape == (503,)
    assert f[0] == pytest.approx(x.mean())
    assert f[1] == pytest.approx(x.var())
    assert f[2] == pytest.approx(np.sqrt(np.mean(x ** 2)))
    cep = f[3:]
    for k in (1, 2, 3, 4):
        assert cep[k * delay] == pytest.approx((-1) ** (k + 1) * a ** k / (2 * k), abs=1e-6)
    others = np.delete(cep, [0, 100, 200, 300, 400])
    assert np.abs(others).max() < 1e-6
    assert describe([Audio(x.astype(np.float32), SR)], n_cepstrum=50).stats.shape == (1, 53)


def test_features_resample_to_16k_and_average_channels():
    rng = np.random.default_rng(1)
    left, right = synth_clip("happy", rng, seconds=1.0), synth_clip("sad", rng, seconds=1.0)
    stereo48 = Audio(np.stack([left.samples, right.samples], 1), SR).resample(48000)
    mono16 = Audio(stereo48.samples.mean(axis=1), 48000).resample(SR)
    same = describe([mono16], n_cepstrum=100).stats
    assert np.array_equal(describe([stereo48], n_cepstrum=100).stats, same)
    assert not np.array_equal(describe([Audio(mono16.samples, 48000)], n_cepstrum=100).stats,
                              describe([mono16], n_cepstrum=100).stats)


@pytest.mark.parametrize("f0", [110.0, 230.0])
def test_pitch_track_finds_the_fundamental_and_rejects_noise(f0):
    t = np.arange(SR) / SR
    x = sum(np.sin(2 * np.pi * h * f0 * t) / h for h in range(1, 8))
    est, per = pitch_track(x)
    assert est.shape == per.shape == (SR // 160 + 1,)
    mid = slice(10, -10)
    assert np.median(np.abs(est[mid] / f0 - 1)) < 0.01
    assert per[mid].min() > 0.9
    _, per_noise = pitch_track(np.random.default_rng(0).standard_normal(SR))
    assert np.median(per_noise) < 0.4


def test_best_descriptors_shapes_and_pitch_statistic():
    rng = np.random.default_rng(2)
    low, high = synth_clip("sad", rng, seconds=1.5), synth_clip("happy", rng, seconds=1.5)
    s_low, fr_low = best_descriptors(low.samples.astype(np.float64))
    s_high, _ = best_descriptors(high.samples.astype(np.float64))
    assert s_low.shape == (410,) and np.all(np.isfinite(s_low))
    assert fr_low.ndim == 2 and fr_low.shape[1] == 40 and fr_low.shape[0] > 50
    # stats[380] is the mean voiced pitch in semitones re 100 Hz: sad ~100 Hz, happy ~190 Hz
    assert s_low[380] == pytest.approx(0.0, abs=1.5)
    assert s_high[380] == pytest.approx(12 * np.log2(1.9), abs=1.5)


def test_too_short_or_empty_audio_is_an_input_error():
    with pytest.raises(InputError, match="too short"):
        describe([Audio(np.zeros(100, np.float32), SR)])
    with pytest.raises(InputError, match="no audio"):
        describe([])


def test_fisher_vector_is_normalised_and_sees_the_component_shift():
    rng = np.random.default_rng(3)
    w, mu, var = np.array([0.5, 0.5]), np.array([[0.0, 0.0], [4.0, 4.0]]), np.ones((2, 2))
    a = fisher_vector(rng.standard_normal((500, 2)), w, mu, var)
    b = fisher_vector(rng.standard_normal((500, 2)) + [0.5, 0.0], w, mu, var)
    assert a.shape == (8,) and np.linalg.norm(a) == pytest.approx(1.0)
    # frames shifted in dimension 0 around component 0: that mean gradient turns positive
    assert b[0] > a[0] + 0.2


# ---------------------------------------------------------------------------------------------
# the numpy SVM is scikit-learn's


@pytest.mark.parametrize("method", ["temperature", "sigmoid"])
@pytest.mark.parametrize("kernel", ["linear", "rbf"])
@pytest.mark.parametrize("n_classes", [2, 4])
def test_numpy_decision_and_probabilities_equal_scikit_learn(kernel, n_classes, method):
    from sklearn.calibration import CalibratedClassifierCV
    from sklearn.model_selection import StratifiedKFold
    from sklearn.svm import SVC

    rng = np.random.default_rng(4)
    y = np.repeat(np.arange(n_classes), 15)
    x = rng.standard_normal((y.size, 6)) + y[:, None] * 0.8
    svc = SVC(kernel=kernel, C=1.0, gamma=0.3).fit(x, y)
    mine = svc_decision(x, support_vectors=svc.support_vectors_, dual_coef=svc.dual_coef_,
                        intercept=svc.intercept_, n_support=svc.n_support_, kernel=kernel, gamma=svc._gamma)
    assert np.allclose(mine, svc.decision_function(x), atol=1e-10)
    cal = CalibratedClassifierCV(SVC(kernel=kernel, gamma=0.3), method=method, ensemble=False,
                                 cv=StratifiedKFold(3, shuffle=True, random_state=0)).fit(x, y)
    (part,) = cal.calibrated_classifiers_
    est = part.estimator
    dec = svc_decision(x, support_vectors=est.support_vectors_, dual_coef=est.dual_coef_,
                       intercept=est.intercept_, n_support=est.n_support_, kernel=kernel, gamma=est._gamma)
    if method == "temperature":
        params = {"beta": np.array([part.calibrators[0].beta_])}
        # one monotone map: the most probable class is the SVM's decision
        top = dec.argmax(1) if n_classes > 2 else (dec >= 0).astype(int)
        assert np.array_equal(calibrated_proba(dec, params).argmax(1), top)
    else:
        params = {"a": np.array([c.a_ for c in part.calibrators]),
                  "b": np.array([c.b_ for c in part.calibrators])}
    p = calibrated_proba(dec, params)
    assert p.shape == (y.size, n_classes)
    assert np.allclose(p, cal.predict_proba(x), atol=1e-12)
    assert np.allclose(p.sum(1), 1.0)


# ---------------------------------------------------------------------------------------------
# the estimator


@pytest.fixture(scope="module")
def synthetic():
    audios, labels = synth_corpus(8, seed=5)
    return audios, labels, describe(audios, n_cepstrum=500)


def test_paper_classifier_learns_synthetic_emotions(synthetic):
    audios, labels, desc = synthetic
    train, test = half_split(labels, seed=0)
    model = EmotionClassifier(kernel="linear", n_cepstrum=500, seed=0)
    model.fit_descriptors(desc.subset(train), np.array(labels)[train])
    assert model.classes_ == list(EMOTIONS)
    pred = model.predict_descriptors(desc.subset(test))
    acc = np.mean(np.array(pred) == np.array(labels)[test])
    assert acc >= 0.9
    p = model.predict_proba_descriptors(desc.subset(test))
    assert p.shape == (len(test), 5) and np.allclose(p.sum(1), 1.0)
    # the probabilities rank the true class first where the prediction is right
    assert np.mean(p.argmax(1) == [EMOTIONS.index(labels[i]) for i in test]) == acc


def test_fit_on_audio_equals_fit_on_descriptors(synthetic):
    audios, labels, desc = synthetic
    a = EmotionClassifier(kernel="rbf", n_cepstrum=100, seed=3).fit(audios, labels)
    b = EmotionClassifier(kernel="rbf", n_cepstrum=100, seed=3).fit_descriptors(desc, labels)
    assert np.array_equal(a.predict_proba(audios[:5]), b.predict_proba_descriptors(desc.subset(range(5))))


@pytest.mark.parametrize("features", ["paper", "best"])
def test_save_load_roundtrip_is_exact_and_safe(tmp_path, synthetic, features):
    audios, labels, _ = synthetic
    spk = ["a" if i % 2 else "b" for i in range(len(labels))]
    kw = dict(C_grid=[1.0, 10.0], gamma_grid=[0.5, 1.0], n_components=4) if features == "best" else {}
    model = EmotionClassifier(kernel="rbf", features=features, seed=1, **kw).fit(audios, labels, speakers=spk)
    path = tmp_path / "svm.h5"
    model.save(path)
    back = EmotionClassifier.load(path)
    assert back.classes_ == model.classes_ and back.get_params() == model.get_params()
    assert back.best_params_ == model.best_params_
    for speakers in (None, spk[:20]):
        assert np.array_equal(back.predict_proba(audios[:20], speakers=speakers),
                              model.predict_proba(audios[:20], speakers=speakers))
        assert back.predict(audios[:20], speakers=speakers) == model.predict(audios[:20], speakers=speakers)
    # only numeric / string datasets and attributes: nothing that needs pickle to read
    with h5py.File(path) as f:
        kinds = []
        f.visititems(lambda _, obj: kinds.append(obj.dtype.kind) if isinstance(obj, h5py.Dataset) else None)
        assert set(kinds) <= {"f", "i"}
        assert {"support_vectors", "dual_coef", "intercept", "calib_beta", "scale", "min"} <= set(f)
        if features == "best":
            assert {"gmm_means", "gmm_vars", "gmm_weights", "frame_mean", "cv_results"} <= set(f)


def test_sigmoid_calibration_roundtrip(tmp_path, synthetic):
    _, labels, desc = synthetic
    model = EmotionClassifier(kernel="linear", calibration="sigmoid", seed=2).fit_descriptors(desc, labels)
    model.save(tmp_path / "m.h5")
    back = EmotionClassifier.load(tmp_path / "m.h5")
    with h5py.File(tmp_path / "m.h5") as f:
        assert f["calib_a"].shape == (5,) and "calib_beta" not in f
    assert np.array_equal(back.predict_proba_descriptors(desc), model.predict_proba_descriptors(desc))


def test_load_rejects_other_files(tmp_path):
    bad = tmp_path / "x.h5"
    with h5py.File(bad, "w") as f:
        f.attrs["format"] = "something else"
    with pytest.raises(InputError, match="not an animepipe"):
        EmotionClassifier.load(bad)
    (tmp_path / "t.h5").write_text("not hdf5")
    with pytest.raises(InputError, match="cannot read"):
        EmotionClassifier.load(tmp_path / "t.h5")


def test_fit_needs_two_clips_per_class(synthetic):
    audios, labels, desc = synthetic
    with pytest.raises(InputError, match="at least two clips"):
        EmotionClassifier().fit_descriptors(desc.subset([0, 1, 8]), [labels[0], labels[1], labels[8]])


def test_speaker_normalisation_removes_a_speaker_offset():
    # two "speakers" whose voices differ (one an octave higher): per-speaker normalisation
    # makes a model trained on one speaker work on the other
    rng = np.random.default_rng(6)
    emos = ("neutral", "happy", "sad", "angry")
    def speaker(shift):
        out, lab = [], []
        for e in emos:
            for _ in range(9):
                c = synth_clip(e, rng)
                out.append(Audio(np.interp(np.arange(0, c.samples.size, 1 / shift)[: c.samples.size],
                                           np.arange(c.samples.size), c.samples), SR))
                lab.append(e)
        return out, lab
    a_aud, a_lab = speaker(1.0)
    b_aud, b_lab = speaker(1.5)
    desc = describe(a_aud + b_aud, features="best")
    lab = np.array(a_lab + b_lab)
    spk = np.array(["a"] * len(a_lab) + ["b"] * len(b_lab))
    ev = {}
    for norm in (False, True):
        def make(norm=norm):
            return EmotionClassifier(kernel="rbf", features="best", speaker_norm=norm, n_components=4, seed=0)
        ev[norm] = leave_one_speaker_out(make, desc, lab, spk).accuracy
    assert ev[True] >= 0.8
    assert ev[True] > ev[False]


# ---------------------------------------------------------------------------------------------
# Table I and the protocols


def test_table1_layout_and_values(tmp_path, synthetic):
    from animepipe.emotion.table1 import plot_table1, write_table

    _, labels, _ = synthetic
    audios, _ = synth_corpus(8, seed=5)
    desc = describe(audios, n_cepstrum=200)
    table, half = table1(desc, labels, n_cepstra=(50, 200), kernels=("linear", "rbf"), seed=0)
    assert list(table.columns) == ["setting", "kernel", "n_cepstrum", "accuracy", "n_train", "n_test"]
    assert list(zip(table.setting, table.kernel, table.n_cepstrum)) == [
        (s, k, n) for s in ("training_set", "half_half") for k in ("linear", "rbf") for n in (50, 200)]
    assert table[table.setting == "half_half"].n_test.unique().tolist() == [20]
    lin = table[(table.setting == "training_set") & (table.kernel == "linear") & (table.n_cepstrum == 200)]
    assert lin.accuracy.iloc[0] == 1.0  # the paper: 100% on the training set with the linear kernel
    assert half[("linear", 200)].accuracy >= 0.9
    write_table(table, tmp_path / "t.tsv")
    plot_table1(table, tmp_path / "t.png")
    back = pd.read_csv(tmp_path / "t.tsv", sep="\t")
    assert np.allclose(back.accuracy, table.accuracy, atol=1e-6)
    assert (tmp_path / "t.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_half_split_is_stratified_and_deterministic():
    labels = ["a"] * 5 + ["b"] * 8 + ["c"] * 2
    tr, te = half_split(labels, seed=7)
    tr2, _ = half_split(labels, seed=7)
    assert np.array_equal(tr, tr2)
    assert sorted(np.concatenate([tr, te])) == list(range(15))
    lab = np.array(labels)
    assert [int(np.sum(lab[tr] == c)) for c in "abc"] == [3, 4, 1]
    assert [int(np.sum(lab[te] == c)) for c in "abc"] == [2, 4, 1]


def test_confusion_matrix_counts():
    cm = confusion_matrix(["a", "a", "b", "c"], ["a", "b", "b", "a"], ["a", "b", "c"])
    assert cm.to_numpy().tolist() == [[1, 1, 0], [0, 1, 0], [1, 0, 0]]
    assert cm.index.name == "true"


def test_parse_ravdess_names():
    assert parse_ravdess("03-01-05-02-01-02-12.flac") == {"emotion": "angry", "intensity": 2, "sentence": 1,
                                                          "repetition": 2, "actor": 12}
    with pytest.raises(InputError):
        parse_ravdess("03-01-09-01-01-01-01.flac")


@pytest.mark.skipif(not RAVDESS.is_dir(), reason=f"RAVDESS not found at {RAVDESS}")
def test_ravdess_two_actors_best_beats_chance():
    from animepipe.audio import read_audio

    tab = ravdess_table(RAVDESS, actors=[1, 2], emotions=("neutral", "happy", "sad", "angry"))
    assert len(tab) == 56 and set(tab.actor) == {1, 2}
    # one sentence only, to keep the test short
    tab = tab[tab.sentence == 1].reset_index(drop=True)
    audios = [read_audio(p) for p in tab.path]
    labels, spk = list(tab.emotion), [f"a{a}" for a in tab.actor]
    best = describe(audios, features="best")

    def make():
        return EmotionClassifier(kernel="rbf", features="best", n_components=4, seed=0, C=10.0)

    r = speaker_dependent(make, best, labels, spk, seed=0)
    assert r.folds[0]["n_test"] == 14 and r.confusion().to_numpy().sum() == 14
    assert r.accuracy >= 0.5  # chance is 0.25


# ---------------------------------------------------------------------------------------------
# the command line


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    """A session sheet and R/audio/{utt}.wav of synthetic clips (train and heldout)."""
    d = tmp_path_factory.mktemp("classify_corpus")
    audios, labels = synth_corpus(6, seed=9)
    rows = []
    (d / "audio").mkdir()
    for i, (a, e) in enumerate(zip(audios, labels)):
        utt = f"u{i:02d}_{e}"
        write_wav(d / "audio" / f"{utt}.wav", a)
        rows.append({"utterance": utt, "sentence": f"s{i % 6}", "transcript": "hello there", "emotion": e,
                     "take": 1, "split": "heldout" if i % 6 == 5 else "train"})
    pd.DataFrame(rows).to_csv(d / "sessions.tsv", sep="\t", index=False)
    return d


def test_cli_fit_classify_and_table1(corpus, tmp_path, capsys):
    cfg = ROOT / "config" / "config.yaml"
    model = tmp_path / "models" / "svm.h5"
    rc = main(["classify-fit", "--config", str(cfg), "--sheet", str(corpus / "sessions.tsv"),
               "--audio-dir", str(corpus / "audio"), "-o", str(model)])
    assert rc == 0 and model.exists()
    assert "25 training clips" in capsys.readouterr().out
    m = EmotionClassifier.load(model)
    assert m.features == "paper" and m.kernel == "linear" and m.n_cepstrum == 500

    heldout = sorted((corpus / "audio").glob("u*5_*.wav"))
    probs = tmp_path / "probs.tsv"
    assert main(["classify", "--model", str(model), *map(str, heldout), "-o", str(probs)]) == 0
    df = pd.read_csv(probs, sep="\t")
    assert list(df.columns) == ["file", "emotion"] + [f"p_{e}" for e in EMOTIONS]
    assert np.allclose(df[[f"p_{e}" for e in EMOTIONS]].sum(axis=1), 1.0, atol=1e-5)
    truth = [p.stem.split("_", 1)[1] for p in heldout]
    assert np.mean(df.emotion == truth) >= 0.8
    assert main(["classify", "--model", str(model), str(heldout[0])]) == 0
    assert capsys.readouterr().out.startswith("file\temotion\tp_neutral")

    out = tmp_path / "classify"
    rc = main(["table1", "--config", str(cfg), "--sheet", str(corpus / "sessions.tsv"),
               "--audio-dir", str(corpus / "audio"), "-o", str(out / "table1.tsv"), "--plot",
               str(out / "table1.png"), "--confusion", str(out / "confusion.tsv")])
    assert rc == 0
    t = pd.read_csv(out / "table1.tsv", sep="\t")
    assert len(t) == 16 and set(t.n_cepstrum) == {50, 100, 500, 1000}
    cm = pd.read_csv(out / "confusion.tsv", sep="\t", index_col=0)
    assert list(cm.index) == list(EMOTIONS) and cm.to_numpy().sum() == 15
    assert (out / "confusion.png").exists() and (out / "table1.png").exists()


def test_cli_missing_audio_exits_2_without_output(corpus, tmp_path, capsys):
    audio = tmp_path / "audio"
    audio.mkdir()
    for p in sorted((corpus / "audio").glob("*.wav"))[1:]:  # u00 (a training clip) is missing
        (audio / p.name).write_bytes(p.read_bytes())
    out = tmp_path / "svm.h5"
    rc = main(["classify-fit", "--config", str(ROOT / "config" / "config.yaml"), "--sheet",
               str(corpus / "sessions.tsv"), "--audio-dir", str(audio), "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "audio file missing" in err and err.count("\n") == 1
    assert not out.exists() and list(tmp_path.glob(".svm*")) == []
    rc = main(["classify", "--model", str(tmp_path / "none.h5"), str(next(audio.glob("*.wav")))])
    assert rc == 2


def test_config_section_and_schema(tmp_path):
    cfg = load_config(ROOT / "config" / "config.yaml")
    m = EmotionClassifier.from_config(cfg["classify"], seed=cfg["seed"])
    assert (m.kernel, m.features, m.n_cepstrum, m.C, m.gamma, m.speaker_norm) == ("linear", "paper", 500, 1.0,
                                                                                   "scale", False)
    b = EmotionClassifier.from_config(cfg["classify"], seed=cfg["seed"], preset="best")
    assert (b.kernel, b.features, b.speaker_norm) == ("rbf", "best", True) and b.C_grid
    text = (ROOT / "config" / "config.yaml").read_text().replace("  kernel: linear\n", "  kernel: poly\n", 1)
    (tmp_path / "c.yaml").write_text(text)
    with pytest.raises(InputError, match="classify/kernel"):
        load_config(tmp_path / "c.yaml")


@pytest.fixture(scope="session")
def tiny_session(simulated_session):
    """The simulator's tiny capture session (48 kHz WAVs beside sessions.tsv)."""
    return simulated_session(seed=2005)


def test_simulated_session_fit_classify_and_table1(tiny_session, tmp_path):
    sheet = tiny_session / "sessions.tsv"
    cfg = ROOT / "config" / "config.yaml"
    model = tmp_path / "svm.h5"
    # the capture WAVs are 48 kHz; the classifier resamples to 16 kHz itself
    assert main(["classify-fit", "--config", str(cfg), "--sheet", str(sheet), "--audio-dir",
                 str(tiny_session), "-o", str(model)]) == 0
    df = pd.read_csv(sheet, sep="\t")
    held = [str(tiny_session / f"{u}.wav") for u in df.utterance[df.split == "heldout"]]
    assert main(["classify", "--model", str(model), *held, "-o", str(tmp_path / "p.tsv")]) == 0
    p = pd.read_csv(tmp_path / "p.tsv", sep="\t")
    assert len(p) == len(held) and set(p.emotion) <= set(EMOTIONS)
    assert np.allclose(p.filter(like="p_").sum(axis=1), 1.0, atol=1e-5)
    out = tmp_path / "classify"
    assert main(["table1", "--config", str(cfg), "--sheet", str(sheet), "--audio-dir", str(tiny_session),
                 "-o", str(out / "table1.tsv"), "--plot", str(out / "table1.png"), "--confusion",
                 str(out / "confusion.tsv")]) == 0
    t = pd.read_csv(out / "table1.tsv", sep="\t")
    lin = t[(t.setting == "training_set") & (t.kernel == "linear")]
    assert lin.accuracy.tolist() == [1.0] * 4  # the paper: 94-100 % on the training set
    n_test = sum(c // 2 for c in df.emotion.value_counts())
    assert t[t.setting == "half_half"].n_test.unique().tolist() == [n_test]


def test_loaded_descriptor_frames_share_one_array(tmp_path, synthetic):
    audios, _, _ = synthetic
    desc = describe(audios[:6], features="best")
    desc.save(tmp_path / "d.npz")
    back = type(desc).load(tmp_path / "d.npz")
    bases = {id(f.base) for f in back.frames}
    # views of one array: memory is the frames' total, not clips x total
    assert len(bases) == 1 and all(f.base is not None for f in back.frames)
    assert sum(f.nbytes for f in back.frames) == back.frames[0].base.nbytes
    for a, b in zip(desc.frames, back.frames):
        assert np.array_equal(a, b)
