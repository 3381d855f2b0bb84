"""``animepipe bench emotion-map``: held-out emotion mapping error on the demo corpus.

The maps are trained on the train sentences spoken in all five emotions; for every held-out
sentence spoken in several emotions, the recorded motion of emotion i is mapped to j and
compared with the recorded motion of j after DTW alignment (``mapped_error_mm``);
``unmapped_error_mm`` compares the source with the target directly. Errors are the mean
face-marker distance (upper + lips, head coordinates, mm) along the path, averaged over all
take pairs; ratios are mean mapped / mean unmapped error. The path comes from the two
recordings (DTW on their mean-removed face markers), not from the model, so every model is
scored on the same correspondences.

Baselines in the same run: the paper's map as printed (eq. 7: identity plus RBFs, no linear
term, no clipping); a static mean shift (add the difference of the two emotions' mean face
poses over the training sentences); and ``take_to_take_error_mm``, two takes of one sentence
and emotion (the variation between repetitions, which no map can remove).

Data: the simulator's truth tracks in head coordinates (``source: truth``), so that the
figures measure the maps, not the cleaning stage.
"""

from __future__ import annotations

import logging
import time
from itertools import product
from pathlib import Path

import numpy as np

from ._util import peak_rss_mb, workdir

log = logging.getLogger(__name__)


def _truth_path(capture: Path, utt: str) -> Path:
    for name in (f"{utt}.head.h5", f"{utt}.h5"):
        p = capture / "truth" / name
        if p.exists():
            return p
    raise FileNotFoundError(f"no truth track for {utt} in {capture / 'truth'}")


def _capture(wd: Path, *, preset: str, seed: int) -> Path:
    from ..simulate import simulate_session

    capture = wd / f"capture-{preset}-{seed}"
    if not (capture / "sessions.tsv").exists():
        simulate_session(capture, preset=preset, seed=seed, threads=1)
    return capture


