"""``animepipe bench align``: phone boundary accuracy and speed of the forced aligner.

Two references:

- the demo corpus (simulated, ``animepipe.capture.simulate``): the TTS engine's own phoneme times,
  ``truth/{utt}.phones.tsv``; its 48 kHz WAVs are resampled to 16 kHz as the clean stage does;
- real English recordings with hand-checked phone TextGrids (praatio's bobby and mary in
  ``SHARED/alignment/praatio``, ``--shared``), IPA labels mapped to ARPAbet.

A boundary is the start of a reference segment after the first (pauses merged). Reference and
aligned phone sequences are matched by edit distance on their labels; the error of a boundary is
the start of the matched aligned segment minus the reference start. Boundaries whose segment
has no match are counted in ``*_boundaries_matched`` and left out of the error figures.

``baseline_*`` figures come from the same run without the refinements (one phone pass, no
realignment of hidden pauses, every boundary where the decoder put it).

Speed: ``realtime_factor`` is audio seconds aligned per wall-clock second (decoder start-up
excluded, ``decoder_startup_s``), ``realtime_factor_cpu`` per CPU second of this process. On
a shared machine the wall figure drops with the load (``cpu_share``: CPU over wall time,
``load_average_1min`` before and after); the CPU figure does not.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd

from animepipe.bench._util import shared_data, workdir
from animepipe.layout import capture_layout

log = logging.getLogger(__name__)

REAL = (("bobby", "bobby_phones.TextGrid", "Bobby ripped the ledger."),
        ("mary", "mary.TextGrid", "Mary rolled the barrel."))


def _segments(table: pd.DataFrame) -> list[tuple[str, float]]:
    """(phone, start) per segment with consecutive pauses merged."""
    out: list[tuple[str, float]] = []
    for r in table.itertuples(index=False):
        if out and r.phone == "sil" and out[-1][0] == "sil":
            continue
        out.append((r.phone, float(r.start)))
    return out


def _match(ref: list[str], hyp: list[str]) -> list[tuple[int, int]]:
    """Index pairs of an edit-distance alignment (matches and substitutions)."""
    n, m = len(ref), len(hyp)
    cost = np.zeros((n + 1, m + 1))
    cost[:, 0] = np.arange(n + 1)
    cost[0, :] = np.arange(m + 1)
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            cost[i, j] = min(cost[i - 1, j] + 1, cost[i, j - 1] + 1,
                             cost[i - 1, j - 1] + (ref[i - 1] != hyp[j - 1]))
    pairs, i, j = [], n, m
    while i > 0 and j > 0:
        if cost[i, j] == cost[i - 1, j - 1] + (ref[i - 1] != hyp[j - 1]):
            pairs.append((i - 1, j - 1))
            i, j = i - 1, j - 1
        elif cost[i, j] == cost[i - 1, j] + 1:
            i -= 1
        else:
            j -= 1
    return pairs[::-1]


def boundary_errors(ref: pd.DataFrame, hyp: pd.DataFrame, *,
                    labels: list | None = None) -> tuple[np.ndarray, int]:
    """Signed boundary errors in seconds (hyp - ref) and the number of reference boundaries.

    ``labels``, when given, gets the reference phone pair of each error ("R-IH").
    """
    r, h = _segments(ref), _segments(hyp)
    pairs = [(i, j) for i, j in _match([p for p, _ in r], [p for p, _ in h]) if i > 0 and j > 0]
    if labels is not None:
        labels.extend(f"{r[i - 1][0]}-{r[i][0]}" for i, _ in pairs)
    errs = [h[j][1] - r[i][1] for i, j in pairs]
    return np.asarray(errs, dtype=np.float64), max(len(r) - 1, 0)


def _figures(errs: list[np.ndarray], n_ref: int, prefix: str) -> dict:
    e = np.abs(np.concatenate(errs)) * 1000.0 if errs else np.zeros(0)
    if e.size == 0:
        return {f"{prefix}median_boundary_error_ms": None, f"{prefix}within_20ms": None}
    return {
        f"{prefix}median_boundary_error_ms": round(float(np.median(e)), 2),
        f"{prefix}within_20ms": round(float(np.mean(e <= 20.0)), 4),
        f"{prefix}mean_boundary_error_ms": round(float(np.mean(e)), 2),
        f"{prefix}bias_ms": round(float(np.median(np.concatenate(errs)) * 1000.0), 2),
        f"{prefix}boundaries": int(e.size),
        f"{prefix}boundaries_matched": round(e.size / max(n_ref, 1), 4),
    }


def _read_truth(path: Path, utterance: str, duration: float) -> pd.DataFrame:
    """The simulator's ``{utt}.phones.tsv`` (columns phone, start, end, ...) as a phoneme table."""
    from animepipe.speech.align import _finish
    from animepipe.vocab import normalize_phone

    df = pd.read_csv(path, sep="\t")
    cols = {c.lower(): c for c in df.columns}
    if not {"phone", "start", "end"} <= set(cols):
        df = pd.read_csv(path, sep="\t", header=None)
        cols = {"phone": df.columns[0], "start": df.columns[1], "end": df.columns[2]}
    rows = [[normalize_phone(str(p)), float(s), float(e), "", -1]
            for p, s, e in zip(df[cols["phone"]], df[cols["start"]], df[cols["end"]])]
    return _finish(rows, duration=duration, utterance=utterance, edge=0.0)


