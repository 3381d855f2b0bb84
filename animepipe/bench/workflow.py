"""``animepipe bench workflow``: a clean run of the default DAG, then a no-op run.

Figures: ``demo_seconds`` (clean run after install), ``noop_seconds`` (second run, nothing to
do), ``jobs`` (jobs in the clean run). Results go to a scratch folder, not ``results/``. It runs
the workflow of the checkout in the working directory (its ``Snakefile``).
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

from animepipe.bench._util import workdir
from animepipe.errors import InputError


def _snakemake(checkout: Path, results: Path, *extra: str) -> tuple[float, str]:
    cmd = [str(Path(sys.executable).parent / "snakemake"), "--cores", "2", "--config",
           f"results={results}", *extra]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=checkout, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"snakemake failed ({r.returncode}):\n{r.stderr[-4000:]}")
    return dt, r.stderr + r.stdout


def run(args) -> dict:
    checkout = Path.cwd()
    if not (checkout / "Snakefile").is_file():
        raise InputError(checkout, "bench workflow runs in a checkout: no Snakefile in the working directory")
    with workdir(args.workdir) as wd:
        results = (wd / "results").resolve()
        extra = ("--config", "capture={source: simulate, preset: tiny}") if args.quick else ()
        demo_s, log = _snakemake(checkout, results, *extra)
        m = re.search(r"(\d+) of (\d+) steps \(100%\) done", log)
        noop_s, log2 = _snakemake(checkout, results, *extra)
        return {
            "preset": "tiny" if args.quick else "demo",
            "demo_seconds": round(demo_s, 1),
            "noop_seconds": round(noop_s, 2),
            "jobs": int(m.group(2)) if m else None,
            "noop_did_nothing": "Nothing to be done" in log2,
        }
