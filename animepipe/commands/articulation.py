"""``animepipe normalise-articulation``: scale each training speaker's expression to the median
speaker's lip amplitude (a motion database from several speakers' videos)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tracks", nargs="+", required=True, help="clean training tracks R/tracks/{utt}.h5")
    p.add_argument("--speakers", required=True,
                   help="speaker table TSV with columns utterance, speaker (a video capture's video.tsv)")
    p.add_argument("--config", help="workflow config YAML (video.rest_quantile); default: built-in settings")
    p.add_argument("--sheet", help="session sheet: every track must be of its train split")
    p.add_argument("--out-dir", required=True, help="folder of the normalised tracks, e.g. R/tracks_db")
    p.add_argument("-o", "--output", required=True, help="normaliser JSON, e.g. R/models/articulation.json")
    p.add_argument("--captures", nargs="+", metavar="C3D",
                   help="raw capture C3D of each track, in the order of --tracks: frames without a face (no "
                        "marker at all) are bridged linearly before the normalisation, as bench video does")
    p.add_argument("--bridge-margin-s", type=seconds_or_none, default=argparse.SUPPRESS,
                   metavar="SECONDS|none",
                   help="tracked seconds bridged too each side of a run without a face (with --captures); "
                        "'none': no bridging; default: the config's video.bridge_margin_s")


def seconds_or_none(text: str) -> float | None:
    """``none``/``null`` -> None, else a non-negative number of seconds."""
    if text.strip().lower() in ("none", "null"):
        return None
    value = float(text)
    if not value >= 0:
        raise ValueError(text)
    return value


def run(args: argparse.Namespace) -> int:
    from animepipe.capture.video.articulation import normalise_track_files
    from animepipe.capture.video.corpus import VideoParams
    from animepipe.config import load_config
    from animepipe.errors import InputError

    cfg = load_config(args.config) if args.config else None
    train = None
    if args.sheet:
        from animepipe.capture.sheet import read_sheet

        df = read_sheet(args.sheet)
        train = list(df.loc[df["split"] == "train", "utterance"])
    vopts = VideoParams.from_config(cfg, whole=True)
    margin = getattr(args, "bridge_margin_s", vopts.bridge_margin_s)
    if args.captures is None:
        if hasattr(args, "bridge_margin_s") and margin is not None:
            raise InputError(None, "--bridge-margin-s needs --captures (the raw C3D of each track)")
        margin = None  # nothing to find the frames without a face in
    norm = normalise_track_files(args.tracks, speakers=args.speakers, out_dir=args.out_dir,
                                 model_out=args.output, rest_quantile=float(vopts.rest_quantile),
                                 train=train, captures=args.captures,
                                 bridge_margin_s=None if margin is None else float(margin))
    for s in sorted(norm.amplitude_):
        print(f"{s}: lip amplitude {norm.amplitude_[s]:.3f} mm, gain {norm.gain(s):.3f}")
    if margin is None:
        print("frames without a face: not bridged" + ("" if args.captures else " (no --captures)"))
    else:  # the counts are in each written track's meta (bridged_frames)
        from pathlib import Path

        from animepipe.track import Track

        counts = {Path(t).stem: Track.load(Path(args.out_dir) / Path(t).name).meta.get("bridged_frames", 0)
                  for t in args.tracks}
        print(f"frames without a face bridged (margin {margin:g} s): "
              + (", ".join(f"{u} {n}" for u, n in counts.items() if n) or "none"))
    print(f"{len(args.tracks)} tracks of {len(norm.amplitude_)} speakers scaled to {norm.common_:.3f} mm "
          f"-> {args.out_dir}, {args.output}")
    return 0
