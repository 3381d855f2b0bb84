"""Forced alignment with pocketsphinx: contract of the phoneme table, accuracy on real speech with
hand-made phone TextGrids, OOV words through espeak-ng, phone recognition, TextGrid import/export,
bad input, and the CLI."""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd
import pytest

from animepipe.audio import Audio, read_audio, write_wav
from animepipe.errors import InputError
from animepipe.io.textgrid import read_textgrid, write_textgrid
from animepipe.speech import align as A
from animepipe.speech import boundaries as B
from animepipe.speech import forced as F
from animepipe.vocab import PHONES

REAL = {"mary": ("mary.TextGrid", "Mary rolled the barrel."),
        "bobby": ("bobby_phones.TextGrid", "Bobby ripped the ledger.")}


@pytest.fixture(scope="module")
def praatio(shared_data):
    d = shared_data / "alignment" / "praatio"
    if not (d / "mary.wav").exists():
        pytest.skip(f"praatio recordings not found in {d}")
    return d


def _check_contract(df: pd.DataFrame, duration: float) -> None:
    assert list(df.columns) == list(A.COLUMNS)
    assert df["index"].tolist() == list(range(len(df)))
    assert df["start"].iloc[0] == 0.0
    assert df["end"].iloc[-1] == pytest.approx(duration, abs=1e-9)
    np.testing.assert_allclose(df["start"].to_numpy()[1:], df["end"].to_numpy()[:-1])
    assert (df["end"] > df["start"]).all()
    assert set(df["phone"]) <= set(PHONES)
    assert (df.loc[df["phone"] == "sil", "word"] == "").all()
    assert not ((df["phone"] == "sil") & (df["phone"].shift() == "sil")).any()  # pauses merged
    A.validate_table(df, duration=duration)


def _starts(df: pd.DataFrame) -> list[tuple[str, float]]:
    return [(r.phone, r.start) for r in df.itertuples() if r.index > 0]


def test_real_speech_alignment_matches_hand_labels(praatio):
    errors = []
    for name, (tg, text) in REAL.items():
        audio = read_audio(praatio / f"{name}.wav").resample(16000)
        df = A.align(audio, text, utterance=name)
        _check_contract(df, audio.duration)
        assert df["utterance"].eq(name).all()
        ref = A.table_from_textgrid(praatio / tg, utterance=name, duration=audio.duration)
        hyp_words = [w for _, _, w in A.word_intervals(df)]
        assert hyp_words == text.lower().rstrip(".").split()
        # same phone sequence up to the references' own labelling choices
        ref_speech = [p for p in ref["phone"] if p != "sil"]
        hyp_speech = [p for p in df["phone"] if p != "sil"]
        assert abs(len(ref_speech) - len(hyp_speech)) <= 1
        for (rp, rt), (hp, ht) in zip(_starts(ref), _starts(df)):
            if rp == hp:
                errors.append(abs(rt - ht))
    errors = np.array(errors)
    assert len(errors) >= 15
    assert np.median(errors) < 0.025  # seconds
    assert np.mean(errors < 0.05) > 0.8


def test_decoder_is_reused(praatio):
    assert A.decoder() is A.decoder()
    assert A.decoder(wide=True) is not A.decoder()


def test_the_small_dictionary_aligner_gives_the_full_decoders_alignment(praatio):
    """Issue 17: forced alignment on a decoder whose dictionary holds only the transcript's CMU
    entries (no language model) gives the segments of the full 135,000-word decoder."""
    for name, (_tg, text) in REAL.items():
        audio = read_audio(praatio / f"{name}.wav").resample(16000)
        pcm = F._pcm16(audio)
        words = F.normalize_text(text)
        small = F.align_decoder(None, words)
        assert small is F.align_decoder(None, words)  # kept for the next clip of the same words
        assert small.lookup_word("door") is None and F.decoder().lookup_word("door") is not None
        F.pronunciations(words, dec=small)
        F.pronunciations(words, dec=F.decoder())
        a = F._decode_align(small, pcm, " ".join(words), shifts=2)
        b = F._decode_align(F.decoder(), pcm, " ".join(words), shifts=2)
        assert a == b
    # every pronunciation variant, as the full dictionary has them
    ent = F.cmu_entries(["the", "barrel", "zorbled"])
    assert [n for n, _ in ent["the"]] == ["the", "the(2)"] and "zorbled" not in ent
    full = F.decoder()
    for variants in ent.values():
        for n, pron in variants:
            assert full.lookup_word(n) == pron


