"""The session plans of the simulator's presets: which sentences, in which emotions and takes.

Pure Python (no numpy, no audio): the Snakefile calls :func:`animepipe.capture.simulate.plan` at parse
time. Sentences use common English words (all in the CMU dictionary) and are chosen to be
phonetically rich, with plenty of bilabials (p b m), labiodentals (f v) and rounded vowels so
that lip shapes vary.
"""

from __future__ import annotations

import random

from animepipe.vocab import EMOTIONS

# ------------------------------------------------------------------------ sentences
#: tiny: 1-2 s utterances
TINY = [
    "Bob ate a plum.",
    "Move the map up.",
    "Pass me the fish.",
    "We buy five pies.",  # held out
]

#: demo: 2-3.5 s utterances
DEMO_ALL_FIVE = [
    "The big brown bear ate my pumpkin pie.",
    "Please move the blue boat before noon.",
    "My father found five maps of the moon.",
    "We bought warm bread from the baker today.",
    "Maybe the purple van will leave by nine.",
    "She opened the window and saw the sea.",
    "Bring a bowl of soup to the old man.",  # held out
    "The farmer keeps sheep on the windy hill.",  # held out
]
#: single-emotion sentences per emotion in the demo (generated, one take each); the graph's
#: lip-sync quality grows with the number of distinct sentences far more than with takes
DEMO_SINGLE_PER_EMOTION = 20
#: of those, held out per emotion (for the held-out regression)
DEMO_SINGLE_HELDOUT = 2
#: novel sentences for the demo clips (never in any session)
DEMO_CLIPS = [
    ("clip_happy", "happy", "My brother plays music by the big fountain."),
    ("clip_sad", "sad", "The empty room was cold when we came home."),
    ("clip_angry", "angry", "Put the map back where you found it."),
]

# word lists for the paper-size corpus (common words, all in the CMU dictionary)
_SUBJECTS = ["the baker", "my mother", "the pilot", "a farmer", "the boy", "my brother", "the doctor",
             "the old man", "a woman", "the teacher", "my father", "the painter", "our neighbor",
             "the waiter", "a student", "the captain", "the miner", "my sister", "the poet", "the boss"]
_VERBS = ["bought", "moved", "found", "painted", "carried", "opened", "brought", "fixed", "dropped",
          "washed", "pushed", "passed", "kept", "sold", "left", "showed", "took", "made", "saw", "held"]
_OBJECTS = ["a blue boat", "the big map", "five plums", "a warm pie", "the purple box", "a broken pump",
            "the money", "a few books", "the paper bag", "some fresh bread", "the milk", "a small bowl",
            "the heavy bottle", "my phone", "the basket", "a wooden spoon", "the movie tickets",
            "a lamp", "the fish", "a bunch of flowers"]
_PLACES = ["by the window", "near the pool", "at the market", "before noon", "in the morning",
           "under the bridge", "on the boat", "at the museum", "by the fountain", "after lunch",
           "in the park", "behind the barn", "on Monday", "at the beach", "over the wall",
           "from the shop", "to the office", "in the evening", "by the mountain", "at home"]


def paper_sentences(n: int, *, seed: int = 442, place_share: float = 0.12,
                    exclude: set[str] | frozenset[str] = frozenset()) -> list[str]:
    """``n`` distinct subject-verb-object(-place) sentences, the same list every time."""
    rng = random.Random(seed)
    seen: set[str] = set(exclude)
    out: list[str] = []
    while len(out) < n:
        s = f"{rng.choice(_SUBJECTS)} {rng.choice(_VERBS)} {rng.choice(_OBJECTS)}"
        # some with a place phrase: the paper's 53 minutes over 1326 takes is 2.4 s each
        s = f"{s} {rng.choice(_PLACES)}." if rng.random() < place_share else f"{s}."
        s = s[0].upper() + s[1:]
        if s not in seen:
            seen.add(s)
            out.append(s)
    return out


#: The paper's counts of (sentence, emotion) pairs per emotion (section 3.1).
PAPER_COUNTS = {"frustrated": 59, "happy": 85, "neutral": 86, "sad": 100, "angry": 112}
PAPER_ALL_FIVE = 10
PAPER_TAKES = 3


def _row(sentence: str, text: str, emotion: str, take: int, split: str) -> dict:
    return {"utterance": f"{sentence}_{emotion}_{take}", "sentence": sentence, "transcript": text,
            "emotion": emotion, "take": take, "split": split}


def plan_rows(preset: str) -> list[dict]:
    """The rows of a preset's session sheet (see ``data_schemas/sessions.schema.yaml``)."""
    rows: list[dict] = []
    if preset == "tiny":
        for i, text in enumerate(TINY[:3], start=1):
            for emo in EMOTIONS:
                rows.append(_row(f"t{i:02d}", text, emo, 1, "train"))
        for emo in ("neutral", "angry"):
            rows.append(_row("t04", TINY[3], emo, 1, "heldout"))
    elif preset == "demo":
        for i, text in enumerate(DEMO_ALL_FIVE, start=1):
            split = "heldout" if i > len(DEMO_ALL_FIVE) - 2 else "train"
            for emo in EMOTIONS:
                rows.append(_row(f"d{i:02d}", text, emo, 1, split))
        clip_texts = {t for _, _, t in DEMO_CLIPS}
        texts = iter(paper_sentences(DEMO_SINGLE_PER_EMOTION * len(EMOTIONS), seed=2005,
                                     place_share=0.5, exclude=clip_texts | set(DEMO_ALL_FIVE)))
        k = len(DEMO_ALL_FIVE)
        for emo in EMOTIONS:
            for j in range(DEMO_SINGLE_PER_EMOTION):
                k += 1
                split = "heldout" if j >= DEMO_SINGLE_PER_EMOTION - DEMO_SINGLE_HELDOUT else "train"
                rows.append(_row(f"d{k:03d}", next(texts), emo, 1, split))
    elif preset == "paper":
        n_unique = sum(PAPER_COUNTS.values()) - PAPER_ALL_FIVE * (len(EMOTIONS) - 1)
        texts = paper_sentences(n_unique)
        k = 0
        for i in range(PAPER_ALL_FIVE):
            split = "heldout" if i < 2 else "train"
            for emo in EMOTIONS:
                for take in range(1, PAPER_TAKES + 1):
                    rows.append(_row(f"p{k + 1:03d}", texts[k], emo, take, split))
            k += 1
        for emo in EMOTIONS:
            for j in range(PAPER_COUNTS[emo] - PAPER_ALL_FIVE):
                split = "heldout" if j % 12 == 11 else "train"
                for take in range(1, PAPER_TAKES + 1):
                    rows.append(_row(f"p{k + 1:03d}", texts[k], emo, take, split))
                k += 1
    else:
        raise ValueError(f"unknown preset {preset!r}; known: tiny, demo, paper")
    return rows


def demo_clips(preset: str) -> list[tuple[str, str, str]]:
    """(clip id, emotion, transcript) of the novel demo sentences (two for ``tiny``)."""
    return DEMO_CLIPS[:2] if preset == "tiny" else list(DEMO_CLIPS)
