"""``animepipe bench video``: a motion database from real talking-face video, leave one clip out (issue 11).

The real clips of ``../shared/data/real`` (GRID 11, LRS2 10, CREMA-D 6) are tracked with
MediaPipe's face mesh and turned into a capture session (``video-corpus``: 97 virtual markers,
speakers normalised, 120 Hz C3D + WAV); every utterance then goes through the real stages
(``clean_utterance``; ``align_file`` with its transcript: pocketsphinx alignment and RASTA-PLP).
For each clip in turn, a database is built from the other 26 (``MotionModel``, ``build_graph``,
the smoother and both baselines fitted on them) and the clip is synthesized from its audio, its
aligned phonemes and its sheet emotion. Figures, means over clips:

- ``tracked_frames_share``: video frames with a face found, over all frames. Frames without
  a face (filled by the cleaning stage) are left out of the figures below: no truth there.
- ``lip_error_over_mouth_width``: mean Euclidean error of the lip-group markers (synthesized vs
  cleaned recording, head coordinates) over the recording's mean mouth width (corner to corner).
- ``mouth_open_corr``: Pearson r of the inner-lip gap (``LIP_UI_0``-``LIP_LI_0``), at 120 Hz.
- the same two for the mean-pose and ridge baselines.
- ``mouth_open_corr_grid_lrs2``: mean per-clip r over the 21 GRID and LRS2 clips, measured as
  the peer figures are: the raw MediaPipe inner-lip gap (landmarks 13-14) over mouth width
  (61-291) at the video frame rate against the synthesized gap / width sampled at the frame
  times. ``loudness_corr_grid_lrs2`` is the audio RMS envelope measured the same way (the peer
  report's loudness reference).

Everything is cached in ``--workdir`` (landmarks, capture, cleaned tracks, alignments, folds).
``--quick``: 6 clips (2 of each corpus).
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"
CORPORA = ("grid", "lrs2", "cremad")
GOALS = {"tracked_frames_share": 0.98, "mouth_open_corr": 0.6, "mouth_open_corr_grid_lrs2": 0.6}
#: (method in heldout_predictions, figure prefix)
METHODS = (("anime", ""), ("mean_pose", "baseline_mean_pose_"), ("ridge", "baseline_ridge_"))
CLEAN_OVERRIDES = {"max_clipped_share": 0.02}
PEERS = {"rhubarb_1.14_pocketsphinx": 0.41, "rhubarb_1.14_phonetic": 0.44, "loudness_envelope": 0.34}


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or np.std(a[ok]) == 0 or np.std(b[ok]) == 0:
        return float("nan")
    return float(np.corrcoef(a[ok], b[ok])[0, 1])


def _capture(wd: Path, *, cfg: dict, quick: bool) -> tuple[Path, list]:
    from ..videotrack.corpus import build_capture, discover_clips

    clips = [c for c in discover_clips(REAL, config=cfg) if c.utterance.split("_")[0] in CORPORA]
    if quick:
        clips = [c for k in CORPORA for c in [c for c in clips if c.utterance.startswith(k)][:2]]
    cap = wd / ("capture_quick" if quick else "capture")
    if not (cap / "sessions.tsv").exists():
        vcfg = {**cfg, "video": {**cfg.get("video", {}), "heldout_every": 0}}
        build_capture(clips, cap, config=vcfg, cache_dir=wd / "landmarks")
    return cap, clips


def _prepare(cap: Path, r: Path, *, cfg: dict) -> None:
    """Clean and align every utterance of the capture (cached)."""
    from ..align import align_file
    from ..clean.job import clean_utterance
    from ..sheet import read_sheet
    from ..track import Track

    sheet = read_sheet(cap / "sessions.tsv")
    for row in sheet.itertuples(index=False):
        u = row.utterance
        tp, ap = r / "tracks" / f"{u}.h5", r / "audio" / f"{u}.wav"
        if not tp.exists():
            clean_utterance(cap / f"{u}.c3d", cap / f"{u}.wav", cfg=cfg, sheet=cap / "sessions.tsv",
                            utterance=u, track_out=tp, audio_out=ap, qc_out=r / "qc" / f"{u}.tsv")
        if not (r / "prosody" / f"{u}.h5").exists():
            tr = Track.load(tp)
            align_file(ap, transcript=row.transcript, utterance=u, config=cfg,
                       phones=r / "phones" / f"{u}.parquet", prosody=r / "prosody" / f"{u}.h5",
                       rate=tr.rate, n_frames=tr.n_frames)


def _fold(r: Path, fold: Path, train: list[str], *, cfg: dict, sheet) -> None:
    """Motion model, graph, smoother and baselines from ``train`` into ``fold`` (cached)."""
    from ..align import load_phones
    from ..baselines import save_baselines
    from ..decompose import MotionModel
    from ..evaluate import fit_baselines
    from ..graph import build_graph
    from ..prosody import load_prosody
    from ..synthesize import fit_smoother
    from ..track import Track

    if (fold / "models" / "baselines.npz").exists():
        return
    fold.mkdir(parents=True, exist_ok=True)
    for sub in ("tracks", "phones", "prosody", "audio"):
        link = fold / sub
        if not link.exists():
            os.symlink(os.path.relpath(r / sub, fold), link)
    d = cfg["decompose"]
    tracks = {u: Track.load(r / "tracks" / f"{u}.h5") for u in train}
    model = MotionModel(variance=d["variance"], seed=int(cfg["seed"]), max_ica_iter=d["max_ica_iter"],
                        ica_tol=d["ica_tol"], max_ica_frames=d["max_ica_frames"],
                        head_ica=d["head_ica"]).fit(list(tracks.values()))
    model.save(fold / "models" / "pca_ica.npz")
    pros, rates = {}, {}
    for u in train:
        pros[u], rates[u] = load_prosody(r / "prosody" / f"{u}.h5")
    graph = build_graph(tracks=tracks, phones={u: load_phones(r / "phones" / f"{u}.parquet") for u in train},
                        prosody=pros, sheet=sheet, model=model, prosody_rate=rates,
                        min_candidates=cfg["graph"]["min_candidates"])
    graph.save(fold / "graph")
    fit_smoother(graph, config=cfg).save(fold / "models" / "smoother.json")
    mp, rr = fit_baselines(fold, train, config=cfg)
    save_baselines(fold / "models" / "baselines.npz", mean_pose=mp, ridge=rr)


def _dist(track, a: str, b: str) -> np.ndarray:
    """Distance (mm) between two markers of a track per frame, shape (n_frames,)."""
    i, j = track.index([a, b])
    return np.linalg.norm(track.markers[:, i] - track.markers[:, j], axis=-1)


def _video_ratio(track, video_rate: float, n_video: int) -> np.ndarray:
    """Inner-lip gap over mouth width of a 120 Hz track at the video's frame times."""
    gap, width = _dist(track, "LIP_UI_0", "LIP_LI_0"), _dist(track, "LIP_CORNER_L", "LIP_CORNER_R")
    t = np.arange(n_video) / video_rate
    return np.interp(t, np.arange(track.n_frames) / track.rate, gap / width, right=np.nan)


