"""``animepipe articulation-fit``: fit the simulator's articulation to tracked real faces (issue 23)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--shared", default="../shared/data", metavar="DIR",
                   help="reference data with real/ and real2/video (default: %(default)s)")
    p.add_argument("--workdir", required=True,
                   help="work folder of tracked landmarks, capture and phones (bench lipsync's own "
                        "<workdir>/lipsync; every step cached there)")
    p.add_argument("--corpora", nargs="+", choices=["grid", "lrs2", "cremad", "real2"],
                   help="fit on these corpora only (default: all)")
    p.add_argument("--config", default="config/config.yaml", help="config file (default: %(default)s)")
    p.add_argument("-o", "--output", default=None,
                   help="table JSON (default: the committed capture/simulate/data/articulation.json)")


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from animepipe.capture.simulate.calibrate import TABLE, fit_real, save_table
    from animepipe.config import load_config

    table = fit_real(Path(args.shared), Path(args.workdir), cfg=load_config(args.config),
                     corpora=tuple(args.corpora) if args.corpora else None)
    out = Path(args.output) if args.output else TABLE
    save_table(table, out)
    print(json.dumps({k: table[k] for k in ("clips", "speakers", "frames", "mean_r", "simulator_mean_r",
                                            "simulator_mean_r_hand", "lead_s", "theta_scale", "anticipation",
                                            "amplitude_log_sd", "rate_log_sd", "asymmetry_sd")}))
    return 0
