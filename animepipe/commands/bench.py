"""``animepipe bench NAME``: run one benchmark, print its figures as one JSON line (the last)."""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys


def _names() -> list[str]:
    import animepipe.bench as pkg

    mods = pkgutil.iter_modules(pkg.__path__)
    return sorted(m.name.replace("_", "-") for m in mods if not m.name.startswith("_"))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", help=f"benchmark name, one of: {', '.join(_names())}")
    p.add_argument("--config", default="config/config.yaml", help="config file (default: %(default)s)")
    p.add_argument("--workdir", default=None, help="scratch folder (default: a temporary one)")
    p.add_argument("--quick", action="store_true", help="smaller inputs, for a smoke run")
    p.add_argument("--shared", default="../shared/data", metavar="DIR",
                   help="the shared reference data (meshes, real recordings; default: %(default)s)")
    p.add_argument("--db", default="results", metavar="DIR",
                   help="bench speed: the built database (default: %(default)s; absent: the tiny preset)")
    p.add_argument("--part", choices=["all", "demo", "video"], default="all",
                   help="bench lipsync: all conditions, only the demo-database ones (issue 23), or all but "
                        "those (default: %(default)s)")
    p.add_argument("--against", metavar="DIR", help="bench speed: also run the clip processes with the code "
                   "of this checkout (e.g. the commit before a change), in the same run")
    p.add_argument("--jobs", type=int, metavar="N", help="bench speed: worker processes of the batch "
                   "(default: the CPUs the bench may use)")


def run(args: argparse.Namespace) -> int:
    if args.name not in _names():
        print(f"error: unknown benchmark {args.name!r}; known: {', '.join(_names())}", file=sys.stderr)
        return 2
    mod = importlib.import_module(f"animepipe.bench.{args.name.replace('-', '_')}")
    figures = mod.run(args)
    print(json.dumps(figures, sort_keys=False))
    return 0