def _loudness(audio, video_rate: float, n_video: int) -> np.ndarray:
    """RMS level (dB) of the audio in a window of one video frame around each frame time."""
    x, sr = audio.mono().samples.astype(np.float64), audio.rate
    half = int(sr / video_rate / 2)
    out = np.full(n_video, np.nan)
    for i in range(n_video):
        c = int(round(i / video_rate * sr))
        seg = x[max(0, c - half): c + half]
        if seg.size:
            out[i] = 10 * np.log10(np.mean(seg**2) + 1e-10)
    return out


def run(args) -> dict:
    import pandas as pd

    from ..align import load_phones
    from ..audio import read_audio
    from ..baselines import load_baselines
    from ..config import load_config
    from ..errors import InputError
    from ..evaluate import heldout_predictions
    from ..io.c3d import read_c3d
    from ..sheet import read_sheet
    from ..synthesize import Database, synthesize
    from ..videotrack import mediapipe_available
    from ..videotrack.landmarks import mouth_open_ratio
    from ._util import workdir

    if not mediapipe_available():
        raise InputError(None, "bench video needs mediapipe 0.10.14: pip install -e '.[video]'")
    missing = [c for c in CORPORA if not (REAL / c).is_dir()]
    if missing:
        raise InputError(REAL, f"real clips missing: {', '.join(missing)}")
    cfg = load_config(args.config)
    # Broadcast and webcam audio clips more than a studio microphone (GRID brbk7n: 0.3% of the
    # samples at full scale); the ingest check would reject the clip, so it is relaxed here.
    cfg = {**cfg, "clean": {**cfg["clean"], **CLEAN_OVERRIDES}}
    with workdir(args.workdir) as root:
        wd = root / "video"
        t0 = time.perf_counter()
        cap, clips = _capture(wd, cfg=cfg, quick=args.quick)
        t_track = time.perf_counter() - t0
        r = wd / ("R_quick" if args.quick else "R")
        _prepare(cap, r, cfg=cfg)
        t_prep = time.perf_counter() - t0 - t_track
        sheet = read_sheet(cap / "sessions.tsv")
        utts = list(sheet["utterance"])
        emotion = dict(zip(sheet["utterance"], sheet["emotion"]))
        facts = {row["utterance"]: row for row in pd.read_csv(cap / "video.tsv", sep="\t").to_dict("records")}
        per: dict[str, dict] = {}
        t_syn = 0.0
        for u in utts:
            fold = wd / ("folds_quick" if args.quick else "folds") / u
            train = [v for v in utts if v != u]
            _fold(r, fold, train, cfg=cfg, sheet=sheet)
            db = Database.load(fold, config=cfg, emotion_maps=False, classifier=False)
            mp, rr = load_baselines(fold / "models" / "baselines.npz")
            audio = read_audio(r / "audio" / f"{u}.wav")
            ts = time.perf_counter()
            syn = synthesize(audio, db=db, phones=load_phones(r / "phones" / f"{u}.parquet"),
                             emotion=emotion[u], config=cfg, name=u)
            t_syn += time.perf_counter() - ts
            rec, preds = heldout_predictions(fold, [u], mean_pose=mp, ridge=rr, model=db.model,
                                             synthesized={u: syn.track})
            # the recording is only known where the face was tracked: the cleaning stage's fill of
            # frames without a face is no ground truth, so those frames are left out of the figures
            rec = rec[u]
            raw = read_c3d(cap / f"{u}.c3d").track.markers
            seen = np.zeros(rec.n_frames, dtype=bool)
            seen[:min(len(raw), rec.n_frames)] = np.isfinite(raw[:rec.n_frames]).all(axis=(1, 2))
            rec = rec.with_markers(np.where(seen[:, None, None], rec.markers, np.nan))
            lips = rec.groups["lips"]
            width = float(np.nanmean(_dist(rec, "LIP_CORNER_L", "LIP_CORNER_R")))
            gap_rec = _dist(rec, "LIP_UI_0", "LIP_LI_0")
            with np.load(wd / "landmarks" / f"{u}.npz") as z:
                ratio_mp = mouth_open_ratio(z["landmarks"])
            vrate, nv = float(facts[u]["video_rate"]), len(ratio_mp)
            row = {"corpus": u.split("_")[0], "frames": rec.n_frames, "mouth_width_mm": width,
                   "loudness_corr_video": _pearson(_loudness(audio, vrate, nv), ratio_mp)}
            for method, key in METHODS:
                p = preds[method][u]
                n = min(rec.n_frames, p.n_frames)
                err = np.linalg.norm(rec.markers[:n, rec.index(lips)] - p.markers[:n, p.index(lips)], axis=-1)
                gap_p = _dist(p, "LIP_UI_0", "LIP_LI_0")[:n]
                row[f"{key}lip_error_over_mouth_width"] = float(np.nanmean(err) / width)
                row[f"{key}mouth_open_corr"] = _pearson(gap_rec[:n], gap_p)
                row[f"{key}mouth_open_corr_video"] = _pearson(ratio_mp, _video_ratio(p, vrate, nv))
            per[u] = row
            log.info("%s: %s", u, {k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()})
        tracked = sum(facts[u]["tracked_share"] * facts[u]["video_frames"] for u in utts)
        frames = sum(facts[u]["video_frames"] for u in utts)

        def mean(key: str, corpora=CORPORA) -> float:
            vals = [per[u][key] for u in utts if per[u]["corpus"] in corpora and np.isfinite(per[u][key])]
            return round(float(np.mean(vals)), 4) if vals else float("nan")

        gl = ("grid", "lrs2")
        out = {
            "clips": len(utts),
            "clips_by_corpus": {k: sum(per[u]["corpus"] == k for u in utts) for k in CORPORA},
            "tracked_frames_share": round(tracked / frames, 4),
            **{f"{k}lip_error_over_mouth_width": mean(f"{k}lip_error_over_mouth_width") for _, k in METHODS},
            **{f"{k}mouth_open_corr": mean(f"{k}mouth_open_corr") for _, k in METHODS},
            "mouth_open_corr_grid_lrs2": mean("mouth_open_corr_video", gl),
            "clips_grid_lrs2": sum(per[u]["corpus"] in gl for u in utts),
            **{f"{k}mouth_open_corr_grid_lrs2": mean(f"{k}mouth_open_corr_video", gl)
               for _, k in METHODS[1:]},
            "loudness_corr_grid_lrs2": mean("loudness_corr_video", gl),
            "mouth_open_corr_by_corpus": {k: mean("mouth_open_corr", (k,)) for k in CORPORA},
            "mean_mouth_width_mm": mean("mouth_width_mm"),
            "peers_grid_lrs2": PEERS,
            "clean_overrides": CLEAN_OVERRIDES,
            "goals": GOALS,
            "seconds_tracking_capture": round(t_track, 1),
            "seconds_clean_align": round(t_prep, 1),
            "seconds_synthesis": round(t_syn, 2),
            "seconds_total": round(time.perf_counter() - t0, 1),
            "quick": bool(args.quick),
        }
        pd.DataFrame([{"utterance": u, **per[u]} for u in utts]).to_csv(
            wd / ("per_clip_quick.tsv" if args.quick else "per_clip.tsv"), sep="\t", index=False,
            float_format="%.4f")
        return out
