"""``animepipe bench lipsync``: lip sync on real speech of unseen speakers, without a transcript (issue 22).

Every real talking-face clip of ``SHARED/real`` (GRID, LRS2, CREMA-D) and ``SHARED/real2/video``
(no transcripts) whose face is tracked in at least ``MIN_TRACKED`` of its frames becomes part of
one video capture (``bench video``'s machinery: MediaPipe landmarks cached per clip, cleaning,
bridging of frames without a face, per-speaker articulation normalisation in each database).
Every clip gets two phone tables: ``phones/`` (forced alignment of its transcript where it has
one, else recognized: what a database is built from) and ``phones_rec/`` (recognized without
the transcript, :mod:`animepipe.speech.recognize`: what a user without a transcript gives).

Folds are grouped by **speaker** (``K_FOLDS`` = 3 groups, speakers dealt largest first to the
lightest fold; LOSO is ~40 databases each with its lip refinement, too slow on 2 cores): a
clip is never synthesized from a database that holds its speaker. Conditions per held-out clip:
``no_transcript`` (recognized phones) and ``transcript`` (its forced alignment; clips with a
transcript only). Methods, all learned from the same fold's training clips:

- ``anime``: the graph search + the learned lip refinement (the workflow's synthesis);
- ``mean_pose``: the mean lip pose per (phone, emotion), with the condition's phones;
- ``acoustic_ridge``: ridge regression from MFCC (13) + RASTA-PLP at 120 Hz, +-10 taps of 5
  frames (+-0.42 s, about +-10 video frames) to the lip and upper-face components;
- ``refiner_without_graph``: :class:`~animepipe.synthesis.refine.LipRefiner` with the same
  features (phones, visemes, emotion, the same audio inputs: ``refine.audio_features`` and
  ``audio_norm``) but the synthesized lips held at zero.

Figures per clip, at the video's frame times against the raw MediaPipe inner-lip gap over mouth
width (landmarks 13-14 over 61-291; frames without a face left out): Pearson r at lag 0 and the
best r over lags -2..2 frames, the best lag (frames; **positive: the synthesized mouth is late**),
and the lip error over mouth width (120 Hz, lip markers, head coordinates). Means over clips with
a 95 % bootstrap interval over clips (:func:`bootstrap_ci`).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import pandas as pd

log = logging.getLogger(__name__)

CORPORA = ("grid", "lrs2", "cremad")


def real2_clips(folder: Path, *, cfg: dict, cache: Path, smallest: int | None = None) -> list:
    """The talking-face clips of ``real2/video`` (no transcripts), speakers from its ``clips.tsv``.

    Utterance ids ``real2_{source}_{stem}``, emotion neutral. The transcript is **recognized**
    (:func:`animepipe.speech.recognize.recognize_words`, cached in ``cache``: JSON clip ->
    words): the database aligns those words as it would a given transcript. A clip where
    nothing is recognized is left out. ``smallest``: only that many clips, the smallest files.
    """
    import json

    from animepipe.atomic import atomic_path
    from animepipe.capture.video.corpus import Clip, _safe
    from animepipe.io.video import _read_audio_stream, find_videos
    from animepipe.speech.recognize import recognize_words

    table = folder / "clips.tsv"
    spk = {}
    if table.exists():
        df = pd.read_csv(table, sep="\t", dtype=str, keep_default_na=False)
        spk = dict(zip(df["file"], df["speaker"]))
    words = json.loads(cache.read_text()) if cache.exists() else {}
    out = []
    paths = find_videos(folder)
    if smallest is not None:
        paths = sorted(sorted(paths, key=lambda p: p.stat().st_size)[:smallest])
    for p in paths:
        rel = p.relative_to(folder).as_posix()
        utt = f"real2_{_safe('_'.join(p.parent.relative_to(folder).parts))}_{_safe(p.stem)}"
        if utt not in words:
            got = _read_audio_stream(p, rate=16000)
            words[utt] = " ".join(w for w, *_ in recognize_words(got[0], config=cfg)) if got else ""
            cache.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(cache, suffix=".json") as tmp:
                Path(tmp).write_text(json.dumps(words, indent=1, sort_keys=True))
        if not words[utt].strip():
            log.warning("%s: no words recognized; left out", p)
            continue
        out.append(Clip(path=p, utterance=utt, sentence=utt, transcript=words[utt].lower(), emotion="neutral",
                        speaker=f"real2_{spk.get(rel, utt)}"))
    return out


def all_clips(shared: Path, *, cfg: dict, cache: Path, quick: bool = False) -> list:
    """Every real clip: GRID, LRS2, CREMA-D of ``shared/real`` and ``shared/real2/video``."""
    clips = _real_only(shared, cfg=cfg)
    if (shared / "real2" / "video").is_dir():
        clips += real2_clips(shared / "real2" / "video", cfg=cfg, cache=cache, smallest=6 if quick else None)
    return clips


def grid_speaker(utt: str) -> str:
    """GRID's clips carry no speaker in their names; ``id2_vcd_*`` is speaker 2 of GRID."""
    return "grid_s2" if "id2" in utt else "grid_shared"