def test_oov_words_get_espeak_pronunciations(praatio, caplog):
    audio = read_audio(praatio / "mary.wav").resample(16000)
    with caplog.at_level(logging.INFO, logger="animepipe.speech"):
        df = A.align(audio, "Mary zorbled the barrel", utterance="m")
    _check_contract(df, audio.duration)
    assert "zorbled" in df.attrs["oov"]
    pron = df.attrs["oov"]["zorbled"].split()
    assert pron[0] == "Z" and "B" in pron and pron[-1] == "D"
    assert df.loc[df["word"] == "zorbled", "phone"].tolist() == pron
    assert any("zorbled" in r.getMessage() and "pronunciation" in r.getMessage() for r in caplog.records)


def test_word_without_pronunciation_is_an_input_error(praatio, monkeypatch):
    audio = read_audio(praatio / "mary.wav").resample(16000)
    monkeypatch.setattr(F, "_g2p", lambda word: [])  # a G2P that knows nothing
    with pytest.raises(InputError, match="no pronunciation for the word 'qxzvbnrk'") as exc:
        A.align(audio, "Mary qxzvbnrk the barrel", utterance="m", path="some/file.wav")
    assert exc.value.path == "some/file.wav"


def test_audio_that_does_not_match_the_transcript_is_an_input_error(praatio):
    audio = read_audio(praatio / "mary.wav").resample(16000)
    long_text = "Mary had a little lamb whose fleece was white as snow and everywhere that Mary went"
    with pytest.raises(InputError, match="could not align"):
        A.align(audio, long_text, path="mary.wav")
    with pytest.raises(InputError, match="no words"):
        A.align(audio, " ?! ", path="mary.wav")
    with pytest.raises(InputError, match="too short"):
        A.align(Audio(np.zeros(100, np.float32), 16000), "hello", path="short.wav")


def test_missing_words_hide_speech_in_pauses(praatio):
    # Recordings joined, transcript of the first only: the others' speech lands in a pause.
    a = read_audio(praatio / "mary.wav").resample(16000)
    b = read_audio(praatio / "bobby.wav").resample(16000)
    joined = Audio(np.concatenate([a.samples] + [b.samples] * 4), 16000)
    with pytest.raises(InputError, match="does not match the transcript"):
        A.align(joined, "Mary rolled the barrel", path="joined.wav")
    full = A.align(joined, "Mary rolled the barrel." + " Bobby ripped the ledger." * 4)
    _check_contract(full, joined.duration)
    assert [w for _, _, w in A.word_intervals(full)].count("bobby") == 4
    found = A.speech_in_pauses(joined, full)
    assert not found or found[0][2] < 0.3


def test_phone_recognition_without_transcript(praatio, caplog):
    audio = read_audio(praatio / "mary.wav").resample(16000)
    with caplog.at_level(logging.WARNING, logger="animepipe.speech.recognize"):
        df = A.align(audio, None, utterance="m", config={"recognizer": "phones"})
    _check_contract(df, audio.duration)
    assert (df["word"] == "").all()
    assert (df["phone"] != "sil").sum() >= 8
    assert any("no transcript" in r.getMessage() and r.levelno == logging.WARNING for r in caplog.records)


