"""A ctypes binding to libespeak-ng (shipped by the PyPI package ``espeakng-loader``).

Three jobs, used by the simulator and the aligner alike:

- :func:`synthesize`: speech audio plus the phoneme events libespeak-ng reports through its
  synthesis callback (``espeakEVENT_PHONEME``), each with its sample position;
- :func:`phonemize`: text to espeak phoneme mnemonics (an offline grapheme-to-phoneme step);
- :func:`espeak_to_arpabet`: espeak mnemonics to ARPAbet phones (no stress, ``animepipe.vocab``).

libespeak-ng keeps global state and is not re-entrant, so every call here holds one lock;
parallel synthesis needs processes, not threads. It also carries synthesis state from one
call to the next (the same text comes out a few samples different each time), so
:func:`synthesize` runs each synthesis in a fresh fork of a small helper process
(``animepipe.speech._espeak_zygote``) whose library has never synthesized: same call, same samples.
The library itself is loaded in this process only for :func:`phonemize` (and for
``synthesize(..., deterministic=False)``).
"""

from __future__ import annotations

import atexit
import ctypes
import json
import os
import struct
import subprocess
import sys
import threading
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from animepipe.audio import Audio
from animepipe.vocab import SILENCE

# speak_lib.h constants
_CHARS_UTF8 = 1
_SSML = 0x10
_P_RATE, _P_VOLUME, _P_PITCH, _P_RANGE, _P_WORDGAP = 1, 2, 3, 4, 7

_LOCK = threading.RLock()
_STATE: dict = {}


def _engine():
    """libespeak-ng in this process (for phonemizing and non-deterministic synthesis)."""
    if "engine" not in _STATE:
        from animepipe.speech._espeak_zygote import Engine

        _STATE["engine"] = Engine()
    return _STATE["engine"]


