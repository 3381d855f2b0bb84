"""``animepipe bench emotion-map``: held-out emotion mapping error on the demo corpus.

The maps are trained on the train sentences spoken in all five emotions; for every held-out
sentence spoken in several emotions, the recorded motion of emotion i is mapped to j and
compared with the recorded motion of j after DTW alignment (``mapped_error_mm``);
``unmapped_error_mm`` compares the source with the target directly. Errors are the mean
face-marker distance (upper + lips, head coordinates, mm) along the path, averaged over all
take pairs; ratios are mean mapped / mean unmapped error. The path comes from the two
recordings (DTW on their mean-removed face markers), not from the model, so every model is
scored on the same correspondences (:func:`animepipe.evaluation.emotion_map.evaluate_maps`).

Headline figures: the cleaned tracks (the simulated C3D files through ``ingest`` and the
clean stage with the config's settings), i.e. what the workflow's ``emotion_map`` rule learns
from and what "recorded motion" means in the issue. ``truth`` repeats the figures on the
simulator's noise-free truth tracks (head coordinates), which measure the maps alone.

Baselines in the same run, on the same takes and paths: ``mean_shift`` (add the difference of
the two emotions' mean face poses over the training sentences), ``paper_rbf_only`` (eq. 7 as
printed: identity plus RBFs of the closest-pair width interpolating the centres, no linear
term, no clipping, the residual outside the ICA basis kept) and ``oracle_shift``: for each
test pair the constant offset fitted on that pair itself, the best any constant-offset map
(a mean shift included) could do. ``rbf_share``: RMS of the RBF term over the RMS of the
whole change ``F(e) - e`` on the test sources' emotion components, for the configured maps
and for the paper's width (how much of the change the kernels carry).

Noise floor: ``truth_vs_cleaned_mm`` (a cleaned take against its truth after one rigid fit
of the two head frames) and ``take_to_take_error_mm``: a second take of every held-out
sentence in every emotion is simulated into the workdir (the simulator's own
``write_utterance``, used only here) and compared with the first take of the same sentence
and emotion; no map can remove that variation (expression intensity, blinks, accents,
timing and, on cleaned tracks, both takes' noise). ``floor_ratio`` is it over the mean
unmapped error.

``cross_validation``: the configured settings against the alternatives named in
:data:`CV_CANDIDATES`, scored by cross-validation over the train sentences only (3 folds of
sentences); the config's choice came from such a search, not from the held-out figures.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from animepipe.bench._util import peak_rss_mb, workdir
from animepipe.layout import capture_layout

log = logging.getLogger(__name__)

#: The paper's map as printed: eq. 7 (identity plus RBFs), closest-pair width, exact
#: interpolation, the face motion outside the ICA basis kept.
PAPER = {"linear": "none", "clip": False, "width_scale": 1.0, "ridge": 1e-9, "keep_residual": True}
#: Alternatives scored by cross-validation beside the configured settings (overrides of the
#: config's ``emotion_map`` section; ``model: mean_shift`` is the baseline). The middle three
#: take the configured settings apart: which of the wide kernel and the rebuilt face helps.
CV_CANDIDATES = {
    "paper_eq7": PAPER,
    "offset_closest_width_keep_residual": {"linear": "offset", "clip": True, "width_scale": 1.0,
                                           "ridge": 1e-9, "keep_residual": True},
    "offset_closest_width_drop_residual": {"linear": "offset", "clip": True, "width_scale": 1.0,
                                           "ridge": 1e-9, "keep_residual": False},
    "config_keep_residual": {"keep_residual": True},
    "mean_shift": {"model": "mean_shift"},
}
CV_FOLDS = 3


def _truth_path(capture: Path, utt: str) -> Path:
    for ext in ("head.h5", "h5"):
        p = Path(capture_layout(capture).truth(utt, ext))
        if p.exists():
            return p
    raise FileNotFoundError(f"no truth track for {utt} in {p.parent}")


def _capture(wd: Path, *, preset: str, seed: int) -> Path:
    from animepipe.capture.simulate import simulate_session

    capture = wd / f"capture-{preset}-{seed}"
    if not Path(capture_layout(capture).capture_sheet()).exists():
        simulate_session(capture, preset=preset, seed=seed, threads=1)
    return capture


def _cleaned(capture: Path, sheet_path: Path, utts: list[str], *, cfg: dict, out: Path) -> dict:
    """Cleaned track of each utterance (ingest + clean stage), cached under ``out``."""
    from animepipe.atomic import atomic_path
    from animepipe.capture.clean import CleanParams, clean_track
    from animepipe.capture.ingest import ingest
    from animepipe.track import Track

    params = CleanParams.from_config(cfg)
    tracks = {}
    for utt in utts:
        path = out / f"{utt}.h5"
        if not path.exists():
            c = capture_layout(capture)
            cap = ingest(c.capture_c3d(utt), c.capture_wav(utt), cfg=cfg, sheet=sheet_path, utterance=utt)
            cleaned, _ = clean_track(cap.track, params=params)
            with atomic_path(path) as tmp:
                cleaned.save(tmp)
        tracks[utt] = Track.load(path)
    return tracks


def _second_takes(capture: Path, wd: Path, rows: list[dict], *, seed: int) -> tuple[Path, Path]:
    """Simulate take 2 of the given take-1 sheet rows into a folder of their own; (folder, sheet)."""
    from animepipe.atomic import write_text
    from animepipe.capture.simulate.session import write_utterance

    out = wd / f"{capture.name}-take2"
    sheet = Path(capture_layout(out).capture_sheet())
    if not sheet.exists():
        cols = ["utterance", "sentence", "transcript", "emotion", "take", "split"]
        lines = ["\t".join(cols)]
        for r in rows:
            r2 = dict(r, take=2, utterance=f"{r['sentence']}_{r['emotion']}_2")
            write_utterance(r2, seed=seed, outdir=out)
            lines.append("\t".join(str(r2[c]) for c in cols))
        write_text(sheet, "\n".join(lines) + "\n")
    return out, sheet


def rigid_error(truth, cleaned, names) -> float:
    """Mean face-marker distance (mm) of a cleaned take from its truth after one rigid fit.

    The clean stage's head frame is the canonical frame of the take's head markers, the
    truth's the simulator's: they differ by one fixed transform, fitted over all markers and
    frames (Kabsch).
    """
    from animepipe.track import kabsch

    a, b = truth.markers.reshape(-1, 3), cleaned.markers.reshape(-1, 3)
    ok = ~(np.isnan(a).any(axis=1) | np.isnan(b).any(axis=1))
    rot, trans, _ = kabsch(a[ok], b[ok])
    ia, ib = truth.index(names), cleaned.index(names)
    fa = truth.markers[:, ia] @ rot.T + trans
    return float(np.nanmean(np.linalg.norm(fa - cleaned.markers[:, ib], axis=-1)))


def take_to_take(first: dict, second: dict, names) -> float | None:
    """Mean error (mm) between take 1 and take 2 of each sentence and emotion, after DTW."""
    from animepipe.emotion.maps import face_matrix
    from animepipe.evaluation.emotion_map import aligned_error, recorded_alignment

    errs = []
    for s, by_emotion in first.items():
        for e, takes in by_emotion.items():
            for ta in takes:
                for tb in second.get(s, {}).get(e, []):
                    p = recorded_alignment(face_matrix(ta, names), face_matrix(tb, names))
                    errs.append(aligned_error(ta.markers[:, ta.index(names)], tb.markers[:, tb.index(names)],
                                              p))
    return round(float(np.mean(errs)), 4) if errs else None


class _OracleShift:
    """Upper bound of constant-offset maps: the offset of each test pair fitted on that pair."""

    def __init__(self, names, emotions, sets, paths):
        from animepipe.emotion.maps import face_matrix

        self.names_, self.emotions, self._sets, self._paths = names, emotions, sets, paths
        self._x = face_matrix

    def apply(self, track, *, source, target):
        s = track.meta["sentence"]
        tb = self._sets[s][target][0]
        p = self._paths[(track.meta["utterance"], tb.meta["utterance"])]
        xa, xb = self._x(track, self.names_), self._x(tb, self.names_)
        idx = track.index(self.names_)
        markers = track.markers.copy()
        markers[:, idx] += (xb[p[:, 1]] - xa[p[:, 0]]).mean(axis=0).reshape(len(idx), 3)
        return track.with_markers(markers)


def rbf_share(mapper, sets: dict) -> float:
    """RMS of the maps' RBF term over RMS of their whole change on the test sources (0..)."""
    from animepipe.emotion.maps import face_matrix

    lin, rbf = [], []
    for by_emotion in sets.values():
        for a, b in ((a, b) for a in by_emotion for b in by_emotion if a != b):
            for t in by_emotion[a]:
                e = mapper.split_.emotion(face_matrix(t, mapper.names_))
                parts = mapper.maps_[(a, b)].parts(e)
                lin.append(parts[0])
                rbf.append(parts[1])
    lin, rbf = np.concatenate(lin), np.concatenate(rbf)
    return round(float(np.sqrt(np.mean(rbf ** 2)) / np.sqrt(np.mean((lin + rbf) ** 2))), 4)


