"""Phoneme segmentation without a transcript: word recognition, then forced alignment.

``recognizer: words`` (the default) decodes the words with the en-us trigram language model
and CMU dictionary that the pocketsphinx wheel ships (nothing is downloaded), then aligns the
recognised words like a transcript (``recognized_alignment: realign``,
:func:`animepipe.speech.forced.force_align` with ``recognized_sub_frame_shifts`` phone passes
and all its boundary refinements), or aligns the phones within the decoded words and pauses
(``decoded``: one phone pass on the word decoder, no word pass; measured slower).
The language-model search is most of the time (0.34 of 0.4 CPU s per s of audio);
``word_max_hmms`` (pocketsphinx ``maxhmmpf``) and ``word_fwdflat`` trade its speed against
accuracy (figures in the README). Each word gets its posterior probability from the decoder's
lattice; each phone the posterior of its word (``attrs["confidence"]``). Where word
recognition finds no words, the words' mean posterior is below ``min_word_confidence``, or the
words cannot be aligned, the clip falls back to the phone loop.

``recognizer: phones`` is the phone loop alone (the model's phone trigram): much lower quality
(``animepipe bench align``, 89 real English clips: phone error rate 0.71 against forced
alignment of the known text, 0.38 with words; viseme error rate 0.53 and 0.29), kept
selectable for comparison and speed (about 9x faster).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re

import numpy as np
import pandas as pd

from animepipe.audio import Audio
from animepipe.errors import InputError
from animepipe.speech.boundaries import refine_pauses
from animepipe.speech.forced import (
    _FILLERS,
    AlignParams,
    _fresh_features,
    _pcm16,
    align_params,
    decoder,
    force_align,
    phone_passes,
    refine_alignment,
)
from animepipe.speech.phones import table_from_segments

log = logging.getLogger(__name__)

_WORD_DECODERS: dict[tuple, object] = {}
_ALLPHONE: set[int] = set()  # decoders that have the phone-loop search


def word_decoder(params: AlignParams):
    """One language-model decoder per process and setting (start-up about 0.5 s).

    pocketsphinx's own beams (the aligner's wide ones make LM search far slower), at most
    ``word_max_hmms`` HMMs a frame, and lattice rescoring on, which gives the word posteriors.
    """
    key = (bool(params.remove_noise), float(params.language_weight), int(params.word_max_hmms),
           bool(params.word_fwdflat))
    if key not in _WORD_DECODERS:
        from pocketsphinx import Decoder

        dec = Decoder(samprate=16000, lw=key[1], maxhmmpf=key[2], fwdflat=key[3], loglevel="FATAL")
        if dec.config["remove_noise"] != key[0]:
            dec.config["remove_noise"] = key[0]  # as in align.decoder: applies after reinit_feat
            dec.reinit_feat()
        _WORD_DECODERS[key] = dec
    return _WORD_DECODERS[key]


def recognize_words(audio: Audio, *, config: dict | AlignParams | None = None) -> list[tuple]:
    """Words of an utterance from the language-model decoder.

    Returns
    -------
    list of (word, start s, end s, posterior)
        Fillers and pauses dropped; pronunciation variants ("the(2)") as the plain word; times
        are decoder frame times (10 ms), posteriors in [0, 1].
    """
    return _decode_words(word_decoder(align_params(config)), _pcm16(audio))


def _decode_words(dec, pcm: bytes) -> list[tuple]:
    """:func:`recognize_words` on 16-bit PCM; the decoder keeps the hypothesis for phone passes."""
    dec.activate_search()  # the language model (a phone pass switches to state alignment)
    _fresh_features(dec)
    dec.start_utt()
    dec.process_raw(pcm, full_utt=True)
    dec.end_utt()
    if dec.hyp() is None:
        return []
    out = []
    for seg in dec.seg():
        if seg.word in _FILLERS or seg.word.startswith("["):
            continue
        out.append((re.sub(r"\(\d+\)$", "", seg.word), seg.start_frame / 100.0,
                    (seg.end_frame + 1) / 100.0, float(min(max(seg.prob, 0.0), 1.0))))
    return out


def speech_runs(pcm: bytes, *, threshold_db: float, margin_s: float,
                min_gap_s: float) -> list[tuple[int, int]]:
    """Where 16 kHz 16-bit PCM holds speech, by frame energy: [(first sample, end sample), ...].

    10 ms frames whose level is within ``threshold_db`` of the clip's 95th-percentile frame
    level are speech; speech frames closer than ``min_gap_s`` form one run; each run is
    widened by ``margin_s`` on both sides (clipped to the clip; overlapping runs merged). A
    clip without any frame above the threshold is one run, the whole clip.
    """
    x = np.frombuffer(pcm, dtype="<i2").astype(np.float64) / 32767.0
    hop = 160
    n = len(x) // hop
    if n == 0:
        return [(0, len(x))]
    level = 10.0 * np.log10(np.mean(x[: n * hop].reshape(n, hop) ** 2, axis=1) + 1e-12)
    idx = np.flatnonzero(level > np.percentile(level, 95) - float(threshold_db))
    if len(idx) == 0:
        return [(0, len(x))]
    cut = np.flatnonzero(np.diff(idx) > float(min_gap_s) * 100.0)
    firsts, lasts = idx[np.concatenate([[0], cut + 1])], idx[np.concatenate([cut, [len(idx) - 1]])]
    m = int(round(float(margin_s) * 100.0))
    runs: list[tuple[int, int]] = []
    for a, b in zip(firsts, lasts):
        lo, hi = max(0, int(a) - m) * hop, min(n, int(b) + 1 + m) * hop
        if runs and lo <= runs[-1][1]:
            runs[-1] = (runs[-1][0], max(runs[-1][1], hi))
        else:
            runs.append((lo, hi))
    if runs[-1][1] == n * hop:  # the samples after the last whole frame go with it
        runs[-1] = (runs[-1][0], len(x))
    return runs


def _decode_speech(dec, pcm: bytes, s: AlignParams) -> list[tuple]:
    """:func:`_decode_words` of each speech run (:func:`speech_runs`), times offset back; the
    whole clip in one decode when the runs would leave out less than ``speech_min_gap_ms`` in
    all (a short clip's edges: little to save, and the decode of the whole is the reference)."""
    runs = speech_runs(pcm, threshold_db=s.speech_threshold_db, margin_s=s.speech_margin_ms / 1000.0,
                       min_gap_s=s.speech_min_gap_ms / 1000.0)
    left_out = len(pcm) // 2 - sum(b - a for a, b in runs)
    if left_out < s.speech_min_gap_ms / 1000.0 * 16000:
        return _decode_words(dec, pcm)
    words = []
    for a, b in runs:
        for w, t0, t1, p in _decode_words(dec, pcm[2 * a:2 * b]):
            words.append((w, t0 + a / 16000.0, t1 + a / 16000.0, p))
    return words


def recognize_phones(audio: Audio, *, utterance: str = "",
                     config: dict | AlignParams | None = None) -> pd.DataFrame:
    """Phone-loop recognition (``recognizer: phones``): a phoneme table without words.

    ``attrs["confidence"]`` holds each row's posterior (1.0 for pauses the table adds).
    """
    from animepipe.speech.forced import decoder

    s = align_params(config)
    dec = decoder(s)
    if id(dec) not in _ALLPHONE:
        from pocketsphinx import get_model_path

        dec.add_allphone_file("allphone", os.path.join(get_model_path(), "en-us", "en-us-phone.lm.bin"))
        _ALLPHONE.add(id(dec))
    dec.activate_search("allphone")
    _fresh_features(dec)
    dec.start_utt()
    dec.process_raw(_pcm16(audio), full_utt=True)
    dec.end_utt()
    segs = [(seg.word, seg.start_frame, seg.end_frame + 1, "", i) for i, seg in enumerate(dec.seg())]
    df = table_from_segments(segs, duration=audio.duration, utterance=utterance,
                             offset=s.time_offset_ms / 1000.0, edge=s.edge_silence_ms / 1000.0)
    if s.refine_pauses:
        df = refine_pauses(df, audio, window=s.refine_window_ms / 1000.0, margin_db=s.margin_db)
    df.attrs["oov"] = {}
    df.attrs["recognizer"] = "phones"
    df.attrs["confidence"] = [float("nan")] * len(df)  # the phone loop gives no posteriors
    return df


def recognize(audio: Audio, *, utterance: str = "", config: dict | AlignParams | None = None,
              path: str | os.PathLike | None = None) -> pd.DataFrame:
    """Phoneme table of an utterance without a transcript (``recognizer`` setting).

    Returns
    -------
    pandas.DataFrame
        A phoneme table (:func:`animepipe.speech.align.align`'s contract) with
        ``attrs["recognizer"]`` ("words" or "phones": what made it), ``attrs["confidence"]``
        (one posterior per row: its word's for phones of recognised words, 1.0 for pauses, NaN
        from the phone loop) and ``attrs["recognized"]`` (the word list with times and
        posteriors).
    """
    s = align_params(config)
    where = os.fspath(path) if path is not None else (utterance or "audio")
    if s.recognizer == "phones":
        log.warning("%s: no transcript: phone-loop recognition (recognizer: phones; lower quality)", where)
        return recognize_phones(audio, utterance=utterance, config=s)
    if s.recognizer != "words":
        raise InputError(where, f"align.recognizer must be 'words' or 'phones', got {s.recognizer!r}")
    if s.recognized_alignment not in ("decoded", "realign"):
        raise InputError(where, "align.recognized_alignment must be 'decoded' or 'realign', "
                                f"got {s.recognized_alignment!r}")
    pcm = _pcm16(audio)
    dec = word_decoder(s)
    if s.word_speech_only and s.recognized_alignment == "realign":
        words = _decode_speech(dec, pcm, s)
    else:  # "decoded" aligns phones within the decoder's last hypothesis: the whole clip
        words = _decode_words(dec, pcm)
    conf = sum(w[3] for w in words) / len(words) if words else 0.0
    reason = None
    if not words:
        reason = "no words recognised"
    elif conf < s.min_word_confidence:
        reason = f"mean word posterior {conf:.2f} < {s.min_word_confidence}"
    else:
        try:
            if s.recognized_alignment == "decoded":
                df = _align_decoded(audio, pcm, dec, [w[0] for w in words], config=s, utterance=utterance,
                                    where=where)
            else:
                once = dataclasses.replace(s, sub_frame_shifts=s.recognized_sub_frame_shifts)
                df = force_align(audio, " ".join(w[0] for w in words), utterance=utterance, config=once,
                                 where=where, check_pauses=False)
        except InputError as exc:
            reason = f"the recognised words did not align ({exc.message})"
        else:
            log.info("%s: no transcript: recognised %r (mean word posterior %.2f)", where,
                     " ".join(w[0] for w in words), conf)
            df.attrs["recognizer"] = "words"
            df.attrs["recognized"] = [list(w) for w in words]
            df.attrs["confidence"] = _phone_confidence(df, words)
            return df
    log.warning("%s: no transcript and %s: phone-loop recognition (lower quality)", where, reason)
    return recognize_phones(audio, utterance=utterance, config=s)


def _align_decoded(audio: Audio, pcm: bytes, dec, words: list[str], *, config: AlignParams,
                   utterance: str, where: str) -> pd.DataFrame:
    """Phones within the words and pauses the language-model decode just found.

    One phone pass on the word decoder (the word times are known: no word-alignment pass), in
    the pronunciation variant the decoder chose; then the refinements of
    :func:`~animepipe.speech.forced.force_align` (a hidden pause realigns the words with the
    forced aligner, with one phone pass).
    """
    s = config
    try:
        segs = phone_passes(dec, pcm, shifts=1)
    except RuntimeError as exc:
        raise InputError(where, f"no phone alignment of the decoded words ({exc})") from exc
    finally:
        dec.activate_search()
    df = table_from_segments(segs, duration=audio.duration, utterance=utterance,
                             offset=s.time_offset_ms / 1000.0, edge=s.edge_silence_ms / 1000.0)
    df = refine_alignment(df, audio, pcm=pcm, words=words, config=s, dec=decoder(s), utterance=utterance,
                          where=where, shifts=1)
    df.attrs["oov"] = {}
    return df


def _phone_confidence(table: pd.DataFrame, words: list[tuple]) -> list[float]:
    """Each row's posterior: its word's (the i-th aligned word is the i-th recognised), pauses 1."""
    spans = [w[:2] for w in table.attrs.get("words") or []]
    probs = [w[3] for w in words]
    out = []
    for r in table.itertuples(index=False):
        if not r.word:
            out.append(1.0)
            continue
        mid = 0.5 * (r.start + r.end)
        k = next((i for i, (a, b) in enumerate(spans) if a <= mid < b), None)
        out.append(float(probs[k]) if k is not None and k < len(probs) else float("nan"))
    return out
