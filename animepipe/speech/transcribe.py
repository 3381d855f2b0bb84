"""``animepipe transcribe``: words, phones and a TextGrid of audio without a transcript.

A by-product of :func:`animepipe.speech.recognize.recognize`: for ``AUDIO`` it writes into the
output folder ``{stem}.words.tsv`` (word, start, end, confidence: the decoder's posterior),
``{stem}.phones.tsv`` (the phoneme table's phone, start, end, word, and each phone's
confidence) and ``{stem}.TextGrid`` (word and phone tiers). Times in seconds. Video files
(GRID's MPEG, LRS2's MP4, ...) are read for their audio track.
"""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd

from animepipe.audio import Audio

_AUDIO_SUFFIXES = {".wav", ".flac", ".ogg"}


def read_speech(path: str | os.PathLike) -> Audio:
    """The 16 kHz mono audio of an audio file, or of a video file's first audio stream."""
    from animepipe.audio import read_audio
    from animepipe.errors import InputError

    path = Path(path)
    if path.suffix.lower() in _AUDIO_SUFFIXES:
        return read_audio(path).mono().resample(16000)
    from animepipe.io.video import _read_audio_stream

    got = _read_audio_stream(path, rate=16000)
    if got is None:
        raise InputError(path, "no audio stream")
    return got[0]


def transcribe_file(audio_path: str | os.PathLike, out_dir: str | os.PathLike, *,
                    config: dict | None = None) -> pd.DataFrame:
    """Recognise one file and write its words, phones and TextGrid into ``out_dir``.

    Returns
    -------
    pandas.DataFrame
        The phoneme table, with a ``confidence`` column added.
    """
    from animepipe.atomic import atomic_path
    from animepipe.io.textgrid import write_textgrid
    from animepipe.speech.align import validate_table, word_intervals
    from animepipe.speech.recognize import recognize

    audio = read_speech(audio_path)
    stem = Path(audio_path).stem
    table = recognize(audio, utterance=stem, config=config, path=audio_path)
    validate_table(table, duration=audio.duration, where=audio_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    phones = table[["phone", "start", "end", "word"]].copy()
    phones["confidence"] = table.attrs.get("confidence", [float("nan")] * len(table))
    words = pd.DataFrame([(w, a, b) for a, b, w in word_intervals(table)], columns=["word", "start", "end"])
    # the aligned words are the recognised ones in order (unless text normalisation split one)
    conf = [w[3] for w in table.attrs.get("recognized", [])]
    words["confidence"] = conf if len(conf) == len(words) else float("nan")
    for name, df in (("words", words), ("phones", phones)):
        with atomic_path(out / f"{stem}.{name}.tsv") as tmp:
            df.to_csv(tmp, sep="\t", index=False, float_format="%.4f")
    spans = [(r.start, r.end, r.phone) for r in table.itertuples(index=False)]
    write_textgrid(out / f"{stem}.TextGrid", spans, word_intervals(table), duration=audio.duration)
    return table.assign(confidence=phones["confidence"].to_numpy())
