"""Phoneme segmentation of an utterance (paper section 4.1): forced alignment with pocketsphinx.

The transcript is normalised (:mod:`animepipe.speech.textnorm`), looked up in pocketsphinx's CMU
dictionary, words it lacks get pronunciations from libespeak-ng (:mod:`animepipe.speech.espeak`), and
the word sequence is aligned to the audio in two passes (words with optional pauses, then
phones and states). Without a transcript, phones are recognised with pocketsphinx's phone
loop instead (lower quality, logged as a warning). TextGrids made elsewhere (Montreal Forced
Aligner, Praat) can replace our alignment (:func:`table_from_textgrid`).

Output: a phoneme table, one row per phone, contiguous from 0 to the end of the audio::

    utterance  index  phone  start  end    word
    utt01      0      sil    0.000  0.310  ""
    utt01      1      M      0.310  0.380  mary

pocketsphinx's frames are 10 ms apart and frame ``t`` is analysed over a 25.6 ms window that
starts at ``t * 10 ms``, so a phone that starts at frame ``t`` starts acoustically about
``t * 10 ms + 10 ms`` (half a window, less half a frame step): the ``time_offset_ms`` setting.
Measured on both references of ``animepipe bench align`` (TTS phoneme times and the hand-made
praatio TextGrids), the raw frame times were 10-11 ms early.

Two refinements work below the 10 ms frame step: the phone pass is repeated on the audio
delayed by half a frame and the times averaged (``sub_frame_shifts``), and speech/pause
boundaries move to the steepest level change within 30 ms (``refine_pauses``): the decoder's
window smears both edges of every pause by about 13 ms. A gradual onset (a nasal's murmur, a
breathy vowel) is steepest in the middle of its rise, so from there the boundary moves back
to where the level leaves the pause's own level by ``pause_margin_db`` (and an offset forward
to where it comes back): the two-threshold endpoint rule of Rabiner & Sambur (1975). A
pause-to-stop boundary keeps the decoder's time (the stop's closure is as quiet as the pause;
the level rises at its burst).

The decoder's stop models absorb a pause that ends in a stop closure (a 150 ms silence becomes
one long "P"): a quiet run of at least ``min_hidden_pause_ms`` across a word boundary without a
pause (:func:`hidden_pauses`) makes the text be aligned once more with an explicit ``<sil>``
there. Vowel-nasal, nasal-stop and plosive-fricative boundaries move to their band-energy
landmark within 30 ms (:data:`LANDMARKS`, :func:`refine_landmarks`).

The model's spectral noise subtraction is off by default (``remove_noise``): it made both
references worse, and it kept state from one utterance to the next (now reset per utterance).
"""

from __future__ import annotations

import functools
import logging
import os
import re
from pathlib import Path

import numpy as np
import pandas as pd

from animepipe.audio import Audio
from animepipe.errors import InputError
from animepipe.speech.textnorm import normalize_text
from animepipe.vocab import PHONES, SILENCE, normalize_phone

log = logging.getLogger(__name__)

#: Columns of a phoneme table, in order.
COLUMNS = ("utterance", "index", "phone", "start", "end", "word")

#: Defaults of the ``align:`` config section.
DEFAULTS = {
    "source": "pocketsphinx",  # or "textgrid": import TextGrids made elsewhere
    "textgrid_dir": None,  # with source textgrid: the folder of {utt}.TextGrid
    "beam": 1e-120,  # wide beams: the defaults lose long or abruptly ending utterances
    "wbeam": 1e-100,
    "pbeam": 1e-120,
    "retry_beam": 1e-200,  # one retry with wider beams before giving up
    "silprob": 0.1,  # prior of an optional pause between words (pocketsphinx default 0.005)
    # pocketsphinx's spectral noise subtraction (the en-us model's default): off, because it
    # made boundaries worse on both references of animepipe bench align (clean recordings);
    # worth trying on noisy ones.
    "remove_noise": False,
    # Phone passes on the audio delayed by k/n of a frame, times averaged (1: off; each more
    # costs one phone pass, about half an alignment).
    "sub_frame_shifts": 2,
    "time_offset_ms": 10.0,  # frame-time to acoustic-time correction (module docstring)
    "edge_silence_ms": 20.0,  # gaps at the ends shorter than this join the next phone
    "g2p": "espeak",  # pronunciations of words the CMU dictionary lacks
    # A transcript that lacks words makes the aligner hide speech in long "silences": more
    # than this much voiced speech-level sound in one pause means audio and text do not
    # match (0 switches the check off). Pauses of real speech reached 0.9 s (RAVDESS).
    "max_speech_in_pause_ms": 1000.0,
    # Speech/pause boundaries moved to the steepest level change within +-refine_window_ms
    # (decoder frames are 10 ms and its 25.6 ms window smears onsets and offsets).
    "refine_pauses": True,
    "refine_window_ms": 30.0,
    # ... then back (onsets) or forward (offsets) to where the level is within this many dB of
    # the pause's median level: the edge of a gradual rise or decay, not its middle (None: off).
    # Chosen on simulated sentences other than the benchmark's (3-20 dB gave the same share
    # within 20 ms there and on the real references; 10-15 dB the lowest median error).
    "pause_margin_db": 10.0,
    # Vowel-nasal, nasal-stop and plosive-fricative boundaries moved to their band-energy
    # landmark within +-refine_window_ms (LANDMARKS).
    "refine_landmarks": True,
    # A quiet run at least this long across a word boundary that the decoder gave to a phone
    # (a stop's closure swallows the pause before it) becomes a pause: the text is aligned
    # again with an explicit pause there (0: off). Stop closures are shorter than 100 ms.
    "min_hidden_pause_ms": 100.0,
    # A transcript of another (shorter) sentence still aligns: its few phones are stretched
    # over the speech. Fewer speech phones per second of speech than this, or one speech phone
    # longer than max_phone_ms, gives the warning "transcript does not match the audio" (read
    # speech has 8-15 phones/s; 0 switches the check off).
    "min_phone_rate": 4.0,
    "max_phone_ms": 700.0,
}

