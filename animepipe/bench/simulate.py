"""``animepipe bench simulate``: time the paper-size capture session (442 sentences, 1326 takes).

Prints utterances, minutes (of audio), markers, seconds (wall clock, with the config's
seed and 2 worker processes). ``--quick`` simulates the plan's first 60 utterances only.
"""

from __future__ import annotations

import argparse
import os


def run(args: argparse.Namespace) -> dict:
    from animepipe.bench._util import peak_rss_mb, workdir
    from animepipe.capture.simulate import simulate_session
    from animepipe.config import load_config

    cfg = load_config(args.config)
    threads = max(1, min(2, os.cpu_count() or 1))
    with workdir(args.workdir) as tmp:
        summary = simulate_session(tmp / "capture", preset="paper", seed=int(cfg["seed"]), threads=threads,
                                   limit=60 if args.quick else None)
        size = sum(p.stat().st_size for p in (tmp / "capture").rglob("*") if p.is_file())
    return {"utterances": summary["utterances"], "minutes": summary["minutes"], "markers": summary["markers"],
            "seconds": summary["seconds"], "threads": threads, "gigabytes": round(size / 2**30, 3),
            "peak_rss_mb": round(peak_rss_mb(), 1)}
