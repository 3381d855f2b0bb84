"""``animepipe manifest``: write a built database's manifest (:mod:`animepipe.database.manifest`)."""

from __future__ import annotations

import argparse
import json
import logging

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--db", required=True, help="the built database (the workflow's results folder)")
    p.add_argument("--config", required=True, help="the effective config it was built under (R/config.yaml)")
    p.add_argument("--files", nargs="+", metavar="KEY",
                   help="model files to list, by key (nodes curves model smoother refiner emotion_maps "
                   "classifier ...); default: every one present")
    p.add_argument("-o", "--output", help="manifest path (default: DB/manifest.json)")


def run(args: argparse.Namespace) -> int:
    from animepipe.config import load_config
    from animepipe.database.manifest import write_manifest

    man = write_manifest(args.db, config=load_config(args.config), files=args.files, output=args.output)
    log.info("manifest: format %s, animepipe %s, %d files", man["format"], man["version"], len(man["files"]))
    print(json.dumps({k: v["sha256"][:12] for k, v in man["files"].items()}))
    return 0
