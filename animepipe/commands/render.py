"""``animepipe render``: map a motion onto a face mesh; write frames, an MP4 and a contact sheet."""

from __future__ import annotations

import argparse
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("motion", help="motion track (HDF5: markers in head coordinates + head motion)")
    p.add_argument("--config", help="workflow config (its render section; default: the package's defaults; "
                   "with --db: the settings this file names, over the database's)")
    p.add_argument("--db", help="take the settings from this database's manifest (the motion's database)")
    p.add_argument("--audio", help="the clip's audio, muxed into the video")
    p.add_argument("--head", choices=["ict", "procedural"],
                   help="without a mesh: ict (the ICT-FaceKit head shipped with animepipe, driven by solved "
                   "blendshape weights; needs --rest) or procedural (give the demo face's --mesh/--binding); "
                   "default: config render.head")
    p.add_argument("--rig-binding", help="ict head: the markers' calibrated places on it "
                   "(animepipe export-bind); default: the geometric binding")
    p.add_argument("--mesh", help="face mesh OBJ (default: config render.mesh)")
    p.add_argument("--binding", help="marker binding JSON of the mesh (default: config render.binding)")
    p.add_argument(
        "--regions",
        help="separate vertex-region JSON (default: config render.regions, else the "
        "binding's vertex_regions)",
    )
    p.add_argument(
        "--rest",
        help="one-frame track of marker rest positions (default: config render.rest, "
        "else the mesh at the bound points)",
    )
    p.add_argument("--frames-dir", help="folder of numbered PNG/EXR frames (replaced atomically)")
    p.add_argument("--video", help="H.264 MP4 to write")
    p.add_argument("--contact", help="contact-sheet PNG to write")
    p.add_argument("--stats", help="also write the run's figures as JSON here")


def run(args: argparse.Namespace) -> int:
    from animepipe.audio import read_audio
    from animepipe.commands import print_stats
    from animepipe.config import load_config
    from animepipe.errors import InputError
    from animepipe.render import load_face, render_clip
    from animepipe.render.gl import GLUnavailable
    from animepipe.track import Track

    if args.db:
        from animepipe.database.manifest import request_config

        full = request_config(args.db, args.config)
    else:
        full = load_config(args.config)
    cfg = full["render"]
    mesh = args.mesh or cfg["mesh"]
    binding = args.binding or cfg["binding"]
    head = args.head or cfg["head"]
    if not (args.frames_dir or args.video or args.contact):
        raise InputError(None, "nothing to write: give --frames-dir, --video and/or --contact")
    rest_path = args.rest or cfg["rest"]
    if not mesh and head == "ict":
        from animepipe.export import in_rest_frame
        from animepipe.render.head import load_rig_head

        if not rest_path:
            raise InputError(None, "the ICT head needs the marker rest positions: give --rest (face/rest.h5)")
        motion = in_rest_frame(Track.load(args.motion), rest_path)
        face = load_rig_head(
            export_cfg=full["export"], rest_path=rest_path, names=motion.names, rig_binding=args.rig_binding
        )
    else:
        if not mesh or not binding:
            raise InputError(
                args.config, "no face mesh: give --mesh and --binding (or render.mesh / render.binding)"
            )
        motion = Track.load(args.motion)
        if rest_path and motion.groups.get("head"):
            # the mesh's head frame, whatever head frame the cleaning stage chose for the takes
            motion = motion.in_head_frame_of(Track.load(rest_path))
        face = load_face(
            mesh_path=mesh,
            binding_path=binding,
            names=motion.names,
            rest_path=rest_path,
            regions_path=args.regions or cfg["regions"],
            cfg=cfg,
        )
    audio = read_audio(args.audio) if args.audio else None
    try:
        stats = render_clip(
            motion=motion,
            face=face,
            cfg=cfg,
            audio=audio,
            frames_dir=args.frames_dir,
            video=args.video,
            contact=args.contact,
        )
    except GLUnavailable as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    print_stats(stats, args.stats)
    return 0


def add_arguments_ict_asset(p: argparse.ArgumentParser) -> None:
    p.add_argument("folder", help="ICT-FaceKit folder (generic_neutral_mesh.obj, expression_deltas.npz, "
                   "LICENSE)")
    p.add_argument("--out", help="npz to write (default: the package's animepipe/render/data/ict_head.npz)")


def run_ict_asset(args: argparse.Namespace) -> int:
    import json

    from animepipe.render.ict import build_asset

    print(json.dumps(build_asset(args.folder, args.out)))
    return 0
