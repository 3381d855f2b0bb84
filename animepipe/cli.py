"""The ``animepipe`` command line: parses arguments and calls one package function per stage.

Subcommands live in :mod:`animepipe.commands`, one module per stage, each with
``add_arguments(parser)`` and ``run(args)``. Modules import their heavy dependencies inside
``run`` so that ``animepipe --help`` and every Snakemake job start fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from animepipe.errors import InputError

#: subcommand -> (module in animepipe.commands, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("simulate", "make the demo capture session (C3D + WAV + session sheet)"),
    "validate": ("validate", "check a config and a session sheet against data_schemas/"),
    "session": ("validate", "the session sheet's usable rows: bad rows reported and left out"),
    "clean": ("clean", "ingest one capture (C3D + WAV) and clean it: gaps, noise, swaps, head motion"),
    "qc-table": ("clean", "gather per-utterance QC rows into one table"),
    "align": ("align", "forced phoneme alignment and RASTA-PLP prosody for one utterance"),
    "transcribe": ("transcribe", "recognise words and phones of audio without a transcript (TSV + TextGrid)"),
    "articulation-fit": ("articulation_fit", "fit the simulator's articulation to tracked real faces"),
    "decompose": ("decompose", "fit PCA (95%%) + FastICA per motion group on the training tracks"),
    "graph": ("graph", "build the Anime Graph (node table + curves) from tracks and alignments"),
    "manifest": ("manifest", "describe a built database: settings, versions and model-file hashes"),
    "synthesize": ("synthesize", "synthesize facial motion for new audio from a built database"),
    "evaluate": ("evaluate", "held-out regression: synthesized vs recorded motion, with baselines"),
    "smoother-fit": ("synthesize", "learn a database's smoothing cut-offs (paper 4.3)"),
    "refine-fit": ("synthesize", "learn the lip refinement from leave-one-sentence-out synthesis"),
    "baselines-fit": ("evaluate", "fit the regression baselines (mean phoneme pose, ridge)"),
    "emotion-map": ("emotion_map", "learn the RBF maps between emotion spaces"),
    "classify-fit": ("classify", "train the SVM emotion classifier on audio"),
    "classify": ("classify", "classify the emotion of audio files"),
    "table1": ("classify", "the paper's Table I harness"),
    "emotion-real-fit": ("emotion_real", "refit the real-speech emotion classifier on a RAVDESS folder"),
    "emotion-real": ("emotion_real", "emotion of real speech files by the real-speech classifier"),
    "render": ("render", "map a motion onto a face mesh and render frames, video and contact sheet"),
    "ict-asset": ("render", "rebuild the shipped ICT-FaceKit head asset from an ICT-FaceKit folder"),
    "track-video": ("track_video", "track face landmarks in a talking-face video into a capture"),
    "video-corpus": ("track_video", "a capture session (sheet, C3D, WAV) from a folder of face videos"),
    "normalise-articulation": ("articulation", "scale each training speaker's lip motion to the median's"),
    "export": ("export", "export blendshape weights (ARKit CSV, glTF) and marker CSV"),
    "export-bind": ("export", "place the markers on the ICT-FaceKit rig, calibrated on training motion"),
    "preview": ("preview", "a self-contained HTML page playing a clip's glTF with its audio"),
    "report-figures": ("report", "the report's alignment example and graph-search path figures"),
    "regress": ("regress", "compare regression metrics with the reference table"),
    "bench": ("bench", "run one benchmark and print its figures as JSON"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The command line; ``only``: just that subcommand's parser (its module alone imported:
    a synthesize process does not import the 20 other stages' command modules)."""
    parser = argparse.ArgumentParser(prog="animepipe", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_) in COMMANDS.items():
        if only is not None and name != only:
            continue
        try:
            mod = importlib.import_module(f"animepipe.commands.{module}")
        except ModuleNotFoundError as exc:
            if exc.name == f"animepipe.commands.{module}":
                continue  # stage not built yet
            raise
        p = sub.add_parser(name, help=help_, description=help_)
        getattr(mod, "add_arguments_" + name.replace("-", "_"), getattr(mod, "add_arguments", None))(p)
        p.set_defaults(_run=getattr(mod, "run_" + name.replace("-", "_"), getattr(mod, "run", None)))
    return parser


def _unraisable(hook_args) -> None:
    """Errors in finalizers (h5py closing a file on a full disk) go to the debug log, not
    stderr as tracebacks: the error that matters has already been raised."""
    logging.getLogger("animepipe").debug("ignored in %r: %s", hook_args.object, hook_args.exc_value)


def _command_of(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names (its first word after the global options), if a known one."""
    for a in argv:
        if a in ("-v", "--verbose"):
            continue
        return a if a in COMMANDS else None
    return None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(_command_of(argv)).parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    if not args.verbose:
        sys.unraisablehook = _unraisable
    from animepipe.progress import use_bars

    use_bars(sys.stderr.isatty())  # a bar on a terminal, a few log lines in a rule's log
    try:
        rc = args._run(args)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        # output faults: -o naming a file, a read-only folder, a full disk, a file-size limit
        if args.verbose:
            raise
        where = exc.filename or getattr(args, "outdir", None) or getattr(args, "output", None) or "(output)"
        what = " ".join(str(exc.strerror or exc).split())
        print(f"error: {where}: {what}", file=sys.stderr)
        return 1
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
