"""``animepipe report-figures``: the alignment example and search-path figures of the report."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--audio", required=True, help="16 kHz WAV of the alignment example")
    p.add_argument("--phones", required=True, help="its phoneme table (Parquet)")
    p.add_argument("--clip-meta", required=True, help="meta.json of a synthesized clip")
    p.add_argument("--alignment-png", required=True)
    p.add_argument("--search-png", required=True)


def run(args: argparse.Namespace) -> int:
    import json

    from animepipe.audio import read_audio
    from animepipe.evaluation.report import plot_alignment, plot_search_path
    from animepipe.speech.align import load_phones

    phones = load_phones(args.phones)
    utt = str(phones["utterance"].iloc[0]) if len(phones) else ""
    plot_alignment(read_audio(args.audio), phones, args.alignment_png, title=f"forced alignment: {utt}")
    with open(args.clip_meta) as f:
        plot_search_path(json.load(f), args.search_png)
    return 0
