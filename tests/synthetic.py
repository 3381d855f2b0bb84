"""Small synthetic corpora shared by the tests: motion + phones (database, search), emotions (maps)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from animepipe.database.decompose import params_to_head
from animepipe.track import Track
from animepipe.vocab import EMOTIONS

LIPS = [f"LIP_{i}" for i in range(8)]
UPPER = [f"BROW_{i}" for i in range(5)]
HEADM = [f"HEAD_{i}" for i in range(3)]
PHONES = ["sil", "AA", "B", "IY", "M", "S", "T", "UW", "F"]


def synth_corpus(n_utts: int = 12, *, seed: int = 0, rate: float = 60.0, prosody_rate: float = 100.0,
                 emotions=("neutral", "happy", "sad")):
    """A small synthetic corpus: phone-driven lip targets, brow motion, head sway, prosody.

    Returns tracks, phones, prosody (at ``prosody_rate``) dicts by utterance and a sheet.
    """
    rng = np.random.default_rng(seed)
    names = HEADM + UPPER + LIPS
    base = rng.normal(scale=30.0, size=(len(names), 3))
    lip_t = {p: rng.normal(scale=4.0, size=(len(LIPS), 3)) for p in PHONES}
    lip_t["sil"] *= 0.1
    brow_t = {e: rng.normal(scale=2.0, size=(len(UPPER), 3)) for e in emotions}
    pros_mean = {p: rng.normal(size=9) for p in PHONES}
    tracks, phones, prosody, rows = {}, {}, {}, []
    for u in range(n_utts):
        utt = f"u{u:03d}"
        emo = emotions[u % len(emotions)]
        seq = ["sil", *rng.choice(PHONES[1:], size=rng.integers(5, 9)), "sil"]
        durs = rng.uniform(0.03, 0.16, size=len(seq))
        ends = np.cumsum(durs)
        starts = ends - durs
        dur = ends[-1]
        n = int(np.rint(dur * rate))
        t = np.arange(n) / rate
        centres = (starts + ends) / 2
        # Lip motion: targets interpolated between phone centres, plus noise.
        targ = np.stack([lip_t[p] for p in seq])  # (P, 8, 3)
        lips = np.empty((n, len(LIPS), 3))
        for m in range(len(LIPS)):
            for d in range(3):
                lips[:, m, d] = np.interp(t, centres, targ[:, m, d])
        lips += rng.normal(scale=0.05, size=lips.shape)
        brows = brow_t[emo][None] * (0.5 + 0.5 * np.sin(2 * np.pi * 0.7 * t + u))[:, None, None]
        brows = brows + rng.normal(scale=0.05, size=brows.shape)
        markers = np.repeat(base[None], n, axis=0)
        markers[:, len(HEADM):len(HEADM) + len(UPPER)] += brows
        markers[:, len(HEADM) + len(UPPER):] += lips
        params = np.zeros((n, 6))
        params[:, 1] = 0.05 * np.sin(2 * np.pi * 0.3 * t + u)
        params[:, 0] = 0.02 * np.cos(2 * np.pi * 0.2 * t)
        params[:, 3:] = [0.0, 1500.0, 0.0] + rng.normal(scale=0.2, size=(n, 3)).cumsum(axis=0) * 0.1
        tracks[utt] = Track(markers=markers, rate=rate, names=names,
                            groups={"head": HEADM, "upper": UPPER, "lips": LIPS}, head=params_to_head(params),
                            meta={"utterance": utt, "emotion": emo})
        phones[utt] = pd.DataFrame({"utterance": utt, "index": np.arange(len(seq)), "phone": seq,
                                    "start": starts, "end": ends, "word": ["w"] * len(seq)})
        npro = int(np.ceil(dur * prosody_rate))
        tp = np.arange(npro) / prosody_rate
        which = np.clip(np.searchsorted(ends, tp, side="right"), 0, len(seq) - 1)
        prosody[utt] = np.stack([pros_mean[seq[k]] for k in which]) + rng.normal(scale=0.3, size=(npro, 9))
        rows.append({"utterance": utt, "sentence": f"s{u // 2:02d}", "transcript": "x", "emotion": emo,
                     "take": 1 + u % 2, "split": "train"})
    return tracks, phones, prosody, pd.DataFrame(rows)


#: The emotion corpus (:func:`emotion_corpus`): its frame rate (Hz) and held-out sentences.
EMOTION_RATE = 50.0
EMOTION_HELD = ("s5", "s6")
_N_UP, _N_LIP = 6, 10


def emotion_corpus(n_sent=7, *, seed=0, gain=None):
    """Emotion-map corpus with a known answer: dict sentence -> emotion -> [Track].

    Every sentence is the same speech motion (three sources mixed into the lips, a little into
    the upper face) in all five emotions, each emotion adding its own offset to the face
    markers and its own speaking rate (timing differences), plus 0.1 mm noise; ``gain``: a
    per-emotion articulation gain (default 1). The four independent directions of the five
    offsets are the emotion components.
    """
    rng = np.random.default_rng(seed)
    names = ([f"HEAD_{i}" for i in range(3)] + [f"BROW_{i}" for i in range(_N_UP)]
             + [f"LIP_{i}" for i in range(_N_LIP)])
    groups = {"head": names[:3], "upper": names[3:3 + _N_UP], "lips": names[3 + _N_UP:]}
    base = rng.normal(size=(len(names), 3)) * 30
    load = np.zeros((3, len(names), 3))
    load[:, 3 + _N_UP:] = rng.normal(size=(3, _N_LIP, 3)) * 3
    load[:, 3:3 + _N_UP] = rng.normal(size=(3, _N_UP, 3)) * 0.3
    style = {e: rng.normal(size=(len(names), 3)) * 2 for e in EMOTIONS}
    style["neutral"][:] = 0
    for e in EMOTIONS:
        style[e][:3] = 0  # the head group is rigid: emotion leaves it alone
    speed = dict(zip(EMOTIONS, [1.0, 1.05, 0.85, 1.1, 0.95]))
    gain = gain or dict.fromkeys(EMOTIONS, 1.0)
    out: dict = {}
    for s in range(n_sent):
        keys = rng.normal(size=(10, 3))
        kt = np.linspace(0, 1, len(keys))
        for e in EMOTIONS:
            n = int(1.6 / speed[e] * EMOTION_RATE)
            tt = np.linspace(0, 1, n)
            warp = tt + 0.03 * np.sin(2 * np.pi * tt) * rng.normal()
            src = np.stack([np.interp(warp, kt, keys[:, k]) for k in range(3)], 1)
            mk = (base + gain[e] * np.einsum("fk,kmd->fmd", src, load) + style[e]
                  + rng.normal(size=(n, len(names), 3)) * 0.1)
            head = np.tile(np.eye(4), (n, 1, 1))
            head[:, :3, 3] = rng.normal(size=3)
            utt = f"s{s}_{e}_1"
            t = Track(mk, EMOTION_RATE, names, groups, head=head,
                      meta={"utterance": utt, "sentence": f"s{s}", "emotion": e, "take": 1,
                            "split": "heldout" if f"s{s}" in EMOTION_HELD else "train"})
            out.setdefault(f"s{s}", {})[e] = [t]
    return out