MIN_TRACKED = 0.5
K_FOLDS = 3
MAX_LAG = 2
BOOTSTRAP = 2000
#: the defaults accept real broadcast speech (GRID brbk7n: 0.3 % of its samples at full scale is a
#: warning, clean.warn_clipped_share; rejected above clean.max_clipped_share, 1 %); one clip of
#: real2 (liveportrait driving d12) has 1.11 % at full scale: accepted here, a warning in its log
CLEAN_OVERRIDES: dict = {"max_clipped_share": 0.02}
METHODS = ("anime", "mean_pose", "acoustic_ridge", "refiner_without_graph")
CONDITIONS = ("no_transcript", "transcript")
GOALS = {"r0_no_transcript_grid_lrs2": 0.5, "mean_best_lag_frames_abs": 0.3}


def lagged_r(tracked: np.ndarray, synthesized: np.ndarray, *, max_lag: int = MAX_LAG) -> dict[int, float]:
    """Pearson r of ``tracked[t]`` with ``synthesized[t + k]`` for k in -max_lag..max_lag.

    Parameters
    ----------
    tracked, synthesized : ndarray, shape (n,)
        Two curves on the same frame clock (NaN: no value; left out pairwise).

    Returns
    -------
    dict lag (frames) -> r. A positive best lag: the synthesized curve is late.
    """
    from animepipe.bench.video import _pearson

    a, b = np.asarray(tracked, dtype=np.float64), np.asarray(synthesized, dtype=np.float64)
    n = min(len(a), len(b))
    out = {}
    for k in range(-max_lag, max_lag + 1):
        if k >= 0:
            out[k] = _pearson(a[:n - k], b[k:n])
        else:
            out[k] = _pearson(a[-k:n], b[:n + k])
    return out


def best_lag(rs: dict[int, float]) -> tuple[int, float]:
    """(lag, r) of the highest r (ties: the smallest |lag|); (0, nan) when none is finite."""
    ok = [(k, r) for k, r in rs.items() if np.isfinite(r)]
    if not ok:
        return 0, float("nan")
    return max(ok, key=lambda kr: (kr[1], -abs(kr[0])))


def bootstrap_ci(values, *, n_boot: int = BOOTSTRAP, seed: int = 0, level: float = 0.95) -> list[float]:
    """Percentile bootstrap interval of the mean over clips ([nan, nan] with fewer than 2 values)."""
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=np.float64)
    if len(v) < 2:
        return [float("nan"), float("nan")]
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), size=(n_boot, len(v)))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return [round(float(lo), 4), round(float(hi), 4)]


def paired_difference(per: dict, a: str, b: str, *, corpora=None) -> dict:
    """Mean per-clip difference ``a - b`` over the clips that have both, with its bootstrap interval.

    The method and a baseline are scored on the same clips, so the interval of their difference
    is much narrower than the two intervals of the means suggest (clip difficulty cancels).
    """
    d = [row[a] - row[b] for row in per.values()
         if a in row and b in row and (corpora is None or row["corpus"] in corpora)]
    d = [x for x in d if np.isfinite(x)]
    return {"mean": round(float(np.mean(d)), 4) if d else float("nan"), "ci95": bootstrap_ci(d)}


def speaker_folds(speakers: dict[str, str], *, k: int = K_FOLDS) -> list[list[str]]:
    """Clips in ``k`` folds with no speaker in two folds (largest speakers first, to the lightest fold)."""
    by: dict[str, list[str]] = {}
    for u, s in sorted(speakers.items()):
        by.setdefault(s, []).append(u)
    folds: list[list[str]] = [[] for _ in range(min(k, len(by)))]
    for s in sorted(by, key=lambda s: (-len(by[s]), s)):
        min(folds, key=len).extend(by[s])
    return [sorted(f) for f in folds]


def _mfcc(audio, *, rate: float, n_frames: int) -> np.ndarray:
    """13 MFCCs (n_frames, 13) of the mono audio, one per motion frame (25 ms windows)."""
    import librosa

    mono = audio.mono()
    x, sr = mono.samples.astype(np.float32), mono.rate
    hop = sr / rate
    m = librosa.feature.mfcc(y=x, sr=sr, n_mfcc=13, n_fft=int(2 ** np.ceil(np.log2(0.025 * sr))),
                             hop_length=max(1, int(round(hop))), center=True).T
    t = np.arange(n_frames) / rate
    src = np.arange(len(m)) * round(hop) / sr
    return np.stack([np.interp(t, src, m[:, j]) for j in range(m.shape[1])], axis=1)


