"""Phoneme tables: the contract, conversion from decoder segments and TextGrids, and their I/O.

A phoneme table has one row per phone, contiguous from 0 to the end of the audio::

    utterance  index  phone  start  end    word
    utt01      0      sil    0.000  0.310  ""
    utt01      1      M      0.310  0.380  mary

``attrs["words"]`` keeps the word intervals of tables made here (a repeated word stays two).
TextGrids made elsewhere (Montreal Forced Aligner, Praat) become tables with
:func:`table_from_textgrid`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from animepipe.errors import InputError
from animepipe.speech.textnorm import normalize_text
from animepipe.vocab import PHONES, SILENCE, normalize_phone

#: Columns of a phoneme table, in order.
COLUMNS = ("utterance", "index", "phone", "start", "end", "word")

#: pocketsphinx filler phones that are pauses in a table.
SILENCE_PHONES = {"SIL", "+NSN+", "+SPN+", "+NOISE+", "+BREATH+"}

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



def table_from_segments(segments, *, duration: float, utterance: str, offset: float, edge: float,
           frame: float = 0.01) -> pd.DataFrame:
    """Frame segments (name, start_frame, end_frame, word, word_id) -> a phoneme table."""
    rows = []
    for name, f0, f1, word, wid in segments:
        phone = SILENCE if name.upper() in SILENCE_PHONES else normalize_phone(name)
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

