"""``animepipe simulate``: make the demo capture session (C3D + WAV + session sheet + truth)."""

from __future__ import annotations

import argparse
import json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="demo", choices=["tiny", "demo", "paper"],
                   help="session size (default: %(default)s)")
    p.add_argument("--seed", type=int, default=2005, help="session seed (default: %(default)s)")
    p.add_argument("--threads", type=int, default=1, help="worker processes (default: %(default)s)")
    p.add_argument("--limit", type=int, default=None, help="only the first N utterances of the plan")
    p.add_argument("--articulation", default="hand", choices=["hand", "calibrated"],
                   help="hand-set articulation, or the table fitted on tracked real faces "
                        "(default: %(default)s)")
    p.add_argument("--speaker-variety", action="store_true",
                   help="calibrated: several simulated speakers drawn from the real tracks' spread")
    p.add_argument("-o", "--output", required=True, help="output folder (replaced atomically)")


def run(args: argparse.Namespace) -> int:
    from animepipe.capture.simulate import simulate_session

    summary = simulate_session(args.output, preset=args.preset, seed=args.seed,
                               threads=max(1, args.threads), limit=args.limit,
                               articulation=args.articulation, speaker_variety=args.speaker_variety)
    print(json.dumps(summary))
    return 0
