"""``animepipe bench video``: a motion database from real talking-face video, leave one clip out (issue 11).

The real clips of ``SHARED/real`` (``--shared``, default ``../shared/data``: GRID 11, LRS2 10,
CREMA-D 6) are tracked with MediaPipe's face mesh and turned into a capture session
(``video-corpus``: 97 virtual markers, speakers normalised, 120 Hz C3D + WAV); every utterance
then goes through the real stages (``clean_utterance``; ``align_file`` with its transcript:
pocketsphinx alignment and RASTA-PLP).
For each clip in turn, a database is built from the other 26 (``MotionModel``, ``build_graph``,
the smoother and both baselines fitted on them) and the clip is synthesized from its audio, its
aligned phonemes and its sheet emotion (none when the database has no node of it: CREMA-D's
one clip per emotion). Two database steps beyond the capture (``video`` config section):

- ``bridge_margin_s``: frames where no face was found carry no marker, and the cleaning
  stage's fill there is no measurement (LRS2 00009's profile turn: 95 mm from any real pose,
  enough to dominate every fold's lip PCA); they are bridged linearly in head coordinates
  (``capture.video.repair``). They never count in the figures.
- ``normalise_articulation``: each training speaker's expression is scaled to the median
  training speaker's lip amplitude (``capture.video.articulation``); the clip synthesized and its
  recording are never scaled. The graph and both baselines learn from the same tracks.

Each fold's database has the learned lip refinement of the workflow (``synthesis.refine``,
:mod:`animepipe.synthesis.refine`: leave-one-sentence-out synthesis of the fold's training clips, its
penalty and audio window chosen by cross-validation among them).
Synthesis settings for this tiny database (``video.select``: overrides of ``synthesis``) are
chosen per clip by cross-validation among the other clips only (:func:`_select`: the clips
dealt into ``select_groups`` groups, a database per pair of groups, the candidate with the
best mean mouth-opening r over the clips of the other groups), never by the clip's own score.
Figures, means over clips:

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

Everything is cached in ``--workdir`` (landmarks, capture, cleaned tracks, alignments, folds,
the selection's databases and scores).
``--quick``: 6 clips (2 of each corpus).
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np

from animepipe.layout import Layout, capture_layout

log = logging.getLogger(__name__)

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


def _capture(wd: Path, *, real: Path, cfg: dict, quick: bool) -> tuple[Path, list]:
    from animepipe.capture.video.corpus import build_capture, discover_clips

    clips = [c for c in discover_clips(real, config=cfg) if c.utterance.split("_")[0] in CORPORA]
    if quick:
        clips = [c for k in CORPORA for c in [c for c in clips if c.utterance.startswith(k)][:2]]
    cap = wd / ("capture_quick" if quick else "capture")
    if not Path(capture_layout(cap).capture_sheet()).exists():
        vcfg = {**cfg, "video": {**cfg.get("video", {}), "heldout_every": 0}}
        build_capture(clips, cap, config=vcfg, cache_dir=wd / "landmarks")
    return cap, clips


def _prepare(cap: Path, r: Path, *, cfg: dict) -> None:
    """Clean and align every utterance of the capture (cached); bridge frames without a face."""
    from animepipe.capture.clean.job import clean_utterance
    from animepipe.capture.sheet import read_sheet
    from animepipe.capture.video.corpus import VideoParams
    from animepipe.capture.video.repair import bridge_capture_gaps
    from animepipe.io.c3d import read_c3d
    from animepipe.speech.align import align_file
    from animepipe.track import Track

    # None: keep the cleaning stage's fill
    margin_s = VideoParams.from_config(cfg, whole=True).bridge_margin_s
    margin_s = None if margin_s is None else float(margin_s)
    lc, lr = capture_layout(cap), Layout(r)
    sheet = read_sheet(lc.capture_sheet())
    for row in sheet.itertuples(index=False):
        u = row.utterance
        tp, ap = Path(lr.track(u)), Path(lr.audio(u))
        done = Track.load(tp).meta if tp.exists() else None
        # bridged with another margin (or bridged, now not wanted, or without the recording kept):
        # clean again from the capture
        if done is None or done.get("bridge_margin_s", margin_s) != margin_s or (
                "bridge_margin_s" in done and not (r / "recorded" / f"{u}.h5").exists()):
            (r / "recorded" / f"{u}.h5").unlink(missing_ok=True)
            clean_utterance(lc.capture_c3d(u), lc.capture_wav(u), cfg=cfg, sheet=lc.capture_sheet(),
                            utterance=u, track_out=tp, audio_out=ap, qc_out=lr.qc(u))
        tr = Track.load(tp)
        # A frame with no face has no marker to fill from: the cleaning stage's fill there is no
        # measurement, so the database gets a straight line across it (capture.video.repair). The
        # figures compare with the cleaning stage's track as it was (R/recorded).
        # (bridge_capture_gaps: the workflow's normalise-articulation step bridges the same way)
        if margin_s is not None and "bridge_margin_s" not in tr.meta:
            bridged = bridge_capture_gaps(tr, read_c3d(lc.capture_c3d(u)).track.markers, margin_s=margin_s)
            if bridged is not tr:
                (r / "recorded").mkdir(exist_ok=True)
                tr.save(r / "recorded" / f"{u}.h5")
                bridged.save(tp)
        if not Path(lr.prosody(u)).exists():
            # no transcript (a clip of real2): recognized
            text = row.transcript if isinstance(row.transcript, str) and row.transcript.strip() else None
            align_file(ap, transcript=text, utterance=u, config=cfg,
                       phones=lr.phones(u), prosody=lr.prosody(u),
                       rate=tr.rate, n_frames=tr.n_frames)


def _recorded(r: Path, u: str) -> Path:
    """The cleaned recording of ``u`` (the cleaning stage's output, before any bridging)."""
    p = r / "recorded" / f"{u}.h5"
    return p if p.exists() else Path(Layout(r).track(u))


def _fold(r: Path, fold: Path, train: list[str], held: str | None, *, cfg: dict, sheet,
          speakers: dict[str, str], baselines: bool = True, refine_config: dict | None = None) -> None:
    """Motion model, graph, smoother and baselines from ``train`` into ``fold`` (cached).

    ``fold/tracks`` holds the held-out clip's recording (a link: it is never rescaled) and,
    while the fold is built, the training tracks the database is made of (with
    ``video.normalise_articulation`` each speaker scaled to the median articulation amplitude
    of the training speakers, :func:`~animepipe.capture.video.articulation.normalise_tracks`, as the
    workflow's ``normalise_articulation`` rule does);
    graph, motion model, smoother and both baselines all learn from those same tracks.
    ``baselines=False`` (the inner databases of the settings selection): no baselines, no tracks.
    With ``synthesis.refine`` on, an outer fold also gets the learned lip refinement
    (``models/refiner.npz``, :func:`animepipe.synthesis.refine.fit_refiner` on the same training tracks, leave
    one sentence out among them), its synthesis settings those of ``refine_config`` (the clip's
    chosen candidate), as the workflow's refine_fit rule would learn it for that database.
    """
    import json
    import shutil

    from animepipe.capture.video.articulation import normalise_tracks
    from animepipe.capture.video.corpus import VideoParams
    from animepipe.database.decompose import MotionModel
    from animepipe.database.graph import build_graph
    from animepipe.evaluation.baselines import save_baselines
    from animepipe.evaluation.heldout import fit_baselines
    from animepipe.speech.align import load_phones
    from animepipe.speech.prosody import load_prosody
    from animepipe.synthesis.params import SynthesisParams
    from animepipe.synthesis.refine_fit import fit_refiner
    from animepipe.synthesis.synthesize import fit_smoother
    from animepipe.track import Track

    vopts = VideoParams.from_config(cfg, whole=True)
    normalise = bool(vopts.normalise_articulation)
    rcfg = refine_config or cfg
    refine = baselines and bool(SynthesisParams.from_config(rcfg, whole=True).refine.enabled)
    stamp = json.dumps({"train": sorted(train), "held": held, "tracks": _track_stamp(r, train),
                        "recorded": _track_stamp(r, [held], recorded=True) if held else None,
                        "normalise_articulation": normalise, "rest_quantile": vopts.rest_quantile,
                        "refine": {"synthesis": rcfg["synthesis"]} if refine else None},
                       sort_keys=True, default=str)
    if (fold / "inputs.json").exists() and (fold / "inputs.json").read_text() == stamp:
        return
    fold.mkdir(parents=True, exist_ok=True)
    for sub in ("phones", "prosody", "audio"):
        link = fold / sub
        if not link.exists():
            os.symlink(os.path.relpath(r / sub, fold), link)
    tdir = Path(Layout(fold).tracks_dir)
    if tdir.is_symlink() or tdir.is_file():
        tdir.unlink()
    elif tdir.exists():
        shutil.rmtree(tdir)
    tdir.mkdir()
    if held:  # heldout_predictions reads the recording from here
        os.symlink(os.path.relpath(_recorded(r, held), tdir), tdir / f"{held}.h5")
    d = cfg["decompose"]
    lr, lf = Layout(r), Layout(fold)
    tracks = {u: Track.load(lr.track(u)) for u in train}
    Path(lf.db("model")).parent.mkdir(exist_ok=True)
    if normalise:  # the workflow's normalise-articulation step, on this fold's training clips
        norm, tracks = normalise_tracks(tracks, speakers=speakers,
                                        rest_quantile=float(vopts.rest_quantile))
        norm.save(lf.db("articulation"))
    for u, t in tracks.items() if baselines else ():  # the baselines read their training tracks here
        if normalise:
            t.save(tdir / f"{u}.h5")
        else:
            os.symlink(os.path.relpath(lr.track(u), tdir), tdir / f"{u}.h5")
    model = MotionModel(variance=d["variance"], seed=int(cfg["seed"]), max_ica_iter=d["max_ica_iter"],
                        ica_tol=d["ica_tol"], max_ica_frames=d["max_ica_frames"],
                        head_ica=d["head_ica"]).fit(list(tracks.values()))
    model.save(lf.db("model"))
    pros, rates = {}, {}
    for u in train:
        pros[u], rates[u] = load_prosody(lr.prosody(u))
    graph = build_graph(tracks=tracks, phones={u: load_phones(lr.phones(u)) for u in train},
                        prosody=pros, sheet=sheet, model=model, prosody_rate=rates,
                        min_candidates=cfg["graph"]["min_candidates"])
    graph.save(lf.graph_dir)
    fit_smoother(graph, config=cfg).save(lf.db("smoother"))
    Path(lf.db("refiner")).unlink(missing_ok=True)
    if baselines:
        mp, rr = fit_baselines(fold, train, config=cfg)
        save_baselines(lf.db("baselines"), mean_pose=mp, ridge=rr)
        if refine:
            fit_refiner(fold, sheet=sheet, config=rcfg, utterances=train, tracks_dir=tdir).save(
                lf.db("refiner"))
        for u in train:  # learned into the models now; 27 folds x 26 tracks would fill the disk
            (tdir / f"{u}.h5").unlink()
    (fold / "inputs.json").write_text(stamp)


def _track_stamp(r: Path, utts: list[str], *, recorded: bool = False) -> dict[str, list[float]]:
    """Size and modification time of each track: a fold built from other tracks is stale."""
    out = {}
    for u in sorted(utts):
        st = (_recorded(r, u) if recorded else Path(Layout(r).track(u))).stat()
        out[u] = [st.st_size, st.st_mtime_ns]
    return out


def _dist(track, a: str, b: str) -> np.ndarray:
    """Distance (mm) between two markers of a track per frame, shape (n_frames,)."""
    i, j = track.index([a, b])
    return np.linalg.norm(track.markers[:, i] - track.markers[:, j], axis=-1)


def _video_ratio(track, video_rate: float, n_video: int) -> np.ndarray:
    """Inner-lip gap over mouth width of a 120 Hz track at the video's frame times."""
    gap, width = _dist(track, "LIP_UI_0", "LIP_LI_0"), _dist(track, "LIP_CORNER_L", "LIP_CORNER_R")
    t = np.arange(n_video) / video_rate
    return np.interp(t, np.arange(track.n_frames) / track.rate, gap / width, right=np.nan)


def _with_synthesis(cfg: dict, overrides: dict) -> dict:
    """The config with ``overrides`` merged into its ``synthesis`` section (one level of dicts)."""
    syn = dict(cfg["synthesis"])
    for k, v in (overrides or {}).items():
        syn[k] = {**syn[k], **v} if isinstance(v, dict) and isinstance(syn.get(k), dict) else v
    return {**cfg, "synthesis": syn}


def _emotion_in(db, emotion: str) -> str | None:
    """The clip's emotion, or None (no preference) when the database has no node of it.

    CREMA-D gives one clip per emotion: left out, its emotion is absent from the database, and
    a preference for it can only be the search's fallback to every node, which None states.
    """
    return emotion if np.any(np.asarray(db.graph.emotion_) == emotion) else None


def _seen(cap: Path, u: str, n_frames: int) -> np.ndarray:
    """Frames (n_frames,) of the capture where the face was tracked (the only ground truth)."""
    from animepipe.io.c3d import read_c3d

    raw = read_c3d(cap / f"{u}.c3d").track.markers
    seen = np.zeros(n_frames, dtype=bool)
    seen[:min(len(raw), n_frames)] = np.isfinite(raw[:n_frames]).all(axis=(1, 2))
    return seen


def _lip_figures(rec, pred) -> tuple[float, float]:
    """(lip error over mouth width, mouth-opening r) of a prediction; ``rec`` NaN where not seen."""
    lips = rec.groups["lips"]
    width = float(np.nanmean(_dist(rec, "LIP_CORNER_L", "LIP_CORNER_R")))
    n = min(rec.n_frames, pred.n_frames)
    err = np.linalg.norm(rec.markers[:n, rec.index(lips)] - pred.markers[:n, pred.index(lips)], axis=-1)
    corr = _pearson(_dist(rec, "LIP_UI_0", "LIP_LI_0")[:n], _dist(pred, "LIP_UI_0", "LIP_LI_0")[:n])
    return float(np.nanmean(err) / width), corr


def selection_groups(utts: list[str], n_groups: int) -> list[list[str]]:
    """Clips dealt into ``n_groups`` groups (sorted by corpus and name, round robin)."""
    order = sorted(utts, key=lambda u: (u.split("_")[0], u))
    return [g for g in (order[i::n_groups] for i in range(n_groups)) if g]


def _select(inner: Path, r: Path, cap: Path, utts: list[str], *, cfg: dict, sheet, speakers: dict,
            emotion: dict, candidates: list[dict], n_groups: int) -> tuple[dict[str, int], dict]:
    """Pick a synthesis setting for every clip by cross-validation among the other clips only.

    The clips are dealt into groups. For each pair of groups (a, b) a database is built from
    every clip outside both, and the clips of a and of b are synthesized from it with every
    candidate. A clip of group g gets the candidate with the highest mean mouth-opening r over
    the clips of all other groups h, each synthesized from the database without g and h: neither
    the clip nor its group is ever in a database or a score its setting is chosen by.

    Returns
    -------
    choice : dict clip -> candidate index
    info : dict
        groups, inner mean r and lip error of each candidate per group.
    """
    import itertools
    import json

    from animepipe.audio import read_audio
    from animepipe.speech.align import load_phones
    from animepipe.synthesis.synthesize import Database, synthesize
    from animepipe.track import Track

    groups = selection_groups(utts, n_groups)
    key = json.dumps({"candidates": candidates, "synthesis": cfg["synthesis"], "graph": cfg["graph"],
                      "recorded": _track_stamp(r, utts, recorded=True)}, sort_keys=True, default=str)
    scores: dict[tuple[int, int], dict] = {}
    for a, b in itertools.combinations(range(len(groups)), 2):
        d = inner / f"g{a}-g{b}"
        train = [u for u in utts if u not in groups[a] and u not in groups[b]]
        _fold(r, d, train, None, cfg=cfg, sheet=sheet, speakers=speakers, baselines=False)
        cache = d / "scores.json"
        got = json.loads(cache.read_text()) if cache.exists() else {}
        stamp = (d / "inputs.json").read_text()
        if got.get("candidates") != key or got.get("db") != stamp:
            db = Database.load(d, config=cfg, emotion_maps=False, classifier=False, manifest=False)
            res = {}
            for u in groups[a] + groups[b]:
                rec = Track.load(_recorded(r, u))
                seen = _seen(cap, u, rec.n_frames)
                rec = rec.with_markers(np.where(seen[:, None, None], rec.markers, np.nan))
                audio = read_audio(Layout(r).audio(u))
                phones = load_phones(Layout(r).phones(u))
                emo = _emotion_in(db, emotion[u])
                res[u] = [list(_lip_figures(rec, synthesize(audio, db=db, phones=phones, emotion=emo,
                                                           config=_with_synthesis(cfg, c), name=u).track))
                          for c in candidates]
            got = {"candidates": key, "db": stamp, "scores": res}
            cache.write_text(json.dumps(got, sort_keys=True))
        scores[(a, b)] = got["scores"]
    choice, per_group = {}, []
    for g in range(len(groups)):
        vals = [scores[tuple(sorted((g, h)))][u] for h in range(len(groups)) if h != g for u in groups[h]]
        v = np.array(vals, dtype=np.float64)  # (clips, candidates, [err, corr])
        corr, err = np.nanmean(v[:, :, 1], axis=0), np.nanmean(v[:, :, 0], axis=0)
        best = int(np.argmax(corr))
        per_group.append({"clips": groups[g], "chosen": best,
                          "inner_mouth_open_corr": np.round(corr, 4).tolist(),
                          "inner_lip_error_over_mouth_width": np.round(err, 4).tolist()})
        choice.update({u: best for u in groups[g]})
    return choice, {"candidates": candidates, "groups": per_group}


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
    import json

    import pandas as pd

    from animepipe.audio import read_audio
    from animepipe.bench._util import workdir
    from animepipe.capture.sheet import read_sheet
    from animepipe.capture.video import mediapipe_available
    from animepipe.capture.video.corpus import VideoParams
    from animepipe.capture.video.landmarks import mouth_open_ratio
    from animepipe.config import load_config
    from animepipe.errors import InputError
    from animepipe.evaluation.baselines import load_baselines
    from animepipe.evaluation.heldout import heldout_predictions
    from animepipe.speech.align import load_phones
    from animepipe.synthesis.synthesize import Database, synthesize

    def json_key(c: dict) -> str:
        return json.dumps(c, sort_keys=True)

    if not mediapipe_available():
        raise InputError(None, "bench video needs mediapipe 0.10.14: pip install -e '.[video]'")
    real = Path(args.shared) / "real"
    missing = [c for c in CORPORA if not (real / c).is_dir()]
    if missing:
        raise InputError(real, f"real clips missing: {', '.join(missing)}")
    cfg = load_config(args.config)
    # Broadcast and webcam audio clips more than a studio microphone (GRID brbk7n: 0.3% of the
    # samples at full scale); the ingest check would reject the clip, so it is relaxed here.
    cfg = {**cfg, "clean": {**cfg["clean"], **CLEAN_OVERRIDES}}
    with workdir(args.workdir) as root:
        wd = root / "video"
        t0 = time.perf_counter()
        cap, clips = _capture(wd, real=real, cfg=cfg, quick=args.quick)
        t_track = time.perf_counter() - t0
        r = wd / ("R_quick" if args.quick else "R")
        _prepare(cap, r, cfg=cfg)
        t_prep = time.perf_counter() - t0 - t_track
        lc, lr = capture_layout(cap), Layout(r)
        sheet = read_sheet(lc.capture_sheet())
        utts = list(sheet["utterance"])
        emotion = dict(zip(sheet["utterance"], sheet["emotion"]))
        facts = {row["utterance"]: row for row in pd.read_csv(lc.speakers(), sep="\t").to_dict("records")}
        speakers = {u: str(f["speaker"]) for u, f in facts.items()}
        vopts = VideoParams.from_config(cfg, whole=True)
        candidates = [dict(c or {}) for c in (vopts.select or [{}])]
        ts0 = time.perf_counter()
        if len(candidates) > 1:
            inner = wd / ("select_quick" if args.quick else "select")
            choice, selection = _select(inner, r, cap, utts, cfg=cfg, sheet=sheet, speakers=speakers,
                                        emotion=emotion, candidates=candidates,
                                        n_groups=int(vopts.select_groups))
        else:
            choice, selection = {u: 0 for u in utts}, {"candidates": candidates}
        t_select = time.perf_counter() - ts0
        per: dict[str, dict] = {}
        t_syn = 0.0
        for u in utts:
            fold = wd / ("folds_quick" if args.quick else "folds") / u
            train = [v for v in utts if v != u]
            _fold(r, fold, train, u, cfg=cfg, sheet=sheet, speakers=speakers,
                  refine_config=_with_synthesis(cfg, candidates[choice[u]]))
            db = Database.load(fold, config=cfg, emotion_maps=False, classifier=False, manifest=False)
            mp, rr = load_baselines(Layout(fold).db("baselines"))
            audio = read_audio(lr.audio(u))
            ts = time.perf_counter()
            syn = synthesize(audio, db=db, phones=load_phones(lr.phones(u)),
                             emotion=_emotion_in(db, emotion[u]),
                             config=_with_synthesis(cfg, candidates[choice[u]]), name=u)
            t_syn += time.perf_counter() - ts
            rec, preds = heldout_predictions(fold, [u], mean_pose=mp, ridge=rr, model=db.model,
                                             synthesized={u: syn.track})
            # the recording is only known where the face was tracked: the cleaning stage's fill of
            # frames without a face is no ground truth, so those frames are left out of the figures
            rec = rec[u]
            seen = _seen(cap, u, rec.n_frames)
            rec = rec.with_markers(np.where(seen[:, None, None], rec.markers, np.nan))
            width = float(np.nanmean(_dist(rec, "LIP_CORNER_L", "LIP_CORNER_R")))
            with np.load(wd / "landmarks" / f"{u}.npz") as z:
                ratio_mp = mouth_open_ratio(z["landmarks"])
            vrate, nv = float(facts[u]["video_rate"]), len(ratio_mp)
            row = {"corpus": u.split("_")[0], "frames": rec.n_frames, "mouth_width_mm": width,
                   "loudness_corr_video": _pearson(_loudness(audio, vrate, nv), ratio_mp),
                   "synthesis_candidate": choice[u]}
            for method, key in METHODS:
                p = preds[method][u]
                err, corr = _lip_figures(rec, p)
                row[f"{key}lip_error_over_mouth_width"] = err
                row[f"{key}mouth_open_corr"] = corr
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
            "synthesis_selection": selection,
            "synthesis_chosen": {json_key(c): sum(choice[u] == k for u in utts)
                                 for k, c in enumerate(candidates)},
            "seconds_selection": round(t_select, 1),
            "seconds_synthesis": round(t_syn, 2),
            "seconds_total": round(time.perf_counter() - t0, 1),
            "quick": bool(args.quick),
        }
        pd.DataFrame([{"utterance": u, **per[u]} for u in utts]).to_csv(
            wd / ("per_clip_quick.tsv" if args.quick else "per_clip.tsv"), sep="\t", index=False,
            float_format="%.4f")
        return out
