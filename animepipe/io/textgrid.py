"""Praat TextGrids (praatio): word and phone tiers of a phoneme table, written and read back.

Written TextGrids have two interval tiers, ``words`` and ``phones``, covering the whole
audio (pauses are empty intervals in ``words`` and ``sil`` in ``phones``), in Praat's long
text format. Reading accepts any TextGrid with a phone tier (Montreal Forced Aligner writes
``words``/``phones``; praatio's examples use ``phone``/``word``).
"""

from __future__ import annotations

import os
import re

from animepipe.atomic import atomic_path
from animepipe.errors import InputError


def write_textgrid(path: str | os.PathLike, phones, words, *, duration: float) -> None:
    """Write a TextGrid with a ``words`` and a ``phones`` tier, atomically.

    Parameters
    ----------
    phones : iterable of (start, end, label)
        Contiguous phone intervals in seconds.
    words : iterable of (start, end, label)
        Word intervals in seconds (gaps are left empty).
    duration : float
        Audio length in seconds (the TextGrid's xmax).
    """
    from praatio import textgrid
    from praatio.utilities.constants import Interval

    def tier(name, items):
        ents = [Interval(float(a), float(b), str(lab)) for a, b, lab in items if float(b) > float(a)]
        return textgrid.IntervalTier(name, ents, 0.0, float(duration))

    tg = textgrid.Textgrid(0.0, float(duration))
    tg.addTier(tier("words", words))
    tg.addTier(tier("phones", phones))
    with atomic_path(path) as tmp:
        tg.save(os.fspath(tmp), format="long_textgrid", includeBlankSpaces=True,
                reportingMode="silence")


def _pick(names: list[str], wanted: str | None, pattern: str) -> str | None:
    if wanted is not None:
        return wanted if wanted in names else None
    hits = [n for n in names if re.search(pattern, n, re.IGNORECASE)]
    return hits[0] if hits else None


def read_textgrid(path: str | os.PathLike, *, phone_tier: str | None = None,
                  word_tier: str | None = None) -> tuple[list, list, float]:
    """Phone and word intervals of a TextGrid.

    Parameters
    ----------
    phone_tier, word_tier : str, optional
        Tier names; default: the first tier whose name contains "phone" (else the only
        tier) and the first containing "word".

    Returns
    -------
    phones : list of (start, end, label)
        Non-empty phone intervals, in time order.
    words : list of (start, end, label)
        Non-empty word intervals (empty list without a word tier).
    xmax : float
        The TextGrid's end time in seconds.
    """
    from praatio import textgrid

    try:
        tg = textgrid.openTextgrid(os.fspath(path), includeEmptyIntervals=False)
    except Exception as exc:  # praatio raises several types for malformed files
        raise InputError(path, f"cannot read TextGrid: {exc}") from None
    names = list(tg.tierNames)
    pname = _pick(names, phone_tier, r"phon")
    if pname is None and phone_tier is None and len(names) == 1:
        pname = names[0]
    if pname is None:
        raise InputError(path, f"no phone tier among {names}")
    wname = _pick([n for n in names if n != pname], word_tier, r"word")

    def intervals(name):
        t = tg.getTier(name)
        if not hasattr(t, "entries") or (t.entries and not hasattr(t.entries[0], "end")):
            raise InputError(path, f"tier {name!r} is not an interval tier")
        return sorted((float(e.start), float(e.end), e.label.strip()) for e in t.entries if e.label.strip())

    return intervals(pname), (intervals(wname) if wname else []), float(tg.maxTimestamp)
