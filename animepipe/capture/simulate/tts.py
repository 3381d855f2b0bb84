"""Speech for the simulated session: espeak-ng with emotion-specific prosody.

Each emotion sets espeak's rate, pitch, pitch range, volume and word gap; frustrated and sad
speech also get a pause inside the sentence. Every take varies these a little (a take is a
new performance), so the takes of a sentence differ in timing and melody.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from animepipe.audio import Audio
from animepipe.capture.simulate.articulation import Segment
from animepipe.speech import espeak
from animepipe.vocab import SILENCE


@dataclass(frozen=True)
class Prosody:
    """espeak-ng settings of one emotion (see :func:`animepipe.speech.espeak.synthesize`)."""

    rate_wpm: int
    pitch: int
    pitch_range: int
    volume: int
    word_gap: int
    pause_ms: int  # a pause after the middle word (0: none)


PROSODY = {
    "neutral": Prosody(162, 40, 30, 90, 0, 0),
    "happy": Prosody(178, 76, 95, 115, 0, 0),
    "sad": Prosody(145, 22, 5, 50, 0, 140),
    "angry": Prosody(198, 55, 62, 200, 0, 0),
    "frustrated": Prosody(156, 28, 72, 105, 0, 180),
}

#: voice quality per emotion: (spectral tilt: + brighter / - darker, breath noise, drive)
VOICE_QUALITY = {
    "neutral": (0.0, 0.0, 0.0),
    "happy": (0.5, 0.0, 0.0),
    "sad": (-0.75, 0.10, 0.0),
    "angry": (0.8, 0.0, 2.5),
    "frustrated": (0.45, 0.0, 1.8),  # pressed, tense phonation: brighter and a little driven
}

VOICE = "en-us"

#: pauses shorter than this (s) inside an utterance are not given their own ``sil`` phone
MIN_PAUSE = 0.04


def take_prosody(emotion: str, rng: np.random.Generator) -> Prosody:
    """The emotion's prosody with this take's variation."""
    p = PROSODY[emotion]
    return Prosody(rate_wpm=int(round(p.rate_wpm * rng.uniform(0.95, 1.05))),
                   pitch=int(np.clip(p.pitch + rng.integers(-4, 5), 0, 100)),
                   pitch_range=int(np.clip(p.pitch_range + rng.integers(-6, 7), 0, 100)),
                   volume=int(round(p.volume * rng.uniform(0.93, 1.07))),
                   word_gap=p.word_gap, pause_ms=int(p.pause_ms * rng.uniform(0.8, 1.2)) if p.pause_ms else 0)


def _filtered(x: np.ndarray, rate: int, response) -> np.ndarray:
    """``x`` through the filter whose complex frequency response is ``response(freqs_hz)``
    (FFT over the zero-padded signal, so nothing wraps around)."""
    n = x.shape[0]
    m = 1 << int(np.ceil(np.log2(2 * n + 1)))
    spec = np.fft.rfft(x, m) * response(np.fft.rfftfreq(m, 1.0 / rate))
    return np.fft.irfft(spec, m)[:n]


def _lowpass1(fc: float):
    return lambda f: 1.0 / (1.0 + 1j * f / fc)


def voice_quality(samples: np.ndarray, rate: int, emotion: str, rng: np.random.Generator) -> np.ndarray:
    """Emotion-specific phonation on top of espeak's prosody.

    Tense (angry) voices have more high-frequency energy and saturate; pressed (frustrated)
    voices likewise, less so and lower; lax, breathy (sad) voices are darker with aspiration
    noise; smiling (happy) voices are a little brighter.
    Modelled as a first-order spectral tilt, envelope-following breath noise and a soft
    clipper.
    """
    tilt, breath, drive = VOICE_QUALITY[emotion]
    x = samples.astype(np.float64)
    if tilt > 0:  # pre-emphasis blend: brighter
        hi = x.copy()
        hi[1:] -= 0.9 * x[:-1]
        x = (1 - tilt) * x + tilt * 1.6 * hi
    elif tilt < 0:  # first-order low-pass blend: darker
        x = (1 + tilt) * x + (-tilt) * 1.3 * _filtered(x, rate, _lowpass1(1200.0))
    if breath > 0:
        env = _filtered(np.abs(x), rate, _lowpass1(30.0))
        noise = _filtered(rng.normal(size=x.shape[0]), rate,
                          lambda f: ((f > 1500.0) & (f < 6000.0)).astype(float))
        x = x + breath * 4.0 * env * noise
    if drive > 0:
        x = np.tanh(drive * x) / np.tanh(drive)
    return x


def _ssml(text: str, pause_ms: int) -> tuple[str, bool]:
    if not pause_ms:
        return text, False
    words = text.split()
    mid = max(1, len(words) // 2)
    body = " ".join(words[:mid]) + f' <break time="{pause_ms}ms"/> ' + " ".join(words[mid:])
    return f"<speak>{body}</speak>", True


def speak(text: str, prosody: Prosody, *, rate: int | None) -> tuple[Audio, list[espeak.PhonemeEvent]]:
    """Synthesize ``text`` with the given prosody, at ``rate`` Hz (None: espeak's own rate)."""
    body, ssml = _ssml(text, prosody.pause_ms)
    return espeak.synthesize(body, voice=VOICE, rate_wpm=prosody.rate_wpm, pitch=prosody.pitch,
                             pitch_range=prosody.pitch_range, volume=prosody.volume,
                             word_gap=prosody.word_gap, ssml=ssml, sample_rate=rate)


def phone_segments(events: list[espeak.PhonemeEvent], *, offset: float, end: float) -> list[tuple]:
    """ARPAbet phones from espeak's phoneme events.

    Returns (phone, start, end, stress, word) tuples covering ``[0, end]``: silence before the
    speech, espeak pauses merged into ``sil``, and silence after it. An espeak phoneme that is
    two ARPAbet phones (``aI3`` fire -> AY ER) is split evenly; the linking ``r`` espeak writes
    after an r-coloured vowel is dropped (its time goes to the vowel).
    """
    raw: list[tuple[str, float, int, str]] = []  # (espeak mnemonic, start, stress, word)
    for ev in events:
        raw.append((ev.phoneme, ev.time + offset, ev.stress, ev.word))
    rows: list[list] = []
    prev = ""
    for i, (mn, start, stress, word) in enumerate(raw):
        stop = raw[i + 1][1] if i + 1 < len(raw) else end
        if mn in ("r", "r-") and prev in espeak.R_VOWELS and rows:
            rows[-1][2] = stop
            prev = mn
            continue
        prev = mn
        phones = espeak.espeak_arpabet_one(mn)
        if not phones:
            if rows:
                rows[-1][2] = stop
            continue
        step = (stop - start) / len(phones)
        for k, ph in enumerate(phones):
            st = stress if ph[0] in "AEIOU" else 0
            w = "" if ph == SILENCE else word.strip(".,;:!?\"'").lower()
            rows.append([ph, start + k * step, start + (k + 1) * step, st, w])
    # silence at both ends; merge consecutive silences
    if not rows or rows[0][1] > 0:
        rows.insert(0, [SILENCE, 0.0, rows[0][1] if rows else end, 0, ""])
    if rows[-1][2] < end:
        rows.append([SILENCE, rows[-1][2], end, 0, ""])
    merged: list[list] = []
    for i, r in enumerate(rows):
        inner = 0 < i < len(rows) - 1
        if merged and r[0] == SILENCE and merged[-1][0] == SILENCE:
            merged[-1][2] = r[2]
        elif merged and r[0] == SILENCE and inner and r[2] - r[1] < MIN_PAUSE:
            merged[-1][2] = r[2]  # a blip of silence between words is part of the phone before
        elif r[2] - r[1] > 1e-9:
            merged.append(r)
    return [tuple(r) for r in merged]


STOPS = ("P", "B", "T", "D", "K", "G", "CH", "JH")


def include_closures(phones: list[tuple], samples: np.ndarray, rate: int) -> list[tuple]:
    """Move each stop's start back over its closure silence.

    espeak reports a stop at its release burst and counts the closure (near-silence) into the
    phone before; a transcriber or forced aligner gives the closure to the stop. The closure
    is found in the audio: the quiet run (< -40 dBFS, 5 ms windows) that ends at the
    reported start, at most 120 ms long and leaving the phone before at least 30 ms. After a
    silence, the stop gets 50 ms of it.
    """
    hop = max(1, rate // 200)
    n = samples.shape[0] // hop
    x = samples[: n * hop].astype(np.float64).reshape(n, hop)
    db = 10 * np.log10(np.mean(x * x, axis=1) + 1e-12)
    rows = [list(r) for r in phones]
    for i in range(1, len(rows)):
        if rows[i][0] not in STOPS:
            continue
        prev = rows[i - 1]
        start = rows[i][1]
        if prev[0] == SILENCE:
            new = max(prev[1] + 0.02, start - 0.05)
        else:
            k = int(start * rate) // hop - 1
            floor = max(prev[1] + 0.03, start - 0.12)
            while k >= 0 and k * hop / rate > floor and db[k] < -40.0:
                k -= 1
            new = max(floor, (k + 1) * hop / rate)
        if new < start:
            prev[2] = new
            rows[i][1] = new
    return [tuple(r) for r in rows]


def segments_of(phones: list[tuple]) -> list[Segment]:
    return [Segment(p, s, e, st) for p, s, e, st, _ in phones]
