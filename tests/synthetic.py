"""A small synthetic motion corpus shared by the database and search tests."""

from __future__ import annotations

import numpy as np
import pandas as pd

from animepipe.database.decompose import params_to_head
from animepipe.track import Track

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
