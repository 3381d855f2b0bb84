"""``animepipe decompose``: fit PCA (95% of the variance) + FastICA per motion group on training tracks."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, help="workflow config YAML (decompose section, seed)")
    p.add_argument("--sheet", required=True, help="session sheet TSV (tracks must be split == train)")
    p.add_argument("--tracks", nargs="+", required=True, help="clean training tracks R/tracks/{utt}.h5")
    p.add_argument("-o", "--output", required=True, help="model to write, R/models/pca_ica.npz")


def run(args: argparse.Namespace) -> int:
    import json

    from animepipe.capture.sheet import read_sheet
    from animepipe.commands.graph import load_tracks
    from animepipe.config import load_config
    from animepipe.database.decompose import MotionModel

    cfg = load_config(args.config)
    sheet = read_sheet(args.sheet)
    tracks = load_tracks(args.tracks, sheet=sheet, sheet_path=args.sheet)
    opts = cfg["decompose"]
    model = MotionModel(variance=opts["variance"], seed=cfg["seed"], max_ica_iter=opts["max_ica_iter"],
                        ica_tol=opts["ica_tol"], max_ica_frames=opts["max_ica_frames"],
                        head_ica=opts["head_ica"]).fit(list(tracks.values()))
    model.save(args.output)
    summary = model.summary()
    for g, s in summary.items():
        kept = "" if s["variance_kept"] is None else f", {100 * s['variance_kept']:.1f}% of the variance"
        print(f"{g}: {s['n_components']} components{kept}")
    print(json.dumps({"tracks": len(tracks), "frames": model.n_frames_, "groups": summary}))
    return 0
