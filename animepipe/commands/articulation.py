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


def run(args: argparse.Namespace) -> int:
    from ..config import load_config
    from ..videotrack.articulation import normalise_track_files
    from ..videotrack.corpus import settings

    cfg = load_config(args.config) if args.config else None
    train = None
    if args.sheet:
        from ..sheet import read_sheet

        df = read_sheet(args.sheet)
        train = list(df.loc[df["split"] == "train", "utterance"])
    norm = normalise_track_files(args.tracks, speakers=args.speakers, out_dir=args.out_dir,
                                 model_out=args.output, rest_quantile=float(settings(cfg)["rest_quantile"]),
                                 train=train)
    for s in sorted(norm.amplitude_):
        print(f"{s}: lip amplitude {norm.amplitude_[s]:.3f} mm, gain {norm.gain(s):.3f}")
    print(f"{len(args.tracks)} tracks of {len(norm.amplitude_)} speakers scaled to {norm.common_:.3f} mm "
          f"-> {args.out_dir}, {args.output}")
    return 0