def test_textgrid_roundtrip_and_repeated_words(tmp_path):
    rows = [["sil", 0.0, 0.1, "", -1], ["DH", 0.1, 0.15, "that", 0], ["AE", 0.15, 0.25, "that", 0],
            ["T", 0.25, 0.3, "that", 0], ["DH", 0.3, 0.35, "that", 1], ["AE", 0.35, 0.45, "that", 1],
            ["T", 0.45, 0.5, "that", 1], ["sil", 0.5, 0.8, "", -1]]
    df = A._finish(rows, duration=0.8, utterance="u", edge=0.02)
    assert A.word_intervals(df) == [(0.1, 0.3, "that"), (0.3, 0.5, "that")]
    p = tmp_path / "u.TextGrid"
    write_textgrid(p, [(r.start, r.end, r.phone) for r in df.itertuples()], A.word_intervals(df),
                   duration=0.8)
    phones, words, xmax = read_textgrid(p)
    assert xmax == pytest.approx(0.8)
    assert [w[2] for w in words] == ["that", "that"]
    back = A.table_from_textgrid(p, utterance="u")
    pd.testing.assert_frame_equal(back, df)
    assert A.word_intervals(back) == A.word_intervals(df)


def test_import_external_textgrids(praatio):
    mary = A.table_from_textgrid(praatio / "mary.TextGrid", utterance="mary")  # IPA labels
    _check_contract(mary, mary["end"].iloc[-1])
    assert mary["phone"].tolist()[:5] == ["sil", "M", "AH", "R", "IY"]
    assert mary.loc[mary["phone"] == "M", "word"].tolist() == ["mary"]
    bobby = A.table_from_textgrid(praatio / "bobby_phones.TextGrid", utterance="b", duration=1.2)
    assert bobby["phone"].tolist()[:4] == ["sil", "B", "AA", "B"]  # ARPAbet with stress digits
    assert bobby["end"].iloc[-1] == 1.2  # extended to the audio's length
    assert (bobby["word"] == "").all()  # no word tier


def test_import_rejects_unknown_labels(tmp_path):
    p = tmp_path / "x.TextGrid"
    write_textgrid(p, [(0.0, 0.2, "M"), (0.2, 0.4, "qq")], [], duration=0.4)
    with pytest.raises(InputError, match="'qq'"):
        A.table_from_textgrid(p)
    (tmp_path / "y.TextGrid").write_text("garbage")
    with pytest.raises(InputError, match="y.TextGrid"):
        A.table_from_textgrid(tmp_path / "y.TextGrid")