_FILLERS = {"<s>", "</s>", "<sil>", "[NOISE]", "[SPEECH]", "(NULL)"}
_SILENCE_PHONES = {"SIL", "+NSN+", "+SPN+", "+NOISE+", "+BREATH+"}
_DECODERS: dict[tuple, object] = {}

#: IPA (and a few other) phone labels seen in imported TextGrids -> ARPAbet.
IPA_ARPABET = {
    "ɑ": "AA", "ɑː": "AA", "a": "AA", "aː": "AA", "ɒ": "AA", "æ": "AE", "ʌ": "AH", "ə": "AH", "ɐ": "AH",
    "ɔ": "AO", "ɔː": "AO", "aʊ": "AW", "aɪ": "AY", "ɛ": "EH", "e": "EY", "eɪ": "EY", "ɝ": "ER",
    "ɚ": "ER", "ɜ": "ER", "ɜː": "ER", "ɪ": "IH", "i": "IY", "iː": "IY", "o": "OW", "oʊ": "OW",
    "əʊ": "OW", "ɔɪ": "OY", "ʊ": "UH", "u": "UW", "uː": "UW", "ʉ": "UW", "ʉː": "UW",
    "œ": "AH",  # not an English phoneme; the praatio example labels barrel's vowel with it
    "b": "B", "tʃ": "CH", "d": "D", "ð": "DH", "f": "F", "ɡ": "G", "g": "G", "h": "HH", "dʒ": "JH",
    "k": "K", "l": "L", "ɫ": "L", "l̩": "L", "m": "M", "m̩": "M", "n": "N", "n̩": "N", "ŋ": "NG", "p": "P",
    "ɹ": "R", "r": "R", "s": "S", "ʃ": "SH", "t": "T", "θ": "TH", "v": "V", "w": "W", "j": "Y",
    "z": "Z", "ʒ": "ZH", "ɾ": "T", "ʔ": "T", "ç": "HH", "c": "K", "ɟ": "G", "tʰ": "T", "pʰ": "P",
    "kʰ": "K", "cʰ": "K", "ʎ": "L", "ɲ": "N", "ɱ": "M", "ɾ̃": "N", "ɫ̩": "L", "dʲ": "D", "tʲ": "T",
    "PT": "P",  # praatio's bobby example: one interval for the cluster of "ripped"
}
_ARPABET = set(PHONES)
#: Stops and affricates: their closure is silent, so their acoustic onset is the burst.
_STOPS = {"P", "B", "T", "D", "K", "G", "CH", "JH"}
_VOWELS = {"AA", "AE", "AH", "AO", "AW", "AY", "EH", "ER", "EY", "IH", "IY", "OW", "OY", "UH", "UW"}
_NASALS = {"M", "N", "NG"}
_PLOSIVES = {"P", "B", "T", "D", "K", "G"}
_FRICATIVES = {"F", "V", "TH", "DH", "S", "Z", "SH", "ZH", "HH"}
#: Inner boundaries with an acoustic landmark (Stevens' abrupt band-energy changes): phones
#: before, phones after, band in Hz, and the level change that marks the boundary. Kept only
#: where it helped on simulated speech of other sentences than the benchmark's and did not hurt
#: the real references (animepipe/bench/align.py). Tried and left out: liquid-vowel and
#: vowel-liquid (worse on simulated speech, whose liquids end later than the real ones' labels),
#: vowel-stop and fricative-vowel (better on simulated speech, worse on the real references),
#: fricative-stop (no real reference boundary to check it on).
LANDMARKS = (
    (_VOWELS, _NASALS, (1000.0, 3000.0), "fall"),  # oral closure: F2-F3 energy drops
    (_NASALS, _STOPS, (0.0, 1000.0), "fall"),  # velum closes: the nasal murmur ends
    # the release: burst and frication start together; above 1 kHz, clear of the voice bar
    # of a voiced closure
    (_PLOSIVES, _FRICATIVES, (1000.0, 8000.0), "rise"),
)


def settings(config: dict | None) -> dict:
    """The ``align`` settings: defaults updated by ``config["align"]`` (or a bare section)."""
    config = config or {}
    section = config.get("align", config) if isinstance(config, dict) else {}
    return {**DEFAULTS, **{k: v for k, v in (section or {}).items() if k in DEFAULTS}}


def to_arpabet(label: str) -> str | None:
    """An imported phone label as ARPAbet without stress (``sil`` for pauses), or None."""
    lab = label.strip()
    sil = normalize_phone(lab)
    if sil == SILENCE:
        return SILENCE
    if sil in _ARPABET:
        return sil
    lab = lab.replace("ˈ", "").replace("ˌ", "")
    for key in (lab, lab.replace("ː", ""), lab.lower()):
        if key in IPA_ARPABET:
            return IPA_ARPABET[key]
    return None


