"""``animepipe bench clean``: cleaning accuracy against the simulator's truth, and paper-size speed.

Accuracy on the demo corpus (``--quick``: the tiny one), simulated into ``--workdir``:

- ``gap_fill_rmse_mm_short`` / ``_long``: RMS distance (mm, world coordinates) between the
  cleaned and the true marker over the frames of every injected gap up to 0.25 s / of 0.25-1 s;
- ``swap_recall`` / ``swap_precision``: injected label swaps found (same pair, frame overlap
  IoU >= 0.5) / repairs that match an injected swap;
- ``head_residual_mm``: RMS distance between the true world markers taken into head coordinates
  by the estimated head transform and by the true one, after one rigid alignment of the two
  head frames per utterance (the head frame is defined up to a fixed transform);
- ``rigid_fit_rms_mm``: the QC residual of the rigid fit (includes the 0.2-0.5 mm noise).

Speed: ``paper_corpus_seconds``, wall time to clean every utterance of the ``paper`` preset
(1326 utterances, about 53 minutes) with 2 worker processes: read and check C3D + WAV, clean,
write track + 16 kHz WAV + QC row (the QC PNG is timed separately on a sample and reported as
``qc_plot_seconds_each``). On a shared machine the wall time depends on everyone else's load,
so the CPU seconds of the same jobs (C3D reader children included) are reported too, with the
wall time they imply on two idle cores. The paper session is simulated once into
``--workdir``/paper.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np

from animepipe.bench._util import timer, workdir
from animepipe.layout import Layout, capture_layout

log = logging.getLogger(__name__)

SHORT_S = 0.25
LONG_S = 1.0


def _session(root: Path, preset: str, seed: int) -> Path:
    """The simulated session of a preset under ``root`` (made once)."""
    from animepipe.capture.simulate import simulate_session

    out = root / preset
    if not Path(capture_layout(out).capture_sheet()).exists():
        log.info("simulating the %s preset into %s", preset, out)
        simulate_session(out, preset=preset, seed=seed, threads=2)
    return out


def _accuracy(session: Path, cfg: dict) -> dict:
    from animepipe.capture.clean import CleanParams, clean_track, rigid
    from animepipe.capture.ingest import ingest
    from animepipe.capture.sheet import read_sheet
    from animepipe.errors import InputError
    from animepipe.track import Track

    sheet = capture_layout(session).capture_sheet()
    utts = list(read_sheet(sheet)["utterance"])
    params = CleanParams.from_config(cfg)
    sq = {"short": [], "long": []}
    n_true = n_found = n_true_hit = n_found_hit = 0
    head_sq, fit_rms = [], []
    sp_true = sp_found = sp_hit = 0
    rejected = 0
    for utt in utts:
        try:
            c = capture_layout(session)
            cap = ingest(c.capture_c3d(utt), c.capture_wav(utt), cfg=cfg, sheet=sheet, utterance=utt)
        except InputError as exc:
            log.warning("rejected: %s", exc)
            rejected += 1
            continue
        cleaned, rep = clean_track(cap.track, params=params)
        truth = Track.load(capture_layout(session).truth(utt))
        truth_head = Track.load(capture_layout(session).truth(utt, "head.h5"))
        idx = {n: i for i, n in enumerate(cleaned.names)}
        tidx = {n: i for i, n in enumerate(truth.names)}
        w = cleaned.world()
        for name, s, e in truth.meta["gaps"]:
            dur = (e - s) / truth.rate
            if name not in idx or dur > LONG_S + 1e-9:
                continue
            d = w[s:e, idx[name]] - truth.markers[s:e, tidx[name]]
            sq["short" if dur <= SHORT_S + 1e-9 else "long"].append(np.sum(d**2, axis=1))
        true_sw = [(frozenset((a, b)), s, e) for a, b, s, e in truth.meta["swaps"]]
        got_sw = [
            (frozenset((cleaned.names[sw.a], cleaned.names[sw.b])), sw.start, sw.end + 1) for sw in rep.swaps
        ]
        n_true += len(true_sw)
        n_found += len(got_sw)
        n_true_hit += sum(any(_match(t, g) for g in got_sw) for t in true_sw)
        n_found_hit += sum(any(_match(t, g) for t in true_sw) for g in got_sw)
        # head motion: truth world markers into our head frame vs into the true head frame
        order = [tidx[n] for n in cleaned.names]
        world_true = truth.markers[:, order]
        est = rigid.apply_inverse(cleaned.head[:, :3, :3], cleaned.head[:, :3, 3], world_true)
        ref = truth_head.markers[:, order]
        fe, ft = est.reshape(-1, 3), ref.reshape(-1, 3)
        rot, tr = rigid.kabsch(fe, ft[None], np.ones((1, len(fe))))
        head_sq.append(np.sum((fe @ rot[0].T + tr[0] - ft) ** 2, axis=1))
        fit_rms.append(rep.values["rigid_rms_mm"])
        true_sp = {(idx[n], f) for n, f in truth.meta["spikes"] if n in idx}
        got_sp = set(map(tuple, np.argwhere(swaps_undone(rep)).tolist()))
        got_sp = {(m, f) for f, m in got_sp}
        sp_true, sp_found, sp_hit = (
            sp_true + len(true_sp),
            sp_found + len(got_sp),
            sp_hit + len(true_sp & got_sp),
        )

    def rms(parts):
        return round(float(np.sqrt(np.mean(np.concatenate(parts)))), 4) if parts else None

    return {
        "utterances": len(utts),
        "rejected": rejected,
        "gaps_short": len(sq["short"]),
        "gaps_long": len(sq["long"]),
        "gap_fill_rmse_mm_short": rms(sq["short"]),
        "gap_fill_rmse_mm_long": rms(sq["long"]),
        "swaps_injected": n_true,
        "swaps_repaired": n_found,
        "swap_recall": round(n_true_hit / n_true, 4) if n_true else None,
        "swap_precision": round(n_found_hit / n_found, 4) if n_found else None,
        "head_residual_mm": rms(head_sq),
        "rigid_fit_rms_mm": round(float(np.mean(fit_rms)), 4),
        "spikes_injected": sp_true,
        "spikes_removed": sp_found,
        "spike_recall": round(sp_hit / sp_true, 4) if sp_true else None,
        "spike_precision": round(sp_hit / sp_found, 4) if sp_found else None,
    }


def swaps_undone(rep) -> np.ndarray:
    """The spike mask of a clean report in the file's labelling (spikes are found before swaps are undone)."""
    from animepipe.capture.clean.swaps import apply_swaps

    return apply_swaps(rep.spikes, rep.swaps[::-1])


