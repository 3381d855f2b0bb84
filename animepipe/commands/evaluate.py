"""``animepipe evaluate``: held-out regression against the recorded motion, with two baselines;
``animepipe baselines-fit``: fit those baselines on the training utterances."""

from __future__ import annotations

import argparse
import logging

log = logging.getLogger(__name__)


def _split(sheet: str | None, utts: list[str] | None, split: str) -> list[str]:
    if utts:
        return list(utts)
    if not sheet:
        from animepipe.errors import InputError

        raise InputError(None, f"give the {split} utterances or a session sheet")
    from animepipe.capture.sheet import read_sheet

    df = read_sheet(sheet)
    return list(df.loc[df["split"] == split, "utterance"])


def add_arguments_baselines_fit(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--db", required=True, help="the built database (results folder: tracks/, phones/, prosody/, models/)"
    )
    p.add_argument("--config", help="workflow config (synthesis.baselines settings)")
    p.add_argument("--sheet", help="session sheet (its train split), unless --train is given")
    p.add_argument("--train", nargs="+", help="training utterances")
    p.add_argument("--tracks-dir", help="folder of the training tracks (default: DB/tracks)")
    p.add_argument("-o", "--output", required=True, help="baselines .npz (e.g. DB/models/baselines.npz)")


def run_baselines_fit(args: argparse.Namespace) -> int:
    from animepipe.config import load_config
    from animepipe.evaluation.baselines import save_baselines
    from animepipe.evaluation.heldout import fit_baselines

    cfg = load_config(args.config) if args.config else None
    train = _split(args.sheet, args.train, "train")
    mp, rr = fit_baselines(args.db, train, config=cfg, tracks_dir=args.tracks_dir)
    save_baselines(args.output, mean_pose=mp, ridge=rr)
    log.info(
        "baselines: %d phonemes, ridge alpha %g, from %d utterances -> %s",
        len(mp.phones_),
        rr.alpha_,
        len(train),
        args.output,
    )
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="workflow config")
    p.add_argument("--db", required=True, help="the results folder (tracks/, clips/heldout-UTT/, models/)")
    p.add_argument("--sheet", help="session sheet (its heldout split), unless --heldout is given")
    p.add_argument("--heldout", nargs="+", help="held-out utterances")
    p.add_argument("--baselines", help="baselines .npz (default: DB/models/baselines.npz)")
    p.add_argument("-o", "--output", required=True, help="results table TSV (per utterance and overall)")
    p.add_argument("--plot", help="plot PNG")
    p.add_argument("--metrics", help="also write the overall figures as a metric/value TSV")


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import pandas as pd

    from animepipe.atomic import write_text
    from animepipe.config import load_config
    from animepipe.evaluation.baselines import load_baselines
    from animepipe.evaluation.heldout import (
        BASELINE_PREFIXES,
        OVERALL,
        heldout_predictions,
        heldout_table,
        plot_heldout,
        summary_metrics,
        traces_for,
    )
    from animepipe.layout import Layout

    cfg = load_config(args.config) if args.config else None
    heldout = _split(args.sheet, args.heldout, "heldout")
    if not heldout:
        from animepipe.errors import InputError

        raise InputError(args.sheet, "no held-out utterances")
    mp, rr = load_baselines(args.baselines or Layout(args.db).db("baselines"))
    recorded, preds = heldout_predictions(args.db, heldout, mean_pose=mp, ridge=rr)
    from animepipe.synthesis.params import SynthesisParams

    mouth = SynthesisParams.from_config(cfg, whole=True).evaluate.mouth
    table = heldout_table(recorded, preds, mouth=tuple(mouth) if mouth else None)
    pair = tuple(table.attrs.get("mouth", ())) or None
    text = table.to_csv(sep="\t", index=False, float_format="%.4f")
    write_text(args.output, text)
    if args.metrics:
        m = summary_metrics(table, baselines=BASELINE_PREFIXES)
        write_text(
            args.metrics,
            pd.DataFrame({"metric": list(m), "value": list(m.values())}).to_csv(
                sep="\t", index=False, float_format="%.6g"
            ),
        )
    if args.plot:
        u = heldout[0]
        traces = traces_for(recorded[u], {k: v[u] for k, v in preds.items()}, pair) if pair else None
        plot_heldout(
            table,
            args.plot,
            traces=traces,
            rate=recorded[u].rate,
            title=f"held-out regression ({len(heldout)} utterances; mouth trace: {u})",
        )
    ov = table[table["utterance"] == OVERALL]
    for r in ov.itertuples(index=False):
        log.info(
            "%-10s lip RMSE %.3f mm, LVE %.3f mm, mouth corr %.3f, upper dyn dev %.3f",
            r.method,
            r.lip_rmse_mm,
            r.lve_mm,
            r.mouth_open_corr,
            r.upper_dyn_dev,
        )
    del np
    return 0
