"""``animepipe emotion-map``: learn the style/content split and the RBF maps between emotions."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, help="workflow config YAML")
    p.add_argument("--sheet", required=True,
                   help="session sheet TSV (sentence, emotion, split per utterance)")
    p.add_argument("--tracks", nargs="+", required=True, metavar="TRACK.h5",
                   help="cleaned tracks (head coordinates); rows of split train are used")
    p.add_argument("-o", "--output", required=True, help="emotion maps HDF5 (R/models/emotion_maps.h5)")
    p.add_argument("--report", required=True, help="split report TSV: criterion and role per component")


def run(args: argparse.Namespace) -> int:
    from animepipe.atomic import write_text
    from animepipe.capture.sheet import read_sheet
    from animepipe.config import load_config
    from animepipe.emotion.maps import annotate, mapper_from_config, split_report, training_sets
    from animepipe.errors import InputError
    from animepipe.track import Track

    cfg = load_config(args.config)
    sheet = read_sheet(args.sheet)
    tracks = [Track.load(p) for p in args.tracks]
    train = annotate(tracks, sheet, sources=args.tracks, split="train")
    mapper = mapper_from_config(cfg)
    data = training_sets(train, emotions=mapper.emotions)
    if not data:
        raise InputError(args.sheet, "no training sentence is spoken in all of " + ", ".join(mapper.emotions))
    mapper.fit(data)
    report = split_report(mapper.split_)
    # Write the report first: a failure of the model write then leaves no model, which reruns both.
    write_text(args.report, report)
    mapper.save(args.output)
    n_emo = int(mapper.split_.is_emotion_.sum())
    print(f"{len(data)} sentences, {mapper.split_.n_components_} components "
          f"({n_emo} emotion, {mapper.split_.n_components_ - n_emo} speech), {len(mapper.maps_)} maps")
    print(report, end="")
    return 0
