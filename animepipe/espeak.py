"""A ctypes binding to libespeak-ng (shipped by the PyPI package ``espeakng-loader``).

Three jobs, used by the simulator and the aligner alike:

- :func:`synthesize`: speech audio plus the phoneme events libespeak-ng reports through its
  synthesis callback (``espeakEVENT_PHONEME``), each with its sample position;
- :func:`phonemize`: text to espeak phoneme mnemonics (an offline grapheme-to-phoneme step);
- :func:`espeak_to_arpabet`: espeak mnemonics to ARPAbet phones (no stress, ``animepipe.vocab``).

libespeak-ng keeps global state and is not re-entrant, so every call here holds one lock;
parallel synthesis needs processes, not threads.
"""

from __future__ import annotations

import ctypes
import json
import os
import struct
import threading
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from .audio import Audio
from .vocab import SILENCE

# speak_lib.h constants
_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INIT_PHONEME_EVENTS = 0x0001
_POS_CHARACTER = 1
_CHARS_UTF8 = 1
_SSML = 0x10
_EV_WORD, _EV_PHONEME, _EV_LIST_TERMINATED = 1, 7, 0
_P_RATE, _P_VOLUME, _P_PITCH, _P_RANGE, _P_WORDGAP = 1, 2, 3, 4, 7


class _EventId(ctypes.Union):
    _fields_ = [("number", ctypes.c_int), ("name", ctypes.c_char_p), ("string", ctypes.c_char * 8)]


class _Event(ctypes.Structure):
    _fields_ = [("type", ctypes.c_int), ("unique_identifier", ctypes.c_uint),
                ("text_position", ctypes.c_int), ("length", ctypes.c_int),
                ("audio_position", ctypes.c_int), ("sample", ctypes.c_int),
                ("user_data", ctypes.c_void_p), ("id", _EventId)]


_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int,
                             ctypes.POINTER(_Event))

_LOCK = threading.RLock()
_STATE: dict = {}


def _lib():
    """Load and initialise libespeak-ng once per process; returns (lib, sample_rate)."""
    if "lib" in _STATE:
        return _STATE["lib"], _STATE["rate"]
    import espeakng_loader

    lib = ctypes.CDLL(espeakng_loader.get_library_path())
    lib.espeak_Initialize.restype = ctypes.c_int
    lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
    lib.espeak_SetSynthCallback.argtypes = [_CALLBACK]
    lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
    lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
    lib.espeak_Synth.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int,
                                 ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p]
    lib.espeak_TextToPhonemes.restype = ctypes.c_char_p
    lib.espeak_TextToPhonemes.argtypes = [ctypes.POINTER(ctypes.c_char_p), ctypes.c_int, ctypes.c_int]
    rate = lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0,
                                 espeakng_loader.get_data_path().encode(), _INIT_PHONEME_EVENTS)
    if rate <= 0:
        raise RuntimeError("espeak_Initialize failed (libespeak-ng data not found)")
    _STATE["chunks"], _STATE["events"] = [], []

    def callback(wav, n, events):  # called by espeak_Synth in this thread (synchronous mode)
        if wav and n > 0:
            _STATE["chunks"].append(np.ctypeslib.as_array(wav, shape=(n,)).copy())
        i = 0
        while events[i].type != _EV_LIST_TERMINATED:
            e = events[i]
            if e.type == _EV_PHONEME:
                _STATE["events"].append(("P", e.id.string.decode("utf-8", "replace"), e.sample,
                                         e.text_position))
            elif e.type == _EV_WORD:
                _STATE["events"].append(("W", e.id.number, e.sample, e.text_position, e.length))
            i += 1
        return 0

    _STATE["callback"] = _CALLBACK(callback)  # keep a reference: ctypes does not
    lib.espeak_SetSynthCallback(_STATE["callback"])
    _STATE["lib"], _STATE["rate"], _STATE["voice"] = lib, rate, None
    return lib, rate