def _demo(args: argparse.Namespace, cfg: dict, wd: Path, timing: dict, *, prefix: str = "") -> dict:
    from animepipe.audio import read_audio
    from animepipe.capture.sheet import read_sheet
    from animepipe.speech.align import align

    cap = wd / "capture"
    preset = "tiny" if args.quick else "demo"
    if not Path(capture_layout(cap).capture_sheet()).exists():
        from animepipe.capture.simulate import simulate_session

        log.info("simulating the %s corpus into %s", preset, cap)
        simulate_session(cap, preset=preset, seed=int(cfg.get("seed", 2005)))
    sheet = read_sheet(capture_layout(cap).capture_sheet())
    errs, n_ref, failed = [], 0, []
    for row in sheet.itertuples(index=False):
        utt = row.utterance
        audio = read_audio(capture_layout(cap).capture_wav(utt)).mono().resample(16000)
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            hyp = align(audio, row.transcript, utterance=utt, config=cfg)
        except Exception as exc:  # report, and go on with the rest
            failed.append(f"{utt}: {exc}")
            continue
        timing["wall"] += time.perf_counter() - t0
        timing["cpu"] += time.process_time() - c0
        timing["audio"] += audio.duration
        ref = _read_truth(capture_layout(cap).truth(utt, "phones.tsv"), utt, audio.duration)
        e, n = boundary_errors(ref, hyp)
        errs.append(e)
        n_ref += n
    out = _figures(errs, n_ref, prefix)
    out[f"{prefix}utterances"] = len(sheet) - len(failed)
    out[f"{prefix}failed"] = failed
    return out


def _real(cfg: dict, timing: dict, *, shared: str | None, prefix: str = "real_") -> dict:
    from animepipe.audio import read_audio
    from animepipe.speech.align import align, table_from_textgrid

    data = shared_data(shared)
    folder = data / "alignment" / "praatio" if data else None
    if folder is None or not (folder / "mary.wav").exists():
        return {"real_note": "praatio recordings not found"}
    errs, n_ref, misses = [], 0, []
    for name, tg, text in REAL:
        audio = read_audio(folder / f"{name}.wav").mono().resample(16000)
        t0, c0 = time.perf_counter(), time.process_time()
        hyp = align(audio, text, utterance=name, config=cfg)
        timing["wall"] += time.perf_counter() - t0
        timing["cpu"] += time.process_time() - c0
        timing["audio"] += audio.duration
        ref = table_from_textgrid(folder / tg, utterance=name, duration=audio.duration)
        labels: list[str] = []
        e, n = boundary_errors(ref, hyp, labels=labels)
        misses += [f"{name} {lab} {x * 1000.0:+.1f} ms" for lab, x in zip(labels, e) if abs(x) > 0.020]
        errs.append(e)
        n_ref += n
    # with 27 boundaries one boundary is 3.7 points of the share: name the ones beyond 20 ms
    return {**_figures(errs, n_ref, prefix), f"{prefix}misses": misses}


def run(args: argparse.Namespace) -> dict:
    from animepipe.config import load_config
    from animepipe.speech.align import decoder

    cfg = load_config(args.config)
    load0 = _load_average()
    t0 = time.perf_counter()
    decoder(cfg)
    import scipy.signal  # noqa: F401  (the refinements' filters: a one-off cost, not per utterance)

    startup = time.perf_counter() - t0
    timing = {"wall": 0.0, "cpu": 0.0, "audio": 0.0}
    out: dict = {}
    with workdir(args.workdir) as wd:
        try:
            out.update(_demo(args, cfg, Path(wd), timing))
        except Exception as exc:  # the simulator may be missing; the real figures still count
            log.warning("demo corpus unavailable: %s", exc)
            out.update({"median_boundary_error_ms": None, "within_20ms": None,
                        "mean_boundary_error_ms": None, "demo_error": f"{type(exc).__name__}: {exc}"})
        out.update(_real(cfg, timing, shared=args.shared))
        # baseline in the same run: the decoder's own frame times, no sub-frame refinement
        base = {**cfg, "align": {**cfg.get("align", {}), "sub_frame_shifts": 1, "refine_pauses": False,
                                 "refine_landmarks": False, "min_hidden_pause_ms": 0.0}}
        spare = {"wall": 0.0, "cpu": 0.0, "audio": 0.0}
        try:
            b = _demo(args, base, Path(wd), spare, prefix="baseline_")
            out.update({k: v for k, v in b.items() if k.endswith(("_ms", "within_20ms"))})
        except Exception as exc:  # as above
            log.warning("demo corpus unavailable for the baseline: %s", exc)
        out.update({k: v for k, v in _real(base, spare, shared=args.shared, prefix="baseline_real_").items()
                    if k.endswith(("_ms", "within_20ms", "misses"))})
        out["baseline_realtime_factor_cpu"] = (round(spare["audio"] / spare["cpu"], 2)
                                               if spare["cpu"] else None)
    # wall-clock figure (what a user waits for), and per CPU second (independent of other
    # processes competing for the cores: the one to compare between runs on a shared machine).
    # cpu_share < 1 and the load averages show how much the wall figure was slowed by them.
    out["realtime_factor"] = round(timing["audio"] / timing["wall"], 2) if timing["wall"] else None
    out["realtime_factor_cpu"] = round(timing["audio"] / timing["cpu"], 2) if timing["cpu"] else None
    out["cpu_share"] = round(timing["cpu"] / timing["wall"], 3) if timing["wall"] else None
    out["load_average_1min"] = [load0, _load_average()]
    out["cpu_cores"] = os.cpu_count()
    out["audio_seconds"] = round(timing["audio"], 2)
    out["decoder_startup_s"] = round(startup, 3)
    return out


def _load_average() -> float | None:
    """The machine's 1-minute load average (None where the OS has none)."""
    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        return None
