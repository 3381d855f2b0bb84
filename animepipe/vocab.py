"""Shared vocabularies: the paper's emotions, the ARPAbet phone set, viseme classes."""

from __future__ import annotations

#: The paper's five emotions (section 3.1), in a fixed order used by every model.
EMOTIONS = ("neutral", "happy", "sad", "angry", "frustrated")

#: Silence / pause labels used by the phoneme tables.
SILENCE = "sil"

#: ARPAbet phones without stress marks (CMU dictionary set), plus silence.
PHONES = (
    "AA", "AE", "AH", "AO", "AW", "AY", "B", "CH", "D", "DH", "EH", "ER", "EY", "F", "G", "HH",
    "IH", "IY", "JH", "K", "L", "M", "N", "NG", "OW", "OY", "P", "R", "S", "SH", "T", "TH",
    "UH", "UW", "V", "W", "Y", "Z", "ZH", SILENCE,
)

#: Viseme classes: phones that look alike on the lips. Used as a fallback when the graph
#: lacks a phone, and by the simulator's articulation model.
VISEMES = {
    "bilabial": ("P", "B", "M"),
    "labiodental": ("F", "V"),
    "dental": ("TH", "DH"),
    "alveolar": ("T", "D", "N", "L", "S", "Z"),
    "postalveolar": ("SH", "ZH", "CH", "JH"),
    "velar": ("K", "G", "NG", "HH"),
    "approximant_r": ("R", "ER"),
    "rounded": ("W", "UW", "UH", "OW", "OY", "AO"),
    "spread": ("IY", "IH", "EY", "Y"),
    "open": ("AA", "AE", "AH", "AW", "AY", "EH"),
    "silence": (SILENCE,),
}

PHONE_TO_VISEME = {p: v for v, ps in VISEMES.items() for p in ps}


def normalize_phone(label: str) -> str:
    """Upper-case ARPAbet without stress digits; silence labels become ``sil``."""
    lab = label.strip()
    if lab.lower() in {"", "sil", "sp", "spn", "pau", "<sil>", "silence", "h#", "#"}:
        return SILENCE
    return lab.upper().rstrip("012")


def viseme_of(phone: str) -> str:
    """The viseme class of an ARPAbet phone (``silence`` for unknown labels)."""
    return PHONE_TO_VISEME.get(normalize_phone(phone), "silence")
