"""Emotion mapping (paper section 5): style/content split, RBF maps, applying, I/O and the CLI.

On the synthetic emotion corpus (:func:`synthetic.emotion_corpus`) the answer is known. The
maps' scoring is tested in ``tests/evaluation/test_emotion_scores.py``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from synthetic import EMOTION_HELD, EMOTION_RATE, emotion_corpus

from animepipe.cli import main
from animepipe.dtw import dtw
from animepipe.emotion.maps import (
    EmotionMapper,
    RBFMap,
    StyleContentSplit,
    annotate,
    mapper_from_config,
    training_sets,
)
from animepipe.errors import InputError
from animepipe.evaluation.emotion_map import aligned_error, evaluate_maps
from animepipe.track import Track
from animepipe.vocab import EMOTIONS

HELD = EMOTION_HELD
RATE = EMOTION_RATE


@pytest.fixture(scope="module")
def corpus():
    return emotion_corpus()


@pytest.fixture(scope="module")
def mapper(corpus):
    train = {s: d for s, d in corpus.items() if s not in HELD}
    return EmotionMapper(n_centres=120).fit(train)


def _errors(mapper, corpus, sentences):
    mapped, unmapped = [], []
    for s in sentences:
        for a in EMOTIONS:
            for b in EMOTIONS:
                if a == b:
                    continue
                ta, tb = corpus[s][a][0], corpus[s][b][0]
                out = mapper.apply(ta, source=a, target=b)
                idx = ta.index(mapper.names_)
                xa = ta.markers[:, idx].reshape(ta.n_frames, -1)
                xb = tb.markers[:, idx].reshape(tb.n_frames, -1)
                _, path = dtw(mapper.split_.speech_features(xa), mapper.split_.speech_features(xb))
                mapped.append(aligned_error(out.markers[:, idx], tb.markers[:, idx], path))
                unmapped.append(aligned_error(ta.markers[:, idx], tb.markers[:, idx], path))
    return np.array(mapped), np.array(unmapped)


# ----------------------------------------------------------------------------- split
def test_split_finds_the_emotion_offsets_as_style_components(mapper):
    split = mapper.split_
    # Five emotion offsets span four directions; three speech sources.
    assert split.n_components_ == 7
    assert split.is_emotion_.sum() == 4
    crit = split.criterion_
    assert np.all(np.diff(crit) <= 0), "components are ordered by decreasing criterion"
    assert crit[split.is_emotion_].min() > 100 * crit[~split.is_emotion_].max()
    # The speech components carry the big lip motion, the emotion ones the small offsets.
    power = np.sum(split.mixing_ ** 2, axis=0)
    assert power[~split.is_emotion_].min() > power[split.is_emotion_].max()
    table = split.table()
    assert [r["role"] for r in table] == ["emotion"] * 4 + ["speech"] * 3


def test_split_transform_roundtrip_and_fixed_n_emotion(corpus):
    x = [corpus[s][e][0].flat()[:, 9:] for s in ("s0", "s1") for e in EMOTIONS]
    sents = [s for s in ("s0", "s1") for _ in EMOTIONS]
    emos = [e for _ in ("s0", "s1") for e in EMOTIONS]
    split = StyleContentSplit(n_emotion=2, seed=1).fit(x, sentences=sents, emotions=emos)
    assert split.is_emotion_.sum() == 2 and split.is_emotion_[:2].all()
    u = split.transform(x[0])
    all_u = np.concatenate([split.transform(xi) for xi in x])
    np.testing.assert_allclose(np.std(all_u, axis=0), 1, rtol=0.05)
    # 99.9% of the variance is kept: reconstruction error is at the noise level (0.1 mm).
    assert np.sqrt(np.mean((split.inverse_transform(u) - x[0]) ** 2)) < 0.25
    with pytest.raises(ValueError, match="two or more emotions"):
        StyleContentSplit().fit(x[:1], sentences=sents[:1], emotions=emos[:1])


# ------------------------------------------------------------------------------- RBF
def test_rbf_interpolates_its_centres_with_closest_pair_width():
    rng = np.random.default_rng(3)
    x = rng.uniform(-1, 1, size=(60, 2))
    y = np.c_[np.sin(2 * x[:, 0]), x[:, 1] ** 2]
    for linear in RBFMap.LINEAR:
        m = RBFMap(n_centres=250, linear=linear).fit(x, y)  # fewer samples than centres: all kept
        assert len(m.centres_) == 60
        d = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1))
        assert m.width_ == pytest.approx(d[np.triu_indices(60, 1)].min())
        # Every sample is its own centre: the map interpolates it.
        which = np.argmin(((m.centres_[:, None] - x[None]) ** 2).sum(-1), axis=1)
        assert sorted(which) == list(range(60))
        np.testing.assert_allclose(m.centres_, x[which], atol=1e-12)
        np.testing.assert_allclose(m.predict(m.centres_), y[which], atol=1e-6)
    # Far from every centre the paper's map (eq. 7) is the identity.
    paper = RBFMap(linear="none", clip=False).fit(x, y)
    far = np.array([[50.0, -40.0]])
    np.testing.assert_allclose(paper.predict(far), far)
    # With clipping the change far away is the change at the nearest training range corner.
    clipped = RBFMap(linear="full").fit(x, y)
    corner = np.clip(far, x.min(axis=0), x.max(axis=0))
    np.testing.assert_allclose(clipped.predict(far) - far, clipped.predict(corner) - corner)


def test_rbf_kmeans_reduces_to_n_centres_and_linear_terms_carry_shift_and_gain():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(2000, 3))
    shift = np.array([2.0, -1.0, 0.5])
    q = rng.normal(size=(200, 3)) * 0.8  # new points between the centres
    m = RBFMap(n_centres=250, seed=0, linear="diagonal").fit(x, 1.5 * x + shift)
    assert m.centres_.shape == (250, 3) and m.coef_.shape == (250, 3)
    np.testing.assert_allclose(m.predict(q), 1.5 * q + shift, atol=1e-3)
    off = RBFMap(n_centres=250, seed=0).fit(x, x + shift)  # default: offset
    np.testing.assert_allclose(off.linear_[-1], shift, atol=1e-12)
    np.testing.assert_allclose(off.predict(q), q + shift, atol=1e-3)
    # The paper's map (eq. 7) only corrects near its centres: between them it falls short.
    paper = RBFMap(n_centres=250, seed=0, linear="none").fit(x, x + shift)
    assert np.abs(paper.predict(q) - (q + shift)).mean() > 100 * np.abs(off.predict(q) - (q + shift)).mean()
    again = RBFMap(n_centres=250, seed=0).fit(x, x + shift)
    np.testing.assert_array_equal(again.coef_, off.coef_)  # fixed seed: same model
    lin, rbf = off.parts(q)
    np.testing.assert_allclose(lin + rbf, off.change(q))
    with pytest.raises(ValueError, match="linear"):
        RBFMap(linear="cubic")


def test_wide_regularised_rbf_learns_a_smooth_change_from_noisy_samples():
    rng = np.random.default_rng(5)
    x = rng.uniform(-2, 2, size=(3000, 2))
    change = np.c_[np.sin(1.5 * x[:, 0]), 0.5 * x[:, 1] ** 2]
    y = x + change + rng.normal(size=x.shape) * 0.5  # noisy targets, as aligned frames are
    q = rng.uniform(-1.8, 1.8, size=(500, 2))
    want = np.c_[np.sin(1.5 * q[:, 0]), 0.5 * q[:, 1] ** 2]
    err = {}
    for name, kw in {"closest": {}, "wide": {"width_scale": 16.0, "ridge": 1.0}}.items():
        m = RBFMap(n_centres=250, seed=0, **kw).fit(x, y)
        lin, rbf = m.parts(q)
        err[name] = np.sqrt(np.mean((lin + rbf - want) ** 2))
        if name == "wide":
            assert np.sqrt(np.mean(rbf ** 2)) > 0.3  # the kernels carry the change, not the offset
    # The closest-pair width is so local that between centres the map is the offset alone.
    assert err["wide"] < 0.5 * err["closest"], err


# ------------------------------------------------------------------- mapping quality
def test_maps_move_heldout_motion_towards_the_target_emotion(mapper, corpus):
    assert set(mapper.maps_) == {(a, b) for a in EMOTIONS for b in EMOTIONS if a != b}
    mapped, unmapped = _errors(mapper, corpus, HELD)
    assert np.all(mapped < unmapped)
    assert mapped.mean() / unmapped.mean() < 0.3


def test_maps_work_when_emotion_also_changes_articulation_gain():
    gain = dict(zip(EMOTIONS, [1.0, 1.2, 0.8, 1.3, 1.0]))
    corpus = emotion_corpus(seed=5, gain=gain)
    train = {s: d for s, d in corpus.items() if s not in HELD}
    m = EmotionMapper(n_centres=120).fit(train)
    assert 4 <= m.split_.is_emotion_.sum() < m.split_.n_components_
    mapped, unmapped = _errors(m, corpus, HELD)
    assert np.all(mapped < unmapped)
    assert mapped.mean() / unmapped.mean() < 0.5


# --------------------------------------------------------------------------- applying
def test_apply_keeps_head_speech_and_gaps(mapper, corpus):
    t = corpus["s5"]["neutral"][0]
    t = t.with_markers(t.markers.copy())
    t.markers[10:14, 5] = np.nan
    out = mapper.apply(t, source="neutral", target="happy")
    head = t.index("head")
    np.testing.assert_array_equal(out.markers[:, head], t.markers[:, head])
    np.testing.assert_array_equal(out.head, t.head)
    assert np.isnan(out.markers[10:14, 5]).all() and not np.isnan(np.delete(out.markers, 5, axis=1)).any()
    idx = t.index(mapper.names_)
    x0 = np.nan_to_num(t.markers[:, idx].reshape(t.n_frames, -1))
    x1 = np.nan_to_num(out.markers[:, idx].reshape(t.n_frames, -1))
    s0, s1 = mapper.split_.speech(x0), mapper.split_.speech(x1)
    np.testing.assert_allclose(s1[14:], s0[14:], atol=1e-8)  # speech components untouched
    assert out.meta["emotion"] == "happy" and out.meta["emotion_map"]["source"] == "neutral"
    assert t.meta["emotion"] == "neutral"  # input not modified


def test_intensity_scales_the_change(mapper, corpus):
    t = corpus["s6"]["sad"][0]
    full = mapper.apply(t, source="sad", target="angry")
    half = mapper.apply(t, source="sad", target="angry", intensity=0.5)
    none = mapper.apply(t, source="sad", target="angry", intensity=0.0)
    np.testing.assert_allclose(none.markers, t.markers)
    np.testing.assert_allclose(half.markers - t.markers, 0.5 * (full.markers - t.markers), atol=1e-9)
    assert np.abs(full.markers - t.markers).max() > 1.0
    with pytest.raises(ValueError, match="intensity"):
        mapper.apply(t, source="sad", target="angry", intensity=1.5)


def test_spans_change_emotion_within_a_motion_with_a_blend(mapper, corpus):
    t = corpus["s5"]["neutral"][0]  # 1.6 s at 50 Hz
    full = mapper.apply(t, source="neutral", target="angry")
    out = mapper.apply(t, source="neutral", spans=[(0.8, 10.0, "angry", 1.0)])
    frac = np.array([np.sum((o - s) * (f - s)) / np.sum((f - s) ** 2)
                     for o, s, f in zip(out.markers, t.markers, full.markers)])
    times = t.times
    np.testing.assert_allclose(frac[times < 0.6], 0.0, atol=1e-9)
    np.testing.assert_allclose(frac[times > 1.0], 1.0, atol=1e-9)
    ramp = frac[(times >= 0.6) & (times <= 1.0)]
    assert np.all(np.diff(ramp) >= -1e-12) and 0.3 < frac[np.argmin(np.abs(times - 0.8))] < 0.7
    rising = times[(frac > 0.01) & (frac < 0.99)]
    assert 0.2 <= rising[-1] - rising[0] + 1 / RATE <= 0.4  # blend over about 0.3 s
    w = mapper.emotion_weights(t.n_frames, RATE, source="neutral", target=None, intensity=0.5,
                               spans=[(0.0, 0.8, "happy", 1.0), (0.8, 1.6, "sad", 0.6)])
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    assert w[0, EMOTIONS.index("happy")] == pytest.approx(0.5)
    assert w[-1, EMOTIONS.index("sad")] == pytest.approx(0.3)
    with pytest.raises(ValueError, match="not both"):
        mapper.apply(t, source="neutral", target="sad", spans=[(0, 1, "sad", 1.0)])
    with pytest.raises(ValueError, match="unknown emotion"):
        mapper.apply(t, source="neutral", target="bored")


def test_same_emotion_is_the_identity(mapper, corpus):
    t = corpus["s6"]["happy"][0]
    np.testing.assert_allclose(mapper.apply(t, source="happy", target="happy").markers, t.markers)


# ------------------------------------------------------------------------------- I/O
def test_save_load_roundtrip(mapper, corpus, tmp_path):
    mapper.save(tmp_path / "maps.h5")
    back = EmotionMapper.load(tmp_path / "maps.h5")
    assert back.names_ == mapper.names_ and back.sentences_ == mapper.sentences_
    t = corpus["s6"]["frustrated"][0]
    spans = [(0.0, 0.7, "sad", 1.0), (0.7, 2.0, "happy", 0.8)]
    np.testing.assert_array_equal(back.apply(t, source="frustrated", spans=spans).markers,
                                  mapper.apply(t, source="frustrated", spans=spans).markers)
    np.testing.assert_array_equal(back.split_.is_emotion_, mapper.split_.is_emotion_)
    assert not list(tmp_path.glob(".*tmp*"))
    (tmp_path / "bad.h5").write_bytes(b"not hdf5")
    with pytest.raises(InputError, match="cannot read"):
        EmotionMapper.load(tmp_path / "bad.h5")
    t.save(tmp_path / "track.h5")
    with pytest.raises(InputError, match="not an animepipe emotion map"):
        EmotionMapper.load(tmp_path / "track.h5")


def test_missing_pair_and_missing_markers_are_reported(corpus):
    part = {"s0": {e: corpus["s0"][e] for e in ("neutral", "happy")}}
    with pytest.raises(ValueError, match="both"):
        EmotionMapper(n_centres=20).fit(part)
    m = EmotionMapper(emotions=("neutral", "happy"), n_centres=20).fit(
        {s: {e: corpus[s][e] for e in ("neutral", "happy")} for s in ("s0", "s1")})
    assert set(m.maps_) == {("neutral", "happy"), ("happy", "neutral")}
    t = corpus["s2"]["neutral"][0].select(corpus["s2"]["neutral"][0].names[:-1])
    with pytest.raises(InputError, match="lacks face marker"):
        m.apply(t, source="neutral", target="happy")


# ------------------------------------------------------------------------------- CLI
def _write_session(corpus, folder):
    rows, paths = [], []
    for s, by_emotion in corpus.items():
        for e, takes in by_emotion.items():
            for t in takes:
                rows.append({"utterance": t.meta["utterance"], "sentence": s, "transcript": "a b c",
                             "emotion": e, "take": 1, "split": t.meta["split"]})
                p = folder / "tracks" / f"{t.meta['utterance']}.h5"
                t.save(p)
                paths.append(str(p))
    pd.DataFrame(rows).to_csv(folder / "sessions.tsv", sep="\t", index=False)
    return folder / "sessions.tsv", paths


def test_cli_fits_on_train_rows_and_reports_the_split(root, corpus, tmp_path, capsys):
    small = {s: corpus[s] for s in ("s0", "s1", "s2", "s5")}
    sheet, paths = _write_session(small, tmp_path)
    cfg = tmp_path / "config.yaml"
    cfg.write_text((root / "config" / "config.yaml").read_text().replace("n_centres: 250", "n_centres: 60"))
    out, rep = tmp_path / "models" / "emotion_maps.h5", tmp_path / "emotion_map" / "split.tsv"
    rc = main(["emotion-map", "--config", str(cfg), "--sheet", str(sheet), "--tracks", *paths,
               "-o", str(out), "--report", str(rep)])
    assert rc == 0
    m = EmotionMapper.load(out)
    assert m.sentences_ == ["s0", "s1", "s2"]  # s5 is held out
    assert len(m.maps_) == 20 and m.n_centres == 60 and m.seed == 2005
    table = pd.read_csv(rep, sep="\t")
    assert list(table.columns[:3]) == ["component", "role", "criterion"]
    assert set(table["role"]) == {"emotion", "speech"}
    assert list(table["role"]) == ["emotion" if e else "speech" for e in m.split_.is_emotion_]
    printed = capsys.readouterr().out
    assert "3 sentences" in printed and "criterion" in printed
    # A track the sheet does not know: one-line error, exit 2, no outputs.
    out.unlink()
    rep.unlink()
    stray = corpus["s3"]["sad"][0]
    stray.save(tmp_path / "stray.h5")
    rc = main(["emotion-map", "--config", str(cfg), "--sheet", str(sheet), "--tracks", *paths,
               str(tmp_path / "stray.h5"), "-o", str(out), "--report", str(rep)])
    assert rc == 2 and not out.exists() and not rep.exists()
    assert "not in the session sheet" in capsys.readouterr().err


def test_helpers_group_and_configure(corpus):
    tracks = [t for d in corpus.values() for ts in d.values() for t in ts]
    sets = training_sets(tracks[:-1])  # last sentence loses one emotion
    assert sorted(sets) == [f"s{i}" for i in range(6)]
    sheet = pd.DataFrame([dict(t.meta, transcript="x") for t in tracks])
    assert {t.meta["split"] for t in annotate(tracks, sheet, split="train")} == {"train"}
    m = mapper_from_config({"seed": 7, "emotion_map": {"n_centres": 10, "linear": "none",
                                                       "keep_residual": False}})
    assert (m.seed, m.n_centres, m.linear, m.clip, m.blend_s) == (7, 10, "none", True, 0.3)
    assert m.keep_residual is False


def test_dropping_the_residual_rebuilds_the_face_from_components(mapper, corpus, tmp_path):
    mapper.save(tmp_path / "maps.h5")
    clean = EmotionMapper.load(tmp_path / "maps.h5")
    clean.keep_residual = False
    t = corpus["s5"]["neutral"][0]
    idx = t.index(mapper.names_)
    out = clean.apply(t, source="neutral", target="angry")
    x = out.markers[:, idx].reshape(t.n_frames, -1)
    split = clean.split_
    np.testing.assert_allclose(split.inverse_transform(split.transform(x)), x, atol=1e-8)  # in the basis
    none = clean.apply(t, source="neutral", target="angry", intensity=0.0)
    np.testing.assert_allclose(none.markers, t.markers)
    # The 0.1 mm noise outside the 7-component basis is gone: closer to the target than with it.
    test = {s: corpus[s] for s in HELD}
    err_clean, err_keep = (evaluate_maps(m, test)["mapped_error_mm"] for m in (clean, mapper))
    assert err_clean < 0.95 * err_keep, (err_clean, err_keep)
    assert EmotionMapper.load(tmp_path / "maps.h5").keep_residual is True


# ------------------------------------------------------------------ simulated corpus
@pytest.fixture(scope="session")
def tiny_session(simulated_session):
    return simulated_session(seed=2005)


@pytest.mark.slow
def test_simulated_heldout_sentence_maps_towards_recorded_emotion(tiny_session):
    from animepipe.bench.emotion_map import evaluate
    from animepipe.capture.sheet import read_sheet

    sheet = read_sheet(tiny_session / "sessions.tsv")
    tracks = annotate([Track.load(tiny_session / "truth" / f"{u}.head.h5") for u in sheet["utterance"]],
                      sheet, split=None)
    train = training_sets([t for t in tracks if t.meta["split"] == "train"])
    test = training_sets([t for t in tracks if t.meta["split"] == "heldout"], require_all=False)
    assert sorted(train) == ["t01", "t02", "t03"] and sorted(test["t04"]) == ["angry", "neutral"]
    m = EmotionMapper(n_centres=120).fit(train)
    assert 0 < m.split_.is_emotion_.sum() < m.split_.n_components_
    res = evaluate(m, test)
    assert res["max_pair_ratio"] < 0.9, res  # neutral <-> angry, a sentence the maps never saw
    assert res["mapped_error_mm"] < res["unmapped_error_mm"]
