"""``animepipe bench graph``: build and load the Anime Graph of the ``paper`` preset (issue 5).

Figures: ``nodes``, ``pca_components_lips`` (and upper), ``build_seconds`` (reading the clean
tracks, alignments and prosody, PCA + FastICA, node table and curves, writing them),
``load_seconds`` (``AnimeGraph.load``, warm page cache, best of three), ``peak_rss_mb`` (of the
process that builds and loads). Goals: build <= 120 s, load <= 1 s, peak <= 4096 MB.

Inputs: producing clean tracks and alignments for the paper's 1326 utterances through the clean
and align stages takes long, so this benchmark uses the simulator's truth instead:
``truth/{utt}.head.h5`` (clean markers in head coordinates with the head transforms) and
``truth/{utt}.phones.tsv`` (the synthesiser's phone times), plus RASTA-PLP prosody of each
``{utt}.wav`` from :mod:`animepipe.speech.prosody` at the motion rate. The ``source`` field says so.
The simulated corpus and the prosody are cached in ``--workdir`` (``paper/`` there); only
the training utterances (``split == train``) go into the model and the graph. ``--quick``:
the first 120 utterances of the paper plan.

Also, for the search (issue 6): ``search_seconds_exact`` / ``search_seconds_windowed`` (the
search alone, no post-processing, emotion neutral, lookahead 4) for at least 10 s of held-out
speech (truth phones, prosody of the audio), and ``exact_over_windowed_cost``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

GOALS = {"build_seconds": 120.0, "load_seconds": 1.0, "peak_rss_mb": 4096.0}
SOURCE = ("simulator truth: truth/{utt}.head.h5 (clean head-coordinate markers + head transforms) "
          "and truth/{utt}.phones.tsv (phone times), "
          "prosody = animepipe.speech.prosody RASTA-PLP of {utt}.wav; "
          "not the clean/align stages")


def _corpus(root: Path, *, seed: int, quick: bool) -> Path:
    """The simulated paper session with prosody, cached under ``root``."""
    from animepipe.capture.simulate import simulate_session
    from animepipe.layout import capture_layout

    sim = root / ("paper_quick" if quick else "paper")
    if not Path(capture_layout(sim).capture_sheet()).exists():
        simulate_session(sim, preset="paper", seed=seed, threads=2, limit=120 if quick else None)
    pros = root / ("prosody_quick" if quick else "prosody")
    done = pros / "done.json"
    if not done.exists():
        _prosody(sim, pros)
        done.write_text(json.dumps({"utterances": len(list(pros.glob("*.h5")))}))
    return sim


def _prosody(sim: Path, out: Path) -> None:
    from animepipe.audio import read_audio
    from animepipe.capture.sheet import read_sheet
    from animepipe.layout import capture_layout
    from animepipe.speech.prosody import prosody_features, save_prosody
    from animepipe.track import Track

    cap = capture_layout(sim)
    sheet = read_sheet(cap.capture_sheet())
    for utt in sheet.loc[sheet["split"] == "train", "utterance"]:
        p = out / f"{utt}.h5"
        if p.exists():
            continue
        track = Track.load(cap.truth(utt, "head.h5"))
        feats = prosody_features(read_audio(cap.capture_wav(utt)), frame_rate=track.rate,
                                 n_frames=track.n_frames)
        save_prosody(p, feats, track.rate)


def measure(sim: Path, pros: Path, out: Path, *, seed: int, config: str | None) -> dict:
    """Build (timed from reading the inputs to the written graph), then load; this process only."""
    import numpy as np
    import pandas as pd

    from animepipe.bench._util import peak_rss_mb
    from animepipe.capture.sheet import read_sheet
    from animepipe.config import load_config
    from animepipe.database.decompose import MotionModel
    from animepipe.database.graph import AnimeGraph, build_graph
    from animepipe.layout import capture_layout
    from animepipe.speech.prosody import load_prosody
    from animepipe.track import Track

    cfg = load_config(config) if config else load_config()
    dopts = cfg["decompose"]
    t0 = time.perf_counter()
    cap = capture_layout(sim)
    sheet = read_sheet(cap.capture_sheet())
    train = list(sheet.loc[sheet["split"] == "train", "utterance"])
    tracks = {u: Track.load(cap.truth(u, "head.h5")) for u in train}
    phones = {u: pd.read_csv(cap.truth(u, "phones.tsv"), sep="\t", keep_default_na=False)
              for u in train}
    prosody, rates = {}, {}
    for u in train:
        prosody[u], rates[u] = load_prosody(pros / f"{u}.h5")
    t_read = time.perf_counter()
    model = MotionModel(variance=dopts["variance"], seed=seed, max_ica_iter=dopts["max_ica_iter"],
                        ica_tol=dopts["ica_tol"], max_ica_frames=dopts["max_ica_frames"],
                        head_ica=dopts["head_ica"]).fit(list(tracks.values()))
    model.save(out / "pca_ica.npz")
    t_fit = time.perf_counter()
    graph = build_graph(tracks=tracks, phones=phones, prosody=prosody, sheet=sheet, model=model,
                        prosody_rate=rates, min_candidates=cfg["graph"]["min_candidates"])
    t_graph = time.perf_counter()
    graph.save(out / "graph")
    t_save = time.perf_counter()
    n_frames = int(sum(t.n_frames for t in tracks.values()))
    del tracks, graph
    loads = []
    for _ in range(3):
        a = time.perf_counter()
        g = AnimeGraph.load(out / "graph")
        loads.append(time.perf_counter() - a)
    per_phone = g.nodes["phone"].value_counts()
    search_figures = _search_timing(g, sim, sheet)
    return {
        "nodes": len(g),
        "utterances": len(train),
        "frames": n_frames,
        "pca_components_lips": model.groups_["lips"].n_components_,
        "pca_components_upper": model.groups_["upper"].n_components_,
        "variance_kept_lips": round(float(np.sum(model.groups_["lips"].explained_variance_ratio_)), 4),
        "build_seconds": round(t_save - t0, 3),
        "read_seconds": round(t_read - t0, 3),
        "fit_seconds": round(t_fit - t_read, 3),
        "graph_seconds": round(t_graph - t_fit, 3),
        "save_seconds": round(t_save - t_graph, 3),
        "load_seconds": round(min(loads), 3),
        "load_seconds_first": round(loads[0], 3),
        "graph_mb": round(sum(f.stat().st_size for f in (out / "graph").iterdir()) / 2**20, 1),
        "phones": int(len(per_phone)),
        "max_nodes_per_phone": int(per_phone.max()),
        **search_figures,
        "peak_rss_mb": round(peak_rss_mb(), 1),
    }


def _search_timing(graph, sim: Path, sheet) -> dict:
    """Search alone (no post-processing) for >= 10 s of held-out speech, both methods."""
    import logging

    import pandas as pd

    from animepipe.audio import read_audio
    from animepipe.database.graph import phone_curves
    from animepipe.layout import capture_layout
    from animepipe.speech.prosody import prosody_features
    from animepipe.synthesis.search import search

    cap = capture_layout(sim)
    held = list(sheet.loc[sheet["split"] == "heldout", "utterance"])
    phones, curves, seconds = [], [], 0.0
    for u in held:
        ph = pd.read_csv(cap.truth(u, "phones.tsv"), sep="\t", keep_default_na=False)
        feats = prosody_features(read_audio(cap.capture_wav(u)), frame_rate=graph.rate)
        phones += list(ph["phone"])
        curves += phone_curves(ph, feats, rate=graph.rate)
        seconds += float(ph["end"].max())
        if seconds >= 10.0:
            break
    if not phones:
        return {}
    logging.getLogger("animepipe.database.graph").setLevel(logging.ERROR)  # viseme fallbacks are expected
    search(graph, phones=phones[:3], prosody=curves[:3], emotion="neutral")  # compile / warm up
    out = {"search_input_seconds": round(seconds, 2), "search_input_phones": len(phones)}
    results = {}
    for method in ("exact", "windowed"):
        t0 = time.perf_counter()
        results[method] = search(graph, phones=phones, prosody=curves, emotion="neutral", method=method,
                                 lookahead=4)
        out[f"search_seconds_{method}"] = round(time.perf_counter() - t0, 3)
    out["search_cost_exact"] = round(results["exact"].cost, 3)
    out["search_cost_windowed"] = round(results["windowed"].cost, 3)
    out["exact_over_windowed_cost"] = round(results["exact"].cost / results["windowed"].cost, 4)
    return out


def run(args) -> dict:
    from animepipe.bench._util import workdir
    from animepipe.config import load_config

    cfg = load_config(args.config)
    with workdir(args.workdir) as root:
        t0 = time.perf_counter()
        sim = _corpus(root, seed=int(cfg["seed"]), quick=bool(args.quick))
        prep = time.perf_counter() - t0
        pros = root / ("prosody_quick" if args.quick else "prosody")
        out = root / ("out_quick" if args.quick else "out")
        out.mkdir(parents=True, exist_ok=True)
        # A fresh process, so that peak memory is the build's and load's alone.
        env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "2"))
        code = ("import json, sys; from pathlib import Path; from animepipe.bench.graph import measure; "
                "print(json.dumps(measure(Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3]), "
                "seed=int(sys.argv[4]), config=sys.argv[5])))")
        proc = subprocess.run([sys.executable, "-c", code, str(sim), str(pros), str(out), str(cfg["seed"]),
                               str(args.config)], capture_output=True, text=True, env=env, check=False)
        if proc.returncode != 0:
            raise RuntimeError(f"graph benchmark failed:\n{proc.stderr[-4000:]}")
        figures = json.loads(proc.stdout.strip().splitlines()[-1])
    figures["preset"] = "paper" + (" (first 120 utterances, --quick)" if args.quick else "")
    figures["source"] = SOURCE
    figures["prepare_seconds"] = round(prep, 1)
    figures["goals"] = GOALS
    figures["meets_goals"] = all(figures[k] <= v for k, v in GOALS.items())
    return figures