def _acoustic(r: Path, u: str, *, rate: float, n_frames: int) -> np.ndarray:
    """MFCC + RASTA-PLP features (n_frames, 13 + n_coeffs) of clip ``u`` at the motion rate (cached)."""
    from animepipe.audio import read_audio
    from animepipe.database.graph import resample_curve
    from animepipe.layout import Layout
    from animepipe.speech.prosody import load_prosody

    p = r / "acoustic" / f"{u}.npy"
    if p.exists():
        x = np.load(p)
        if len(x) == n_frames:
            return x
    lr = Layout(r)
    pros, prate = load_prosody(lr.prosody(u))
    pros = resample_curve(pros, rate_from=prate, rate_to=rate, n_frames=n_frames)
    x = np.hstack([_mfcc(read_audio(lr.audio(u)), rate=rate, n_frames=n_frames), pros])
    p.parent.mkdir(exist_ok=True)
    np.save(p, x)
    return x


def _usable(clips: list, landmarks: Path, *, cfg: dict) -> tuple[list, dict]:
    """The clips whose face is found in at least MIN_TRACKED of their frames (tracking cached)."""
    from animepipe.capture.video.corpus import clip_landmarks
    from animepipe.capture.video.landmarks import mouth_open_ratio

    keep, dropped = [], {}
    for c in clips:
        p = landmarks / f"{c.utterance}.npz"
        if not p.exists():
            lm, _ = clip_landmarks(c.path, cache=p, config=cfg)
            del _
        with np.load(p) as z:
            share = float(np.isfinite(mouth_open_ratio(z["landmarks"])).mean())
        if share >= MIN_TRACKED:
            keep.append(c)
        else:
            dropped[c.utterance] = round(share, 3)
            log.warning("%s: face found in %.0f %% of the frames; left out", c.utterance, 100 * share)
    return keep, dropped


def _align_all(cap: Path, r: Path, *, cfg: dict) -> dict[str, float]:
    """``phones_rec/{u}.parquet``: every clip's phones recognized without its transcript (cached).

    Clips without a transcript were recognized by ``_prepare`` already (their ``phones/``).
    Returns the seconds recognition took per clip (cached runs: nan).
    """
    import shutil

    from animepipe.capture.sheet import read_sheet
    from animepipe.layout import Layout
    from animepipe.speech.align import align_file

    lr, out = Layout(r), {}
    (r / "phones_rec").mkdir(exist_ok=True)
    for row in read_sheet(capture_layout_sheet(cap)).itertuples(index=False):
        u, dst = row.utterance, r / "phones_rec" / f"{row.utterance}.parquet"
        if dst.exists():
            out[u] = float("nan")
            continue
        t = time.perf_counter()
        if u.startswith("real2_"):  # its sheet transcript is the recognized words
            shutil.copyfile(lr.phones(u), dst)
        else:
            align_file(lr.audio(u), transcript=None, utterance=u, config=cfg, phones=dst)
        out[u] = time.perf_counter() - t
    return out


def capture_layout_sheet(cap: Path) -> str:
    from animepipe.layout import capture_layout

    return capture_layout(cap).capture_sheet()


def _speech_phones(table: pd.DataFrame) -> list[str]:
    from animepipe.bench.align import _speech

    return _speech(table)


def _per_ver(r: Path, utts: list[str]) -> dict:
    """Phone and viseme error rates of recognition against the forced alignment (clips with a transcript)."""
    from animepipe.bench.align import edit_distance
    from animepipe.layout import Layout
    from animepipe.speech.align import load_phones
    from animepipe.vocab import PHONE_TO_VISEME, normalize_phone

    lr = Layout(r)
    e = n = ev = 0
    for u in utts:
        ref, hyp = (_speech_phones(load_phones(p)) for p in (lr.phones(u), r / "phones_rec" / f"{u}.parquet"))
        e, n = e + edit_distance(ref, hyp), n + len(ref)
        vis = [[PHONE_TO_VISEME.get(normalize_phone(x), x) for x in s] for s in (ref, hyp)]
        ev += edit_distance(*vis)
    return {"per": round(e / n, 4) if n else float("nan"), "ver": round(ev / n, 4) if n else float("nan"),
            "per_clips": len(utts), "per_reference_phones": n}


def _tracks_for(r: Path, train: list[str], *, speakers: dict, cfg: dict) -> dict:
    """The training tracks as the fold's database learns them (articulation normalised per speaker)."""
    from animepipe.capture.video.articulation import normalise_tracks
    from animepipe.capture.video.corpus import VideoParams
    from animepipe.layout import Layout
    from animepipe.track import Track

    v = VideoParams.from_config(cfg, whole=True)
    tracks = {u: Track.load(Layout(r).track(u)) for u in train}
    if v.normalise_articulation:
        _, tracks = normalise_tracks(tracks, speakers=speakers, rest_quantile=float(v.rest_quantile))
    return tracks


def _labels(phones: pd.DataFrame, *, n: int, rate: float, cfg: dict):
    from animepipe.synthesis.params import SynthesisParams
    from animepipe.synthesis.refine import frame_labels
    from animepipe.synthesis.synthesize import segment

    gap = SynthesisParams.from_config(cfg, whole=True).min_gap_s
    table = segment(phones, n_frames=n, rate=rate, min_gap_s=gap)
    return frame_labels(table, n)


