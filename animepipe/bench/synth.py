"""``animepipe bench synth``: lip-sync quality on held-out speech and search speed (issue 6).

Quality (the ``demo`` preset; ``--quick``: ``tiny``): the demo session is simulated and every
utterance goes through the real stages (``clean_utterance``, ``align_file`` with the session
transcript, ``MotionModel``, ``build_graph``); the smoother and both baselines are fitted on
the training utterances; each held-out utterance is synthesized from its audio, phonemes and
sheet emotion exactly as the workflow's ``synthesize_heldout`` rule does, and compared with
its cleaned recording: ``lip_rmse_mm``, ``lve_mm``, ``mouth_open_corr``, ``upper_dyn_dev``
and the two baselines' lip RMSE. Ablations on the same data (``lip_rmse_mm_<label>``):
``paper_settings`` (DTW warp, whole-segment blends, equation 2 without extensions, one
path from the wanted emotion's nodes, no refinement), ``no_refine`` (the learned lip
refinement off, :mod:`animepipe.synthesis.refine`), ``no_average`` (the single searched path),
``no_cross_emotion`` (the wanted emotion's nodes only), ``single_emotion_average_3``,
``context_weight_30`` (the coarticulation context term, off in the config), ``dtw_warp``,
``whole_segment_blend``, ``no_silence_position``, ``marker_jump_cost``,
``duration_weight_10`` (extensions the config leaves off, for their held-out effect),
``no_blend``, ``no_smooth``; and ``oracle_selection_lip_rmse_mm`` (``_no_blend_``): per phoneme
the candidate closest to the recording itself in lip-marker space, the floor of any node
selection among the wanted emotion's nodes (the paper's candidates; one node per phoneme, no
averaging). Everything is cached in ``--workdir``.

Speed (the ``paper`` preset's graph, built from the simulator's truth as ``bench graph``
does, and shared with it in the same ``--workdir``): a 10 s utterance made of held-out paper
utterances (audio concatenated, truth phone times shifted) is synthesized with the exact and
the windowed search; ``search_seconds_10s`` is search + post-processing (time-warping,
blending, smoothing, back to markers), scaled to 10 s of speech, best of three;
``exact_over_windowed_cost`` is the mean ratio of total cost (equation 2, no extensions) over
several held-out utterances; ``peak_rss_mb`` is the peak memory of the process that loads the graph and
synthesizes. Goals: lip RMSE <= 0.6 x baseline (i) and <= 0.8 x baseline (ii); <= 1 s per
10 s of speech; <= 2048 MB.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

log = logging.getLogger(__name__)

GOALS = {
    "lip_rmse_over_mean_pose": 0.6,
    "lip_rmse_over_ridge": 0.8,
    "search_seconds_10s": 1.0,
    "peak_rss_mb": 2048.0,
}


# ------------------------------------------------------------------ the demo database
def build_demo_db(root: Path, *, cfg: dict, config_path: str, preset: str) -> tuple[Path, dict]:
    """Simulate a session and run it through clean, align, decompose, graph (cached in ``root``)."""
    import pandas as pd

    from animepipe.capture.sheet import read_sheet
    from animepipe.capture.simulate import simulate_session
    from animepipe.database.decompose import MotionModel
    from animepipe.database.graph import build_graph
    from animepipe.layout import Layout
    from animepipe.speech.align import align_file
    from animepipe.speech.prosody import load_prosody
    from animepipe.track import Track

    seed = int(cfg["seed"])
    # capture.articulation (issue 23): the calibrated simulator's session is cached apart
    articulation = cfg.get("capture", {}).get("articulation", "hand")
    variety = bool(cfg.get("capture", {}).get("speaker_variety", False)) and articulation != "hand"
    name = f"{preset}-{seed}" + ("" if articulation == "hand" else f"-{articulation}")
    name += "-speakers" if variety else ""
    capture = root / name / "capture"
    r = root / name / "R"
    lay = Layout(r, capture_folder=capture)
    t0 = time.perf_counter()
    if not Path(lay.capture_sheet()).exists():
        simulate_session(capture, preset=preset, seed=seed, threads=2, articulation=articulation,
                         speaker_variety=variety)
    sheet = read_sheet(lay.capture_sheet())
    try:
        from animepipe.capture.clean.job import clean_utterance
    except ImportError:  # pragma: no cover - the clean stage is part of the package
        clean_utterance = None
    source = {
        "capture": f"animepipe.capture.simulate preset {preset}, seed {seed}"
                   + ("" if articulation == "hand" else f", articulation {articulation}"),
        "tracks": "clean stage (clean_utterance)"
        if clean_utterance
        else "simulator truth (head coordinates)",
        "phones": "align stage (align_file, pocketsphinx forced alignment of the transcript)",
        "prosody": "align stage (RASTA-PLP)",
    }
    for row in sheet.itertuples(index=False):
        u = row.utterance
        track_p, audio_p = Path(lay.track(u)), Path(lay.audio(u))
        if not track_p.exists():
            if clean_utterance is not None:
                clean_utterance(
                    lay.capture_c3d(u),
                    lay.capture_wav(u),
                    cfg=cfg,
                    sheet=lay.capture_sheet(),
                    utterance=u,
                    track_out=track_p,
                    audio_out=audio_p,
                    qc_out=lay.qc(u),
                )
            else:  # pragma: no cover
                from animepipe.audio import read_audio, write_wav

                Track.load(lay.truth(u, "head.h5")).save(track_p)
                write_wav(audio_p, read_audio(lay.capture_wav(u)).mono().resample(16000))
        if not Path(lay.prosody(u)).exists():
            tr = Track.load(track_p)
            align_file(
                audio_p,
                transcript=row.transcript,
                utterance=u,
                config=cfg,
                phones=lay.phones(u),
                textgrid=lay.phones(u, "TextGrid"),
                prosody=lay.prosody(u),
                rate=tr.rate,
                n_frames=tr.n_frames,
            )
    train = list(sheet.loc[sheet["split"] == "train", "utterance"])
    if not Path(lay.db("curves")).exists():
        from animepipe.speech.align import load_phones

        d = cfg["decompose"]
        tracks = {u: Track.load(lay.track(u)) for u in train}
        model = MotionModel(
            variance=d["variance"],
            seed=seed,
            max_ica_iter=d["max_ica_iter"],
            ica_tol=d["ica_tol"],
            max_ica_frames=d["max_ica_frames"],
            head_ica=d["head_ica"],
        ).fit(list(tracks.values()))
        model.save(lay.db("model"))
        phones = {u: load_phones(lay.phones(u)) for u in train}
        pros, rates = {}, {}
        for u in train:
            pros[u], rates[u] = load_prosody(lay.prosody(u))
        build_graph(
            tracks=tracks,
            phones=phones,
            prosody=pros,
            sheet=sheet,
            model=model,
            prosody_rate=rates,
            min_candidates=cfg["graph"]["min_candidates"],
        ).save(lay.graph_dir)
    source["build_seconds"] = round(time.perf_counter() - t0, 1)
    del pd
    return r, source


def heldout_figures(r: Path, *, cfg: dict) -> dict:
    """Smoother, baselines, held-out synthesis and the regression table (the workflow's rules)."""
    from animepipe.audio import read_audio
    from animepipe.capture.sheet import read_sheet
    from animepipe.database.graph import AnimeGraph
    from animepipe.evaluation.baselines import save_baselines
    from animepipe.evaluation.heldout import (
        BASELINE_PREFIXES,
        OVERALL,
        config_mouth,
        fit_baselines,
        heldout_predictions,
        heldout_table,
        summary_metrics,
    )
    from animepipe.layout import Layout
    from animepipe.speech.align import load_phones
    from animepipe.synthesis.params import SynthesisParams
    from animepipe.synthesis.refine_fit import fit_refiner
    from animepipe.synthesis.synthesize import Database, fit_smoother, synthesize, write_synthesis

    lay = Layout(r, capture_folder=r.parent / "capture")  # as database() lays them out
    sheet = read_sheet(lay.capture_sheet())
    train = list(sheet.loc[sheet["split"] == "train", "utterance"])
    heldout = list(sheet.loc[sheet["split"] == "heldout", "utterance"])
    fit_smoother(AnimeGraph.load(lay.graph_dir), config=cfg).save(lay.db("smoother"))
    mp, rr = fit_baselines(r, train, config=cfg)
    save_baselines(lay.db("baselines"), mean_pose=mp, ridge=rr)
    refiner = None
    if SynthesisParams.from_config(cfg, whole=True).refine.enabled:
        t_ref = time.perf_counter()
        refiner = fit_refiner(r, sheet=sheet, config=cfg)
        refiner.save(lay.db("refiner"))
        t_ref = time.perf_counter() - t_ref
    else:
        Path(lay.db("refiner")).unlink(missing_ok=True)
    db = Database.load(r, config=cfg, manifest=False)
    emotion = dict(zip(sheet["utterance"], sheet["emotion"]))
    seconds, n_jumps, n_phones = 0.0, 0, 0
    for u in heldout:
        audio = read_audio(lay.audio(u))
        t0 = time.perf_counter()
        syn = synthesize(
            audio,
            db=db,
            phones=load_phones(lay.phones(u)),
            emotion=emotion[u],
            config=cfg,
            name=u,
        )
        seconds += time.perf_counter() - t0
        n_jumps += int(syn.meta["cost"]["n_jumps"])
        n_phones += len(syn.meta["path"])
        write_synthesis(lay.clip_dir(f"heldout-{u}"), syn, audio=audio)
    recorded, preds = heldout_predictions(r, heldout, mean_pose=mp, ridge=rr, model=db.model)
    table = heldout_table(recorded, preds, mouth=config_mouth(cfg))
    Path(lay.regression("heldout.tsv")).parent.mkdir(exist_ok=True)
    table.to_csv(lay.regression("heldout.tsv"), sep="\t", index=False, float_format="%.4f")
    m = summary_metrics(table, baselines=BASELINE_PREFIXES)
    out = {k: round(v, 4) for k, v in m.items()}

    def overall_lip_rmse(tracks: dict) -> float:
        """The overall lip RMSE (mm) of other held-out motions, on the same mouth pair."""
        t = heldout_table(recorded, {"anime": tracks}, mouth=tuple(table.attrs["mouth"]))
        return round(float(t.loc[t["utterance"] == OVERALL, "lip_rmse_mm"].iloc[0]), 4)

    # Ablations on the same data: what each step and each extension is worth.
    paper_search = {"jump_metric": "ica", "duration_weight": 0.0, "silence_weight": 0.0,
                    "context_weight": 0.0, "emotion_weight": 0.0}
    variants = {
        "paper_settings": {"warp": "dtw", "blend_window_s": None, "search": paper_search,
                           "cross_emotion": False, "average_n": 1, "refine": False},
        "no_refine": {"refine": False},
        "no_average": {"average_n": 1},
        "no_cross_emotion": {"cross_emotion": False, "search": {"emotion_weight": 0.0}},
        "single_emotion_average_3": {"cross_emotion": False, "average_n": 3,
                                     "search": {"emotion_weight": 0.0}},
        "context_weight_30": {"search": {"context_weight": 30.0}},
        "dtw_warp": {"warp": "dtw"},
        "whole_segment_blend": {"blend_window_s": None},
        "no_silence_position": {"search": {"silence_weight": 0.0}},
        "marker_jump_cost": {"search": {"jump_metric": "marker"}},
        "duration_weight_10": {"search": {"duration_weight": 10.0}},
        "no_blend": {"blend": False},
        "no_smooth": {"smooth": False},
    }
    for label, change in variants.items():
        syn_cfg = {**cfg["synthesis"], **change}
        syn_cfg["search"] = {**cfg["synthesis"].get("search", {}), **change.get("search", {})}
        c = {**cfg, "synthesis": syn_cfg}
        alt = {}
        for u in heldout:
            audio = read_audio(lay.audio(u))
            ph = load_phones(lay.phones(u))
            alt[u] = synthesize(audio, db=db, phones=ph, emotion=emotion[u], config=c, name=u).track
        out[f"lip_rmse_mm_{label}"] = overall_lip_rmse(alt)
    # The floor of node selection on this database: per phoneme, the candidate whose (uniformly
    # time-scaled) lip motion is closest to the recording; no search can beat it by choice alone.
    no_blend = {**cfg, "synthesis": {**cfg["synthesis"], "blend": False}}
    floors = {
        key: {
            u: oracle_track(db, read_audio(lay.audio(u)),
                            load_phones(lay.phones(u)), recorded[u],
                            emotion=emotion[u], config=conf)
            for u in heldout
        }
        for key, conf in (("oracle_selection_lip_rmse_mm", cfg),
                          ("oracle_selection_no_blend_lip_rmse_mm", no_blend))
    }
    for key, tracks in floors.items():
        out[key] = overall_lip_rmse(tracks)
    out.update(
        {
            "heldout_utterances": len(heldout),
            "train_utterances": len(train),
            "graph_nodes": len(db.graph),
            "heldout_jumps_per_phone": round(n_jumps / max(n_phones, 1), 3),
            "heldout_synthesis_seconds": round(seconds, 2),
            "ridge_alpha": rr.alpha_,
            **({"refine_alpha": refiner.alpha_, "refine_cv_rmse_mm": refiner.cv_rmse_,
                "refine_fit_seconds": round(t_ref, 1)} if refiner is not None else {}),
            "mouth_pair": list(table.attrs.get("mouth", [])),
        }
    )
    return out


def oracle_track(db, audio, phones, recorded, *, emotion: str, config: dict):
    """Motion from the per-phoneme candidates closest to the recording (an upper bound, not a method).

    Candidates are the search's (``graph.candidates``); each is scaled uniformly to its phoneme's
    frames and compared with the recorded lips in marker space (the ICA differences mapped
    through the mixing matrix, so the choice minimises the lip-marker error the figures report);
    the chosen nodes then go through the config's post-processing with uniform scaling
    (blending as configured, smoothing).
    """
    import numpy as np

    from animepipe.speech.prosody import prosody_features
    from animepipe.synthesis.params import SynthesisParams
    from animepipe.synthesis.postprocess import apply_warp, linear_path, stitch
    from animepipe.synthesis.synthesize import segment
    from animepipe.track import interp_gaps

    g = db.graph
    n_frames = int(round(audio.duration * g.rate))
    table = segment(phones, n_frames=n_frames, rate=g.rate)
    feats = prosody_features(audio.mono(), frame_rate=g.rate, n_frames=n_frames, config=config)
    truth = interp_gaps(db.model.transform(recorded)["lips"])
    truth = np.concatenate([truth, np.repeat(truth[-1:], max(0, n_frames - len(truth)), axis=0)])[:n_frames]
    mixing = np.asarray(db.model.groups_["lips"].mixing_)
    path = []
    for s, e, p in zip(table["start_frame"], table["end_frame"], table["phone"]):
        errs = []
        cands = g.candidates(p, emotion)
        for c in cands:
            m = g.motion(int(c), "lips")
            w = apply_warp(m, linear_path(int(e - s), m.shape[0]), int(e - s))
            errs.append(float(np.sum(((w - truth[s:e]) @ mixing.T) ** 2)))
        path.append(int(cands[int(np.argmin(errs))]))
    targets = [feats[s:e] for s, e in zip(table["start_frame"], table["end_frame"])]
    opts = SynthesisParams.from_config(config, whole=True)
    window = opts.blend_window_s
    st = stitch(
        g,
        path,
        targets,
        groups=g.groups,
        examples=bool(opts.examples),
        blend=bool(opts.blend),
        warp="linear",
        blend_frames=None if window is None else max(1, int(round(window * g.rate))),
    )
    curves = db.smoother.transform(st.curves)
    return db.model.inverse_transform({k: curves[k] for k in g.groups}, template=db.template)


# ------------------------------------------------------------------ the paper graph
def paper_graph(root: Path, *, cfg: dict, config_path: str, quick: bool) -> tuple[Path, Path]:
    """The paper preset's graph (simulator truth), as ``bench graph`` builds it, cached in ``root``."""
    from animepipe.bench.graph import _corpus, measure

    sim = _corpus(root, seed=int(cfg["seed"]), quick=quick)
    out = root / ("out_quick" if quick else "out")
    if not (out / "graph" / "curves.h5").exists():
        out.mkdir(parents=True, exist_ok=True)
        pros = root / ("prosody_quick" if quick else "prosody")
        measure(sim, pros, out, seed=int(cfg["seed"]), config=config_path)
    return sim, out


def _long_input(sim: Path, heldout: list[str], *, seconds: float):
    """Held-out utterances back to back until ``seconds`` of speech: (Audio, phones DataFrame)."""
    import numpy as np
    import pandas as pd

    from animepipe.audio import Audio, read_audio
    from animepipe.layout import capture_layout

    cap = capture_layout(sim)
    chunks, tables, t = [], [], 0.0
    for u in heldout:
        a = read_audio(cap.capture_wav(u)).mono().resample(16000)
        ph = pd.read_csv(cap.truth(u, "phones.tsv"), sep="\t", keep_default_na=False)
        ph = ph.assign(start=ph["start"] + t, end=ph["end"] + t)
        chunks.append(a.samples)
        tables.append(ph)
        t += a.duration
        if t >= seconds:
            break
    return Audio(np.concatenate(chunks), 16000), pd.concat(tables, ignore_index=True)


def measure_speed(sim: Path, out: Path, *, config_path: str, n_cost: int = 8) -> dict:
    """Speed and cost figures in this process (run it in a fresh one for its peak memory)."""
    import numpy as np

    from animepipe.bench._util import peak_rss_mb
    from animepipe.capture.sheet import read_sheet
    from animepipe.config import load_config
    from animepipe.database.decompose import MotionModel
    from animepipe.database.graph import AnimeGraph
    from animepipe.layout import capture_layout
    from animepipe.synthesis.synthesize import Database, _template, fit_smoother, synthesize

    cfg = load_config(config_path)
    t0 = time.perf_counter()
    graph = AnimeGraph.load(out / "graph")
    model = MotionModel.load(out / "pca_ica.npz")
    load_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    smoother = fit_smoother(graph, config=cfg)
    smoother_s = time.perf_counter() - t0
    db = Database(graph=graph, model=model, smoother=smoother, template=_template(model, cfg))
    sheet = read_sheet(capture_layout(sim).capture_sheet())
    held = sheet.loc[sheet["split"] == "heldout"]
    if held.empty:  # a --quick subset may hold no held-out utterance: use the last ones
        held = sheet.iloc[::-1]
    audio, phones = _long_input(sim, list(held["utterance"]), seconds=10.0)
    emotion = str(held["emotion"].iloc[0])

    def run(method: str) -> tuple[float, float, dict]:
        c = {
            **cfg,
            "synthesis": {**cfg["synthesis"], "search": {**cfg["synthesis"]["search"], "method": method}},
        }
        best, syn, post = None, None, None
        for _ in range(3):
            syn = synthesize(audio, db=db, phones=phones, emotion=emotion, config=c)
            t = syn.timings
            s = t["search"] + t["post-processing"] + t["markers"]
            if best is None or s < best:
                best, post = s, t["post-processing"] + t["markers"]
        syn.meta["post_seconds"] = post
        return best, syn.timings["prosody"], syn.meta

    scale = 10.0 / audio.duration
    exact_s, prosody_s, exact_meta = run("exact")
    win_s, _, win_meta = run("windowed")
    ratios = []
    from animepipe.database.graph import phone_curves
    from animepipe.speech.prosody import prosody_features
    from animepipe.synthesis.search import search

    sopts = cfg["synthesis"]["search"]
    for u, emo in list(zip(held["utterance"], held["emotion"]))[:n_cost]:
        a, ph = _long_input(sim, [u], seconds=0.0)
        feats = prosody_features(a, frame_rate=graph.rate)
        curves = phone_curves(ph, feats, rate=graph.rate)
        kw = {"weights": tuple(sopts["weights"]), "lookahead": int(sopts["lookahead"])}
        ex = search(graph, phones=list(ph["phone"]), prosody=curves, emotion=emo, method="exact", **kw)
        wi = search(graph, phones=list(ph["phone"]), prosody=curves, emotion=emo, method="windowed", **kw)
        ratios.append(ex.cost / wi.cost if wi.cost > 0 else 1.0)
    return {
        "search_seconds_10s": round(exact_s * scale, 4),
        "search_seconds_10s_windowed": round(win_s * scale, 4),
        "postprocess_seconds_10s": round(exact_meta["post_seconds"] * scale, 4),
        "exact_over_windowed_cost": round(float(np.mean(ratios)), 4),
        "exact_over_windowed_cost_max": round(float(np.max(ratios)), 4),
        "cost_utterances": len(ratios),
        "speed_input_seconds": round(audio.duration, 2),
        "speed_input_phones": len(exact_meta["path"]),
        "speed_jumps_exact": exact_meta["cost"]["n_jumps"],
        "speed_jumps_windowed": win_meta["cost"]["n_jumps"],
        "prosody_seconds_10s": round(prosody_s * scale, 4),
        "paper_graph_nodes": len(graph),
        "paper_graph_load_seconds": round(load_s, 3),
        "smoother_fit_seconds": round(smoother_s, 3),
        "peak_rss_mb": round(peak_rss_mb(), 1),
    }


def run(args) -> dict:
    from animepipe.bench._util import workdir
    from animepipe.config import load_config

    logging.getLogger("animepipe").setLevel(logging.WARNING)
    cfg = load_config(args.config)
    figures: dict = {}
    with workdir(args.workdir) as root:
        preset = "tiny" if args.quick else "demo"
        r, source = build_demo_db(root / "synth", cfg=cfg, config_path=args.config, preset=preset)
        figures.update(heldout_figures(r, cfg=cfg))
        figures["quality_preset"] = preset
        figures["source"] = source
        sim, out = paper_graph(root, cfg=cfg, config_path=args.config, quick=bool(args.quick))
        env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "2"))
        code = (
            "import json, sys; from pathlib import Path; from animepipe.bench.synth import measure_speed; "
            "print(json.dumps(measure_speed(Path(sys.argv[1]), Path(sys.argv[2]), config_path=sys.argv[3])))"
        )
        proc = subprocess.run(
            [sys.executable, "-c", code, str(sim), str(out), str(args.config)],
            capture_output=True,
            text=True,
            env=env,
            check=False,
        )
        if proc.returncode != 0:
            raise RuntimeError(f"synth speed benchmark failed:\n{proc.stderr[-4000:]}")
        figures.update(json.loads(proc.stdout.strip().splitlines()[-1]))
    figures["speed_preset"] = "paper" + (" (first 120 utterances, --quick)" if args.quick else "")
    figures["speed_source"] = (
        "paper graph from simulator truth (truth/{utt}.head.h5, truth phone times), "
        "as `bench graph`; 10 s input = held-out paper utterances back to back"
    )
    figures["lip_rmse_over_mean_pose"] = round(
        figures["lip_rmse_mm"] / figures["baseline_mean_pose_lip_rmse_mm"], 4
    )
    figures["lip_rmse_over_ridge"] = round(figures["lip_rmse_mm"] / figures["baseline_ridge_lip_rmse_mm"], 4)
    figures["goals"] = GOALS
    figures["meets_goals"] = all(figures[k] <= v for k, v in GOALS.items())
    return figures