def _figures(cfg: dict, train: dict, test: dict) -> dict:
    """The configured maps, the baselines and the per-pair table on one kind of track."""
    from animepipe.emotion.maps import mapper_from_config
    from animepipe.evaluation.emotion_map import MeanShift, evaluate_maps

    paths: dict = {}
    t0 = time.perf_counter()
    mapper = mapper_from_config(cfg).fit(train)
    fit_s = time.perf_counter() - t0
    res = evaluate_maps(mapper, test, paths=paths)
    shift = evaluate_maps(MeanShift(emotions=mapper.emotions).fit(train), test, paths=paths)
    literal = {**cfg["emotion_map"], **PAPER}
    paper_maps = mapper_from_config({**cfg, "emotion_map": literal}).fit(train)
    paper = evaluate_maps(paper_maps, test, paths=paths)
    closest = {**cfg["emotion_map"], "width_scale": PAPER["width_scale"], "ridge": PAPER["ridge"]}
    narrow = mapper_from_config({**cfg, "emotion_map": closest}).fit(train)
    oracle = evaluate_maps(_OracleShift(mapper.names_, mapper.emotions, test, paths), test, paths=paths)
    pairs, table = {}, ["source -> target: mapped_mm unmapped_mm ratio | mean_shift_ratio oracle_shift_ratio"]
    for a, row in res["pairs"].items():
        for b, p in row.items():
            ms, orc = shift["pairs"][a][b]["ratio"], oracle["pairs"][a][b]["ratio"]
            pairs.setdefault(a, {})[b] = {**p, "mean_shift_ratio": ms, "oracle_shift_ratio": orc}
            table.append(f"{a:>10} -> {b:<10}: {p['mapped_error_mm']:.3f} {p['unmapped_error_mm']:.3f} "
                         f"{p['ratio']:.3f} | {ms:.3f} {orc:.3f}")
    split = mapper.split_
    keys = ("mapped_error_mm", "mapped_over_unmapped", "max_pair_ratio")
    return {
        "mapper": mapper,
        "n_components": int(split.n_components_),
        "n_emotion_components": int(split.is_emotion_.sum()),
        "explained_variance": round(split.explained_variance_, 5),
        "mapped_error_mm": res["mapped_error_mm"],
        "unmapped_error_mm": res["unmapped_error_mm"],
        "mapped_over_unmapped": res["mapped_over_unmapped"],
        "max_pair_ratio": res["max_pair_ratio"],
        "goal_met": bool(res["mapped_over_unmapped"] <= 0.5 and res["max_pair_ratio"] < 1.0),
        "mean_shift_baseline": {k: shift[k] for k in keys},
        "paper_rbf_only": {k: paper[k] for k in keys},
        "oracle_shift": {k: oracle[k] for k in keys},
        "rbf_share": {"config": rbf_share(mapper, test), "closest_pair_width": rbf_share(narrow, test)},
        "fit_seconds": round(fit_s, 2),
        "pairs": pairs,
        "table": table,
    }