def _match(true, got) -> bool:
    """Same pair and frame ranges [s, e) overlapping by IoU >= 0.5."""
    if true[0] != got[0]:
        return False
    inter = min(true[2], got[2]) - max(true[1], got[1])
    union = max(true[2], got[2]) - min(true[1], got[1])
    return inter > 0 and inter / union >= 0.5


def _cpu_seconds() -> float:
    """CPU time of this process and of its reaped children (the C3D reader forks one per file)."""
    import resource

    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def _clean_one(job: tuple) -> tuple[float, float, str]:
    """Worker: one full clean job without the PNG; its wall and CPU seconds, and its error if any.

    A rejected capture is a result (the workflow would report it and go on), not a crash.
    """
    from threadpoolctl import threadpool_limits

    from animepipe.capture.clean.job import clean_utterance
    from animepipe.errors import InputError

    session, out, cfg, utt = job
    t0, c0 = time.perf_counter(), _cpu_seconds()
    error = ""
    with threadpool_limits(1):
        try:
            clean_utterance(
                capture_layout(session).capture_c3d(utt),
                capture_layout(session).capture_wav(utt),
                cfg=cfg,
                sheet=capture_layout(session).capture_sheet(),
                utterance=utt,
                track_out=Layout(out).track(utt),
                audio_out=Layout(out).audio(utt),
                qc_out=Layout(out).qc(utt),
                plot_out=None,
            )
        except InputError as exc:  # sent back as text: InputError does not pickle
            error = str(exc)
    return time.perf_counter() - t0, _cpu_seconds() - c0, error