# ------------------------------------------------------------------ leave-one-sentence-out (model selection)
def loso_lip_rmse(r: Path, variants: dict, *, every: int = 1, baseline: bool = True) -> dict:
    """Leave-one-sentence-out lip RMSE (mm) of synthesis settings on the TRAINING utterances of R.

    For every ``every``-th training sentence: the graph without that sentence's nodes, each of its
    takes synthesized from its audio, phonemes and emotion with each variant (a dict merged into
    the config's ``synthesis`` section, ``search`` merged too) and compared with its cleaned
    recording; with ``baseline`` the mean-pose baseline fitted without the sentence as well.
    How the synthesis extensions were chosen (never on the held-out utterances).
    """
    import numpy as np

    from animepipe.audio import read_audio
    from animepipe.capture.sheet import read_sheet
    from animepipe.config import load_config
    from animepipe.database.graph import without_nodes
    from animepipe.evaluation.baselines import MeanPoseBaseline
    from animepipe.layout import Layout
    from animepipe.speech.align import load_phones
    from animepipe.synthesis.synthesize import Database, synthesize
    from animepipe.track import Track

    lay = Layout(r)  # a workflow's results folder
    cfg = load_config(lay.config)
    sheet = read_sheet(lay.capture_sheet())
    train = sheet[sheet["split"] == "train"]
    # the refinement was learned from every training sentence: it would have seen the left-out one
    db = Database.load(r, config=cfg, emotion_maps=False, classifier=False, refiner_model=False,
                       manifest=False)
    data = {u: (read_audio(lay.audio(u)), load_phones(lay.phones(u)), Track.load(lay.track(u)))
            for u in train["utterance"]}
    emotion = dict(zip(train["utterance"], train["emotion"]))
    lips = db.template.groups["lips"]
    acc = {k: [0.0, 0] for k in [*variants, *(["mean_pose"] if baseline else [])]}

    def add(key, rec, pred):
        n = min(rec.n_frames, pred.n_frames)
        d = np.linalg.norm(rec.markers[:n, rec.index(lips)] - pred.markers[:n, pred.index(lips)], axis=-1)
        ok = np.isfinite(d)
        acc[key][0] += float(np.sum(d[ok] ** 2))
        acc[key][1] += int(ok.sum())

    confs = {}
    for k, change in variants.items():
        syn = {**cfg["synthesis"], **{a: b for a, b in change.items() if a != "search"}}
        syn["search"] = {**cfg["synthesis"].get("search", {}), **change.get("search", {})}
        confs[k] = {**cfg, "synthesis": syn}
    sentence = db.graph.nodes["sentence"].to_numpy()
    for s in sorted(train["sentence"].unique())[::every]:
        sub = Database(graph=without_nodes(db.graph, sentence == s), model=db.model, smoother=db.smoother,
                       template=db.template)
        utts = list(train.loc[train["sentence"] == s, "utterance"])
        if baseline:
            rest = [u for u in train["utterance"] if u not in utts]
            mp = MeanPoseBaseline().fit([data[u][2] for u in rest], [data[u][1] for u in rest])
        for u in utts:
            audio, ph, rec = data[u]
            for k, c in confs.items():
                add(k, rec, synthesize(audio, db=sub, phones=ph, emotion=emotion[u], config=c, name=u).track)
            if baseline:
                add("mean_pose", rec, mp.predict(ph, n_frames=rec.n_frames, rate=rec.rate))
    return {k: round(float(np.sqrt(a / max(n, 1))), 4) for k, (a, n) in acc.items()}


if __name__ == "__main__":  # python -m animepipe.bench.synth R '{"label": {...}, ...}' [every]
    logging.getLogger("animepipe").setLevel(logging.ERROR)
    print(json.dumps(loso_lip_rmse(Path(sys.argv[1]), json.loads(sys.argv[2]),
                                   every=int(sys.argv[3]) if len(sys.argv) > 3 else 1)))
