"""Figures for the workflow report: an alignment example and the graph-search path of a clip."""

from __future__ import annotations

import os

import numpy as np
import pandas as pd

from animepipe.atomic import atomic_path
from animepipe.audio import Audio


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_alignment(audio: Audio, phones: pd.DataFrame, path: str | os.PathLike, *, title: str = "") -> None:
    """Waveform and spectrogram of one utterance with its phone and word segmentation.

    Parameters
    ----------
    audio : Audio
        Mono speech.
    phones : DataFrame
        Phoneme table (``phone``, ``start``, ``end``, ``word``; seconds).
    """
    plt = _pyplot()
    x = audio.mono().samples
    t = np.arange(len(x)) / audio.rate
    fig, (ax0, ax1, ax2) = plt.subplots(3, 1, figsize=(11, 5.2), sharex=True,
                                        gridspec_kw={"height_ratios": [1, 2, 0.8]})
    ax0.plot(t, x, lw=0.4, color="0.2")
    ax0.set_ylabel("wave")
    ax1.specgram(x, NFFT=512, Fs=audio.rate, noverlap=384, cmap="magma")
    ax1.set_ylim(0, min(8000, audio.rate / 2))
    ax1.set_ylabel("Hz")
    for ax in (ax0, ax1):
        for s in phones["start"]:
            ax.axvline(s, color="c", lw=0.6, alpha=0.8)
    ax2.set_ylim(0, 2)
    ax2.set_yticks([0.5, 1.5], ["phones", "words"])
    for r in phones.itertuples():
        ax2.axvline(r.start, ymax=0.5, color="k", lw=0.5)
        ax2.text((r.start + r.end) / 2, 0.5, r.phone if r.phone != "sil" else "", ha="center",
                 va="center", fontsize=7)
    words = phones[phones["word"].astype(bool)].groupby(
        (phones["word"] != phones["word"].shift()).cumsum()).agg(
        word=("word", "first"), start=("start", "min"), end=("end", "max"))
    for r in words.itertuples():
        ax2.axvline(r.start, ymin=0.5, color="k", lw=0.5)
        ax2.text((r.start + r.end) / 2, 1.5, r.word, ha="center", va="center", fontsize=8)
    ax2.set_xlabel("time (s)")
    ax2.set_xlim(0, t[-1] if len(t) else 1)
    fig.suptitle(title or "forced alignment")
    fig.subplots_adjust(left=0.07, right=0.99, top=0.93, bottom=0.1, hspace=0.08)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def plot_search_path(meta: dict, path: str | os.PathLike) -> None:
    """The Anime Graph path of one synthesized clip.

    One bar per input phone, placed at its time and coloured by the recorded utterance its
    anime node comes from; a red tick marks each jump match (a step that leaves the graph's
    edges). ``meta`` is a clip's ``meta.json`` (synthesis stage).
    """
    plt = _pyplot()
    phones, nodes = meta["phones"], meta["path_nodes"]
    utts = list(dict.fromkeys(n["utterance"] for n in nodes))
    cmap = plt.get_cmap("tab20")
    fig, ax = plt.subplots(figsize=(11, 2.8))
    for k, (p, n) in enumerate(zip(phones, nodes)):
        row = utts.index(n["utterance"])
        ax.barh(row, p["end"] - p["start"], left=p["start"], color=cmap(row % 20), edgecolor="k", lw=0.3)
        ax.text((p["start"] + p["end"]) / 2, row, p["phone"] if p["phone"] != "sil" else "",
                ha="center", va="center", fontsize=6)
        if k and nodes[k - 1]["node_id"] + 1 != n["node_id"]:
            ax.axvline(p["start"], color="r", lw=0.8, alpha=0.7)
    ax.set_yticks(range(len(utts)), [f"{u} ({next(n['emotion'] for n in nodes if n['utterance'] == u)})"
                                     for u in utts], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("time (s)")
    c = meta.get("cost", {})
    ax.set_title(f"{meta.get('utterance', '')}: {c.get('n_jumps', '?')} jump matches, total cost "
                 f"{c.get('cost', float('nan')):.1f} (emotion {meta.get('emotion')})", fontsize=9)
    fig.subplots_adjust(left=0.22, right=0.99, top=0.88, bottom=0.17)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