# ----------------------------------------------------------------------------- decoder
def decoder(config: dict | None = None, *, wide: bool = False):
    """One pocketsphinx Decoder per process and setting (start-up costs about 0.3 s).

    ``wide`` selects the retry beams.
    """
    s = settings(config)
    beams = (s["retry_beam"],) * 3 if wide else (s["beam"], s["wbeam"], s["pbeam"])
    key = (*(float(b) for b in beams), float(s["silprob"]), bool(s["remove_noise"]))
    if key not in _DECODERS:
        from pocketsphinx import Decoder

        # bestpath=False: with the lattice rescoring the second (phone) pass can fail.
        dec = Decoder(samprate=16000, bestpath=False, beam=key[0], wbeam=key[1],
                      pbeam=key[2], silprob=key[3], loglevel="FATAL")
        if dec.config["remove_noise"] != key[4]:
            # the model's feat.params switches noise subtraction on over the constructor's
            # arguments; the setting applies once the feature extraction is rebuilt
            dec.config["remove_noise"] = key[4]
            dec.reinit_feat()
        _DECODERS[key] = dec
    return _DECODERS[key]


def _pcm16(audio: Audio) -> bytes:
    a = audio.mono().resample(16000)
    return (np.clip(a.samples, -1.0, 1.0) * 32767.0).astype("<i2").tobytes()


def pronunciations(words: list[str], *, config: dict | None = None, where: str | None = None,
                   dec=None) -> dict[str, str]:
    """Make sure every word is in a decoder's dictionary; returns the words that were added.

    Words missing from the CMU dictionary get an ARPAbet pronunciation from libespeak-ng
    (computed once per process, logged the first time). A word without one raises
    :class:`InputError` naming ``where``.

    Parameters
    ----------
    dec : pocketsphinx.Decoder, optional
        The decoder to extend (default: ``decoder(config)``).
    """
    dec = dec if dec is not None else decoder(config)
    added: dict[str, str] = {}
    for w in dict.fromkeys(words):
        if w in _OOV:
            pron = _OOV[w]
        elif dec.lookup_word(w) is not None:
            continue
        else:
            phones = _g2p(w)
            if not phones:
                raise InputError(where, f"no pronunciation for the word {w!r} (not in the CMU "
                                        "dictionary, and the grapheme-to-phoneme step gave none)")
            pron = _OOV[w] = " ".join(phones)
            log.info("out-of-vocabulary word %r: pronunciation %s (espeak-ng)", w, pron)
        if dec.lookup_word(w) is None:
            dec.add_word(w, pron, True)
        added[w] = pron
    return added


_OOV: dict[str, str] = {}  # pronunciations made by the G2P step in this process


def _g2p(word: str) -> list[str]:
    from animepipe.speech.espeak import espeak_to_arpabet, phonemize

    phones = [p for p in espeak_to_arpabet(phonemize(word.replace("'", ""))) if p != SILENCE]
    return [p for p in phones if p in _ARPABET]


def _fresh_features(dec) -> None:
    """Restart the decoder's feature extraction (about 40 us).

    With ``remove_noise`` on, the spectral noise subtraction carries its noise estimate over
    from one utterance to the next; without the restart an utterance's times depend on what
    the process aligned before (bobby's P-DH boundary moved by 10 ms). Called before each
    utterance's first pass; its later passes keep the estimate made on its own audio.
    """
    dec.reinit_feat()


def _decode_align(dec, pcm: bytes, text: str, *, shifts: int = 1):
    """Two-pass alignment; segments (name, start_frame, end_frame, word, word_id).

    With ``shifts > 1`` the phone pass is repeated on the audio delayed by fractions of a
    frame (the word pass is reused) and the frame times are averaged over the passes that
    give the same phone sequence, which halves the 10 ms quantisation.
    """
    dec.set_align_text(text)
    _fresh_features(dec)
    dec.start_utt()
    dec.process_raw(pcm, full_utt=True)
    dec.end_utt()
    runs = []
    for k in range(max(1, int(shifts))):
        delay = int(round(k * 160 / shifts))  # samples at 16 kHz; a frame is 160
        dec.set_alignment()  # RuntimeError when the first pass found no path through the words
        dec.start_utt()
        dec.process_raw(b"\0\0" * delay + pcm, full_utt=True)
        dec.end_utt()
        out = []
        for wi, w in enumerate(dec.get_alignment()):
            word = "" if w.name in _FILLERS else re.sub(r"\(\d+\)$", "", w.name)
            for p in w:
                out.append((p.name, p.start - delay / 160, p.start + p.duration - delay / 160, word, wi))
        if not out:
            raise RuntimeError("empty alignment")
        runs.append(out)
    base = runs[0]
    same = [r for r in runs if [x[0] for x in r] == [x[0] for x in base]]
    if len(same) == 1:
        return base
    f0 = np.mean([[x[1] for x in r] for r in same], axis=0)
    f1 = np.mean([[x[2] for x in r] for r in same], axis=0)
    return [(b[0], float(a), float(e), b[3], b[4]) for b, a, e in zip(base, f0, f1)]


def _recognise_phones(dec, pcm: bytes):
    """Phone-loop recognition (the model's phone trigram); segments as :func:`_decode_align`."""
    if id(dec) not in _ALLPHONE:
        from pocketsphinx import get_model_path

        dec.add_allphone_file("allphone", os.path.join(get_model_path(), "en-us", "en-us-phone.lm.bin"))
        _ALLPHONE.add(id(dec))
    dec.activate_search("allphone")
    _fresh_features(dec)
    dec.start_utt()
    dec.process_raw(pcm, full_utt=True)
    dec.end_utt()
    return [(s.word, s.start_frame, s.end_frame + 1, "", i) for i, s in enumerate(dec.seg())]


