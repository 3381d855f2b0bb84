"""Text normalisation for alignment: numbers, abbreviations and punctuation to spoken words.

The output is lower-case words of letters and inner apostrophes (``don't``), the form the
CMU pronouncing dictionary uses. Everything is rule-based and deterministic.
"""

from __future__ import annotations

import re
import unicodedata

_ONES = ("zero one two three four five six seven eight nine ten eleven twelve thirteen fourteen "
         "fifteen sixteen seventeen eighteen nineteen").split()
_TENS = "_ _ twenty thirty forty fifty sixty seventy eighty ninety".split()
_SCALES = ((10**12, "trillion"), (10**9, "billion"), (10**6, "million"), (1000, "thousand"))
_ORDINAL_IRREGULAR = {"one": "first", "two": "second", "three": "third", "five": "fifth",
                      "eight": "eighth", "nine": "ninth", "twelve": "twelfth"}

#: Abbreviations (lower case, without the final period) to their spoken words.
ABBREVIATIONS = {
    "mr": "mister", "mrs": "missus", "ms": "miz", "dr": "doctor", "prof": "professor",
    "st": "saint", "jr": "junior", "sr": "senior", "mt": "mount", "ft": "feet", "vs": "versus",
    "etc": "et cetera", "e.g": "for example", "i.e": "that is", "approx": "approximately",
    "no": "number", "jan": "january", "feb": "february", "mar": "march", "apr": "april",
    "aug": "august", "sept": "september", "sep": "september", "oct": "october",
    "nov": "november", "dec": "december", "mon": "monday", "tue": "tuesday", "wed": "wednesday",
    "thu": "thursday", "fri": "friday", "sat": "saturday", "sun": "sunday", "ave": "avenue",
    "dept": "department", "govt": "government", "min": "minutes", "hr": "hour", "hrs": "hours",
    "km": "kilometers", "kg": "kilograms", "cm": "centimeters",
}
#: Abbreviations expanded only when written with a period (``no.`` but not ``no``).
_NEED_PERIOD = {"no", "st", "min", "mar", "jan", "sun", "sat", "wed", "dec", "ft", "hr", "sep"}

#: Latin letters that NFKD does not decompose (``Straße`` is "strasse", not "stra e")
_LIGATURES = str.maketrans({"ß": "ss", "ẞ": "SS", "æ": "ae", "Æ": "AE", "œ": "oe", "Œ": "OE",
                            "ø": "o", "Ø": "O", "ł": "l", "Ł": "L", "đ": "d", "Đ": "D",
                            "þ": "th", "Þ": "Th", "ð": "d", "Ð": "D", "ı": "i"})


def foreign_words(text: str) -> list[str]:
    """The words of ``text`` written with letters English spelling does not use (``läuft``).

    Returns
    -------
    list of str
        Those words as written, in order (a doubtful-language hint: names such as ``Zoë`` occur
        in English text too).
    """
    tokens = re.findall(r"[^\W\d_]+(?:'[^\W\d_]+)*", unicodedata.normalize("NFC", text))
    return [w for w in tokens if not w.isascii()]


_SYMBOLS = {"&": " and ", "@": " at ", "+": " plus ", "=": " equals ", "%": " percent ",
            "#": " number "}
_CURRENCY = {"$": ("dollar", "dollars", "cent", "cents"), "£": ("pound", "pounds", "penny", "pence"),
             "€": ("euro", "euros", "cent", "cents")}