def _fit_fold_baselines(r: Path, train: list[str], *, model, tracks: dict, emotion: dict, cfg: dict):
    """The acoustic ridge and the refiner without the graph, from the fold's training tracks."""
    from animepipe.audio import read_audio
    from animepipe.evaluation.baselines import RidgeBaseline
    from animepipe.evaluation.heldout import interp_gaps
    from animepipe.layout import Layout
    from animepipe.speech.align import load_phones
    from animepipe.synthesis.params import SynthesisParams
    from animepipe.synthesis.refine import LipRefiner, Sample, audio_features

    lr = Layout(r)
    ropts = SynthesisParams.from_config(cfg, whole=True).refine
    feats, coeffs, samples = [], [], []
    for u in train:
        t = tracks[u]
        x = _acoustic(r, u, rate=t.rate, n_frames=t.n_frames)
        c = model.transform(t)
        feats.append(x)
        coeffs.append({g: interp_gaps(v) for g, v in c.items()})
        lips = c["lips"]
        phone, viseme = _labels(load_phones(lr.phones(u)), n=len(lips), rate=t.rate, cfg=cfg)
        emo = emotion[u] if emotion[u] in EMOTIONS_OK else None
        # the same audio inputs as the method's refinement (refine.audio_features, audio_norm)
        aud = audio_features(x[:, 13:], audio=read_audio(lr.audio(u)), rate=t.rate,
                             features=ropts.audio_features, norm=ropts.audio_norm)
        samples.append(Sample(synthesized=np.zeros_like(lips), recorded=lips, phone=phone, viseme=viseme,
                              emotion=emo, group=u, prosody=aud))
    ridge = RidgeBaseline(context=10, stride=5).fit(feats, coeffs, groups=("lips", "upper"))
    refiner = LipRefiner.from_config(cfg, rate=float(tracks[train[0]].rate)).fit(samples)
    # its fallback, "the synthesized lips as they are", would be a constant mouth here: the
    # baseline is the regression itself (penalty and audio window still chosen by cross-validation)
    refiner.identity_ = False
    return ridge, refiner


from animepipe.vocab import EMOTIONS as EMOTIONS_OK  # noqa: E402


def _fold_dbs(wd: Path, r: Path, folds: list[list[str]], *, cfg, sheet, speakers, tag: str,
              fraction: float = 1.0, seed: int = 0):
    """(held-out clips, fold folder, training clips) per fold; ``fraction`` of the training clips."""
    from animepipe.bench.video import _fold

    utts = sorted(u for f in folds for u in f)
    rng = np.random.default_rng(seed)
    for i, held in enumerate(folds):
        train = [u for u in utts if u not in held]
        if fraction < 1:
            train = sorted(rng.choice(train, size=max(2, int(round(fraction * len(train)))), replace=False))
        fold = wd / f"folds_{tag}" / f"f{i}"
        _fold(r, fold, train, None, cfg=cfg, sheet=sheet, speakers=speakers, refine_config=cfg)
        yield held, fold, train


def _clip_figures(ratio_mp: np.ndarray, pred, rec, *, vrate: float) -> dict:
    """r at lag 0, best r within +-MAX_LAG video frames, its lag, lip error over mouth width."""
    from animepipe.bench.video import _lip_figures, _video_ratio

    rs = lagged_r(ratio_mp, _video_ratio(pred, vrate, len(ratio_mp)))
    lag, rb = best_lag(rs)
    err, _ = _lip_figures(rec, pred)
    return {"r0": rs[0], "rbest2": rb, "lag": float(lag), "lip_error": err}


def _clip_figures_ratio(ratio_mp: np.ndarray, pred, *, vrate: float) -> dict:
    """r at lag 0, best r within +-MAX_LAG video frames and its lag (a track of any marker set
    with the inner-lip and corner markers: the demo databases' simulated face)."""
    from animepipe.bench.video import _video_ratio

    rs = lagged_r(ratio_mp, _video_ratio(pred, vrate, len(ratio_mp)))
    lag, rb = best_lag(rs)
    return {"r0": rs[0], "rbest2": rb, "lag": float(lag)}