def alignment(xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """DTW path between two recorded face motions (n, 3 * n_face) mm, independent of any model.

    Each motion's mean pose is removed first, so that the static expression of an emotion
    does not pull the alignment; the same path serves the mapped and the unmapped error.
    """
    from ..dtw import dtw

    return dtw(xa - xa.mean(axis=0), xb - xb.mean(axis=0))[1]


def evaluate(mapper, sets: dict) -> dict:
    """Mapped and unmapped errors per ordered pair on sentence sets.

    Parameters
    ----------
    mapper : EmotionMapper
        Fitted maps.
    sets : dict sentence -> emotion -> list of Track
        The test sentences.

    Returns
    -------
    dict with ``pairs`` {source: {target: {mapped_error_mm, unmapped_error_mm, ratio, n}}},
    ``mapped_error_mm``, ``unmapped_error_mm``, ``mapped_over_unmapped``, ``max_pair_ratio``.
    """
    from ..emotion_map import aligned_error, face_matrix

    rows: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for by_emotion in sets.values():
        for a, b in product(mapper.emotions, repeat=2):
            if a == b or a not in by_emotion or b not in by_emotion:
                continue
            for ta, tb in product(by_emotion[a], by_emotion[b]):
                out = mapper.apply(ta, source=a, target=b)
                idx_a, idx_b = ta.index(mapper.names_), tb.index(mapper.names_)
                path = alignment(face_matrix(ta, mapper.names_), face_matrix(tb, mapper.names_))
                mapped = aligned_error(out.markers[:, idx_a], tb.markers[:, idx_b], path)
                unmapped = aligned_error(ta.markers[:, idx_a], tb.markers[:, idx_b], path)
                rows.setdefault((a, b), []).append((mapped, unmapped))
    if not rows:
        raise ValueError("no test sentence is spoken in two emotions")
    pairs: dict[str, dict[str, dict]] = {}
    for (a, b), vals in rows.items():
        m, u = np.mean(vals, axis=0)
        pairs.setdefault(a, {})[b] = {"mapped_error_mm": round(float(m), 4),
                                      "unmapped_error_mm": round(float(u), 4),
                                      "ratio": round(float(m / u), 4), "n": len(vals)}
    allv = np.concatenate([np.array(v) for v in rows.values()])
    m, u = allv.mean(axis=0)
    return {"mapped_error_mm": round(float(m), 4), "unmapped_error_mm": round(float(u), 4),
            "mapped_over_unmapped": round(float(m / u), 4),
            "max_pair_ratio": round(max(p["ratio"] for d in pairs.values() for p in d.values()), 4),
            "pairs": pairs}


def mean_shift(mapper, train: dict, sets: dict) -> dict:
    """Baseline: add the difference of the emotions' mean face poses (train sentences) to the source."""
    from ..emotion_map import aligned_error, face_matrix

    mu = {e: np.mean([face_matrix(t, mapper.names_).mean(axis=0) for d in train.values() for t in d[e]],
                     axis=0) for e in mapper.emotions}
    rows: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for by_emotion in sets.values():
        for a, b in product(mapper.emotions, repeat=2):
            if a == b or a not in by_emotion or b not in by_emotion:
                continue
            for ta, tb in product(by_emotion[a], by_emotion[b]):
                xa, xb = face_matrix(ta, mapper.names_), face_matrix(tb, mapper.names_)
                path = alignment(xa, xb)
                shifted = (xa + mu[b] - mu[a]).reshape(len(xa), -1, 3)
                rows.setdefault((a, b), []).append(
                    (aligned_error(shifted, xb.reshape(len(xb), -1, 3), path),
                     aligned_error(xa.reshape(len(xa), -1, 3), xb.reshape(len(xb), -1, 3), path)))
    allv = np.concatenate([np.array(v) for v in rows.values()])
    ratios = [np.mean(v, axis=0) for v in rows.values()]
    return {"mapped_error_mm": round(float(allv[:, 0].mean()), 4),
            "mapped_over_unmapped": round(float(allv[:, 0].mean() / allv[:, 1].mean()), 4),
            "max_pair_ratio": round(float(max(m / u for m, u in ratios)), 4)}


def take_to_take(mapper, sets: dict) -> float | None:
    """Mean error between two takes of one sentence and emotion (after DTW), mm."""
    from ..emotion_map import aligned_error, face_matrix

    errs = []
    for by_emotion in sets.values():
        for takes in by_emotion.values():
            for ta, tb in zip(takes[:-1], takes[1:]):
                path = alignment(face_matrix(ta, mapper.names_), face_matrix(tb, mapper.names_))
                errs.append(aligned_error(ta.markers[:, ta.index(mapper.names_)],
                                          tb.markers[:, tb.index(mapper.names_)], path))
    return round(float(np.mean(errs)), 4) if errs else None


def run(args) -> dict:
    from ..config import load_config
    from ..emotion_map import annotate, mapper_from_config, training_sets
    from ..sheet import read_sheet
    from ..track import Track

    cfg = load_config(args.config)
    preset = "tiny" if args.quick else "demo"
    seed = int(cfg["seed"])
    with workdir(args.workdir) as wd:
        t0 = time.perf_counter()
        capture = _capture(wd, preset=preset, seed=seed)
        sim_s = time.perf_counter() - t0
        sheet = read_sheet(capture / "sessions.tsv")
        tracks = [Track.load(_truth_path(capture, u)) for u in sheet["utterance"]]
        tracks = annotate(tracks, sheet, split=None)
        mapper = mapper_from_config(cfg)
        train = training_sets([t for t in tracks if t.meta["split"] == "train"], emotions=mapper.emotions)
        test = training_sets([t for t in tracks if t.meta["split"] == "heldout"], emotions=mapper.emotions,
                             require_all=False)
        test = {s: d for s, d in test.items() if len(d) >= 2 and s not in train}
        t0 = time.perf_counter()
        mapper.fit(train)
        fit_s = time.perf_counter() - t0
        res = evaluate(mapper, test)
        literal = {**cfg["emotion_map"], "linear": "none", "clip": False}
        paper = mapper_from_config({**cfg, "emotion_map": literal}).fit(train)
        res_paper = evaluate(paper, test)
        split = mapper.split_
        return {
            "source": "truth",
            "preset": preset,
            "seed": seed,
            "train_sentences": sorted(train),
            "test_sentences": sorted(test),
            "n_components": int(split.n_components_),
            "n_emotion_components": int(split.is_emotion_.sum()),
            "explained_variance": round(split.explained_variance_, 5),
            "mapped_error_mm": res["mapped_error_mm"],
            "unmapped_error_mm": res["unmapped_error_mm"],
            "mapped_over_unmapped": res["mapped_over_unmapped"],
            "max_pair_ratio": res["max_pair_ratio"],
            "goal_met": bool(res["mapped_over_unmapped"] <= 0.5 and res["max_pair_ratio"] < 1.0),
            "take_to_take_error_mm": take_to_take(mapper, test),
            "mean_shift_baseline": mean_shift(mapper, train, test),
            "paper_rbf_only": {k: res_paper[k] for k in ("mapped_error_mm", "mapped_over_unmapped",
                                                          "max_pair_ratio")},
            "pairs": res["pairs"],
            "fit_seconds": round(fit_s, 2),
            "simulate_seconds": round(sim_s, 1),
            "peak_rss_mb": round(peak_rss_mb(), 1),
        }
