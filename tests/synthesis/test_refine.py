"""The learned lip refinement (animepipe.synthesis.refine): features, fit/predict, persistence, CLI errors."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from animepipe.errors import InputError
from animepipe.synthesis.params import RefineParams, SynthesisParams
from animepipe.synthesis.refine import LipRefiner, Sample, _offsets, frame_labels
from animepipe.vocab import PHONES, VISEMES

RATE = 120.0


def _table(phones: list[str], frames: list[int]) -> pd.DataFrame:
    ends = np.cumsum(frames)
    return pd.DataFrame({"phone": phones, "start_frame": ends - frames, "end_frame": ends})


def _samples(n_utt: int = 24, seed: int = 0) -> list[Sample]:
    """Utterances whose 'synthesis' misses a viseme-dependent offset and overshoots by 1.5x."""
    rng = np.random.default_rng(seed)
    inventory = ["sil", "AA", "IY", "UW", "P", "M", "F", "S", "T", "OW"]
    offset = {p: rng.normal(size=2) for p in inventory}
    out = []
    for i in range(n_utt):
        phones = ["sil", *rng.choice(inventory[1:], 12), "sil"]
        frames = rng.integers(8, 20, len(phones))
        table = _table(list(phones), list(frames))
        n = int(frames.sum())
        phone, viseme = frame_labels(table, n)
        truth = np.concatenate([np.tile(offset[p], (f, 1)) for p, f in zip(phones, frames)])
        truth = truth + 0.2 * rng.normal(size=truth.shape)
        swapped = np.concatenate([np.tile(offset[p][::-1], (f, 1)) for p, f in zip(phones, frames)])
        synth = 1.5 * truth + 0.3 * swapped
        rec = truth.copy()
        rec[5:9] = np.nan  # a gap in the recording is skipped, not learned
        out.append(Sample(synthesized=synth, recorded=rec, phone=phone, viseme=viseme,
                          emotion=["neutral", "happy"][i % 2], group=f"s{i // 2}"))
    return out


def test_frame_labels_tile_the_clip():
    table = _table(["sil", "B", "AA", "XX"], [3, 2, 4, 1])
    phone, viseme = frame_labels(table, 10)
    labels = [PHONES[i] if i < len(PHONES) else "?" for i in phone]
    assert labels == ["sil"] * 3 + ["B"] * 2 + ["AA"] * 4 + ["?"]
    names = list(VISEMES)
    assert [names[i] for i in viseme] == ["silence"] * 3 + ["bilabial"] * 2 + ["open"] * 4 + ["silence"]


def test_offsets_are_given_in_seconds():
    assert _offsets(0.1, 1 / 30, 120.0) == [0, -4, 4, -8, 8, -12, 12]
    assert _offsets(0.1, 1 / 30, 60.0) == [0, -2, 2, -4, 4, -6, 6]
    assert _offsets(0.0, 0.05, 120.0) == [0]


def test_refiner_learns_a_systematic_error_and_cross_validates_it():
    both = _samples(30, seed=0)  # the same offsets; the last six are new utterances
    train, test = both[:24], both[24:]
    ref = LipRefiner(rate=RATE, audio_context_s=[None], alphas=[0.1, 10.0, 1e6]).fit(train)
    assert ref.alpha_ in (0.1, 10.0)  # the huge penalty (the mean alone) loses the cross-validation
    assert ref.cv_rmse_[f"{ref.alpha_:g}"] < 0.5 * ref.cv_rmse_["unrefined"]
    assert ref.n_frames_ == sum(int(np.isfinite(s.recorded).all(axis=1).sum()) for s in train)
    for s in test:
        ok = np.isfinite(s.recorded).all(axis=1)
        before = np.sqrt(np.mean((s.synthesized - s.recorded)[ok] ** 2))
        fixed = ref.predict(s.synthesized, s.phone, s.viseme, s.emotion)
        after = np.sqrt(np.mean((fixed - s.recorded)[ok] ** 2))
        assert after < 0.5 * before


def test_nothing_to_learn_leaves_the_synthesis_as_it_is():
    rng = np.random.default_rng(3)
    samples = []
    for s in _samples(12):
        rec = s.synthesized + rng.normal(size=s.synthesized.shape)  # the error is pure noise
        samples.append(Sample(synthesized=s.synthesized, recorded=rec, phone=s.phone, viseme=s.viseme,
                              emotion=s.emotion, group=s.group))
    ref = LipRefiner(rate=RATE, audio_context_s=[None], alphas=[0.01, 0.1]).fit(samples)
    assert ref.identity_
    s = samples[0]
    np.testing.assert_array_equal(ref.predict(s.synthesized, s.phone, s.viseme, s.emotion), s.synthesized)


def test_audio_features_are_chosen_when_the_recording_follows_the_audio():
    rng = np.random.default_rng(5)
    samples = []
    for s in _samples(16):
        pros = rng.normal(size=(len(s.synthesized), 3))
        pros = np.cumsum(pros, axis=0) / 10  # slow, like RASTA-PLP trajectories
        rec = s.recorded + np.stack([pros[:, 0], -pros[:, 1]], axis=1)  # what the labels cannot know
        samples.append(Sample(synthesized=s.synthesized, recorded=rec, phone=s.phone, viseme=s.viseme,
                              emotion=s.emotion, group=s.group, prosody=pros))
    ref = LipRefiner(rate=RATE, audio_context_s=[None, 0.05], alphas=[1.0]).fit(samples)
    assert ref.audio_context_s_ == 0.05
    assert ref.cv_rmse_["1/audio 0.05"] < 0.7 * ref.cv_rmse_["1"]
    s = samples[0]
    assert ref.predict(s.synthesized, s.phone, s.viseme, s.emotion, s.prosody).shape == s.synthesized.shape
    with pytest.raises(ValueError, match="prosody"):
        ref.predict(s.synthesized, s.phone, s.viseme, s.emotion)
    plain = LipRefiner(rate=RATE, audio_context_s=[None], alphas=[1.0]).fit(_samples(16))
    assert plain.audio_context_s_ is None  # the default: no audio features, none needed to predict
    s = _samples(1)[0]
    assert plain.predict(s.synthesized, s.phone, s.viseme, s.emotion).shape == s.synthesized.shape


def test_basis_scores_the_cross_validation_in_marker_units():
    train = _samples(12)
    basis = np.vstack([np.eye(2) * 3.0, np.zeros((1, 2))])  # 3 coordinates = one marker, 3 mm per unit
    plain = LipRefiner(rate=RATE, audio_context_s=[None], alphas=[1.0, 10.0]).fit(train)
    mm = LipRefiner(rate=RATE, audio_context_s=[None], alphas=[1.0, 10.0]).fit(train, basis=basis)
    assert mm.cv_rmse_["unrefined"] == pytest.approx(3.0 * plain.cv_rmse_["unrefined"], rel=1e-3)
    np.testing.assert_allclose(mm.coef_, plain.coef_)


def test_save_load_round_trip_predicts_the_same(tmp_path):
    train = _samples(10)
    ref = LipRefiner(rate=RATE, audio_context_s=[None], alphas=[1.0, 100.0]).fit(train)
    p = tmp_path / "refiner.npz"
    ref.save(p)
    back = LipRefiner.load(p)
    s = train[0]
    np.testing.assert_array_equal(back.predict(s.synthesized, s.phone, s.viseme, s.emotion),
                                  ref.predict(s.synthesized, s.phone, s.viseme, s.emotion))
    assert back.alpha_ == ref.alpha_ and back.cv_rmse_ == ref.cv_rmse_ and back.identity_ == ref.identity_
    assert back.audio_context_s_ == ref.audio_context_s_
    assert not list(tmp_path.glob("*.tmp*"))


def test_bad_model_file_and_bad_inputs_are_clear(tmp_path):
    bad = tmp_path / "refiner.npz"
    bad.write_bytes(b"not an npz")
    with pytest.raises(InputError, match="damaged lip refinement model"):
        LipRefiner.load(bad)
    ref = LipRefiner(rate=RATE, audio_context_s=[None], alphas=[1.0]).fit(_samples(4))
    s = _samples(1)[0]
    with pytest.raises(ValueError, match="must be"):
        ref.predict(s.synthesized[:, :1], s.phone, s.viseme, None)
    with pytest.raises(InputError, match="unknown emotion"):
        ref.predict(s.synthesized, s.phone, s.viseme, "bored")
    with pytest.raises(InputError, match="no training"):
        LipRefiner(rate=RATE, audio_context_s=[None]).fit([])
    with pytest.raises(RuntimeError, match="not fitted"):
        LipRefiner(rate=RATE).predict(s.synthesized, s.phone, s.viseme, None)


def test_settings_switch():
    assert SynthesisParams.from_config(None).refine.enabled is True
    assert SynthesisParams.from_config({"synthesis": {"refine": False}}).refine.enabled is False
    assert SynthesisParams.from_config({"synthesis": {"refine": {"alphas": [5]}}}).refine.alphas == (5,)


def test_the_refiners_defaults_are_the_settings_defaults():
    # one source: LipRefiner() is what synthesis.refine's defaults make (audio windows included)
    plain = LipRefiner(rate=RATE)._params()
    from_cfg = LipRefiner.from_config(None, rate=RATE)._params()
    assert plain == from_cfg
    assert plain["audio_context_s"] == [None, 0.2] == list(RefineParams.audio_context_s)


def test_cli_names_the_missing_database(tmp_path):
    sheet = tmp_path / "sessions.tsv"
    sheet.write_text("utterance\tsentence\ttranscript\temotion\ttake\tsplit\n"
                     "u1\ts1\thello there\tneutral\t1\ttrain\n")
    r = subprocess.run([sys.executable, "-m", "animepipe", "refine-fit", "--db", str(tmp_path / "nowhere"),
                        "--sheet", str(sheet), "-o", str(tmp_path / "out.npz")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "nowhere" in r.stderr and "graph" in r.stderr.lower()
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out.npz").exists()


def _voice(seconds: float = 1.5, rate: int = 16000, seed: int = 0):
    """A vowel-like tone whose loudness moves at 4 Hz (syllables), with a little noise."""
    from animepipe.audio import Audio

    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * rate)) / rate
    env = 0.5 + 0.5 * np.sin(2 * np.pi * 4 * t)
    x = env * (np.sin(2 * np.pi * 180 * t) + 0.4 * np.sin(2 * np.pi * 720 * t))
    x = x + 0.01 * rng.normal(size=t.size)
    return Audio(samples=(0.3 * x).astype(np.float32)[:, None], rate=rate)


def test_audio_features_mfcc_and_per_utterance_norm():
    from animepipe.speech.prosody import prosody_features
    from animepipe.synthesis.refine import audio_features, mfcc_features

    quiet = _voice()
    loud = quiet.__class__(samples=quiet.samples * 8.0, rate=quiet.rate)
    n = int(round(quiet.duration * RATE))
    pq, pl = (prosody_features(a, frame_rate=RATE, n_frames=n) for a in (quiet, loud))
    m = mfcc_features(quiet, rate=RATE, n_frames=n)
    assert m.shape == (n, 13) and np.isfinite(m).all()
    # c0 (log energy) follows the 4 Hz loudness: its spectrum peaks near 4 Hz
    c0 = m[:, 0] - m[:, 0].mean()
    freqs = np.fft.rfftfreq(n, 1 / RATE)
    assert abs(freqs[1:][np.argmax(np.abs(np.fft.rfft(c0))[1:])] - 4.0) < 1.0
    plain = audio_features(pq, audio=quiet, rate=RATE, features="rasta", norm="none")
    np.testing.assert_array_equal(plain, pq)
    both = audio_features(pq, audio=quiet, rate=RATE, features="rasta_mfcc", norm="none")
    assert both.shape == (n, pq.shape[1] + 13)
    zq = audio_features(pq, audio=quiet, rate=RATE, features="rasta_mfcc", norm="utterance")
    zl = audio_features(pl, audio=loud, rate=RATE, features="rasta_mfcc", norm="utterance")
    np.testing.assert_allclose(zq.mean(0), 0.0, atol=1e-9)
    sd = zq.std(0)
    assert np.all(np.isclose(sd, 1.0) | (sd < 1e-9)) and np.isclose(sd, 1.0).sum() >= 20
    # 18 dB louder: the raw MFCC c0 moves, the standardised columns do not
    assert abs(mfcc_features(loud, rate=RATE, n_frames=n)[:, 0].mean() - m[:, 0].mean()) > 5
    np.testing.assert_allclose(zl[:, pq.shape[1]:], zq[:, pq.shape[1]:], atol=1e-3)
    with pytest.raises(InputError, match="audio_features"):
        audio_features(pq, audio=quiet, rate=RATE, features="wav2vec")
    with pytest.raises(InputError, match="audio_norm"):
        audio_features(pq, audio=quiet, rate=RATE, norm="global")
    with pytest.raises(ValueError, match="need the audio"):
        audio_features(pq, rate=RATE, features="rasta_mfcc")


def test_the_refiner_makes_its_own_audio_inputs_and_old_files_keep_theirs(tmp_path):
    import json

    from animepipe.speech.prosody import prosody_features

    voice = _voice()
    n = int(round(voice.duration * RATE))
    pros = prosody_features(voice, frame_rate=RATE, n_frames=n)
    train = _samples(8)
    for s in train:  # any audio columns of the right length: what the fit sees
        s.prosody = np.random.default_rng(1).normal(size=(len(s.synthesized), pros.shape[1] + 13))
    ref = LipRefiner(rate=RATE, audio_context_s=[0.05], alphas=[1.0]).fit(train)
    assert (ref.audio_features, ref.audio_norm) == ("rasta_mfcc", "utterance")  # the defaults
    assert ref.audio(pros, audio=voice).shape == (n, pros.shape[1] + 13)
    assert LipRefiner(rate=RATE, audio_context_s=[None], alphas=[1.0]).fit(_samples(4)).audio(pros) is None
    p = tmp_path / "refiner.npz"
    ref.save(p)
    back = LipRefiner.load(p)
    assert (back.audio_features, back.audio_norm) == ("rasta_mfcc", "utterance")
    np.testing.assert_array_equal(back.audio(pros, audio=voice), ref.audio(pros, audio=voice))
    # a model saved before these settings existed was fitted on the RASTA-PLP features as they are
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    for k in ("audio_features", "audio_norm"):
        del meta["params"][k]
    arrays["meta"] = np.array(json.dumps(meta))
    old = tmp_path / "old.npz"
    with open(old, "wb") as fh:
        np.savez(fh, **arrays)
    legacy = LipRefiner.load(old)
    assert (legacy.audio_features, legacy.audio_norm) == ("rasta", "none")
    np.testing.assert_array_equal(legacy.audio(pros, audio=voice), pros)
    with pytest.raises(InputError, match="audio_norm"):
        LipRefiner(rate=RATE, audio_norm="global")