_ALLPHONE: set[int] = set()  # decoders that have the phone-loop search


def _table(segments, *, duration: float, utterance: str, offset: float, edge: float,
           frame: float = 0.01) -> pd.DataFrame:
    """Frame segments (name, start_frame, end_frame, word, word_id) -> a phoneme table."""
    rows = []
    for name, f0, f1, word, wid in segments:
        phone = SILENCE if name.upper() in _SILENCE_PHONES else normalize_phone(name)
        word = "" if phone == SILENCE else word
        rows.append([phone, round(f0 * frame + offset, 6), round(f1 * frame + offset, 6), word,
                     wid if word else -1])
    return _finish(rows, duration=duration, utterance=utterance, edge=edge)


def _finish(rows: list[list], *, duration: float, utterance: str, edge: float) -> pd.DataFrame:
    """Rows [phone, start, end, word, word_id] -> a table contiguous over [0, duration].

    Adjacent silences are merged; ``attrs["words"]`` gets the word intervals (phones with the
    same word id), so that a repeated word ("that that") stays two words.
    """
    rows = [list(r) for r in rows if r[1] < duration]
    if not rows:
        rows = [[SILENCE, 0.0, duration, "", -1]]
    for a, b in zip(rows[:-1], rows[1:]):  # each phone ends where the next starts
        a[2] = b[1]
    if rows[0][1] > 0:
        if rows[0][0] == SILENCE or rows[0][1] < edge:
            rows[0][1] = 0.0
        else:
            rows.insert(0, [SILENCE, 0.0, rows[0][1], "", -1])
    if rows[-1][0] == SILENCE or duration - rows[-1][2] < edge:
        rows[-1][2] = duration
    else:
        rows.append([SILENCE, rows[-1][2], duration, "", -1])
    merged: list[list] = []
    for r in rows:
        if r[2] <= r[1] and merged:
            continue  # zero length after clipping
        if merged and r[0] == SILENCE and merged[-1][0] == SILENCE:
            merged[-1][2] = r[2]
        else:
            merged.append(r)
    merged[-1][2] = duration
    words: dict[int, list] = {}
    for _phone, a, b, word, wid in merged:
        if word:
            words.setdefault(wid, [a, b, word])[1] = b
    df = pd.DataFrame([r[:4] for r in merged], columns=["phone", "start", "end", "word"])
    df.insert(0, "index", np.arange(len(df), dtype=np.int64))
    df.insert(0, "utterance", str(utterance))
    df["start"] = df["start"].astype(np.float64)
    df["end"] = df["end"].astype(np.float64)
    df = df[list(COLUMNS)]
    df.attrs["words"] = [(float(a), float(b), w) for a, b, w in words.values()]
    return df


def word_intervals(table: pd.DataFrame) -> list[tuple[float, float, str]]:
    """Word intervals ``(start, end, word)`` of a phoneme table.

    Tables made here keep their word boundaries in ``table.attrs["words"]``; otherwise (a
    table read back from Parquet) consecutive phones with the same non-empty word form one.
    """
    if table.attrs.get("words") is not None:
        return [tuple(w) for w in table.attrs["words"]]
    out: list[list] = []
    prev = None
    for r in table.itertuples(index=False):
        if r.word and r.word == prev:
            out[-1][1] = r.end
        elif r.word:
            out.append([r.start, r.end, r.word])
        prev = r.word
    return [tuple(w) for w in out]


