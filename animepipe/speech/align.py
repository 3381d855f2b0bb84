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
from pathlib import Path

import pandas as pd

from animepipe.audio import Audio
from animepipe.errors import InputError
from animepipe.speech.boundaries import (  # noqa: F401  (re-exported: callers import them from here)
    LANDMARKS,
    hidden_pauses,
    refine_landmarks,
    refine_pauses,
    speech_in_pauses,
)
from animepipe.speech.forced import (  # noqa: F401  (re-exported: callers import them from here)
    _FILLERS,
    AlignParams,
    _fresh_features,
    _pcm16,
    align_params,
    decoder,
    force_align,
    pronunciations,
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

log = logging.getLogger(__name__)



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
