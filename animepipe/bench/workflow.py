"""``animepipe bench workflow``: a clean run of the default DAG, a no-op run, then a second
clean run into the same folder, compared file by file with the first.

Figures: ``demo_seconds`` (clean run after install), ``noop_seconds`` (second run, nothing to
do), ``jobs`` (jobs in the clean run), ``byte_identical_clean_runs`` (every file of the two
clean runs' results folders equal, byte for byte) with ``compared_files`` and
``differing_files`` (the first few that differ). Results, logs and per-rule timings go to a
scratch folder, not ``results/``. It runs the workflow of the checkout in the working directory
(its ``Snakefile``).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

from animepipe.bench._util import workdir
from animepipe.errors import InputError


def _snakemake(checkout: Path, results: Path, *config: str) -> tuple[float, str]:
    scratch = results.parent
    # one --config list: a second --config replaces the first
    cmd = [str(Path(sys.executable).parent / "snakemake"), "--cores", "2", "--config",
           f"results={results}", f"logs={scratch / 'logs'}", f"benchmarks={scratch / 'benchmarks'}", *config]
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
        extra = ("capture={source: simulate, preset: tiny}",) if args.quick else ()
        demo_s, log = _snakemake(checkout, results, *extra)
        m = re.search(r"(\d+) of (\d+) steps \(100%\) done", log)
        noop_s, log2 = _snakemake(checkout, results, *extra)
        first = wd / "first-run"
        shutil.rmtree(first, ignore_errors=True)
        results.rename(first)  # the second clean run writes to the same path as the first
        _snakemake(checkout, results, *extra)
        same, differ = compare_folders(first, results)
        return {
            "preset": "tiny" if args.quick else "demo",
            "demo_seconds": round(demo_s, 1),
            "noop_seconds": round(noop_s, 2),
            "jobs": int(m.group(2)) if m else None,
            "noop_did_nothing": "Nothing to be done" in log2,
            "byte_identical_clean_runs": not differ,
            "compared_files": same + len(differ),
            "differing_files": differ[:20],
        }


def compare_folders(a: Path, b: Path) -> tuple[int, list[str]]:
    """Files equal in both folders, and the relative paths that differ or exist in only one."""
    def files(root: Path) -> dict[str, Path]:
        return {str(p.relative_to(root)): p for p in sorted(root.rglob("*")) if p.is_file()}

    fa, fb = files(a), files(b)
    differ = sorted(set(fa) ^ set(fb))
    same = 0
    for k in sorted(set(fa) & set(fb)):
        if fa[k].stat().st_size == fb[k].stat().st_size and fa[k].read_bytes() == fb[k].read_bytes():
            same += 1
        else:
            differ.append(k)
    return same, sorted(differ)
