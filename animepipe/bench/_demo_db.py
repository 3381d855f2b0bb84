"""``bench lipsync``'s demo-database conditions (issue 23): real speech through simulated databases.

Per speaker fold of ``bench lipsync`` (the same folds): the articulation is calibrated
(:func:`animepipe.capture.simulate.calibrate.fit`) on the tracked clips of every speaker
*outside* the fold, a reduced demo session is simulated with that table (47 of the demo
preset's 120 train utterances, 41 sentences, :func:`demo_utterances`;
``demo_db_sentences`` in the JSON),
cleaned, aligned and built into a database as the workflow would (motion model, graph,
smoother, lip refinement), and every clip of the fold is synthesized from it without its
transcript (recognized phones) and with it. The uncalibrated condition is one database of
today's hand-set simulator, the same reduced session, scored on every clip. Figures: r at lag
0 and the best r within +-2 frames of the synthesized mouth opening (the simulated face's
inner-lip gap over mouth width) against the tracked one, as the other conditions. Each
session, database and fold table is cached under ``<workdir>/lipsync/demo_db``.

The headline calibrated databases are said by one simulated speaker; ``demo_db_speaker_variety``:
the same table with the utterances said by speakers drawn from the real tracks' spread of
amplitude, rate and asymmetry (the table's ``speaker_variety``).

Also per clip (calibrated databases, no transcript): the audio cost switched off
(``search.weights`` third term 0) and the prosody features normalised per utterance
(``synthesis.prosody_norm: utterance``), to measure whether the audio term helps on real speech.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

#: the reduced demo corpus (:func:`demo_utterances`): 47 utterances of 41 sentences (the first
#: 40 utterances of the plan, 8 sentences in 5 emotions, lacked phones such as SH)
DEMO_EMOTIONS = 2


def demo_utterances() -> list[str]:
    """The reduced demo corpus: the first takes of the demo preset's train utterances whose
    emotion is neutral or the sentence's turn of the other four (sentence k, in sorted order:
    ``EMOTIONS[1 + k % 4]``); most train sentences of the demo preset have one emotion only."""
    from animepipe.capture.simulate.corpus import plan_rows
    from animepipe.vocab import EMOTIONS

    rows = [r for r in plan_rows("demo") if r["split"] == "train" and int(r["take"]) == 1]
    sentences = sorted({r["sentence"] for r in rows})
    want = {(s, e) for k, s in enumerate(sentences) for e in ("neutral", EMOTIONS[1 + k % 4])}
    return [r["utterance"] for r in rows if (r["sentence"], r["emotion"]) in want]
#: synthesis variants per clip of the calibrated databases, no transcript (name -> overrides)
AUDIO_VARIANTS = {"audio_off": {"search": {"weights": [100.0, 1.0, 0.0]}},
                  "prosody_norm": {"prosody_norm": "utterance"}}


def _table_for(wd: Path, held_speakers: set[str], *, tag: str) -> dict:
    """The articulation table fitted on every tracked clip but those of ``held_speakers`` (cached)."""
    from animepipe.capture.simulate.calibrate import clips_from_workdir, fit, save_table

    p = wd / "demo_db" / f"table_{tag}.json"
    key = sorted(held_speakers)
    if p.exists():
        t = json.loads(p.read_text())
        if t.get("held_out_speakers") == key:
            return t
    t = fit(clips_from_workdir(wd, exclude_speakers=set(held_speakers)))
    t["held_out_speakers"] = key
    p.parent.mkdir(parents=True, exist_ok=True)
    save_table(t, p)
    return t


def demo_database(wd: Path, *, table: dict | None, tag: str, cfg: dict, seed: int) -> Path:
    """Simulate, clean, align and build a reduced demo database (cached by its inputs).

    ``table``: the articulation table (None: the hand-set simulator). Returns the database folder.
    """
    from animepipe.bench.video import _fold, _prepare
    from animepipe.capture.sheet import read_sheet
    from animepipe.capture.simulate import simulate_session
    from animepipe.layout import capture_layout

    base = wd / "demo_db" / tag
    utts = demo_utterances()
    # The simulated, cleaned and aligned session is cached by what simulates it; the database
    # built from it by ``_fold``'s own stamp (its training tracks and the synthesis settings),
    # so a change of the synthesis settings (the refinement's inputs) rebuilds only that.
    stamp = json.dumps({"table": table, "utterances": utts, "seed": int(seed)}, sort_keys=True)
    done = base / "session.json"
    cap, r, db = base / "capture", base / "R", base / "db"
    if not (done.exists() and done.read_text() == stamp):
        if base.exists():
            shutil.rmtree(base)
        base.mkdir(parents=True)
        simulate_session(cap, preset="demo", seed=int(seed), threads=2, only=utts,
                         articulation=table if table is not None else "hand")
        _prepare(cap, r, cfg=cfg)
        done.write_text(stamp)
    sheet = read_sheet(capture_layout(cap).capture_sheet())
    train = [str(u) for u, s in zip(sheet["utterance"], sheet["split"]) if s == "train"]
    _fold(r, db, train, None, cfg=cfg, sheet=sheet, speakers={u: "simulated" for u in train},
          refine_config=cfg)
    return db


def evaluate_demo(wd: Path, r: Path, folds: list[list[str]], *, cfg: dict, speakers: dict, has_text: dict,
                  facts: dict, figures) -> tuple[dict, dict]:
    """(per clip: ``demo_db_{cond}_{r0,rbest2,lag,seconds}``, ``demo_db_uncalibrated_no_transcript_*``
    and the audio variants ``demo_db_{variant}_no_transcript_*``; the fold -> table fitted).

    ``figures(tracked_ratio, track, vrate=...)``: a clip's figures (``bench lipsync``'s own).
    """
    from animepipe.audio import read_audio
    from animepipe.bench.video import _with_synthesis
    from animepipe.capture.video.landmarks import mouth_open_ratio
    from animepipe.layout import Layout
    from animepipe.speech.align import load_phones
    from animepipe.synthesis.synthesize import Database, synthesize

    lr, per = Layout(r), {}
    seed = int(cfg["seed"])

    def score(db, u: str, cond: str, key: str, overrides: dict | None = None) -> None:
        with np.load(wd / "landmarks" / f"{u}.npz") as z:
            ratio_mp = mouth_open_ratio(z["landmarks"])
        phones = load_phones(lr.phones(u) if cond == "transcript" else r / "phones_rec" / f"{u}.parquet")
        t0 = time.perf_counter()
        pred = synthesize(read_audio(lr.audio(u)), db=db, phones=phones, emotion=None,
                          config=_with_synthesis(cfg, overrides or {}), name=u).track
        row = per.setdefault(u, {"corpus": u.split("_")[0], "speaker": speakers[u]})
        for k, v in figures(ratio_mp, pred, vrate=float(facts[u]["video_rate"])).items():
            row[f"{key}_{cond}_{k}"] = v
        row[f"{key}_{cond}_seconds"] = time.perf_counter() - t0

    tables = {}
    for i, held in enumerate(folds):
        held_spk = {speakers[u] for u in held}
        tables[i] = table = _table_for(wd, held_spk, tag=f"f{i}")
        # the calibrated motion said by one simulated speaker (the headline condition), and by
        # speakers drawn from the real spread (``speaker_variety``)
        db = Database.load(demo_database(wd, table={**table, "speaker_variety": False},
                                         tag=f"calibrated_novariety_f{i}", cfg=cfg, seed=seed),
                           config=cfg, emotion_maps=False, classifier=False, manifest=False)
        dbv = Database.load(demo_database(wd, table=table, tag=f"calibrated_f{i}", cfg=cfg, seed=seed),
                            config=cfg, emotion_maps=False, classifier=False, manifest=False)
        for u in held:
            for key, d in (("demo_db", db), ("demo_db_speaker_variety", dbv)):
                score(d, u, "no_transcript", key)
                if has_text[u]:
                    score(d, u, "transcript", key)
            for name, ov in AUDIO_VARIANTS.items():
                score(db, u, "no_transcript", f"demo_db_{name}", ov)
            log.info("demo f%d %s: %s", i, u,
                     {k: round(v, 3) for k, v in per[u].items() if isinstance(v, float)})
    db = Database.load(demo_database(wd, table=None, tag="hand", cfg=cfg, seed=seed),
                       config=cfg, emotion_maps=False, classifier=False, manifest=False)
    for held in folds:
        for u in held:
            score(db, u, "no_transcript", "demo_db_uncalibrated")
    return per, tables