def _demo_figures(per: dict, tables: dict, *, utts: list[str]) -> dict:
    """The JSON keys of the demo-database conditions (:mod:`animepipe.bench._demo_db`)."""
    from animepipe.bench._demo_db import AUDIO_VARIANTS, demo_utterances
    from animepipe.capture.simulate.corpus import plan_rows

    gl = ("grid", "lrs2")
    out: dict = {}
    for key, cond in (("demo_db", "no_transcript"), ("demo_db", "transcript"),
                      ("demo_db_speaker_variety", "no_transcript"), ("demo_db_speaker_variety", "transcript"),
                      ("demo_db_uncalibrated", "no_transcript"),
                      *((f"demo_db_{v}", "no_transcript") for v in AUDIO_VARIANTS)):
        for fig in ("r0", "rbest2"):
            _put(out, f"{key}_{fig}_{cond}", _summary(per, f"{key}_{cond}_{fig}"))
            _put(out, f"{key}_{fig}_{cond}_grid_lrs2", _summary(per, f"{key}_{cond}_{fig}", corpora=gl))
        out[f"{key}_mean_best_lag_frames_{cond}"] = _summary(per, f"{key}_{cond}_lag", ci=False)["mean"]
        out[f"{key}_clips_{cond}"] = _summary(per, f"{key}_{cond}_r0", ci=False)["clips"]
        out[f"{key}_seconds_per_clip_{cond}"] = _summary(per, f"{key}_{cond}_seconds", ci=False)["mean"]
    unc = out["demo_db_uncalibrated_r0_no_transcript"]
    out["demo_db_calibrated_over_uncalibrated_r0_no_transcript"] = (
        round(out["demo_db_r0_no_transcript"] / unc, 3) if unc and np.isfinite(unc) and unc > 0 else None)
    _put(out, "demo_db_minus_uncalibrated_r0_no_transcript",
         paired_difference(per, "demo_db_no_transcript_r0", "demo_db_uncalibrated_no_transcript_r0"))
    _put(out, "demo_db_speaker_variety_minus_demo_db_r0_no_transcript",
         paired_difference(per, "demo_db_speaker_variety_no_transcript_r0", "demo_db_no_transcript_r0"))
    for v in AUDIO_VARIANTS:
        _put(out, f"demo_db_{v}_minus_demo_db_r0_no_transcript",
             paired_difference(per, f"demo_db_{v}_no_transcript_r0", "demo_db_no_transcript_r0"))
    sentence = {r["utterance"]: r["sentence"] for r in plan_rows("demo")}
    chosen = demo_utterances()
    n, n_s = len(chosen), len({sentence[u] for u in chosen})
    out["demo_db_sentences"] = n_s
    out["demo_db_utterances"] = n
    out["demo_db_note"] = (f"reduced demo corpus: {n} of the demo preset's 120 train utterances ({n_s} "
                           "sentences: first takes, neutral or the sentence's turn of the other emotions); "
                           "articulation calibrated per fold on the "
                           "other folds' speakers, said by one simulated speaker (demo_db_speaker_variety_*: "
                           "8 speakers drawn from the real spread); synthesized without an emotion "
                           "preference")
    keep = ("clips", "speakers", "mean_r", "simulator_mean_r", "simulator_mean_r_hand", "lead_s",
            "theta_scale", "anticipation")
    out["demo_db_fold_tables"] = {str(i): {k: t[k] for k in keep} for i, t in tables.items()}
    out["demo_db_goals"] = {"calibrated_over_uncalibrated": 2.0, "demo_db_r0_transcript_grid_lrs2": 0.45}
    return out