def test_long_utterance_is_aligned(shared_data):
    """About 35 s of real emotional speech (RAVDESS, ten clips joined) in one alignment."""
    clips = sorted((shared_data / "real" / "ravdess16k").glob("Actor_0[1-5]/03-01-0[1-5]-01-0[12]-01-*.flac"))
    if len(clips) < 10:
        pytest.skip("RAVDESS clips not found")
    sentences = {"01": "Kids are talking by the door.", "02": "Dogs are sitting by the door."}
    clips = clips[:: max(1, len(clips) // 10)][:10]
    audio = Audio(np.concatenate([read_audio(c).samples for c in clips]), 16000)
    text = " ".join(sentences[c.name.split("-")[4]] for c in clips)
    df = A.align(audio, text, utterance="long")
    _check_contract(df, audio.duration)
    assert audio.duration > 30
    assert [w for _, _, w in A.word_intervals(df)] == F.normalize_text(text)


def test_cli_writes_three_files_or_none(praatio, tmp_path):
    from animepipe.cli import main
    from animepipe.speech.prosody import load_prosody

    wav = tmp_path / "mary16k.wav"
    write_wav(wav, read_audio(praatio / "mary.wav").resample(16000))
    out = {k: tmp_path / "out" / f"mary.{k}" for k in ("parquet", "TextGrid", "h5")}
    args = [str(wav), "--transcript", "Mary rolled the barrel.", "--utterance", "mary", "--rate", "120",
            "--phones", str(out["parquet"]), "--textgrid", str(out["TextGrid"]), "--prosody", str(out["h5"])]
    assert main(["align", *args]) == 0
    df = A.load_phones(out["parquet"])
    _check_contract(df, read_audio(wav).duration)
    feats, rate = load_prosody(out["h5"])
    assert rate == 120.0 and feats.shape == (int(round(read_audio(wav).duration * 120)), 9)
    phones, words, _ = read_textgrid(out["TextGrid"])
    assert [p[2] for p in phones] == df["phone"].tolist()
    assert [w[2] for w in words] == ["mary", "rolled", "the", "barrel"]
    # --n-frames, and an imported TextGrid instead of alignment
    args2 = [str(wav), "--textgrid-in", str(praatio / "mary.TextGrid"), "--n-frames", "300",
             "--phones", str(tmp_path / "imp.parquet"), "--prosody", str(tmp_path / "imp.h5")]
    assert main(["align", *args2]) == 0
    assert load_prosody(tmp_path / "imp.h5")[0].shape == (300, 9)
    assert A.load_phones(tmp_path / "imp.parquet")["phone"].tolist()[1] == "M"
    # a failing utterance: exit status 2, nothing written
    bad = {k: tmp_path / "bad" / f"mary.{k}" for k in ("parquet", "TextGrid", "h5")}
    args3 = [str(wav), "--transcript", "one two three four five six seven eight nine ten eleven twelve",
             "--phones", str(bad["parquet"]), "--textgrid", str(bad["TextGrid"]), "--prosody", str(bad["h5"])]
    assert main(["align", *args3]) == 2
    assert not (tmp_path / "bad").exists() or not any((tmp_path / "bad").iterdir())


def test_pause_boundaries_move_to_the_level_edges():
    rate = 16000
    t = np.arange(int(1.0 * rate)) / rate
    x = (0.3 * np.sin(2 * np.pi * 150 * t) * ((t >= 0.4123) & (t < 0.7377))).astype(np.float32)
    audio = Audio(x, rate)
    rows = [["sil", 0.0, 0.39, "", -1], ["AA", 0.39, 0.76, "a", 0], ["sil", 0.76, 1.0, "", -1]]
    table = A._finish(rows, duration=1.0, utterance="u", edge=0.02)
    out = A.refine_pauses(table, audio, window=0.05)
    assert out["start"].iloc[1] == pytest.approx(0.4123, abs=0.004)
    assert out["start"].iloc[2] == pytest.approx(0.7377, abs=0.004)
    A.validate_table(out, duration=1.0)
    assert A.word_intervals(out)[0][0] == out["start"].iloc[1]  # the word moves with its phones
    far = A._finish([["sil", 0.0, 0.2, "", -1], ["AA", 0.2, 0.9, "a", 0], ["sil", 0.9, 1.0, "", -1]],
                    duration=1.0, utterance="u", edge=0.02)
    moved = A.refine_pauses(far, audio, window=0.05)
    assert abs(moved["start"].iloc[1] - 0.2) <= 0.05  # never further than the search window


def test_sub_frame_shifts_refine_times(praatio):
    audio = read_audio(praatio / "mary.wav").resample(16000)
    raw = {"refine_pauses": False, "refine_landmarks": False}  # decoder frame times only
    one = A.align(audio, "Mary rolled the barrel", config={"align": {"sub_frame_shifts": 1, **raw}})
    two = A.align(audio, "Mary rolled the barrel", config={"align": {"sub_frame_shifts": 2, **raw}})
    _check_contract(two, audio.duration)
    assert one["phone"].tolist() == two["phone"].tolist()
    inner = one["start"].to_numpy()[1:]
    assert np.allclose((inner * 1000) % 10, 0, atol=1e-6) or np.allclose((inner * 1000) % 10, 10, atol=1e-6)
    d = np.abs(two["start"].to_numpy() - one["start"].to_numpy())
    assert d.max() <= 0.011 and (d > 0).any()  # half-frame averages, never far from one pass


def test_config_sections_validate(root):
    from animepipe.config import load_config

    cfg = load_config(root / "config" / "config.yaml")
    assert cfg["align"]["source"] in ("pocketsphinx", "textgrid")
    assert cfg["prosody"]["n_coeffs"] == 9
    assert A.align_params(cfg).time_offset_ms == cfg["align"]["time_offset_ms"]


def _tone(rate: int, spans: list[tuple[float, float]], duration: float) -> Audio:
    t = np.arange(int(duration * rate)) / rate
    on = np.zeros(t.shape, bool)
    for a, b in spans:
        on |= (t >= a) & (t < b)
    return Audio((0.3 * np.sin(2 * np.pi * 150 * t) * on).astype(np.float32), rate)


def test_pause_to_stop_boundaries_keep_the_decoder_time():
    # the level rises at 0.45 s; a vowel's start moves there, a stop's (closure first) does not
    audio = _tone(16000, [(0.45, 0.9)], 1.0)
    for phone, expect in (("AA", 0.45), ("P", 0.43)):
        rows = [["sil", 0.0, 0.43, "", -1], [phone, 0.43, 0.6, "pa", 0], ["AA", 0.6, 0.9, "pa", 0],
                ["sil", 0.9, 1.0, "", -1]]
        out = A.refine_pauses(A._finish(rows, duration=1.0, utterance="u", edge=0.02), audio, window=0.03)
        assert out["start"].iloc[1] == pytest.approx(expect, abs=0.004), phone


def test_hidden_pauses_are_found_between_words():
    # speech, 150 ms of silence, speech: the decoder gave the silence to the stop of word 1
    audio = _tone(16000, [(0.0, 0.5), (0.65, 1.0)], 1.0)
    rows = [["AA", 0.0, 0.5, "a", 0], ["P", 0.5, 0.7, "pa", 1], ["AA", 0.7, 1.0, "pa", 1]]
    table = A._finish(rows, duration=1.0, utterance="u", edge=0.0)
    assert A.hidden_pauses(audio, table, min_pause=0.1) == {0}
    assert A.hidden_pauses(audio, table, min_pause=0.2) == set()  # shorter than asked
    assert A.hidden_pauses(audio, table, min_pause=0.0) == set()  # switched off
    # two stops in the quiet run ("pt" cluster): two closures explain it, no pause
    rows2 = [["AA", 0.0, 0.5, "apt", 0], ["P", 0.5, 0.55, "apt", 0], ["T", 0.55, 0.6, "apt", 0],
             ["AA", 0.6, 1.0, "a", 1]]
    assert A.hidden_pauses(audio, A._finish(rows2, duration=1.0, utterance="u", edge=0.0),
                           min_pause=0.1) == set()
    # a pause already there
    rows3 = [["AA", 0.0, 0.5, "a", 0], ["sil", 0.5, 0.62, "", -1], ["P", 0.62, 0.7, "pa", 1],
             ["AA", 0.7, 1.0, "pa", 1]]
    assert A.hidden_pauses(audio, A._finish(rows3, duration=1.0, utterance="u", edge=0.0),
                           min_pause=0.1) == set()


def test_hidden_pause_is_aligned_explicitly(praatio, monkeypatch, caplog):
    # mary with 150 ms of silence spliced in before "barrel"; the decoder is made to see a hidden
    # pause after "the" (on the demo corpus its stop models swallow such pauses) and aligns the
    # text again with an explicit pause there
    audio = read_audio(praatio / "mary.wav").resample(16000)
    ref = A.table_from_textgrid(praatio / "mary.TextGrid", duration=audio.duration)
    cut = int(round(ref.loc[ref["phone"] == "B", "start"].iloc[0] * audio.rate))
    gap = np.zeros(int(0.15 * audio.rate), np.float32)
    x = np.concatenate([audio.samples[:cut], gap, audio.samples[cut:]])
    longer = Audio(x, audio.rate)
    monkeypatch.setattr(F, "hidden_pauses", lambda *a, **k: {2})
    with caplog.at_level(logging.INFO, logger="animepipe.speech"):
        df = A.align(longer, "Mary rolled the barrel.", utterance="m")
    assert "pauses hidden in phones after words ['the']" in caplog.text
    _check_contract(df, longer.duration)
    i = df.index[df["phone"] == "B"][0]
    assert df["phone"].iloc[i - 1] == "sil"
    assert df["end"].iloc[i - 1] - df["start"].iloc[i - 1] > 0.08
    assert df["start"].iloc[i] == pytest.approx(ref["start"][ref["phone"] == "B"].iloc[0] + 0.15, abs=0.04)
    assert [w for _, _, w in A.word_intervals(df)] == ["mary", "rolled", "the", "barrel"]


def test_real_speech_has_no_hidden_pause(praatio):
    # bobby's "pt" cluster is one quiet run longer than a closure, but two stops explain it
    bobby = read_audio(praatio / "bobby.wav").resample(16000)
    table = A.align(bobby, "Bobby ripped the ledger.", utterance="b")
    assert A.hidden_pauses(bobby, table, min_pause=0.1) == set()
    assert A.hidden_pauses(bobby, table, min_pause=0.05)  # one stop's worth of closure would not
    assert (table["phone"].iloc[1:-1] != "sil").all()


def test_vowel_nasal_boundaries_move_to_the_band_landmark():
    # a vowel (harmonics up to 3 kHz) until 0.5123 s, then a nasal murmur (250 Hz, its higher
    # harmonics 26 dB down)
    rate = 16000
    t = np.arange(int(1.0 * rate)) / rate
    vowel = sum(np.sin(2 * np.pi * 150 * h * t) / h for h in range(1, 21))
    fade = np.clip((t - 0.5123) / 0.004 + 0.5, 0.0, 1.0)  # 4 ms cross-fade: no click
    murmur = np.sin(2 * np.pi * 250 * t) + 0.05 * vowel
    x = (0.2 * ((1 - fade) * vowel + fade * murmur)).astype(np.float32)
    audio = Audio(x, rate)
    for phone, expect in (("N", 0.5123), ("L", 0.49)):  # only the listed classes move
        rows = [["AA", 0.0, 0.49, "an", 0], [phone, 0.49, 1.0, "an", 0]]
        table = A._finish(rows, duration=1.0, utterance="u", edge=0.0)
        out = A.refine_landmarks(table, audio, window=0.03)
        assert out["start"].iloc[1] == pytest.approx(expect, abs=0.005), phone
        A.validate_table(out, duration=1.0)
        assert A.word_intervals(out) == A.word_intervals(table)  # a word-inner boundary
    far = A._finish([["AA", 0.0, 0.4, "an", 0], ["N", 0.4, 1.0, "an", 0]], duration=1.0, utterance="u",
                    edge=0.0)
    assert abs(A.refine_landmarks(far, audio, window=0.03)["start"].iloc[1] - 0.4) <= 0.03


@pytest.mark.parametrize("remove_noise", [False, True])
def test_alignment_does_not_depend_on_what_came_before(praatio, remove_noise):
    cfg = {"align": {"remove_noise": remove_noise}}
    bobby = read_audio(praatio / "bobby.wav").resample(16000)
    mary = read_audio(praatio / "mary.wav").resample(16000)
    F._DECODERS.clear()
    first = A.align(bobby, "Bobby ripped the ledger.", config=cfg)
    A.align(mary, "Mary rolled the barrel.", config=cfg)
    again = A.align(bobby, "Bobby ripped the ledger.", config=cfg)
    pd.testing.assert_frame_equal(first, again)
    assert A.decoder(cfg).config["remove_noise"] is remove_noise


def test_gradual_pause_edges_move_to_where_the_level_leaves_the_pause():
    # a tone whose level (dB) rises along a logistic curve centred on 0.43 s and falls along
    # one centred on 0.70 s, over a noise floor: the steepest change is at the centres, the
    # edges (10 dB above the floor) are 10-12 ms outside them
    rate, width = 16000, 0.008
    t = np.arange(int(1.0 * rate)) / rate
    rise = 1 / (1 + np.exp(-(t - 0.43) / width))
    fall = 1 / (1 + np.exp((t - 0.70) / width))
    env_db = -60.0 + 55.0 * np.minimum(rise, fall)
    noise = np.random.default_rng(0).normal(size=t.shape) * 1e-3  # -60 dB
    x = (np.sqrt(2) * 10 ** (env_db / 20) * np.sin(2 * np.pi * 150 * t) + noise).astype(np.float32)
    audio = Audio(x, rate)
    # the edges: where the tone's power is 9 x the noise's (the sum is 10 dB above the floor)
    edge = t[np.flatnonzero(10 ** (env_db / 10) >= 9e-6)[[0, -1]]]
    rows = [["sil", 0.0, 0.425, "", -1], ["AA", 0.425, 0.705, "a", 0], ["sil", 0.705, 1.0, "", -1]]
    table = A._finish(rows, duration=1.0, utterance="u", edge=0.02)
    steep = A.refine_pauses(table, audio, window=0.03)
    assert steep["start"].iloc[1] == pytest.approx(0.43, abs=0.003)
    assert steep["start"].iloc[2] == pytest.approx(0.70, abs=0.003)
    out = A.refine_pauses(table, audio, window=0.03, margin_db=10.0)
    assert out["start"].iloc[1] == pytest.approx(edge[0], abs=0.003)
    assert out["start"].iloc[2] == pytest.approx(edge[1], abs=0.003)
    assert out["start"].iloc[1] < 0.422 and out["start"].iloc[2] > 0.708
    A.validate_table(out, duration=1.0)
    # the setting reaches refine_pauses through align's defaults
    assert A.AlignParams().pause_margin_db == 10.0
    assert A.align_params({"align": {"pause_margin_db": None}}).margin_db is None


def test_plosive_fricative_boundary_moves_to_the_release():
    # vowel, a voiced closure (its voice bar grows at 0.432 s), and at 0.4567 s the release:
    # burst and frication above 2 kHz; the decoder put the fricative's start in the closure
    import scipy.signal as sig

    rate = 16000
    t = np.arange(int(1.0 * rate)) / rate
    vowel = sum(np.sin(2 * np.pi * 150 * h * t) / h for h in range(1, 21)) * (t < 0.3)
    grow = np.clip((t - 0.432) / 0.005 + 0.5, 0.0, 1.0)  # over 5 ms: no click
    bar = np.sin(2 * np.pi * 150 * t) * (0.02 + 0.18 * grow) * (t >= 0.3)
    rng = np.random.default_rng(1)
    hiss = sig.sosfilt(sig.butter(4, 2000, btype="highpass", fs=rate, output="sos"), rng.normal(size=t.shape))
    hiss *= 0.05 * np.clip((t - 0.4567) / 0.005, 0.0, 1.0)  # the burst: 5 ms to full level
    floor = rng.normal(size=t.shape) * 1e-3  # -60 dB of recording noise
    audio = Audio((0.2 * vowel + bar + hiss + floor).astype(np.float32), rate)
    for fricative in ("DH", "S"):
        rows = [["AH", 0.0, 0.3, "a", 0], ["D", 0.3, 0.43, "a", 0], [fricative, 0.43, 0.7, "b", 1],
                ["AH", 0.7, 1.0, "b", 1]]
        table = A._finish(rows, duration=1.0, utterance="u", edge=0.0)
        out = A.refine_landmarks(table, audio, window=0.03)
        # (the level's 10 ms windows: the estimate is good to about half a window)
        assert out["start"].iloc[2] == pytest.approx(0.4567, abs=0.005), fricative
        assert A.word_intervals(out)[1][0] == out["start"].iloc[2]  # a word boundary moves too
        A.validate_table(out, duration=1.0)
    # a broadband level would take the voice bar's rise for the release
    broad = [(B._PLOSIVES, B._FRICATIVES, (0.0, 8000.0), "rise")]
    assert A.refine_landmarks(table, audio, window=0.03, landmarks=broad)["start"].iloc[2] < 0.44


def test_real_references_meet_the_boundary_goal(praatio):
    # issue 4's goal on the hand-labelled recordings, measured as animepipe bench align does
    # (21 of 27 boundaries; without the pause-edge margin mary's M onset is 23 ms late: 20)
    from animepipe.bench.align import boundary_errors

    errs, labels = [], []
    for name, (tg, text) in REAL.items():
        audio = read_audio(praatio / f"{name}.wav").resample(16000)
        ref = A.table_from_textgrid(praatio / tg, utterance=name, duration=audio.duration)
        e, _ = boundary_errors(ref, A.align(audio, text, utterance=name), labels=labels)
        errs.append(e)
    e = np.abs(np.concatenate(errs))
    assert len(e) == len(labels) == 27 and labels[:2] == ["sil-M", "M-AH"]  # mary first
    assert np.mean(e <= 0.020) >= 0.75
