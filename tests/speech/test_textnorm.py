"""Text normalisation: numbers, abbreviations and punctuation to the words the aligner looks up."""

from __future__ import annotations

import pytest

from animepipe.speech.textnorm import normalize_text, number_to_words, ordinal_to_words, year_to_words


def words(text: str) -> str:
    return " ".join(normalize_text(text))


@pytest.mark.parametrize("n, expected", [
    (0, "zero"), (7, "seven"), (13, "thirteen"), (40, "forty"), (42, "forty two"),
    (100, "one hundred"), (101, "one hundred one"), (999, "nine hundred ninety nine"),
    (1000, "one thousand"), (2005, "two thousand five"),
    (1_234_567, "one million two hundred thirty four thousand five hundred sixty seven"),
    (-3, "minus three"),
])
def test_cardinals(n, expected):
    assert number_to_words(n) == expected


def test_years_and_ordinals():
    assert year_to_words(1999) == "nineteen ninety nine"
    assert year_to_words(1905) == "nineteen oh five"
    assert year_to_words(2005) == "two thousand five"
    assert year_to_words(1900) == "nineteen hundred"
    assert ordinal_to_words(1) == "first"
    assert ordinal_to_words(22) == "twenty second"
    assert ordinal_to_words(40) == "fortieth"
    assert ordinal_to_words(112) == "one hundred twelfth"


@pytest.mark.parametrize("text, expected", [
    ("Hello, World!", "hello world"),
    ("Don't STOP: it's fine.", "don't stop it's fine"),
    ("Dr. Smith met Mr Brown and Mrs. Green", "doctor smith met mister brown and missus green"),
    ("Born on May 2nd, 1999", "born on may second nineteen ninety nine"),
    ("It costs $3.50", "it costs three dollars fifty cents"),
    ("He paid $1", "he paid one dollar"),
    ("45% of 1,200 people", "forty five percent of one thousand two hundred people"),
    ("Pi is 3.14", "pi is three point one four"),
    ("Meet at 10:30", "meet at ten thirty"),
    ("Agent 007", "agent zero zero seven"),
    ("In the 1990s", "in the nineteen nineties"),
    ("Rock & roll", "rock and roll"),
    ("twenty-one re-entries", "twenty one re entries"),
    ("the U.S.A. e.g. now", "the u s a for example now"),
    ("Number No. 5 but I said no.", "number number five but i said no"),
    ("\u201cCaf\u00e9\u201d \u2014 na\u00efve", "cafe naive"),
    ("", ""),
    ("?!...", ""),
])
def test_sentences(text, expected):
    assert words(text) == expected


def test_output_is_dictionary_form():
    out = normalize_text("Mixed CASE, punctuation; (brackets) [and] {braces} / slashes \\ 'quotes' 2nd-place")
    assert out
    for w in out:
        assert w == w.lower()
        assert all(c.isalpha() or c == "'" for c in w), w
        assert not w.startswith("'") and not w.endswith("'")


def test_letters_nfkd_does_not_split_are_transliterated():
    assert normalize_text("Straße, Ærø, Łódź") == ["strasse", "aero", "lodz"]


def test_foreign_words_are_the_non_english_spellings():
    from animepipe.speech.textnorm import foreign_words

    assert foreign_words("Der Hund läuft über die Straße") == ["läuft", "über", "Straße"]
    assert foreign_words("Kids are talking by the door, don't they?") == []
