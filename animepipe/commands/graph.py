"""``animepipe graph``: build the Anime Graph (node table + curves) from tracks, alignments and prosody.

Also holds :func:`load_tracks` (shared with ``animepipe decompose``): files are matched to
utterances by their stem (``{utt}.h5``, ``{utt}.parquet``). Phone tables and prosody are read by
their stages' own readers.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, help="workflow config YAML (graph section)")
    p.add_argument("--sheet", required=True, help="session sheet TSV")
    p.add_argument("--model", required=True, help="motion model from `animepipe decompose` (.npz)")
    p.add_argument("--tracks", nargs="+", required=True, help="clean tracks R/tracks/{utt}.h5 (training set)")
    p.add_argument("--phones", nargs="+", required=True, help="phone tables R/phones/{utt}.parquet")
    p.add_argument("--prosody", nargs="+", required=True, help="prosody R/prosody/{utt}.h5")
    p.add_argument("-o", "--output", required=True, help="graph folder to write (nodes.parquet, curves.h5)")


def _utt(path: str | os.PathLike) -> str:
    return Path(path).name.split(".")[0] if Path(path).suffix == ".gz" else Path(path).stem


def load_tracks(paths, *, sheet, sheet_path=None) -> dict:
    """Tracks by utterance (file stem); every one must be a training utterance of the sheet."""
    from animepipe.errors import InputError
    from animepipe.track import Track

    split = dict(zip(sheet["utterance"], sheet["split"]))
    from animepipe.progress import progress

    out = {}
    for p in progress(list(paths), desc="load tracks", unit="tracks"):
        utt = _utt(p)
        if utt not in split:
            raise InputError(p, f"utterance {utt!r} is not in the session sheet {sheet_path or ''}".rstrip())
        if split[utt] != "train":
            raise InputError(p, f"utterance {utt!r} is {split[utt]!r}, not a training utterance")
        out[utt] = Track.load(p)
    return out


def run(args: argparse.Namespace) -> int:
    import json

    from animepipe.capture.sheet import read_sheet
    from animepipe.config import load_config
    from animepipe.database.decompose import MotionModel
    from animepipe.database.graph import build_graph
    from animepipe.errors import InputError
    from animepipe.speech.align import load_phones
    from animepipe.speech.prosody import load_prosody

    cfg = load_config(args.config)
    sheet = read_sheet(args.sheet)
    model = MotionModel.load(args.model)
    tracks = load_tracks(args.tracks, sheet=sheet, sheet_path=args.sheet)
    phones = {_utt(p): load_phones(p) for p in args.phones}
    prosody, rates = {}, {}
    for p in args.prosody:
        prosody[_utt(p)], rates[_utt(p)] = load_prosody(p)
    for name, d, paths in (("phone table", phones, args.phones), ("prosody", prosody, args.prosody)):
        lacking = sorted(set(tracks) - set(d))
        if lacking:
            raise InputError(paths[0], f"no {name} for utterance {lacking[0]!r}")
    graph = build_graph(tracks=tracks, phones={u: phones[u] for u in tracks},
                        prosody={u: prosody[u] for u in tracks}, sheet=sheet, model=model, prosody_rate=rates,
                        min_candidates=cfg["graph"]["min_candidates"])
    graph.save(args.output)
    print(json.dumps({"nodes": len(graph), "utterances": len(graph.utterances),
                      "frames": int(graph.offsets[-1]),
                      "phones": len(graph.phones_present), "rate": graph.rate, "dims": graph.dims}))
    return 0
