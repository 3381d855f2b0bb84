"""``animepipe export``: blendshape weights of a motion (Live Link Face CSV, glTF) and a marker CSV;
``animepipe export-bind``: the markers' places on the ICT-FaceKit rig, calibrated on training motion."""

from __future__ import annotations

import argparse
import json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("motion", help="motion track (HDF5: markers in head coordinates + head motion)")
    p.add_argument("--config", help="workflow config (its export section; default: the package's defaults; "
                   "with --db: the settings this file names, over the database's)")
    p.add_argument("--db", help="take the settings from this database's manifest (the motion's database)")
    p.add_argument("--rest", required=True, help="one-frame track of marker rest positions (face/rest.h5)")
    p.add_argument("--rig", choices=["auto", "ict", "pca"], help="override config export.rig")
    p.add_argument("--rig-dir", help="ICT-FaceKit folder (override config export.rig_dir)")
    p.add_argument("--mesh", help="demo face OBJ (pca rig)")
    p.add_argument("--binding", help="demo face marker binding JSON (pca rig)")
    p.add_argument("--pca", help="the database's PCA model, models/pca_ica.npz (pca rig)")
    p.add_argument("--rig-binding", help="calibrated binding JSON from animepipe export-bind (ict rig)")
    p.add_argument("--arkit-csv", help="weights as a Live Link Face CSV")
    p.add_argument("--glb", help="binary glTF with the mesh, morph targets and the weight animation")
    p.add_argument("--markers-csv", help="marker trajectories as CSV")
    p.add_argument("--audio", help="the clip's audio: the weights (CSV, glTF) span its length, "
                   "the last pose held (default: the motion's length)")
    p.add_argument("--stats", help="also write the figures (fit residual, timing) as JSON here")


def run(args: argparse.Namespace) -> int:
    from animepipe.audio import read_audio
    from animepipe.commands import print_stats
    from animepipe.config import load_config
    from animepipe.errors import InputError
    from animepipe.export import export_clip, in_rest_frame, load_rig
    from animepipe.track import Track

    if args.db:
        from animepipe.database.manifest import request_config

        full = request_config(args.db, args.config)
    else:
        full = load_config(args.config)
    cfg = full["export"]
    if args.rig:
        cfg["rig"] = args.rig
    if args.rig_dir:
        cfg["rig_dir"] = args.rig_dir
    if not (args.arkit_csv or args.glb or args.markers_csv):
        raise InputError(None, "nothing to write: give --arkit-csv, --glb and/or --markers-csv")
    duration_s = read_audio(args.audio).duration if args.audio else None
    motion = in_rest_frame(Track.load(args.motion), args.rest)
    rig, binding, rest = load_rig(
        cfg,
        mesh_path=args.mesh,
        binding_path=args.binding,
        pca_path=args.pca,
        rest_path=args.rest,
        rig_binding=args.rig_binding,
        names=motion.names,
        render_cfg=full["render"],
    )
    stats = export_clip(
        motion=motion,
        rig=rig,
        binding=binding,
        rest=rest,
        cfg=cfg,
        arkit_csv=args.arkit_csv,
        glb=args.glb,
        markers_csv=args.markers_csv,
        duration_s=duration_s,
    )
    print_stats(stats, args.stats)
    return 0


def add_arguments_export_bind(p: argparse.ArgumentParser) -> None:
    p.add_argument("tracks", nargs="+", help="training motions (cleaned tracks, HDF5)")
    p.add_argument("--config", help="workflow config (its export section; default: the package's defaults; "
                   "with --db: the settings this file names, over the database's)")
    p.add_argument("--db", help="take the settings from this database's manifest (the motion's database)")
    p.add_argument("--rest", required=True, help="one-frame track of marker rest positions (face/rest.h5)")
    p.add_argument("--rig-dir", help="ICT-FaceKit folder (override config export.rig_dir)")
    p.add_argument("--out", required=True, help="binding JSON to write")


def run_export_bind(args: argparse.Namespace) -> int:
    from animepipe.config import load_config
    from animepipe.export import calibrated_rig
    from animepipe.track import Track

    if args.db:
        from animepipe.database.manifest import request_config

        full = request_config(args.db, args.config)
    else:
        full = load_config(args.config)
    cfg = full["export"]
    if args.rig_dir:
        cfg["rig_dir"] = args.rig_dir
    names = Track.load(args.tracks[0]).names
    _, binding, _, info = calibrated_rig(
        cfg,
        rest_path=args.rest,
        names=names,
        tracks=(Track.load(t) for t in args.tracks),
        render_cfg=full["render"],
    )
    binding.save(args.out, meta=dict(info, tracks=len(args.tracks)))
    print(json.dumps(info))
    return 0