# ----------------------------------------------------------------------------- API
def align(audio: Audio, transcript: str | None, *, utterance: str = "", config: dict | None = None,
          path: str | os.PathLike | None = None) -> pd.DataFrame:
    """Phoneme table of one utterance.

    Parameters
    ----------
    audio : Audio
        Speech, normally 16 kHz mono (other layouts are converted).
    transcript : str or None
        What is said, free text (normalised here). None: phone recognition without words,
        with a logged warning that quality is lower.
    utterance : str
        The ``utterance`` column value.
    config : dict, optional
        Workflow config (its ``align`` section is used) or the section itself.
    path : path-like, optional
        The audio's file, named by errors (default: the utterance).

    Returns
    -------
    pandas.DataFrame
        Columns ``utterance, index, phone, start, end, word``; phones ARPAbet without stress,
        pauses ``sil`` with word ""; times in seconds, contiguous from 0 to the audio's end.
        ``attrs["words"]`` holds the word intervals, ``attrs["oov"]`` the added pronunciations.

    Raises
    ------
    InputError
        Empty audio or transcript, a word without pronunciation, or audio the decoder cannot
        align to the transcript.
    """
    s = settings(config)
    where = os.fspath(path) if path is not None else (utterance or None)
    duration = audio.duration
    if duration < 0.1:
        raise InputError(where, f"audio too short to align ({duration:.3f} s)")
    pcm = _pcm16(audio)
    offset = float(s["time_offset_ms"]) / 1000.0
    edge = float(s["edge_silence_ms"]) / 1000.0
    if transcript is None:
        log.warning("%s: no transcript: phone recognition instead of forced alignment "
                    "(lower quality segmentation, no words)", where or "audio")
        segs = _recognise_phones(decoder(config), pcm)
        df = _table(segs, duration=duration, utterance=utterance, offset=offset, edge=edge)
        if s["refine_pauses"]:
            df = refine_pauses(df, audio, window=float(s["refine_window_ms"]) / 1000.0,
                               margin_db=_margin(s))
        df.attrs["oov"] = {}
        return df
    words = normalize_text(transcript)
    if not words:
        raise InputError(where, f"transcript has no words to align: {transcript!r}")
    oov = pronunciations(words, config=config, where=where)
    text = " ".join(words)
    segs = None
    for wide in (False, True):
        dec = decoder(config, wide=wide)
        if wide:
            pronunciations(words, where=where, dec=dec)
        try:
            segs = _decode_align(dec, pcm, text, shifts=int(s["sub_frame_shifts"]))
            break
        except RuntimeError as exc:
            log.info("%s: alignment failed with %s beams (%s)", where, "wide" if wide else "default", exc)
    if segs is None:
        raise InputError(where, "the decoder could not align the audio to the transcript "
                                f"({len(words)} words, {duration:.2f} s): audio and text do not match?")
    df = _table(segs, duration=duration, utterance=utterance, offset=offset, edge=edge)
    gaps = hidden_pauses(audio, df, min_pause=float(s["min_hidden_pause_ms"]) / 1000.0)
    if gaps:
        # align again with explicit pauses there; keep the first result if that fails
        marked = [w + (" <sil>" if k in gaps else "") for k, w in enumerate(words)]
        try:
            segs = _decode_align(dec, pcm, " ".join(marked), shifts=int(s["sub_frame_shifts"]))
            df = _table(segs, duration=duration, utterance=utterance, offset=offset, edge=edge)
            log.info("%s: pauses hidden in phones after words %s", where, [words[k] for k in sorted(gaps)])
        except RuntimeError as exc:
            log.info("%s: alignment with explicit pauses failed (%s)", where, exc)
    if s["refine_pauses"]:
        df = refine_pauses(df, audio, window=float(s["refine_window_ms"]) / 1000.0, margin_db=_margin(s))
    if s["refine_landmarks"]:
        df = refine_landmarks(df, audio, window=float(s["refine_window_ms"]) / 1000.0)
    df.attrs["oov"] = oov
    _warn_mismatch(df, where=where, min_rate=float(s["min_phone_rate"]),
                   max_s=float(s["max_phone_ms"]) / 1000.0)
    limit = float(s["max_speech_in_pause_ms"]) / 1000.0
    if limit > 0:
        found = speech_in_pauses(audio, df, min_pause=limit)
        if found and found[0][2] > limit:
            a, b, run = found[0]
            raise InputError(where, f"audio does not match the transcript: {run:.2f} s of voiced speech "
                                    f"in the pause at {a:.2f}-{b:.2f} s (words missing from the transcript?)")
    return df


def _margin(s: dict) -> float | None:
    """The ``pause_margin_db`` setting (None when off)."""
    m = s["pause_margin_db"]
    return None if m is None else float(m)


