"""Forced alignment of a known transcript with pocketsphinx, and the ``align`` settings.

The decoder, pronunciations (CMU dictionary, espeak-ng for the rest) and the two-pass
alignment that :mod:`animepipe.speech.align` describes; recognition without a transcript
(:mod:`animepipe.speech.recognize`) aligns its recognised words with :func:`force_align`.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import pandas as pd

from animepipe.audio import Audio
from animepipe.errors import InputError
from animepipe.params import Params, section
from animepipe.speech.boundaries import (
    hidden_pauses,
    refine_landmarks,
    refine_pauses,
    speech_in_pauses,
)
from animepipe.speech.phones import (
    table_from_segments,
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
    # A transcript of another (shorter) sentence still aligns: its few phones are stretched over
    # the speech. Fewer speech phones per second of speech than this, or one speech phone longer
    # than max_phone_ms, gives the warning "transcript does not match the audio" (read speech has
    # 8-15 phones/s; 0 switches the check off).
    min_phone_rate: float = 4.0
    max_phone_ms: float = 700.0
    #: A transcript of which more than this share of words is missing from the CMU dictionary or
    #: spelled with non-English letters is probably not English (the acoustic model is en-us):
    #: warning "transcript is not English?" (1 switches it off). English sentences of the
    #: shared corpora: at most 1 word in 6 (names); German: about half.
    max_foreign_share: float = 0.3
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
    #: Word recognition: at most this many HMMs active per frame (pocketsphinx ``maxhmmpf``; the
    #: model's 30000 is about real time on one core; -1: no limit). Measured in bench align
    #: (README): the cut keeps the phone error rate and is the largest speed-up.
    word_max_hmms: int = 3000
    #: Word recognition: pocketsphinx's second, flat-lexicon pass (``fwdflat``): off, it cost
    #: a fifth of the decoding time and gave no fewer word errors (5 GRID/LRS2 clips, 46 words).
    word_fwdflat: bool = False
    #: Recognised words: "realign" aligns the recognised text again like a transcript (word
    #: pass and phone passes on the aligner's decoder); "decoded" aligns the phones within the
    #: recognition's own words and pauses (one phone pass on the word decoder: measured slower,
    #: 0.053 against 0.040 CPU s per s of audio, and 1 point fewer boundaries within 20 ms of
    #: the transcript's alignment).
    recognized_alignment: str = "realign"
    #: Recognised words: ``sub_frame_shifts`` of their alignment (a second phone pass cost 60 %
    #: more alignment time and gave no more boundaries within 20 ms of the transcript's).
    recognized_sub_frame_shifts: int = 1
    #: Word recognition (with ``recognized_alignment: realign``) decodes only the speech an
    #: energy detector finds: 10 ms frames within ``speech_threshold_db`` of the clip's
    #: 95th-percentile level are speech; runs of it, each with ``speech_margin_ms`` of pause on
    #: either side, are decoded one after another, a pause longer than ``speech_min_gap_ms``
    #: separating two runs (leading and trailing pauses are left out); the words' times are
    #: offset back. A clip of which the runs would leave out less than ``speech_min_gap_ms``
    #: is decoded whole, as before (on short clips trimming only their edges moved words both
    #: ways: GRID and CREMA-D got worse, RAVDESS better). Measured on bench align's 89 real
    #: clips (RAVDESS stride 12): PER 0.3949 -> 0.3905, VER 0.2895 -> 0.2852, 4 clips changed,
    #: GRID / LRS2 / CREMA-D unchanged; the language-model decode of the bench speed clips
    #: (three and eighteen RAVDESS sentences back to back) 30 % less CPU. Tried and not taken:
    #: without the whole-clip rule (0.3938 / 0.2825 here, but PER 0.3978 against 0.3968 in
    #: ``bench align --quick``), a margin of 0.3 s (PER 0.3971), runs split at 0.6 s pauses
    #: (0.4014), and cheaper decoder settings (maxwpf 20: 0.3976, topn 2: 0.4237, maxhmmpf 2000:
    #: 0.4112). False: the whole clip in one decode.
    word_speech_only: bool = True
    speech_threshold_db: float = 25.0
    speech_margin_ms: float = 500.0
    speech_min_gap_ms: float = 1000.0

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


_ALIGNERS: dict[tuple, object] = {}


def align_decoder(config: dict | AlignParams | None, words: list[str], *, wide: bool = False):
    """A forced-alignment decoder whose dictionary holds only ``words``' CMU entries.

    The same model, beams and settings as :func:`decoder`, but no language model (the
    alignment search never reads it) and, instead of the 135,000-word CMU dictionary, those
    of its entries (every pronunciation variant, in the dictionary's order) that the
    transcript uses (:func:`cmu_entries`): start-up 0.02 s against 0.37 s. An alignment's
    search graph is built from the transcript's words alone, so its result is the same.
    Words not in the CMU dictionary are added by :func:`pronunciations`. The last decoder
    of each setting is kept (a batch of one sentence builds it once).
    """
    import tempfile

    s = align_params(config)
    beams = (s.retry_beam,) * 3 if wide else (s.beam, s.wbeam, s.pbeam)
    entries = cmu_entries(words)
    known = tuple(sorted(entries))
    key = (*(float(b) for b in beams), float(s.silprob), bool(s.remove_noise))
    held = _ALIGNERS.get(key)
    if held is not None and held[0] == known:
        return held[1]
    from pocketsphinx import Decoder

    lines = [f"{name} {pron}\n" for w in known for name, pron in entries[w]]
    if not lines:  # pocketsphinx refuses an empty dictionary: a word the text does not use
        lines = [f"{name} {pron}\n" for name, pron in cmu_entries(["a"]).get("a", [])]
    with tempfile.TemporaryDirectory(prefix="animepipe-dict-") as tmp:
        path = Path(tmp) / "words.dict"
        path.write_text("".join(lines), encoding="utf-8")
        dec = Decoder(samprate=16000, bestpath=False, beam=key[0], wbeam=key[1], pbeam=key[2],
                      silprob=key[3], loglevel="FATAL", dict=str(path), lm=None)
    if dec.config["remove_noise"] != key[4]:  # as in :func:`decoder`
        dec.config["remove_noise"] = key[4]
        dec.reinit_feat()
    _ALIGNERS[key] = (known, dec)
    return dec


_CMU: dict[str, object] = {}


def _cmu_lines():
    """The pocketsphinx model's CMU dictionary: its bytes and the byte offset of every line."""
    if "data" not in _CMU:
        from pocketsphinx import Config

        data = Path(Config()["dict"]).read_bytes()
        nl = np.flatnonzero(np.frombuffer(data, dtype=np.uint8) == 10)
        starts = np.concatenate([[0], nl + 1])
        starts = starts[starts < len(data)]
        _CMU["data"], _CMU["starts"] = data, starts
    return _CMU["data"], _CMU["starts"]


def cmu_entries(words: list[str]) -> dict[str, list[tuple[str, str]]]:
    """Each word's entries in the CMU dictionary pocketsphinx uses: {word: [(name, pron), ...]}
    (names ``word``, ``word(2)``, ...; words it lacks are left out).

    The file is sorted by word (variants follow their word), so each word is a binary search
    over its lines (no 135,000-entry table is built).
    """
    import bisect

    data, starts = _cmu_lines()
    n = len(starts)

    def line(i: int) -> bytes:
        a = int(starts[i])
        b = int(starts[i + 1]) - 1 if i + 1 < n else len(data)
        return data[a:b].rstrip(b"\r")

    def base(i: int) -> bytes:
        name = line(i).split(b" ", 1)[0]
        k = name.find(b"(")
        return name[:k] if k > 0 and name.endswith(b")") else name

    out: dict[str, list[tuple[str, str]]] = {}
    for w in dict.fromkeys(words):
        key = w.encode("utf-8")
        i = bisect.bisect_left(range(n), key, key=base)
        found = []
        while i < n and base(i) == key:
            name, pron = line(i).decode("utf-8").split(" ", 1)
            found.append((name, pron.strip()))
            i += 1
        if found:
            out[w] = found
    return out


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
    return phone_passes(dec, pcm, shifts=shifts)


def phone_passes(dec, pcm: bytes, *, shifts: int = 1):
    """Phone alignment within the word sequence the decoder's last search found.

    That search may be a word alignment (``set_align_text``) or a language-model decode: the
    phones are aligned within its words and pauses. Segments as :func:`_decode_align` gives.
    """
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



def refine_alignment(table: pd.DataFrame, audio: Audio, *, pcm: bytes, words: list[str],
                     config: AlignParams, dec, utterance: str = "", where: str | None = None,
                     shifts: int | None = None) -> pd.DataFrame:
    """Hidden-pause realignment and the boundary refinements of an aligned phoneme table.

    ``words`` are the table's words in order (all in ``dec``'s dictionary); ``dec`` the
    forced-alignment decoder that realigns them with explicit pauses where
    :func:`hidden_pauses` finds some, with ``shifts`` phone passes (default
    ``sub_frame_shifts``).
    """
    s = config
    offset, edge = s.time_offset_ms / 1000.0, s.edge_silence_ms / 1000.0
    window = s.refine_window_ms / 1000.0
    df = table
    gaps = hidden_pauses(audio, df, min_pause=s.min_hidden_pause_ms / 1000.0)
    if gaps:
        # align again with explicit pauses there; keep the first result if that fails
        marked = [w + (" <sil>" if k in gaps else "") for k, w in enumerate(words)]
        try:
            segs = _decode_align(dec, pcm, " ".join(marked),
                                 shifts=int(s.sub_frame_shifts if shifts is None else shifts))
            df = table_from_segments(segs, duration=audio.duration, utterance=utterance, offset=offset,
                                     edge=edge)
            log.info("%s: pauses hidden in phones after words %s", where, [words[k] for k in sorted(gaps)])
        except RuntimeError as exc:
            log.info("%s: alignment with explicit pauses failed (%s)", where, exc)
    if s.refine_pauses:
        df = refine_pauses(df, audio, window=window, margin_db=s.margin_db)
    if s.refine_landmarks:
        df = refine_landmarks(df, audio, window=window)
    return df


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
    words = normalize_text(transcript)
    if not words:
        raise InputError(where, f"transcript has no words to align: {transcript!r}")
    dec = align_decoder(s, words)
    oov = pronunciations(words, config=s, where=where, dec=dec)
    _warn_foreign(transcript, words, oov, where=where, max_share=s.max_foreign_share)
    text = " ".join(words)
    segs = None
    for wide in (False, True):
        if wide:
            dec = align_decoder(s, words, wide=True)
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
    df = refine_alignment(df, audio, pcm=pcm, words=words, config=s, dec=dec, utterance=utterance,
                          where=where)
    df.attrs["oov"] = oov
    if check_pauses:  # a given transcript (recognised words are the audio's by construction)
        _warn_mismatch(df, where=where, min_rate=s.min_phone_rate, max_s=s.max_phone_ms / 1000.0)
    limit = s.max_speech_in_pause_ms / 1000.0
    if check_pauses and limit > 0:
        found = speech_in_pauses(audio, df, min_pause=limit)
        if found and found[0][2] > limit:
            a, b, run = found[0]
            raise InputError(where, f"audio does not match the transcript: {run:.2f} s of voiced speech "
                                    f"in the pause at {a:.2f}-{b:.2f} s (words missing from the transcript?)")
    return df


def _warn_foreign(transcript: str, words: list[str], oov: dict[str, str], *, where: str | None,
                  max_share: float) -> None:
    """Warn when a transcript looks like another language than the acoustic model's."""
    if max_share >= 1 or not words:
        return
    from animepipe.speech.textnorm import foreign_words

    odd = {w for w in words if w in oov}
    for raw in foreign_words(transcript):
        odd.update(normalize_text(raw))
    n = sum(w in odd for w in words)
    if n / len(words) > max_share:
        shown = ", ".join(sorted(odd)[:6]) + (", ..." if len(odd) > 6 else "")
        log.warning("%s: transcript is not English? %d of %d words are not in the en-us dictionary "
                    "or use non-English letters (%s); the acoustic model is en-us", where or "audio",
                    n, len(words), shown)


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
