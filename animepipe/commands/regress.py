"""``animepipe regress``: gather held-out metrics, compare with the reference table."""

from __future__ import annotations

import argparse
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sources", nargs="+", help="metrics sources (TSV metric/value or JSON)")
    p.add_argument("--reference", required=True,
                   help="reference table (metric, reference, tolerance, better)")
    p.add_argument("-o", "--output", required=True, help="the gathered, judged table (TSV)")


def run(args: argparse.Namespace) -> int:
    from animepipe.atomic import atomic_path
    from animepipe.evaluation.regress import compare, failures, gather, read_reference

    judged = compare(gather(args.sources), read_reference(args.reference))
    with atomic_path(args.output) as tmp:
        judged.to_csv(tmp, sep="\t", index=False, float_format="%.6g")
    print(judged.to_string(index=False))
    bad = failures(judged)
    for line in bad:
        print(f"regression: {line}", file=sys.stderr)
    return 1 if bad else 0