def _cross_validation(cfg: dict, train: dict) -> dict:
    from animepipe.emotion.maps import mapper_from_config
    from animepipe.evaluation.emotion_map import MeanShift, cross_validate

    def make(settings):
        if settings.get("model") == "mean_shift":
            return MeanShift()
        return mapper_from_config({**cfg, "emotion_map": {**cfg["emotion_map"], **settings}})

    names = ["config", *CV_CANDIDATES]
    rows = cross_validate(train, candidates=[{}, *CV_CANDIDATES.values()], make=make, n_folds=CV_FOLDS)
    out = {n: {k: r[k] for k in ("mapped_error_mm", "mapped_over_unmapped", "max_pair_ratio")}
           for n, r in zip(names, rows)}
    return {"folds": min(CV_FOLDS, len(train)), "sentences": sorted(train), "scores": out,
            "best": min(out, key=lambda n: out[n]["mapped_error_mm"])}


def run(args) -> dict:
    from animepipe.capture.sheet import read_sheet
    from animepipe.config import load_config
    from animepipe.emotion.maps import annotate, training_sets
    from animepipe.track import Track

    cfg = load_config(args.config)
    preset = "tiny" if args.quick else "demo"
    seed = int(cfg["seed"])
    with workdir(args.workdir) as wd:
        t0 = time.perf_counter()
        capture = _capture(wd, preset=preset, seed=seed)
        sim_s = time.perf_counter() - t0
        sheet = read_sheet(capture_layout(capture).capture_sheet())
        multi = sheet.groupby("sentence")["emotion"].transform("nunique") >= 2
        sheet = sheet[multi]
        utts = list(sheet["utterance"])
        t0 = time.perf_counter()
        cleaned = _cleaned(capture, capture_layout(capture).capture_sheet(), utts, cfg=cfg,
                           out=wd / f"{capture.name}-tracks")
        clean_s = time.perf_counter() - t0
        truth = {u: Track.load(_truth_path(capture, u)) for u in utts}
        kinds = {}
        for kind, tracks in (("cleaned", cleaned), ("truth", truth)):
            ann = annotate([tracks[u] for u in utts], sheet, split=None)
            train = training_sets([t for t in ann if t.meta["split"] == "train"])
            test = training_sets([t for t in ann if t.meta["split"] == "heldout"], require_all=False)
            kinds[kind] = (train, {s: d for s, d in test.items() if len(d) >= 2 and s not in train})
        train, test = kinds["cleaned"]
        head = _figures(cfg, train, test)
        mapper = head.pop("mapper")
        names = mapper.names_
        tr = _figures(cfg, *kinds["truth"])
        tr.pop("mapper")
        tr.pop("table")

        # Noise floor: truth vs cleaned per take, and a second take of every test recording.
        noise = [rigid_error(truth[u], cleaned[u], names) for u in utts]
        rows = [r for r in sheet.to_dict("records") if r["sentence"] in test]
        t0 = time.perf_counter()
        folder2, sheet2 = _second_takes(capture, wd, rows, seed=seed)
        s2 = read_sheet(sheet2)
        u2 = list(s2["utterance"])
        clean2 = _cleaned(folder2, sheet2, u2, cfg=cfg, out=folder2 / "tracks")
        take2_s = time.perf_counter() - t0
        second_c = training_sets(annotate([clean2[u] for u in u2], s2, split=None), require_all=False)
        second_t = training_sets(annotate([Track.load(_truth_path(folder2, u)) for u in u2], s2, split=None),
                                 require_all=False)
        ttt_c = take_to_take(test, second_c, names)
        ttt_t = take_to_take(kinds["truth"][1], second_t, names)
        tr["take_to_take_error_mm"] = ttt_t
        tr["floor_ratio"] = round(ttt_t / tr["unmapped_error_mm"], 4) if ttt_t else None

        t0 = time.perf_counter()
        cv = _cross_validation(cfg, train)
        cv_s = time.perf_counter() - t0
        return {
            "source": "cleaned",
            "preset": preset,
            "seed": seed,
            "settings": {k: cfg["emotion_map"][k] for k in sorted(cfg["emotion_map"])},
            "train_sentences": sorted(train),
            "test_sentences": sorted(test),
            **{k: head[k] for k in ("n_components", "n_emotion_components", "explained_variance",
                                    "mapped_error_mm", "unmapped_error_mm", "mapped_over_unmapped",
                                    "max_pair_ratio", "goal_met", "mean_shift_baseline", "paper_rbf_only",
                                    "oracle_shift", "rbf_share")},
            "beats_mean_shift": bool(head["mapped_error_mm"]
                                     < head["mean_shift_baseline"]["mapped_error_mm"]),
            "noise_floor": {
                "truth_vs_cleaned_mm": round(float(np.mean(noise)), 4),
                "take_to_take_error_mm": ttt_c,
                "floor_ratio": round(ttt_c / head["unmapped_error_mm"], 4) if ttt_c else None,
                "face_markers": len(names),
            },
            "cross_validation": cv,
            "table": head["table"],
            "pairs": head["pairs"],
            "truth": tr,
            "fit_seconds": head["fit_seconds"],
            "simulate_seconds": round(sim_s, 1),
            "clean_seconds": round(clean_s, 1),
            "second_takes_seconds": round(take2_s, 1),
            "cv_seconds": round(cv_s, 1),
            "peak_rss_mb": round(peak_rss_mb(), 1),
        }


def evaluate(mapper, sets: dict) -> dict:
    """Mapped and unmapped errors per ordered pair (``evaluation.emotion_map.evaluate_maps``)."""
    from animepipe.evaluation.emotion_map import evaluate_maps

    res = evaluate_maps(mapper, sets)
    res.pop("rows")
    return res