def _speed(session: Path, out: Path, cfg: dict, *, workers: int = 2) -> dict:
    import multiprocessing as mp
    import shutil

    from animepipe.capture.sheet import read_sheet

    utts = list(read_sheet(capture_layout(session).capture_sheet())["utterance"])
    shutil.rmtree(out, ignore_errors=True)
    jobs = [(session, out, cfg, u) for u in utts]
    ctx = mp.get_context("fork")
    with timer() as t, ctx.Pool(workers, initializer=_quiet) as pool:
        results = pool.map(_clean_one, jobs, chunksize=8)
    cpu = float(sum(r[1] for r in results))
    rejected = [r[2] for r in results if r[2]]
    for msg in rejected:
        log.warning("rejected: %s", msg)
    return {
        "paper_utterances": len(utts),
        "paper_minutes": round(float(sum(_duration(session, u) for u in utts)) / 60, 2),
        "paper_corpus_seconds": round(t["seconds"], 2),
        "paper_corpus_cpu_seconds": round(cpu, 2),
        "paper_corpus_seconds_if_2_idle_cores": round(cpu / workers, 2),
        "paper_cpu_seconds_per_utterance": round(cpu / len(utts), 4),
        "paper_rejected": len(rejected),
        "load_average_1min_at_end": round(os.getloadavg()[0], 2),
    }


def _quiet() -> None:
    """Workers log warnings only (a line per job would drown the figures)."""
    logging.getLogger().setLevel(logging.WARNING)


def _duration(session: Path, utt: str) -> float:
    import soundfile as sf

    return sf.info(capture_layout(session).capture_wav(utt)).duration


def _plot_seconds(session: Path, out: Path, cfg: dict, n: int = 5) -> float:
    from animepipe.capture.clean.job import clean_utterance
    from animepipe.capture.sheet import read_sheet

    utts = list(read_sheet(capture_layout(session).capture_sheet())["utterance"])[:n]
    per = []
    for u in utts:
        args = dict(
            cfg=cfg,
            sheet=capture_layout(session).capture_sheet(),
            utterance=u,
            track_out=out / "t.h5",
            audio_out=out / "a.wav",
            qc_out=out / "q.tsv",
        )
        t0 = time.perf_counter()
        c = capture_layout(session)
        clean_utterance(c.capture_c3d(u), c.capture_wav(u), plot_out=None, **args)
        t1 = time.perf_counter()
        clean_utterance(c.capture_c3d(u), c.capture_wav(u), plot_out=out / "p.png", **args)
        per.append(time.perf_counter() - t1 - (t1 - t0))
    return round(float(np.median(per)), 4)


def run(args) -> dict:
    from animepipe.config import load_config

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    cfg = load_config(args.config)
    seed = int(cfg["seed"])
    with workdir(args.workdir) as wd:
        demo = _session(wd, "tiny" if args.quick else "demo", seed)
        with timer() as t:
            out = _accuracy(demo, cfg)
        out = {"corpus": "tiny" if args.quick else "demo", **out, "accuracy_seconds": round(t["seconds"], 2)}
        scratch = wd / "scratch"
        out["qc_plot_seconds_each"] = _plot_seconds(demo, scratch, cfg)
        if args.quick:
            out["paper_corpus_seconds"] = None  # not measured in a quick run
        else:
            paper = _session(wd, "paper", seed)
            out.update(_speed(paper, scratch / "paper", cfg))
        out["goals"] = {
            "gap_fill_rmse_mm_short": "<= 0.5",
            "gap_fill_rmse_mm_long": "<= 1.5",
            "swap_recall": ">= 0.95",
            "swap_precision": ">= 0.95",
            "paper_corpus_seconds": "<= 180",
        }
    return out
