"""Phoneme segmentation of an utterance (paper section 4.1): forced alignment with pocketsphinx.

The transcript is normalised (:mod:`animepipe.speech.textnorm`), looked up in pocketsphinx's CMU
dictionary, words it lacks get pronunciations from libespeak-ng (:mod:`animepipe.speech.espeak`), and
the word sequence is aligned to the audio in two passes (words with optional pauses, then
phones and states). Without a transcript, the words are recognised first
(:mod:`animepipe.speech.recognize`) and then aligned the same way. TextGrids made elsewhere
(Montreal Forced Aligner, Praat) can replace our alignment
(:func:`animepipe.speech.phones.table_from_textgrid`).

Output: a phoneme table (:mod:`animepipe.speech.phones`), one row per phone, contiguous from 0
to the end of the audio. The boundary refinements live in :mod:`animepipe.speech.boundaries`.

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

import logging
import os
import re
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import pandas as pd

from animepipe.audio import Audio
from animepipe.errors import InputError
from animepipe.params import Params, section
from animepipe.speech.boundaries import (  # noqa: F401  (re-exported: callers import them from here)
    LANDMARKS,
    hidden_pauses,
    refine_landmarks,
    refine_pauses,
    speech_in_pauses,
)
from animepipe.speech.phones import (  # noqa: F401  (re-exported: callers import them from here)
    COLUMNS,
    IPA_ARPABET,
    _finish,
    load_phones,
    normalize_word,
    save_phones,
    table_from_segments,
    table_from_textgrid,
    to_arpabet,
    validate_table,
    word_intervals,
)
from animepipe.speech.textnorm import normalize_text
from animepipe.vocab import PHONES, SILENCE

log = logging.getLogger(__name__)


@section("align")
@dataclass(frozen=True)
class AlignParams(Params):
    """Phoneme alignment settings (config section ``align``; ``data_schemas/config.schema.yaml``)."""

    source: str = "pocketsphinx"  #: or "textgrid": import TextGrids made elsewhere
    textgrid_dir: str | None = None  #: with source textgrid: the folder of {utt}.TextGrid
    beam: float = 1e-120  #: wide beams: the defaults lose long or abruptly ending utterances
    wbeam: float = 1e-100
    pbeam: float = 1e-120
    retry_beam: float = 1e-200  #: one retry with wider beams before giving up
    silprob: float = 0.1  #: prior of an optional pause between words (pocketsphinx: 0.005)
    #: pocketsphinx's spectral noise subtraction (the en-us model's default): off, because it
    #: made boundaries worse on both references of animepipe bench align (clean recordings);
    #: worth trying on noisy ones.
    remove_noise: bool = False
    #: Phone passes on the audio delayed by k/n of a frame, times averaged (1: off; each more
    #: costs one phone pass, about half an alignment).
    sub_frame_shifts: int = 2
    time_offset_ms: float = 10.0  #: frame-time to acoustic-time correction (module docstring)
    edge_silence_ms: float = 20.0  #: gaps at the ends shorter than this join the next phone
    g2p: str = "espeak"  #: pronunciations of words the CMU dictionary lacks
    #: A transcript that lacks words makes the aligner hide speech in long "silences": more
    #: than this much voiced speech-level sound in one pause means audio and text do not
    #: match (0 switches the check off). Pauses of real speech reached 0.9 s (RAVDESS).
    max_speech_in_pause_ms: float = 1000.0
    #: Speech/pause boundaries moved to the steepest level change within +-refine_window_ms
    #: (decoder frames are 10 ms and its 25.6 ms window smears onsets and offsets).
    refine_pauses: bool = True
    refine_window_ms: float = 30.0
    #: ... then back (onsets) or forward (offsets) to where the level is within this many dB of
    #: the pause's median level: the edge of a gradual rise or decay, not its middle (None:
    #: off). Chosen on simulated sentences other than the benchmark's (3-20 dB gave the same
    #: share within 20 ms there and on the real references; 10-15 dB the lowest median error).
    pause_margin_db: float | None = 10.0
    #: Vowel-nasal, nasal-stop and plosive-fricative boundaries moved to their band-energy
    #: landmark within +-refine_window_ms (LANDMARKS).
    refine_landmarks: bool = True
    #: A quiet run at least this long across a word boundary that the decoder gave to a phone
    #: (a stop's closure swallows the pause before it) becomes a pause: the text is aligned
    #: again with an explicit pause there (0: off). Stop closures are shorter than 100 ms.
    min_hidden_pause_ms: float = 100.0
    #: Without a transcript: "words" recognises words with the en-us language model and CMU
    #: dictionary, then aligns them (phone loop where that fails); "phones": the phone loop.
    recognizer: str = "words"
    #: Word recognition: a clip whose mean word posterior is below this goes to the phone loop
    #: (0: never).
    min_word_confidence: float = 0.0
    #: Word recognition: the language model's weight against the acoustic scores (pocketsphinx
    #: ``lw``; the model's own 6.5). At 4 word errors on 17 real clips fell from 0.62 to 0.57, but
    #: the phone error rate of the same 29 GRID/LRS2/CREMA-D/praatio clips only from 0.430 to
    #: 0.423 (bench align), at twice the decoding time.
    language_weight: float = 6.5

    @property
    def margin_db(self) -> float | None:
        """``pause_margin_db`` as a float (None when off)."""
        return None if self.pause_margin_db is None else float(self.pause_margin_db)


_FILLERS = {"<s>", "</s>", "<sil>", "[NOISE]", "[SPEECH]", "(NULL)"}
_DECODERS: dict[tuple, object] = {}
_ARPABET = set(PHONES)

def align_params(config: dict | AlignParams | None) -> AlignParams:
    """The ``align`` settings of a whole config, of its section, or given as they are."""
    if isinstance(config, dict) and "align" not in config and not set(config) <= _FIELDS:
        return AlignParams.from_config(config, whole=True)  # a whole config without the section
    return AlignParams.from_config(config)


_FIELDS = {f.name for f in fields(AlignParams)}


# ----------------------------------------------------------------------------- decoder
def decoder(config: dict | AlignParams | None = None, *, wide: bool = False):
    """One pocketsphinx Decoder per process and setting (start-up costs about 0.3 s).

    ``wide`` selects the retry beams.
    """
    s = align_params(config)
    beams = (s.retry_beam,) * 3 if wide else (s.beam, s.wbeam, s.pbeam)
    key = (*(float(b) for b in beams), float(s.silprob), bool(s.remove_noise))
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


# ----------------------------------------------------------------------------- API
def align(audio: Audio, transcript: str | None, *, utterance: str = "",
          config: dict | AlignParams | None = None,
          path: str | os.PathLike | None = None) -> pd.DataFrame:
    """Phoneme table of one utterance.

    Parameters
    ----------
    audio : Audio
        Speech, normally 16 kHz mono (other layouts are converted).
    transcript : str or None
        What is said, free text (normalised here). None: recognition without a transcript
        (:func:`animepipe.speech.recognize.recognize`; ``recognizer`` setting).
    utterance : str
        The ``utterance`` column value.
    config : dict or AlignParams, optional
        Workflow config (its ``align`` section is used), the section itself, or the settings.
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
    s = align_params(config)
    where = os.fspath(path) if path is not None else (utterance or None)
    if audio.duration < 0.1:
        raise InputError(where, f"audio too short to align ({audio.duration:.3f} s)")
    if transcript is None:
        from animepipe.speech.recognize import recognize

        return recognize(audio, utterance=utterance, config=s, path=path)
    return force_align(audio, transcript, utterance=utterance, config=s, where=where)


