"""Fitting the lip refinement (:class:`animepipe.synthesis.refine.LipRefiner`) of a built database
by leave-one-sentence-out synthesis of its training utterances.

Kept apart from :mod:`animepipe.synthesis.refine` (the model and applying it), which
:mod:`animepipe.synthesis.synthesize` imports: fitting needs synthesis, applying does not, so
neither module imports the other.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from animepipe.errors import InputError
from animepipe.synthesis.params import SynthesisParams
from animepipe.synthesis.refine import LipRefiner, Sample, audio_features, frame_labels
from animepipe.synthesis.synthesize import Database, segment, synthesize


def loso_samples(db: Database, utterances: Sequence[dict], *, config: dict | None) -> list[Sample]:
    """Leave-one-sentence-out syntheses of training utterances, paired with their recordings.

    Parameters
    ----------
    db : Database
        The database built from these utterances (its graph nodes carry ``sentence``).
    utterances : sequence of dict
        Each with ``utterance``, ``sentence``, ``emotion``, ``audio`` (Audio), ``phones``
        (phoneme table) and ``track`` (the cleaned recording, head coordinates).
    config : dict
        The workflow config; its ``synthesis`` settings are used with the refinement off.

    Returns
    -------
    list of Sample
    """
    from animepipe.database.graph import without_nodes
    from animepipe.progress import progress
    from animepipe.speech.prosody import prosody_features

    params = SynthesisParams.from_config(config, whole=True)
    opts = params.refine
    cfg = {**dict(config or {}), "synthesis": params.replace(refine=opts.replace(enabled=False)).to_dict()}
    group = opts.group
    rate = float(db.graph.rate)
    wants_audio = any(a is not None for a in opts.audio_context_s)
    sentence = db.graph.nodes["sentence"].astype(str).to_numpy()
    by_sentence: dict[str, list[dict]] = {}
    for u in utterances:
        by_sentence.setdefault(str(u["sentence"]), []).append(u)
    out = []
    for s, items in progress(sorted(by_sentence.items()), desc="refine: leave-one-sentence-out synthesis",
                             unit="sentences"):
        drop = sentence == s
        if drop.all():
            raise InputError(None, f"sentence {s} is the whole database: nothing to synthesize it from")
        sub = Database(graph=without_nodes(db.graph, drop), model=db.model, smoother=db.smoother,
                       template=db.template)
        for u in items:
            emotion = u["emotion"] if np.any(sub.graph.nodes["emotion"].to_numpy() == u["emotion"]) else None
            syn = synthesize(u["audio"], db=sub, phones=u["phones"], emotion=emotion, config=cfg,
                             name=str(u["utterance"]))
            rec = db.model.transform(u["track"])[group]
            n = min(len(rec), len(syn.curves[group]))
            table = segment(u["phones"], n_frames=n, rate=rate, min_gap_s=params.min_gap_s)
            phone, viseme = frame_labels(table, n)
            pros = None
            if wants_audio:  # as synthesize computes them: the whole clip at the motion rate
                mono = u["audio"].mono()
                pros = prosody_features(mono, frame_rate=rate, n_frames=int(round(mono.duration * rate)),
                                        config=cfg)[:n]
                # the refiner's audio inputs, made as LipRefiner.audio makes them at synthesis
                pros = audio_features(pros, audio=mono, rate=rate, features=opts.audio_features,
                                      norm=opts.audio_norm)
            out.append(Sample(synthesized=syn.curves[group][:n], recorded=rec[:n], phone=phone, viseme=viseme,
                              emotion=emotion, group=s, prosody=pros))
    return out


def fit_refiner(db_dir: str | os.PathLike, *, sheet: pd.DataFrame, config: dict | None,
                utterances: Sequence[str] | None = None,
                tracks_dir: str | os.PathLike | None = None) -> LipRefiner:
    """Fit a :class:`LipRefiner` for a built database from its training utterances.

    Parameters
    ----------
    db_dir : path-like
        The results folder R: graph, models, and for each training utterance
        ``audio/{utt}.wav``, ``phones/{utt}.parquet`` and ``tracks/{utt}.h5``.
    sheet : DataFrame
        The session sheet (utterance, sentence, emotion, split).
    config : dict
        The config the database is being built under (its manifest, if any, is being rebuilt
        too: it is not read).
    utterances : sequence of str, optional
        Default: the sheet's ``train`` split.
    tracks_dir : path-like, optional
        Where the training tracks the database was built from are (default ``db_dir/tracks``;
        a video corpus: ``R/tracks_db``, each speaker's articulation normalised).
    """
    from animepipe.audio import read_audio
    from animepipe.speech.align import load_phones
    from animepipe.track import Track

    r = Path(db_dir)
    tdir = Path(tracks_dir) if tracks_dir is not None else r / "tracks"
    db = Database.load(r, config=config, emotion_maps=False, classifier=False, refiner_model=False,
                       manifest=False)
    rows = sheet.set_index("utterance")
    if utterances is None:
        utterances = sheet.loc[sheet["split"] == "train", "utterance"]
    utts = list(utterances)
    if not utts:
        raise InputError(None, "the session has no training utterances")
    items = []
    for u in utts:
        items.append({"utterance": u, "sentence": str(rows.loc[u, "sentence"]),
                      "emotion": str(rows.loc[u, "emotion"]),
                      "audio": read_audio(r / "audio" / f"{u}.wav"),
                      "phones": load_phones(r / "phones" / f"{u}.parquet"),
                      "track": Track.load(tdir / f"{u}.h5")})
    samples = loso_samples(db, items, config=config)
    params = SynthesisParams.from_config(config, whole=True).refine
    basis = db.model.groups_[params.group].motion_basis_
    return LipRefiner.from_config(params, rate=float(db.graph.rate)).fit(samples, basis=basis)
