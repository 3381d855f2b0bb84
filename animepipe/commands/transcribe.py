"""``animepipe transcribe``: words, phones and TextGrid of audio without a transcript."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("audio", nargs="+", help="audio (WAV/FLAC/OGG) or video files with an audio track")
    p.add_argument("-o", "--out", required=True,
                   help="output folder: {stem}.words.tsv, {stem}.phones.tsv, {stem}.TextGrid")
    p.add_argument("--config", default=None,
                   help="workflow config whose align section is used (default: the built-in settings)")
    p.add_argument("--recognizer", choices=["words", "phones"], default=None,
                   help="override align.recognizer: words (language model, then alignment) or phones")


def run(args: argparse.Namespace) -> int:
    import logging

    from animepipe.speech.transcribe import transcribe_file

    cfg: dict = {}
    if args.config:
        from animepipe.config import load_config

        cfg = load_config(args.config)
    if args.recognizer:
        cfg = {**cfg, "align": {**cfg.get("align", {}), "recognizer": args.recognizer}}
    log = logging.getLogger("animepipe.speech.transcribe")
    for path in args.audio:
        table = transcribe_file(path, args.out, config=cfg)
        words = " ".join(w for _a, _b, w in table.attrs.get("words", []))
        log.info("%s (%s): %s", path, table.attrs.get("recognizer"), words or "(no words)")
    return 0