class _Zygote:
    """Client of the helper process that serves each synthesis from a fresh fork
    (``animepipe.speech._espeak_zygote``)."""

    def __init__(self) -> None:
        self.pid = os.getpid()
        # the helper imports the same animepipe as this process: its sys.path, not the cwd's
        self.proc = subprocess.Popen([sys.executable, "-m", "animepipe.speech._espeak_zygote"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, bufsize=0,
                                     env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
        self.rate = int(self._read()[0]["rate"])

    def _read(self) -> tuple[dict, bytes]:
        def exact(n: int) -> bytes:
            buf = bytearray()
            while len(buf) < n:
                block = self.proc.stdout.read(n - len(buf))
                if not block:
                    raise RuntimeError("the espeak-ng helper process exited")
                buf += block
            return bytes(buf)

        n_head, n_pcm = struct.unpack("<QQ", exact(16))
        head = json.loads(exact(n_head))
        return head, exact(n_pcm)

    def synth(self, text: str, flags: int, params: tuple, voice: str) -> tuple[np.ndarray, list]:
        req = json.dumps({"text": text, "flags": flags, "params": [list(p) for p in params], "voice": voice})
        self.proc.stdin.write(req.encode() + b"\n")
        head, pcm = self._read()
        if not head["ok"]:
            raise RuntimeError(f"espeak-ng synthesis failed: {head['error']}")
        return np.frombuffer(pcm, dtype="<i2").astype(np.int16), [tuple(e) for e in head["events"]]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout):
            if f is not None and not f.closed:
                f.close()


def _zygote() -> _Zygote:
    z = _STATE.get("zygote")
    if z is None or z.pid != os.getpid() or z.proc.poll() is not None:
        z = _STATE["zygote"] = _Zygote()
        atexit.register(z.close)
    return z


def native_rate() -> int:
    """The sampling rate libespeak-ng synthesizes at (22050 Hz for its own voices)."""
    with _LOCK:
        return _engine().rate


@dataclass(frozen=True)
class PhonemeEvent:
    """One phoneme as libespeak-ng reported it.

    Attributes
    ----------
    phoneme : str
        espeak mnemonic with stress marks removed (``"aI"``, ``"t#"``; pauses start with ``_``).
    stress : int
        0 unstressed, 1 secondary (``,``), 2 primary (``'``).
    sample : int
        Start, in samples of the returned audio.
    time : float
        Start in seconds.
    word : str
        The word of the text it belongs to (empty for pauses).
    word_index : int
        0-based index of that word in the text (-1 for pauses).
    """

    phoneme: str
    stress: int
    sample: int
    time: float
    word: str
    word_index: int


def synthesize(text: str, *, voice: str = "en-us", rate_wpm: int = 175, pitch: int = 50,
               pitch_range: int = 50, volume: int = 100, word_gap: int = 0, ssml: bool = False,
               sample_rate: int | None = None,
               deterministic: bool = True) -> tuple[Audio, list[PhonemeEvent]]:
    """Speak ``text`` with libespeak-ng; return the audio and its phoneme events.

    Parameters
    ----------
    text : str
        UTF-8 text (SSML when ``ssml``; ``<break time="300ms"/>`` inserts pauses).
    voice : str
        espeak voice name, optionally with a variant (``"en-us+m3"``).
    rate_wpm : int
        Speaking rate, words per minute (80-450).
    pitch, pitch_range : int
        Base pitch and pitch range, 0-100 (50 = the voice's normal).
    volume : int
        0-200 (100 = normal; above it espeak compresses, as loud speech does).
    word_gap : int
        Extra pause between words, units of 10 ms.
    sample_rate : int, optional
        Resample the audio (soxr) and the event positions to this rate; default: native.
    deterministic : bool
        libespeak-ng carries synthesis state from one call to the next (the same text comes
        out a few samples different each time), so by default each synthesis runs in a
        fork of a small helper process whose library has never synthesized
        (``animepipe.speech._espeak_zygote``): the same call then gives the same samples in any
        process and any order (a few ms extra).

    Returns
    -------
    audio : Audio
        Mono float32 speech.
    events : list of PhonemeEvent
        In time order. The last one is a pause (``_``) at the end of the speech.
    """
    data = text.encode("utf-8")
    flags = _CHARS_UTF8 | (_SSML if ssml else 0)
    params = ((_P_RATE, rate_wpm), (_P_VOLUME, volume), (_P_PITCH, pitch), (_P_RANGE, pitch_range),
              (_P_WORDGAP, word_gap))
    with _LOCK:
        if deterministic and hasattr(os, "fork"):
            z = _zygote()
            rate = z.rate
            pcm, raw = z.synth(text, flags, params, voice)
        else:
            eng = _engine()
            rate = eng.rate
            pcm_bytes, events = eng.synth(data, flags, [list(p) for p in params], voice)
            pcm, raw = np.frombuffer(pcm_bytes, dtype="<i2").astype(np.int16), [tuple(e) for e in events]
    audio = Audio(pcm.astype(np.float32) / 32768.0, rate)
    # Word events give the character span of each word; phoneme events name the position of
    # the word they belong to.
    words: dict[int, tuple[int, str]] = {}
    for ev in raw:
        if ev[0] == "W":
            _, number, _, pos, length = ev
            word = text.encode("utf-8")[pos - 1:pos - 1 + length].decode("utf-8", "replace")
            words[pos] = (number - 1, word)
    scale = 1.0
    if sample_rate is not None and int(sample_rate) != rate:
        scale = int(sample_rate) / rate
        audio = audio.resample(int(sample_rate))
    out: list[PhonemeEvent] = []
    for ev in raw:
        if ev[0] != "P":
            continue
        _, name, sample, pos = ev
        stress = 2 if name.startswith("'") else 1 if name.startswith(",") else 0
        name = name.lstrip("',")
        s = int(round(sample * scale))
        if name.startswith("_"):
            idx, word = -1, ""
        else:
            idx, word = words.get(pos, (-1, ""))
        out.append(PhonemeEvent(name, stress, s, s / audio.rate, word, idx))
    return audio, out


def phonemize(text: str, *, voice: str = "en-us", separator: str = "_") -> str:
    """Text to espeak phoneme mnemonics: words separated by spaces, phonemes by ``separator``.

    Stress marks (``'`` primary, ``,`` secondary) stay on the vowel they precede; clauses
    (commas, full stops) are joined with a space. Example: ``"big cat"`` gives
    ``"b_'I_g k_'a_t"``.
    """
    out = []
    with _LOCK:
        eng = _engine()
        eng.set_voice(voice)
        lib = eng.lib
        buf = ctypes.c_char_p(text.encode("utf-8"))
        ptr = ctypes.pointer(buf)
        mode = ord(separator) << 8 if separator else 0
        while ptr.contents.value:
            res = lib.espeak_TextToPhonemes(ptr, _CHARS_UTF8, mode)
            if res:
                out.append(res.decode("utf-8", "replace").strip())
    return " ".join(s for s in out if s)


# ------------------------------------------------------------------ espeak -> ARPAbet
#: espeak-ng en-us mnemonics to ARPAbet (CMU set, no stress). Vowels whose mnemonic
#: carries an r (``A@`` car, ``e@`` hair, ``o@`` four) give the vowel plus R, and the
#: linking ``r``/``r-`` espeak sometimes writes after them is then dropped.
ESPEAK_ARPABET: dict[str, tuple[str, ...]] = {
    # vowels
    "a": ("AE",), "aa": ("AE",), "a#": ("AH",), "A:": ("AA",), "A": ("AA",), "0": ("AA",),
    "A@": ("AA", "R"), "e@": ("EH", "R"), "o@": ("AO", "R"), "O@": ("AO", "R"), "U@": ("UH", "R"),
    "i@3": ("IH", "R"), "IR": ("IH", "R"), "VR": ("ER",), "aI3": ("AY", "ER"), "aU3": ("AW", "ER"),
    "aI@": ("AY", "AH"), "aU@": ("AW", "AH"), "i@": ("IY", "AH"),
    "E": ("EH",), "e": ("EH",), "I": ("IH",), "I#": ("IH",), "I2": ("IH",), "i": ("IY",), "i:": ("IY",),
    "O": ("AO",), "O:": ("AO",), "OI": ("OY",), "U": ("UH",), "V": ("AH",), "u:": ("UW",), "u": ("UW",),
    "aI": ("AY",), "aU": ("AW",), "eI": ("EY",), "oU": ("OW",), "oU#": ("OW",),
    "@": ("AH",), "@-": ("AH",), "@2": ("AH",), "@5": ("AH",), "@L": ("AH", "L"), "3": ("ER",), "3:": ("ER",),
    # consonants
    "p": ("P",), "b": ("B",), "t": ("T",), "d": ("D",), "k": ("K",), "g": ("G",), "f": ("F",), "v": ("V",),
    "s": ("S",), "z": ("Z",), "h": ("HH",), "m": ("M",), "n": ("N",), "l": ("L",), "r": ("R",), "w": ("W",),
    "j": ("Y",), "T": ("TH",), "D": ("DH",), "S": ("SH",), "Z": ("ZH",), "tS": ("CH",), "dZ": ("JH",),
    "N": ("NG",), "t#": ("T",), "d#": ("D",), "z#": ("Z",), "r-": ("R",), "n-": ("AH", "N"),
    "m-": ("AH", "M"), "l-": ("AH", "L"), "?": ("T",), "x": ("K",), "W": ("W",), "hw": ("W",), "C": ("HH",),
}
R_VOWELS = {k for k, v in ESPEAK_ARPABET.items() if len(v) == 2 and v[1] == "R"}
_IGNORED = {";", "", "||", "|", "=", "%"}


def espeak_arpabet_one(mnemonic: str) -> tuple[str, ...]:
    """ARPAbet phones of one espeak mnemonic (stress marks ignored; pauses give ``sil``).

    Unknown mnemonics fall back to their longest known prefix, else give ``()``.
    """
    m = mnemonic.strip().lstrip("',%=")
    if m in _IGNORED:
        return ()
    if m.startswith("_"):
        return (SILENCE,)
    if m in ESPEAK_ARPABET:
        return ESPEAK_ARPABET[m]
    for k in range(len(m) - 1, 0, -1):  # e.g. "aI@3" -> "aI@", "t#2" -> "t#"
        if m[:k] in ESPEAK_ARPABET:
            return ESPEAK_ARPABET[m[:k]]
    return ()


def espeak_to_arpabet(phonemes: str | Iterable[str]) -> list[str]:
    """espeak mnemonics to a flat list of ARPAbet phones (no stress marks).

    Parameters
    ----------
    phonemes : str or iterable of str
        Output of :func:`phonemize` (split on spaces and ``_``), or a sequence of mnemonics.
    """
    if isinstance(phonemes, str):
        items = [p for w in phonemes.split() for p in w.split("_")]
    else:
        items = list(phonemes)
    out: list[str] = []
    prev = ""
    for item in items:
        m = item.strip().lstrip("',%=")
        if m in ("r", "r-") and prev in R_VOWELS:
            prev = m
            continue
        out.extend(espeak_arpabet_one(m))
        if m not in _IGNORED:
            prev = m
    return out


def pronounce(word: str, *, voice: str = "en-us") -> list[str]:
    """ARPAbet pronunciation of one word (or short text) by espeak's rules and dictionary."""
    return [p for p in espeak_to_arpabet(phonemize(word, voice=voice)) if p != SILENCE]
