"""``animepipe validate``: check a config and (optionally) a session sheet; ``animepipe session``:
the rows of a session sheet a build uses."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="config YAML")
    p.add_argument("--sheet", help="session sheet TSV")
    p.add_argument("--check-files", action="store_true", help="also require the sheet's files to exist")


def run(args: argparse.Namespace) -> int:
    from animepipe.capture.sheet import read_sheet
    from animepipe.config import load_config

    load_config(args.config)
    n = 0
    if args.sheet:
        n = len(read_sheet(args.sheet, check_files=args.check_files))
    print(f"ok: {args.config}" + (f", {args.sheet} ({n} rows)" if args.sheet else ""))
    return 0


def add_arguments_session(p: argparse.ArgumentParser) -> None:
    p.add_argument("sheet", help="session sheet TSV (sessions.tsv of a capture folder)")
    p.add_argument("-o", "--output", required=True, help="the session as built (TSV)")


def run_session(args: argparse.Namespace) -> int:
    from animepipe.capture.sheet import write_session

    n = write_session(args.sheet, args.output)
    print(f"{n} utterances -> {args.output}")
    return 0
