"""The libespeak-ng binding: synthesis with phoneme events, G2P mnemonics, ARPAbet mapping."""

from __future__ import annotations

import numpy as np
import pytest

from animepipe.speech import espeak
from animepipe.vocab import PHONES, SILENCE

VOWELS = {"AA", "AE", "AH", "AO", "AW", "AY", "EH", "ER", "EY", "IH", "IY", "OW", "OY", "UH", "UW"}
TEXT = "Peter picked a cup of tea, and Kate kept the pot."


@pytest.fixture(scope="module")
def spoken():
    return espeak.synthesize(TEXT, rate_wpm=160)


def _db(x: np.ndarray) -> float:
    return 10 * np.log10(np.mean(x.astype(np.float64) ** 2) + 1e-12)


def test_synthesize_returns_audio_and_ordered_events(spoken):
    audio, events = spoken
    assert audio.rate == espeak.native_rate() == 22050
    assert 2.0 < audio.duration < 5.0
    assert np.abs(audio.samples).max() > 0.1
    samples = [e.sample for e in events]
    assert samples == sorted(samples)
    assert events[-1].phoneme.startswith("_")
    words = [e.word for e in events if e.word_index >= 0]
    assert words[0] == "Peter" and "Kate" in words and words[-1].startswith("pot")
    assert all(abs(e.time - e.sample / audio.rate) < 1e-9 for e in events)
    assert any(e.stress == 2 for e in events)


def test_energy_rises_at_voiceless_plosive_releases(spoken):
    """espeak reports a stop at its burst: quiet closure before the event, energy after it."""
    audio, events = spoken
    x, r = audio.samples, audio.rate
    win = int(0.012 * r)
    rises = []
    for i, e in enumerate(events[1:], start=1):
        if e.phoneme in ("p", "t", "k") and not events[i - 1].phoneme.startswith("_"):
            before = _db(x[max(0, e.sample - win):e.sample])
            after = _db(x[e.sample:e.sample + win])
            rises.append(after - before)
    assert len(rises) >= 6
    assert np.median(rises) > 15.0, rises
    assert min(rises) > 5.0, rises


def test_phoneme_times_match_fricatives_and_vowels():
    """/s/ spans are noisy (high-frequency energy), vowel spans are voiced (low-frequency)."""
    audio, events = espeak.synthesize("Sue sees six seas, so sassy.", rate_wpm=150)
    x, r = audio.samples.astype(np.float64), audio.rate

    def hf_ratio(a: int, b: int) -> float:
        spec = np.abs(np.fft.rfft(x[a:b] * np.hanning(b - a))) ** 2
        f = np.fft.rfftfreq(b - a, 1 / r)
        return spec[f > 4000].sum() / (spec[f < 1000].sum() + 1e-12)

    fric, vow = [], []
    for e, nxt in zip(events, events[1:]):
        if nxt.sample - e.sample < int(0.03 * r):
            continue
        if e.phoneme == "s":
            fric.append(hf_ratio(e.sample, nxt.sample))
        elif set(espeak.espeak_arpabet_one(e.phoneme)[:1]) & VOWELS:
            vow.append(hf_ratio(e.sample, nxt.sample))
    assert len(fric) >= 5 and len(vow) >= 5
    assert np.median(fric) > 20 * np.median(vow)


def test_synthesis_is_deterministic_in_any_order():
    a1, e1 = espeak.synthesize("Bob ate a plum.", rate_wpm=170, pitch=60)
    espeak.synthesize("Something else entirely, with a pause.", rate_wpm=120, volume=150)
    a2, e2 = espeak.synthesize("Bob ate a plum.", rate_wpm=170, pitch=60)
    assert np.array_equal(a1.samples, a2.samples)
    assert [(e.phoneme, e.sample) for e in e1] == [(e.phoneme, e.sample) for e in e2]


def test_prosody_parameters_change_the_speech():
    slow, _ = espeak.synthesize("The boat moved slowly.", rate_wpm=100)
    fast, _ = espeak.synthesize("The boat moved slowly.", rate_wpm=300)
    assert slow.duration > 1.8 * fast.duration
    quiet, _ = espeak.synthesize("The boat moved slowly.", volume=40)
    loud, _ = espeak.synthesize("The boat moved slowly.", volume=160)
    assert _db(loud.samples) > _db(quiet.samples) + 6


def test_resampled_events_scale_with_the_audio():
    a, e = espeak.synthesize("Map the moon.")
    b, f = espeak.synthesize("Map the moon.", sample_rate=48000)
    assert b.rate == 48000
    assert abs(b.duration - a.duration) < 1e-3
    for x, y in zip(e, f):
        assert x.phoneme == y.phoneme
        assert abs(x.time - y.time) < 1e-4


def test_ssml_break_inserts_a_pause():
    plain, _ = espeak.synthesize("We went home.")
    paused, ev = espeak.synthesize('<speak>We went <break time="400ms"/> home.</speak>', ssml=True)
    assert paused.duration > plain.duration + 0.3
    assert [e.word for e in ev if e.word_index >= 0][-1] == "home"


def test_phonemize_gives_espeak_mnemonics():
    assert espeak.phonemize("big cat") == "b_'I_g k_'a_t"
    out = espeak.phonemize("Hello world, fire here")
    assert out.split() == ["h_@_l_'oU", "w_'3:_l_d", "f_'aI3", "h_'i@3"]


@pytest.mark.parametrize("word,expected", [
    ("hair", ["HH", "EH", "R"]), ("car", ["K", "AA", "R"]), ("button", ["B", "AH", "T", "AH", "N"]),
    ("judge", ["JH", "AH", "JH"]), ("thing", ["TH", "IH", "NG"]), ("measure", ["M", "EH", "ZH", "ER"]),
    ("boy", ["B", "OY"]), ("pumpkin", ["P", "AH", "M", "P", "K", "IH", "N"]), ("where", ["W", "EH", "R"]),
])
def test_pronounce_gives_arpabet(word, expected):
    assert espeak.pronounce(word) == expected


def test_arpabet_mapping_covers_espeak_english():
    text = ("The quick brown fox jumps over the lazy dog; she sells sea shells. Your car is near the "
            "fire here, where our tour ended. Bottle, button, water, judge, church, vision, thing, "
            "singing, hurry, bird, sure, pure, four, door, boy, coin, out, cow, go, father, cat, bath, "
            "cot, caught, put, boot, cut, about, sofa, happy, city, real, idea, flower, player, usual.")
    mnemonics = [p for w in espeak.phonemize(text).split() for p in w.split("_")]
    unknown = [m for m in mnemonics if not espeak.espeak_arpabet_one(m) and m.lstrip("',") not in (";", "")]
    assert unknown == []
    phones = espeak.espeak_to_arpabet(espeak.phonemize(text))
    assert set(phones) <= set(PHONES)
    assert espeak.espeak_arpabet_one("_:") == (SILENCE,)
    # the linking r espeak writes after r-coloured vowels does not double the R
    assert espeak.espeak_to_arpabet(["k", "'A@", "r-"]) == ["K", "AA", "R"]