def number_to_words(n: int) -> str:
    """Cardinal number in words: ``2005 -> "two thousand five"``, ``-3 -> "minus three"``."""
    if n < 0:
        return "minus " + number_to_words(-n)
    if n < 20:
        return _ONES[n]
    if n < 100:
        return _TENS[n // 10] + ("" if n % 10 == 0 else " " + _ONES[n % 10])
    if n < 1000:
        rest = n % 100
        return _ONES[n // 100] + " hundred" + ("" if rest == 0 else " " + number_to_words(rest))
    for value, name in _SCALES:
        if n >= value:
            head, rest = divmod(n, value)
            return number_to_words(head) + " " + name + ("" if rest == 0 else " " + number_to_words(rest))
    raise AssertionError("unreachable")


def year_to_words(n: int) -> str:
    """A year the way it is said: ``1999 -> "nineteen ninety nine"``, ``2005 -> "two thousand five"``."""
    if 2000 <= n <= 2009 or n % 1000 == 0 or not 1100 <= n <= 2099:
        return number_to_words(n)
    hi, lo = divmod(n, 100)
    if lo == 0:
        return number_to_words(hi) + " hundred"
    return number_to_words(hi) + " " + ("oh " + _ONES[lo] if lo < 10 else number_to_words(lo))


def ordinal_to_words(n: int) -> str:
    """Ordinal in words: ``21 -> "twenty first"``."""
    words = number_to_words(n).split()
    last = words[-1]
    if last in _ORDINAL_IRREGULAR:
        words[-1] = _ORDINAL_IRREGULAR[last]
    elif last.endswith("y"):
        words[-1] = last[:-1] + "ieth"
    else:
        words[-1] = last + "th"
    return " ".join(words)


def _digits(s: str) -> str:
    return " ".join(_ONES[int(c)] for c in s)


def _number_token(tok: str, *, next_word: str = "") -> str:
    """Words for one numeric token (already without currency / percent signs)."""
    m = re.fullmatch(r"(\d+)(st|nd|rd|th)", tok)
    if m:
        return ordinal_to_words(int(m.group(1)))
    if re.fullmatch(r"\d{1,3}(,\d{3})+", tok):
        return number_to_words(int(tok.replace(",", "")))
    m = re.fullmatch(r"(\d*)\.(\d+)", tok.replace(",", ""))
    if m:
        whole = number_to_words(int(m.group(1))) if m.group(1) else "zero"
        return whole + " point " + _digits(m.group(2))
    m = re.fullmatch(r"(\d+)s", tok)  # 1990s, 80s
    if m:
        words = (year_to_words if len(m.group(1)) == 4 else number_to_words)(int(m.group(1))).split()
        last = words[-1]
        words[-1] = last[:-1] + "ies" if last.endswith("y") else last + "s"
        return " ".join(words)
    if re.fullmatch(r"\d+", tok):
        if len(tok) > 1 and tok.startswith("0"):
            return _digits(tok)  # codes like 007
        n = int(tok)
        if len(tok) == 4 and 1100 <= n <= 2099 and next_word not in {"dollars", "people", "times"}:
            return year_to_words(n)
        return number_to_words(n)
    m = re.fullmatch(r"(\d+):(\d\d)", tok)  # times of day
    if m:
        h, mi = int(m.group(1)), int(m.group(2))
        return number_to_words(h) + ("" if mi == 0 else " " + (
            "oh " + _ONES[mi] if mi < 10 else number_to_words(mi)))
    return " ".join(_number_token(p) for p in re.findall(r"\d+", tok))


def _money(symbol: str, amount: str) -> str:
    one, many, sub_one, sub_many = _CURRENCY[symbol]
    whole, _, frac = amount.replace(",", "").partition(".")
    n = int(whole or 0)
    out = number_to_words(n) + " " + (one if n == 1 else many)
    if frac and int(frac[:2].ljust(2, "0")):
        c = int(frac[:2].ljust(2, "0"))
        out += " " + number_to_words(c) + " " + (sub_one if c == 1 else sub_many)
    return out


def normalize_text(text: str) -> list[str]:
    """Spoken words of a transcript, lower case.

    Parameters
    ----------
    text : str
        Free text: mixed case, punctuation, digits (cardinals, ordinals, decimals, years,
        times, money, percentages), common abbreviations.

    Returns
    -------
    list of str
        Words of ASCII letters with inner apostrophes only (``["doctor", "smith's", ...]``).

    Examples
    --------
    >>> " ".join(normalize_text("Dr. Smith paid $3.50 on May 2nd, 1999!"))
    'doctor smith paid three dollars fifty cents on may second nineteen ninety nine'
    """
    t = unicodedata.normalize("NFKD", text.translate(_LIGATURES))
    t = "".join(c for c in t if not unicodedata.combining(c))
    t = t.replace("\u2019", "'").replace("\u2018", "'").replace("`", "'")
    t = re.sub(r"[\u2013\u2014]", " ", t)
    # money and percentages before the symbols lose their meaning
    t = re.sub(r"([$£€])\s?(\d[\d,]*(?:\.\d+)?)",
               lambda m: " " + _money(m.group(1), m.group(2)) + " ", t)
    t = re.sub(r"(\d)\s?%", r"\1 percent", t)
    for sym, word in _SYMBOLS.items():
        t = t.replace(sym, word)
    raw: list[str] = re.findall(
        r"\d[\d,.:]*\d(?:st|nd|rd|th|s)?|\d(?:st|nd|rd|th|s)?|[A-Za-z]+(?:['.][A-Za-z]+)*\.?", t)
    words: list[str] = []
    for i, tok in enumerate(raw):
        if tok[0].isdigit():
            nxt = raw[i + 1].lower() if i + 1 < len(raw) else ""
            words.extend(_number_token(tok.rstrip(".,"), next_word=nxt).split())
            continue
        low = tok.lower()
        key = low.rstrip(".")
        if key in ABBREVIATIONS:
            nxt = raw[i + 1] if i + 1 < len(raw) else ""
            # "no." is "number" only before a number; "Sat." etc. only capitalised with a period
            ambiguous = key in _NEED_PERIOD and not (
                low.endswith(".") and (nxt[:1].isdigit() if key == "no" else tok[0].isupper()))
            words.extend([key] if ambiguous else ABBREVIATIONS[key].split())
            continue
        if re.fullmatch(r"(?:[a-z]\.){2,}", low):  # U.S.A. -> u s a
            words.extend(low.replace(".", " ").split())
            continue
        for part in key.split("."):
            part = part.strip("'")
            if part:
                words.append(part)
    return words
