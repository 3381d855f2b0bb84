"""``animepipe align``: phoneme table, TextGrid and RASTA-PLP prosody of one utterance."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("audio", help="the utterance's audio (16 kHz mono WAV from the clean stage)")
    p.add_argument("--config", help="workflow config (default: the package's defaults)")
    p.add_argument("--transcript", default=None,
                   help="what is said (free text); without it (or empty) phones are recognised, "
                        "with a warning")
    p.add_argument("--utterance", default=None, help="utterance name (default: the audio file's stem)")
    p.add_argument("--rate", type=float, default=120.0,
                   help="prosody frame rate in Hz (default: %(default)s)")
    p.add_argument("--n-frames", type=int, default=None,
                   help="prosody frames (default: round(duration * rate), or the --track's count)")
    p.add_argument("--track", default=None, help="cleaned track (HDF5): take --rate and --n-frames from it")
    p.add_argument("--textgrid-in", default=None,
                   help="import this TextGrid (e.g. Montreal Forced Aligner output) instead of aligning")
    p.add_argument("--phones", required=True, help="output phoneme table (Parquet)")
    p.add_argument("--textgrid", default=None, help="output TextGrid with word and phone tiers")
    p.add_argument("--prosody", default=None, help="output prosody trajectories (HDF5)")


def run(args: argparse.Namespace) -> int:
    import logging
    from pathlib import Path

    from animepipe.config import load_config
    from animepipe.errors import InputError
    from animepipe.speech.align import align_file, align_params

    cfg = load_config(args.config)
    if align_params(cfg).source == "textgrid" and not args.textgrid_in:
        raise InputError(args.config, "align.source is 'textgrid' but no --textgrid-in was given")
    rate, n_frames = args.rate, args.n_frames
    if args.track:
        from animepipe.track import Track

        track = Track.load(args.track)
        rate, n_frames = track.rate, (n_frames if n_frames is not None else track.n_frames)
    transcript = args.transcript if args.transcript and args.transcript.strip() else None
    table = align_file(args.audio, transcript=transcript,
                       utterance=args.utterance or Path(args.audio).stem, config=cfg,
                       textgrid_in=args.textgrid_in, phones=args.phones, textgrid=args.textgrid,
                       prosody=args.prosody, rate=rate, n_frames=n_frames)
    logging.getLogger("animepipe.speech.align").info(
        "%s: %d phones, %d words (%s) -> %s", args.audio, len(table), len(table.attrs.get("words", [])),
        f"imported from {args.textgrid_in}" if args.textgrid_in else "aligned", args.phones)
    return 0