def _set_voice(lib, voice: str) -> None:
    if _STATE.get("voice") != voice:
        if lib.espeak_SetVoiceByName(voice.encode()) != 0:
            raise ValueError(f"espeak-ng has no voice {voice!r}")
        _STATE["voice"] = voice


def native_rate() -> int:
    """The sampling rate libespeak-ng synthesizes at (22050 Hz for its own voices)."""
    with _LOCK:
        return _lib()[1]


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
               sample_rate: int | None = None, deterministic: bool = True) -> tuple[Audio, list[PhonemeEvent]]:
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
        forked child of a process whose library has never synthesized: the same call then
        gives the same samples in any process, in any order (about 10-30 ms extra).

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
        _, rate = _lib()
        if deterministic and hasattr(os, "fork"):
            pcm, raw = _in_child(_synth_raw, data, flags, params, voice)
        else:
            pcm, raw = _synth_raw(data, flags, params, voice)
    audio = Audio(pcm.astype(np.float32) / 32768.0, rate)
    # Word events give the character span of each word; phoneme events name the position of
    # the word they belong to.
    words: dict[int, tuple[int, str]] = {}
    for ev in raw:
        if ev[0] == "W":
            _, number, _, pos, length = ev
            words[pos] = (number - 1, text.encode("utf-8")[pos - 1:pos - 1 + length].decode("utf-8", "replace"))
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


def _synth_raw(data: bytes, flags: int, params: tuple, voice: str) -> tuple[np.ndarray, list]:
    """Synthesize in this process; returns int16 samples and the raw event tuples."""
    lib, _ = _lib()
    _set_voice(lib, voice)
    for param, value in params:
        lib.espeak_SetParameter(param, int(value), 0)
    _STATE["chunks"].clear()
    _STATE["events"].clear()
    err = lib.espeak_Synth(data, len(data) + 1, 0, _POS_CHARACTER, 0, flags, None, None)
    lib.espeak_Synchronize()
    if err != 0:
        raise RuntimeError(f"espeak_Synth failed with code {err}")
    chunks = _STATE["chunks"]
    pcm = np.concatenate(chunks) if chunks else np.zeros(0, np.int16)
    return pcm.astype(np.int16), [list(e) for e in _STATE["events"]]


def _in_child(fn, *args) -> tuple[np.ndarray, list]:
    """Run ``fn(*args) -> (int16 array, JSON-able list)`` in a forked child, so this
    process's libespeak-ng state stays as initialised."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: compute, send, leave without running any Python clean-up
        code = 0
        try:
            os.close(r)
            try:
                pcm, events = fn(*args)
                head = json.dumps(events).encode()
                msg = struct.pack("<QQ", len(head), pcm.nbytes) + head + pcm.tobytes()
            except Exception as exc:  # noqa: BLE001 - reported to the parent
                code = 1
                msg = struct.pack("<QQ", 0, 0) + repr(exc).encode()
            with os.fdopen(w, "wb") as f:
                f.write(msg)
        finally:
            os._exit(code)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        data = f.read()
    _, status = os.waitpid(pid, 0)
    if status != 0 or len(data) < 16:
        raise RuntimeError(f"espeak-ng synthesis failed in child process: {data[16:].decode(errors='replace')}")
    n_head, n_pcm = struct.unpack("<QQ", data[:16])
    events = [tuple(e) for e in json.loads(data[16:16 + n_head])]
    pcm = np.frombuffer(data[16 + n_head:16 + n_head + n_pcm], dtype=np.int16).copy()
    return pcm, events


def phonemize(text: str, *, voice: str = "en-us", separator: str = "_") -> str:
    """Text to espeak phoneme mnemonics: words separated by spaces, phonemes by ``separator``.

    Stress marks (``'`` primary, ``,`` secondary) stay on the vowel they precede; clauses
    (commas, full stops) are joined with a space. Example: ``"big cat"`` gives
    ``"b_'I_g k_'a_t"``.
    """
    out = []
    with _LOCK:
        lib, _ = _lib()
        _set_voice(lib, voice)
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