def _evaluate(wd: Path, r: Path, cap: Path, folds, *, cfg, sheet, speakers, emotion, has_text,
              facts, tag: str, fraction: float = 1.0, methods=METHODS, conditions=CONDITIONS) -> dict:
    """Per clip, condition and method: the figures of :func:`_clip_figures` and seconds."""
    from animepipe.audio import read_audio
    from animepipe.bench.video import _emotion_in, _recorded, _seen, _with_synthesis
    from animepipe.capture.video.landmarks import mouth_open_ratio
    from animepipe.evaluation.baselines import load_baselines
    from animepipe.layout import Layout
    from animepipe.speech.align import load_phones
    from animepipe.synthesis.synthesize import Database, synthesize
    from animepipe.track import Track

    lr, per = Layout(r), {}
    for held, fold, train in _fold_dbs(wd, r, folds, cfg=cfg, sheet=sheet, speakers=speakers, tag=tag,
                                       fraction=fraction):
        db = Database.load(fold, config=cfg, emotion_maps=False, classifier=False, manifest=False)
        mp, _ = load_baselines(Layout(fold).db("baselines"))
        extra = set(methods) & {"acoustic_ridge", "refiner_without_graph"}
        if extra:
            tracks = _tracks_for(r, train, speakers=speakers, cfg=cfg)
            ridge, ref0 = _fit_fold_baselines(r, train, model=db.model, tracks=tracks, emotion=emotion,
                                              cfg=cfg)
        for u in held:
            rec = Track.load(_recorded(r, u))  # the cleaning stage's track, before any bridging
            seen = _seen(cap, u, rec.n_frames)
            rec = rec.with_markers(np.where(seen[:, None, None], rec.markers, np.nan))
            with np.load(wd / "landmarks" / f"{u}.npz") as z:
                ratio_mp = mouth_open_ratio(z["landmarks"])
            vrate = float(facts[u]["video_rate"])
            audio = read_audio(lr.audio(u))
            emo = _emotion_in(db, emotion[u])
            tmpl = Track(rec.markers[:1], rec.rate, rec.names, rec.groups, rec.units, meta={})
            x = _acoustic(r, u, rate=rec.rate, n_frames=rec.n_frames) if extra else None
            row = {"corpus": u.split("_")[0], "speaker": speakers[u]}
            for cond in conditions:
                if cond == "transcript" and not has_text[u]:
                    continue
                phones = load_phones(lr.phones(u) if cond == "transcript"
                                     else r / "phones_rec" / f"{u}.parquet")
                for m in methods:
                    t0 = time.perf_counter()
                    if m == "anime":
                        pred = synthesize(audio, db=db, phones=phones, emotion=emo,
                                          config=_with_synthesis(cfg, {}), name=u).track
                    elif m == "mean_pose":
                        pred = mp.predict(phones, n_frames=rec.n_frames, rate=rec.rate)
                    elif m == "acoustic_ridge":
                        if cond == "transcript":  # no phones: the same prediction in both conditions
                            continue
                        pred = db.model.inverse_transform(ridge.predict(x), template=tmpl)
                    else:
                        k = ref0.n_components_
                        phone, viseme = _labels(phones, n=rec.n_frames, rate=rec.rate, cfg=cfg)
                        lips = ref0.predict(np.zeros((rec.n_frames, k)), phone, viseme,
                                            emo if emo in EMOTIONS_OK else None,
                                            ref0.audio(x[:, 13:], audio=audio))
                        up = db.model.transform(tmpl)["upper"]
                        pred = db.model.inverse_transform(
                            {"lips": lips, "upper": np.zeros((rec.n_frames, up.shape[1]))}, template=tmpl)
                    sec = time.perf_counter() - t0
                    for key, v in _clip_figures(ratio_mp, pred, rec, vrate=vrate).items():
                        row[f"{m}_{cond}_{key}"] = v
                    row[f"{m}_{cond}_seconds"] = sec
            per[u] = row
            log.info("%s %s: %s", tag, u, {k: round(v, 3) for k, v in row.items() if isinstance(v, float)})
    return per


def _summary(per: dict, key: str, *, corpora=None, ci: bool = True) -> dict:
    vals = [row[key] for row in per.values() if key in row and (corpora is None or row["corpus"] in corpora)]
    vals = [v for v in vals if np.isfinite(v)]
    out = {"mean": round(float(np.mean(vals)), 4) if vals else float("nan"), "clips": len(vals)}
    if ci:
        out["ci95"] = bootstrap_ci(vals)
    return out


def _put(out: dict, key: str, s: dict) -> None:
    """``out[key]`` the mean, ``out[key + "_ci95"]`` its interval."""
    out[key], out[f"{key}_ci95"] = s["mean"], s["ci95"]


def prepare_real(shared: Path, wd: Path, *, cfg: dict, quick: bool = False,
                 corpora: tuple[str, ...] | None = None) -> tuple[Path, Path, dict, float]:
    """Track, capture, clean and align the real clips into ``wd`` (every step cached).

    ``wd/landmarks/{u}.npz`` (MediaPipe), the video capture ``wd/capture[_quick|_<corpora>]``,
    ``wd/R[...]``: cleaned tracks, audio and ``phones/`` (forced alignment of the transcript,
    else recognized). ``corpora``: only those of ``grid, lrs2, cremad, real2`` (a subset:
    capture and R folders of their own). Returns (capture folder, R folder, clips left out
    for want of a face, seconds of clip discovery and tracking).
    """
    from animepipe.bench.video import _prepare
    from animepipe.capture.video.corpus import build_capture
    from animepipe.layout import capture_layout

    t0 = time.perf_counter()
    cfg = {**cfg, "clean": {**cfg["clean"], **CLEAN_OVERRIDES}}
    want = corpora or (*CORPORA, "real2")
    if "real2" in want:
        clips = all_clips(shared, cfg=cfg, cache=wd / "real2_recognized_words.json", quick=quick)
    else:  # no recognition of real2's clips
        clips = _real_only(shared, cfg=cfg)
    clips = [c for c in clips if c.utterance.split("_")[0] in want]
    if quick:  # 2 clips of each real corpus, the 6 smallest files of real2
        pick = [c for k in CORPORA for c in [c for c in clips if c.utterance.startswith(k + "_")][:2]]
        clips = pick + [c for c in clips if c.utterance.startswith("real2_")]
    clips, dropped = _usable(clips, wd / "landmarks", cfg=cfg)
    t_track = time.perf_counter() - t0
    suffix = "_quick" if quick else ("" if corpora is None else "_" + "_".join(corpora))
    cap = wd / f"capture{suffix}"
    if not Path(capture_layout(cap).capture_sheet()).exists():
        build_capture(clips, cap, config={**cfg, "video": {**cfg.get("video", {}), "heldout_every": 0}},
                      cache_dir=wd / "landmarks")
    r = wd / f"R{suffix}"
    _prepare(cap, r, cfg=cfg)  # phones/: forced alignment of the transcript, else recognized
    return cap, r, dropped, t_track


