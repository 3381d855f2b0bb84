"""``animepipe preview``: a self-contained HTML page that plays a clip's glTF with its audio."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("glb", help="the clip's binary glTF (animepipe export --glb)")
    p.add_argument("--audio", required=True, help="the clip's audio (WAV/FLAC/OGG)")
    p.add_argument("--out", required=True, help="the page to write (preview.html)")
    p.add_argument("--title", help="page title (default: the glb's name)")
    p.add_argument("--stats", help="also write the figures (sizes, durations) as JSON here")


def run(args: argparse.Namespace) -> int:
    from animepipe.commands import print_stats
    from animepipe.preview import write_preview

    stats = write_preview(args.out, glb=args.glb, audio=args.audio, title=args.title)
    print_stats(stats, args.stats)
    return 0
