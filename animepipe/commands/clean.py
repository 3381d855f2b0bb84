"""``animepipe clean`` (one utterance: ingest, check, clean) and ``animepipe qc-table`` (gather QC rows)."""

from __future__ import annotations

import argparse


def add_arguments_clean(p: argparse.ArgumentParser) -> None:
    p.add_argument("c3d", metavar="C3D", help="the capture's C3D file")
    p.add_argument("wav", metavar="WAV", help="the audio recorded with it")
    p.add_argument("--config", required=True, help="config YAML")
    p.add_argument("--sheet", required=True, help="session sheet TSV (the utterance's row is checked)")
    p.add_argument("--utterance", required=True, help="utterance id (sheet row)")
    p.add_argument(
        "--track", required=True, help="output: cleaned track HDF5 (head coordinates + head motion)"
    )
    p.add_argument("--audio", required=True, help="output: 16 kHz mono WAV")
    p.add_argument("--qc", required=True, help="output: one-row QC TSV")
    p.add_argument("--plot", help="output: QC PNG (trajectories before and after)")


def run_clean(args: argparse.Namespace) -> int:
    from animepipe.capture.clean.job import clean_utterance
    from animepipe.config import load_config

    cfg = load_config(args.config)
    clean_utterance(
        args.c3d,
        args.wav,
        cfg=cfg,
        sheet=args.sheet,
        utterance=args.utterance,
        track_out=args.track,
        audio_out=args.audio,
        qc_out=args.qc,
        plot_out=args.plot,
    )
    return 0


def add_arguments_qc_table(p: argparse.ArgumentParser) -> None:
    p.add_argument("qc", nargs="+", metavar="QC", help="per-utterance QC TSV files")
    p.add_argument("-o", "--output", required=True, help="output TSV")


def run_qc_table(args: argparse.Namespace) -> int:
    from animepipe.capture.clean.job import qc_table

    n = qc_table(args.qc, args.output)
    print(f"{n} QC rows -> {args.output}")
    return 0