def _real_only(shared: Path, *, cfg: dict) -> list:
    """The clips of ``shared/real`` (GRID, LRS2, CREMA-D), GRID's speakers set."""
    from animepipe.capture.video.corpus import discover_clips

    clips = [c for c in discover_clips(shared / "real", config=cfg) if c.utterance.split("_")[0] in CORPORA]
    for c in clips:
        if c.utterance.startswith("grid_"):
            c.speaker = grid_speaker(c.utterance)
    return clips


def run(args) -> dict:
    import json

    from animepipe.bench._util import workdir
    from animepipe.capture.sheet import read_sheet
    from animepipe.capture.video import mediapipe_available
    from animepipe.config import load_config
    from animepipe.errors import InputError
    from animepipe.layout import capture_layout

    if not mediapipe_available():
        raise InputError(None, "bench lipsync needs mediapipe 0.10.14: pip install -e '.[video]'")
    shared = Path(args.shared)
    if not (shared / "real").is_dir():
        raise InputError(shared / "real", "real clips missing")
    cfg = load_config(args.config)
    cfg = {**cfg, "clean": {**cfg["clean"], **CLEAN_OVERRIDES}}
    with workdir(args.workdir) as root:
        wd = root / "lipsync"
        t0 = time.perf_counter()
        cap, r, dropped, t_track = prepare_real(shared, wd, cfg=cfg, quick=args.quick)
        rec_seconds = _align_all(cap, r, cfg=cfg)
        t_prep = time.perf_counter() - t0 - t_track
        sheet = read_sheet(capture_layout(cap).capture_sheet())
        utts = list(sheet["utterance"])
        # real2's sheet transcripts are recognized words: no known transcript
        has_text = {u: not u.startswith("real2_") for u in utts}
        emotion = dict(zip(sheet["utterance"], sheet["emotion"]))
        facts = {row["utterance"]: row for row in
                 pd.read_csv(capture_layout(cap).speakers(), sep="\t").to_dict("records")}
        speakers = {u: str(facts[u]["speaker"]) for u in utts}
        folds = speaker_folds(speakers)
        tag = "quick" if args.quick else "full"
        part = getattr(args, "part", "all")
        demo: dict = {}
        t_demo = time.perf_counter()
        if part in ("all", "demo"):
            from animepipe.bench._demo_db import evaluate_demo

            per_demo, tables = evaluate_demo(wd, r, folds, cfg=cfg, speakers=speakers, has_text=has_text,
                                             facts=facts, figures=_clip_figures_ratio)
            pd.DataFrame([{"utterance": u, **per_demo[u]} for u in utts if u in per_demo]).to_csv(
                wd / f"per_clip_demo_{tag}.tsv", sep="\t", index=False, float_format="%.4f")
            demo = _demo_figures(per_demo, tables, utts=utts)
            demo["seconds_demo_db"] = round(time.perf_counter() - t_demo, 1)
            if part == "demo":
                out = {"clips": len(utts), "clips_with_transcript": sum(has_text.values()),
                       "speakers": len(set(speakers.values())),
                       "folds": f"{len(folds)} folds grouped by speaker",
                       "left_out_no_face": dropped, **demo, "quick": bool(args.quick),
                       "seconds_total": round(time.perf_counter() - t0, 1)}
                (wd / f"figures_demo_{tag}.json").write_text(json.dumps(out, indent=1, default=str))
                return out
        per = _evaluate(wd, r, cap, folds, cfg=cfg, sheet=sheet, speakers=speakers, emotion=emotion,
                        has_text=has_text, facts=facts, tag=tag)
        t_eval = time.perf_counter() - t0 - t_track - t_prep - demo.get("seconds_demo_db", 0.0)
        pd.DataFrame([{"utterance": u, **per[u]} for u in utts]).to_csv(
            wd / f"per_clip_{tag}.tsv", sep="\t", index=False, float_format="%.4f")
        gl = ("grid", "lrs2")
        out: dict = {"clips": len(utts),
                     "clips_by_corpus": {k: sum(per[u]["corpus"] == k for u in utts)
                                         for k in (*CORPORA, "real2")},
                     "clips_with_transcript": sum(has_text.values()), "speakers": len(set(speakers.values())),
                     "folds": f"{len(folds)} folds grouped by speaker", "left_out_no_face": dropped}
        for cond in CONDITIONS:
            s = _summary(per, f"anime_{cond}_r0")
            out[f"r0_{cond}"], out[f"r0_{cond}_ci95"] = s["mean"], s["ci95"]
            s = _summary(per, f"anime_{cond}_rbest2")
            out[f"rbest2_{cond}"], out[f"rbest2_{cond}_ci95"] = s["mean"], s["ci95"]
            s = _summary(per, f"anime_{cond}_r0", corpora=gl)
            out[f"r0_{cond}_grid_lrs2"], out[f"r0_{cond}_grid_lrs2_ci95"] = s["mean"], s["ci95"]
            s = _summary(per, f"anime_{cond}_rbest2", corpora=gl)
            out[f"rbest2_{cond}_grid_lrs2"], out[f"rbest2_{cond}_grid_lrs2_ci95"] = s["mean"], s["ci95"]
            out[f"clips_{cond}"] = s["clips"] if cond == "transcript" else len(utts)
            lag = _summary(per, f"anime_{cond}_lag")
            _put(out, f"mean_best_lag_frames_{cond}", lag)
            out[f"lip_error_over_mouth_width_{cond}"] = _summary(per, f"anime_{cond}_lip_error")["mean"]
            out[f"seconds_per_clip_{cond}"] = _summary(per, f"anime_{cond}_seconds", ci=False)["mean"]
        # timing (cause 2): per corpus and per method, so a delay of the recordings themselves
        # (every method late or early alike) is told apart from one of the synthesis
        out["mean_best_lag_frames_by_corpus"] = {
            m: {k: _summary(per, f"{m}_no_transcript_lag", corpora=(k,), ci=False)["mean"]
                for k in (*CORPORA, "real2")} for m in METHODS}
        out["mean_best_lag_frames"] = out["mean_best_lag_frames_no_transcript"]
        out["mean_best_lag_frames_ci95"] = out["mean_best_lag_frames_no_transcript_ci95"]
        for m in METHODS[1:]:
            for cond in CONDITIONS:
                if m == "acoustic_ridge" and cond == "transcript":
                    continue
                for fig in ("r0", "rbest2"):
                    s = _summary(per, f"{m}_{cond}_{fig}")
                    _put(out, f"baseline_{m}_{fig}_{cond}", s)
                s = _summary(per, f"{m}_{cond}_r0", corpora=gl)
                out[f"baseline_{m}_r0_{cond}_grid_lrs2"] = s["mean"]
                out[f"baseline_{m}_r0_{cond}_grid_lrs2_ci95"] = s["ci95"]
                out[f"baseline_{m}_mean_best_lag_frames_{cond}"] = _summary(per, f"{m}_{cond}_lag")["mean"]
                out[f"baseline_{m}_lip_error_over_mouth_width_{cond}"] = _summary(
                    per, f"{m}_{cond}_lip_error", ci=False)["mean"]
                out[f"baseline_{m}_seconds_per_clip_{cond}"] = _summary(per, f"{m}_{cond}_seconds")["mean"]
        for m in METHODS[1:]:  # the method minus each baseline, clip by clip
            for cond in CONDITIONS:
                other = f"{m}_no_transcript_r0" if m == "acoustic_ridge" else f"{m}_{cond}_r0"
                _put(out, f"anime_minus_{m}_r0_{cond}", paired_difference(per, f"anime_{cond}_r0", other))
                _put(out, f"anime_minus_{m}_r0_{cond}_grid_lrs2",
                     paired_difference(per, f"anime_{cond}_r0", other, corpora=gl))
        out.update(_per_ver(r, [u for u in utts if has_text[u]]))
        rs = [v for v in rec_seconds.values() if np.isfinite(v)]
        out["seconds_recognition_per_clip"] = round(float(np.mean(rs)), 2) if rs else None
        out["clean_overrides"] = CLEAN_OVERRIDES
        out["goals"] = GOALS
        out["lag_sign"] = "positive: synthesized mouth later than the video"
        out["seconds_tracking"] = round(t_track, 1)
        out["seconds_capture_clean_align"] = round(t_prep, 1)
        out["seconds_evaluation"] = round(t_eval, 1)
        out.update(demo)
        out["quick"] = bool(args.quick)
        # written before the learning curve (its 10 smaller databases take a while)
        (wd / f"figures_{tag}.json").write_text(json.dumps(out, indent=1, default=str))
        curve = {"100": out["r0_no_transcript"]}
        sizes = {"100": len(utts) - min(len(f) for f in folds)}
        for frac in (0.5, 0.25):
            sub = _evaluate(wd, r, cap, folds, cfg=cfg, sheet=sheet, speakers=speakers, emotion=emotion,
                            has_text=has_text, facts=facts, tag=f"{tag}_{int(frac * 100)}", fraction=frac,
                            methods=("anime",), conditions=("no_transcript",))
            curve[str(int(frac * 100))] = _summary(sub, "anime_no_transcript_r0", ci=False)["mean"]
            sizes[str(int(frac * 100))] = max(2, int(round(frac * sizes["100"])))
        out["learning_curve_r0_no_transcript"] = {k: curve[k] for k in ("25", "50", "100") if k in curve}
        out["learning_curve_training_clips_about"] = sizes
        out["seconds_total"] = round(time.perf_counter() - t0, 1)
        (wd / f"figures_{tag}.json").write_text(json.dumps(out, indent=1, default=str))
        return out