def _level_db(x: np.ndarray, rate: int, *, win_s: float = 0.005, hop_s: float = 0.001):
    """Short-time level in dB (window ``win_s``, step ``hop_s``) and the window centres in s."""
    w, h = max(1, int(win_s * rate)), max(1, int(hop_s * rate))
    n = max(0, (x.shape[0] - w) // h + 1)
    c = np.concatenate([[0.0], np.cumsum(x.astype(np.float64) ** 2)])
    starts = np.arange(n) * h
    energy = (c[starts + w] - c[starts]) / w
    return 10.0 * np.log10(energy + 1e-12), (starts + w / 2) / rate


def refine_pauses(table: pd.DataFrame, audio: Audio, *, window: float = 0.05, lag: float = 0.005,
                  min_phone: float = 0.01, margin_db: float | None = None) -> pd.DataFrame:
    """Move each speech/pause boundary to the steepest level change near it.

    The level is taken in 5 ms windows every 1 ms; its change over ``lag`` either side is
    searched within ``window`` seconds of the boundary: the steepest rise for a
    pause-to-speech boundary, the steepest fall for speech-to-pause. With ``margin_db`` the
    boundary then moves back from the steepest rise (forward from the steepest fall), still
    within the window, to the last point whose level is more than ``margin_db`` above the
    pause's median level: a gradual onset or decay starts (ends) there, not at its steepest
    point (the endpoint rule of Rabiner & Sambur 1975 with the pause as the noise reference).
    Scale-free, so it works on quiet and noisy recordings alike; no segment gets shorter than
    ``min_phone``.
    A pause-to-stop boundary stays where the decoder put it: a stop starts with its silent
    closure, and the level rises only at its burst.

    Parameters
    ----------
    table : DataFrame
        A phoneme table (contiguous).
    audio : Audio
        The utterance's audio.
    margin_db : float, optional
        Level above the pause's median (dB) that marks the edge of a rise or decay; None:
        the boundary stays at the steepest change.

    Returns
    -------
    DataFrame
        A copy with moved ``start``/``end`` times (same rows; ``attrs`` kept, words moved).
    """
    a = audio.mono()
    level, t = _level_db(a.samples, a.rate)
    k = max(1, int(round(lag / 0.001)))
    if level.size <= 2 * k:
        return table
    slope = np.zeros_like(level)
    slope[k:-k] = level[2 * k:] - level[:-2 * k]
    st = table["start"].to_numpy().copy()
    en = table["end"].to_numpy()
    ph = table["phone"].to_numpy()
    for i in range(1, len(st)):
        onset = ph[i - 1] == SILENCE and ph[i] != SILENCE and ph[i] not in _STOPS
        offset = ph[i - 1] != SILENCE and ph[i] == SILENCE
        if not (onset or offset):
            continue
        lo, hi = st[i - 1] + min_phone, en[i] - min_phone
        idx = np.flatnonzero((t > max(st[i] - window, lo)) & (t < min(st[i] + window, hi)))
        if idx.size < 3:
            continue
        j = idx[np.argmax(slope[idx])] if onset else idx[np.argmin(slope[idx])]
        if margin_db is not None:
            # from the steepest change to the edge of the rise (decay): where the level comes
            # within margin_db of the pause's own (median) level
            p0, p1 = (st[i - 1], en[i - 1]) if onset else (st[i], en[i])
            pause = level[(t >= p0) & (t < p1)]
            if pause.size:
                quiet, step = float(np.median(pause)) + float(margin_db), -1 if onset else 1
                while idx[0] < j + step < idx[-1] and level[j + step] > quiet:
                    j += step
        st[i] = round(float(min(max(t[j], lo), hi)), 6)
    return _moved(table, st)


def refine_landmarks(table: pd.DataFrame, audio: Audio, *, window: float = 0.03, lag: float = 0.005,
                     min_phone: float = 0.01, landmarks=LANDMARKS) -> pd.DataFrame:
    """Move inner boundaries of the classes in ``landmarks`` to their band-energy landmark.

    For each rule (phones before, phones after, band, "rise" or "fall") the band's level is
    taken in 10 ms windows every 1 ms (4th-order Butterworth, zero phase) and a matching
    boundary moves to its steepest rise or fall (change over ``lag`` either side) within
    ``window`` seconds; no segment gets shorter than ``min_phone``.

    Returns
    -------
    DataFrame
        A copy with moved times (same rows; ``attrs`` kept, words moved with their phones).
    """
    import scipy.signal as sig

    a = audio.mono()
    x = a.samples.astype(np.float64)
    st = table["start"].to_numpy().copy()
    en = table["end"].to_numpy()
    ph = table["phone"].to_numpy()
    k = max(1, int(round(lag / 0.001)))
    for before, after, (lo, hi), change in landmarks:
        hits = [i for i in range(1, len(st)) if ph[i - 1] in before and ph[i] in after]
        if not hits:
            continue
        sos = _band_filter(float(lo), float(hi), int(a.rate))
        for i in hits:
            # filter only the stretch around the boundary (50 ms of context beyond the window)
            c0 = max(0, int((st[i] - window - 0.05) * a.rate))
            c1 = min(x.shape[0], int((st[i] + window + 0.05) * a.rate))
            if c1 - c0 < int(0.05 * a.rate):
                continue
            level, t = _level_db(sig.sosfiltfilt(sos, x[c0:c1]), a.rate, win_s=0.01, hop_s=0.001)
            t = t + c0 / a.rate
            slope = np.zeros_like(level)
            slope[k:-k] = level[2 * k:] - level[:-2 * k]
            lo_t, hi_t = st[i - 1] + min_phone, en[i] - min_phone
            idx = np.flatnonzero((t > max(st[i] - window, lo_t)) & (t < min(st[i] + window, hi_t)))
            if idx.size < 3:
                continue
            j = idx[np.argmax(slope[idx])] if change == "rise" else idx[np.argmin(slope[idx])]
            st[i] = round(float(t[j]), 6)
    return _moved(table, st)


@functools.lru_cache(maxsize=16)
def _band_filter(lo: float, hi: float, rate: int) -> np.ndarray:
    """4th-order Butterworth band (low-pass when ``lo <= 0``) as second-order sections."""
    import scipy.signal as sig

    hi = min(hi, 0.49 * rate)
    if lo <= 0:
        return sig.butter(4, hi, btype="lowpass", fs=rate, output="sos")
    return sig.butter(4, [lo, hi], btype="bandpass", fs=rate, output="sos")


def _moved(table: pd.DataFrame, st: np.ndarray) -> pd.DataFrame:
    """``table`` with new phone starts ``st`` (ends follow); word edges move with their phones."""
    en = table["end"].to_numpy()
    out = table.copy()
    out["start"] = st
    out["end"] = np.r_[st[1:], en[-1]]
    out.attrs = dict(table.attrs)
    if out.attrs.get("words"):
        moved = dict(zip(table["start"].to_numpy()[1:], st[1:]))
        moved_end = dict(zip(en[:-1], st[1:]))
        out.attrs["words"] = [(moved.get(a0, a0), moved_end.get(b0, b0), w)
                              for a0, b0, w in out.attrs["words"]]
    return out


def hidden_pauses(audio: Audio, table: pd.DataFrame, *, min_pause: float, tolerance: float = 0.02,
                  margin_db: float = 10.0) -> set[int]:
    """Word boundaries without a pause in ``table`` that lie in a long quiet run of the audio.

    Quiet: the level (10 ms windows every 5 ms) within ``margin_db`` of the recording's noise
    floor (its 5th percentile). A run at least ``min_pause`` seconds long that contains (within
    ``tolerance`` s) the end of word k where word k+1 follows without a pause gives k. Each
    stop centred in the run explains ``min_pause`` of it as closure (a cluster such as the
    "pt" of "ripped" is quiet for longer than one closure without being a pause).

    Returns
    -------
    set of int
        Indices k into the table's words (``attrs["words"]``); empty when ``min_pause <= 0``.
    """
    words = word_intervals(table)
    if min_pause <= 0 or len(words) < 2:
        return set()
    a = audio.mono()
    level, t = _level_db(a.samples, a.rate, win_s=0.01, hop_s=0.005)
    if level.size < 3:
        return set()
    quiet = np.r_[False, level < np.percentile(level, 5) + margin_db, False]
    edges = np.flatnonzero(np.diff(quiet.astype(np.int8)))
    runs = [(t[i0] - 0.005, t[i1 - 1] + 0.005) for i0, i1 in zip(edges[::2], edges[1::2])]
    ph, mid = table["phone"].to_numpy(), 0.5 * (table["start"].to_numpy() + table["end"].to_numpy())
    stops = mid[np.isin(ph, list(_STOPS))]
    runs = [(r0, r1) for r0, r1 in runs
            if r1 - r0 >= min_pause * max(1, int(np.count_nonzero((stops >= r0) & (stops <= r1))))]
    out = set()
    for k, ((_a0, b0, _w0), (a1, _b1, _w1)) in enumerate(zip(words[:-1], words[1:])):
        if a1 - b0 > 1e-9:
            continue  # a pause is there already
        if any(r0 - tolerance <= b0 <= r1 + tolerance for r0, r1 in runs):
            out.add(k)
    return out


def speech_in_pauses(audio: Audio, table: pd.DataFrame, *, hop_s: float = 0.01,
                     min_pause: float = 0.0) -> list[tuple]:
    """Pauses of a phoneme table that contain voiced, speech-level sound, longest run first.

    A frame (40 ms window, 10 ms apart) counts as speech when it is voiced (normalised
    autocorrelation peak above 0.6 at a lag of 2.5-16 ms, 60-400 Hz) and its level is above
    halfway between the noise floor (10th percentile) and the median level of the phones.
    Breath and noise in real pauses are unvoiced, so they do not count. Pauses shorter
    than ``min_pause`` seconds are skipped.

    Returns
    -------
    list of (start s, end s, speech inside s)
    """
    a = audio.mono().resample(16000)
    x = a.samples.astype(np.float64)
    hop, win = int(round(hop_s * a.rate)), int(0.04 * a.rate)
    if x.shape[0] < win:
        return []
    n = (x.shape[0] - win) // hop + 1
    t = (np.arange(n) * hop + win / 2) / a.rate  # window centres
    pauses = [(float(r.start), float(r.end)) for r in table.itertuples(index=False)
              if r.phone == SILENCE and r.end - r.start >= min_pause]
    if not pauses or (table["phone"] == SILENCE).all():
        return []
    starts = np.arange(n) * hop
    c = np.concatenate([[0.0], np.cumsum(x**2)])
    s1 = np.concatenate([[0.0], np.cumsum(x)])
    power = (c[starts + win] - c[starts]) / win - ((s1[starts + win] - s1[starts]) / win) ** 2
    level = 10.0 * np.log10(np.maximum(power, 0.0) + 1e-12)
    phone = np.zeros(n, bool)
    for r in table.itertuples(index=False):
        if r.phone != SILENCE:
            phone |= (t >= r.start) & (t < r.end)
    floor = np.percentile(level, 10)
    loud = level > floor + 0.5 * (np.median(level[phone]) - floor) if phone.any() else np.zeros(n, bool)
    lo, hi = int(a.rate / 400), int(a.rate / 60)
    out = []
    for p0, p1 in pauses:
        idx = np.flatnonzero((t >= p0) & (t < p1) & loud)  # only loud frames need the voicing test
        if idx.size == 0:
            continue
        frames = x[starts[idx, None] + np.arange(win)[None, :]]
        frames = frames - frames.mean(axis=1, keepdims=True)
        ac = np.fft.irfft(np.abs(np.fft.rfft(frames * np.hanning(win), 2 * win)) ** 2)[:, :win]
        voiced = ac[:, lo:hi].max(axis=1) / np.maximum(ac[:, 0], 1e-12) > 0.6
        total = int(np.count_nonzero(voiced))
        if total:
            out.append((p0, p1, total * hop_s))
    return sorted(out, key=lambda o: -o[2])


def table_from_textgrid(path: str | os.PathLike, *, utterance: str = "", duration: float | None = None,
                        phone_tier: str | None = None, word_tier: str | None = None) -> pd.DataFrame:
    """A phoneme table from a TextGrid made elsewhere (Montreal Forced Aligner, Praat, ...).

    Phone labels are mapped to ARPAbet (stress digits dropped; IPA mapped by
    :data:`IPA_ARPABET`); empty intervals and gaps become ``sil``; each phone's word is the
    word interval containing its midpoint. ``duration`` (the audio's) extends or clips the end.
    """
    from animepipe.io.textgrid import read_textgrid

    phones, words, xmax = read_textgrid(path, phone_tier=phone_tier, word_tier=word_tier)
    end = float(duration) if duration is not None else xmax
    rows: list[list] = []
    t = 0.0
    for a, b, label in phones:
        if a > t + 1e-6:
            rows.append([SILENCE, t, a, "", -1])
        ph = to_arpabet(label)
        if ph is None:
            raise InputError(path, f"phone label {label!r} at {a:.3f} s is not ARPAbet or a known IPA symbol")
        mid = 0.5 * (a + b)
        wid = next((k for k, (wa, wb, _) in enumerate(words) if wa <= mid < wb), -1) if ph != SILENCE else -1
        word = normalize_word(words[wid][2]) if wid >= 0 else ""
        rows.append([ph, a, b, word, wid if word else -1])
        t = b
    if not rows:
        raise InputError(path, "TextGrid has no phone intervals")
    df = _finish(rows, duration=end, utterance=utterance, edge=0.0)
    validate_table(df, duration=end, where=path)  # e.g. overlapping intervals
    return df


def normalize_word(word: str) -> str:
    """A TextGrid word label in the table's form (lower case, letters and apostrophes)."""
    return " ".join(normalize_text(word)) if word.strip() else ""


def validate_table(table: pd.DataFrame, *, duration: float | None = None, where=None) -> None:
    """Check the phoneme-table contract; raises InputError naming ``where``."""
    if list(table.columns) != list(COLUMNS):
        raise InputError(where, f"phoneme table columns {list(table.columns)} != {list(COLUMNS)}")
    if len(table) == 0:
        raise InputError(where, "empty phoneme table")
    st, en = table["start"].to_numpy(), table["end"].to_numpy()
    if abs(st[0]) > 1e-9 or np.any(en <= st) or np.any(np.abs(st[1:] - en[:-1]) > 1e-9):
        raise InputError(where, "phone intervals are not contiguous and increasing from 0")
    if duration is not None and abs(en[-1] - duration) > 1e-6:
        raise InputError(where, f"phones end at {en[-1]:.4f} s, audio at {duration:.4f} s")
    bad = set(table["phone"]) - _ARPABET
    if bad:
        raise InputError(where, f"phones outside the ARPAbet set: {sorted(bad)}")


def save_phones(path: str | os.PathLike, table: pd.DataFrame) -> None:
    """Write a phoneme table as Parquet, atomically."""
    from animepipe.atomic import atomic_path

    with atomic_path(path) as tmp:
        out = table[list(COLUMNS)].copy()
        out.attrs = {}
        out.to_parquet(tmp, index=False)


def load_phones(path: str | os.PathLike) -> pd.DataFrame:
    """Read a phoneme table written by :func:`save_phones`."""
    try:
        df = pd.read_parquet(Path(path))
    except Exception as exc:  # pyarrow raises several types
        raise InputError(path, f"cannot read phoneme table: {exc}") from None
    validate_table(df, where=path)
    return df


def _warn_mismatch(df: pd.DataFrame, *, where: str | None, min_rate: float, max_s: float) -> None:
    """Warn when a forced alignment looks like the transcript of another sentence: too few
    speech phones per second of speech, or one stretched far beyond a phone's length."""
    speech = df[df["phone"] != SILENCE]
    if min_rate <= 0 or speech.empty:
        return
    dur = (speech["end"] - speech["start"]).to_numpy(dtype=np.float64)
    rate = len(speech) / max(float(dur.sum()), 1e-6)
    k = int(np.argmax(dur))
    if rate < min_rate or dur[k] > max_s:
        log.warning("%s: transcript does not match the audio? %.1f phones per second of speech "
                    "(less than %g is doubtful), the longest %s lasts %.2f s", where or "audio", rate,
                    min_rate, speech["phone"].iloc[k], dur[k])


def align_file(audio_path: str | os.PathLike, *, transcript: str | None, utterance: str,
               config: dict | None = None, textgrid_in: str | os.PathLike | None = None,
               phones: str | os.PathLike, textgrid: str | os.PathLike | None = None,
               prosody: str | os.PathLike | None = None, rate: float = 120.0,
               n_frames: int | None = None) -> pd.DataFrame:
    """Align (or import) one utterance and write its phoneme table, TextGrid and prosody.

    Everything is computed before anything is written; each file is written atomically and
    a failure removes the files this call already wrote.

    Parameters
    ----------
    rate : float
        Prosody frame rate in Hz (the motion rate).
    n_frames : int, optional
        Prosody frames; default ``int(round(duration * rate))``, the cleaned track's length
        when the track spans the audio.
    """
    from animepipe.audio import read_audio
    from animepipe.checks import speech_audio
    from animepipe.io.textgrid import write_textgrid
    from animepipe.speech.prosody import prosody_features, save_prosody
    from animepipe.speech.prosody import settings as prosody_settings

    audio = read_audio(audio_path).mono()
    speech_audio(audio.samples, path=audio_path)  # NaN or digital silence: nothing to align
    if textgrid_in is not None:
        table = table_from_textgrid(textgrid_in, utterance=utterance, duration=audio.duration)
        table.attrs["oov"] = {}
    else:
        table = align(audio, transcript, utterance=utterance, config=config, path=audio_path)
    validate_table(table, duration=audio.duration, where=textgrid_in or audio_path)
    feats = None
    if prosody is not None:
        if n_frames is None:
            n_frames = int(round(audio.duration * rate))
        feats = prosody_features(audio, frame_rate=rate, n_frames=n_frames, config=config,
                                 n_coeffs=int(prosody_settings(config)["n_coeffs"]))
    written: list[Path] = []
    try:
        save_phones(phones, table)
        written.append(Path(phones))
        if textgrid is not None:
            write_textgrid(textgrid, [(r.start, r.end, r.phone) for r in table.itertuples(index=False)],
                           word_intervals(table), duration=audio.duration)
            written.append(Path(textgrid))
        if feats is not None:
            save_prosody(prosody, feats, rate, attrs={"utterance": utterance,
                                                      "audio_duration_s": audio.duration})
            written.append(Path(prosody))
    except BaseException:
        for p in written:
            p.unlink(missing_ok=True)
        raise
    return table