def force_align(audio: Audio, transcript: str, *, utterance: str = "",
                config: AlignParams | dict | None = None, where: str | None = None,
                check_pauses: bool = True) -> pd.DataFrame:
    """Forced alignment of a known transcript (:func:`align` with a transcript).

    ``check_pauses=False`` skips the check for speech in pauses (recognised words, which may
    miss some of what is said).
    """
    s = align_params(config)
    duration = audio.duration
    pcm = _pcm16(audio)
    offset, edge = s.time_offset_ms / 1000.0, s.edge_silence_ms / 1000.0
    window = s.refine_window_ms / 1000.0
    words = normalize_text(transcript)
    if not words:
        raise InputError(where, f"transcript has no words to align: {transcript!r}")
    oov = pronunciations(words, config=s, where=where)
    text = " ".join(words)
    segs = None
    for wide in (False, True):
        dec = decoder(s, wide=wide)
        if wide:
            pronunciations(words, where=where, dec=dec)
        try:
            segs = _decode_align(dec, pcm, text, shifts=int(s.sub_frame_shifts))
            break
        except RuntimeError as exc:
            log.info("%s: alignment failed with %s beams (%s)", where, "wide" if wide else "default", exc)
    if segs is None:
        raise InputError(where, "the decoder could not align the audio to the transcript "
                                f"({len(words)} words, {duration:.2f} s): audio and text do not match?")
    df = table_from_segments(segs, duration=duration, utterance=utterance, offset=offset, edge=edge)
    gaps = hidden_pauses(audio, df, min_pause=s.min_hidden_pause_ms / 1000.0)
    if gaps:
        # align again with explicit pauses there; keep the first result if that fails
        marked = [w + (" <sil>" if k in gaps else "") for k, w in enumerate(words)]
        try:
            segs = _decode_align(dec, pcm, " ".join(marked), shifts=int(s.sub_frame_shifts))
            df = table_from_segments(segs, duration=duration, utterance=utterance, offset=offset, edge=edge)
            log.info("%s: pauses hidden in phones after words %s", where, [words[k] for k in sorted(gaps)])
        except RuntimeError as exc:
            log.info("%s: alignment with explicit pauses failed (%s)", where, exc)
    if s.refine_pauses:
        df = refine_pauses(df, audio, window=window, margin_db=s.margin_db)
    if s.refine_landmarks:
        df = refine_landmarks(df, audio, window=window)
    df.attrs["oov"] = oov
    limit = s.max_speech_in_pause_ms / 1000.0
    if check_pauses and limit > 0:
        found = speech_in_pauses(audio, df, min_pause=limit)
        if found and found[0][2] > limit:
            a, b, run = found[0]
            raise InputError(where, f"audio does not match the transcript: {run:.2f} s of voiced speech "
                                    f"in the pause at {a:.2f}-{b:.2f} s (words missing from the transcript?)")
    return df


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
    from animepipe.io.textgrid import write_textgrid
    from animepipe.speech.prosody import prosody_features, save_prosody

    audio = read_audio(audio_path).mono()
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
        feats = prosody_features(audio, frame_rate=rate, n_frames=n_frames, config=config)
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
