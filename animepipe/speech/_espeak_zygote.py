"""A small helper process that forks one child per espeak-ng synthesis.

libespeak-ng keeps synthesis state from one call to the next, so the same text comes out a
few samples different each time. This process initialises the library and never
synthesizes itself; each request is served by a fresh fork of it, so every synthesis starts
from the same state (deterministic in any process and any order). It imports only the
standard library and ``espeakng_loader``, so forking it is cheap (a forked numpy-laden
worker costs tens of milliseconds).

Protocol on stdin/stdout: a request is one JSON line ``{"text", "flags", "params", "voice"}``;
the answer is ``<u64 header length><u64 pcm length>`` + JSON header (``{"ok", "events"}`` or
``{"ok": false, "error"}``) + int16 little-endian PCM.
"""

from __future__ import annotations

import ctypes
import json
import os
import struct
import sys

_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INIT_PHONEME_EVENTS = 0x0001
_POS_CHARACTER = 1
_EV_WORD, _EV_PHONEME, _EV_LIST_TERMINATED = 1, 7, 0


class EventId(ctypes.Union):
    _fields_ = [("number", ctypes.c_int), ("name", ctypes.c_char_p), ("string", ctypes.c_char * 8)]


class Event(ctypes.Structure):
    _fields_ = [("type", ctypes.c_int), ("unique_identifier", ctypes.c_uint),
                ("text_position", ctypes.c_int), ("length", ctypes.c_int),
                ("audio_position", ctypes.c_int), ("sample", ctypes.c_int),
                ("user_data", ctypes.c_void_p), ("id", EventId)]


CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.POINTER(Event))


class Engine:
    """libespeak-ng loaded and initialised in this process (synchronous mode, phoneme events)."""

    def __init__(self) -> None:
        import espeakng_loader

        lib = ctypes.CDLL(espeakng_loader.get_library_path())
        lib.espeak_Initialize.restype = ctypes.c_int
        lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
        lib.espeak_SetSynthCallback.argtypes = [CALLBACK]
        lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
        lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
        lib.espeak_Synth.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int,
                                     ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p]
        lib.espeak_TextToPhonemes.restype = ctypes.c_char_p
        lib.espeak_TextToPhonemes.argtypes = [ctypes.POINTER(ctypes.c_char_p), ctypes.c_int, ctypes.c_int]
        self.rate = lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0,
                                          espeakng_loader.get_data_path().encode(), _INIT_PHONEME_EVENTS)
        if self.rate <= 0:
            raise RuntimeError("espeak_Initialize failed (libespeak-ng data not found)")
        self.lib = lib
        self.voice: str | None = None
        self.chunks: list[bytes] = []
        self.events: list[list] = []

        def callback(wav, n, events):  # called from espeak_Synth, in this thread
            if wav and n > 0:
                self.chunks.append(ctypes.string_at(wav, 2 * n))
            i = 0
            while events[i].type != _EV_LIST_TERMINATED:
                e = events[i]
                if e.type == _EV_PHONEME:
                    name = e.id.string.decode("utf-8", "replace")
                    self.events.append(["P", name, e.sample, e.text_position])
                elif e.type == _EV_WORD:
                    self.events.append(["W", e.id.number, e.sample, e.text_position, e.length])
                i += 1
            return 0

        self._callback = CALLBACK(callback)  # keep a reference: ctypes does not
        lib.espeak_SetSynthCallback(self._callback)

    def set_voice(self, voice: str) -> None:
        if self.voice != voice:
            if self.lib.espeak_SetVoiceByName(voice.encode()) != 0:
                raise ValueError(f"espeak-ng has no voice {voice!r}")
            self.voice = voice

    def synth(self, text: bytes, flags: int, params: list, voice: str) -> tuple[bytes, list]:
        """Synthesize in this process: little-endian int16 PCM and the raw event lists."""
        self.set_voice(voice)
        for param, value in params:
            self.lib.espeak_SetParameter(int(param), int(value), 0)
        self.chunks, self.events = [], []
        err = self.lib.espeak_Synth(text, len(text) + 1, 0, _POS_CHARACTER, 0, int(flags), None, None)
        self.lib.espeak_Synchronize()
        if err != 0:
            raise RuntimeError(f"espeak_Synth failed with code {err}")
        return b"".join(self.chunks), self.events


def _answer(out: int, head: dict, pcm: bytes = b"") -> None:
    h = json.dumps(head).encode()
    msg = struct.pack("<QQ", len(h), len(pcm)) + h + pcm
    view = memoryview(msg)
    while view:
        view = view[os.write(out, view):]


def main() -> None:
    engine = Engine()
    out = sys.stdout.fileno()
    _answer(out, {"ok": True, "rate": engine.rate})
    for line in sys.stdin.buffer:
        req = json.loads(line)
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:  # child: one synthesis from the pristine state, then leave
            try:
                os.close(r)
                try:
                    pcm, events = engine.synth(req["text"].encode("utf-8"), req["flags"], req["params"],
                                               req["voice"])
                    _answer(w, {"ok": True, "events": events}, pcm)
                except Exception as exc:  # noqa: BLE001 - reported to the client
                    _answer(w, {"ok": False, "error": repr(exc)})
            finally:
                os._exit(0)
        os.close(w)
        parts = []
        while True:
            block = os.read(r, 1 << 20)
            if not block:
                break
            parts.append(block)
        os.close(r)
        _, status = os.waitpid(pid, 0)
        data = b"".join(parts)
        if status != 0 or len(data) < 16:
            _answer(out, {"ok": False, "error": f"synthesis process died (status {status})"})
        else:
            view = memoryview(data)
            while view:
                view = view[os.write(out, view):]


if __name__ == "__main__":
    main()
