"""``animepipe bench classify``: emotion-classification accuracy, paper vs best configuration.

Figures (accuracy in [0, 1]):

- ``demo_linear_500_half``: the demo corpus (``animepipe simulate --preset demo``), linear
  kernel, 500 cepstral coefficients, half/half split stratified by emotion (paper Table I:
  96.96 %); ``..._sentence_strata``: stratified by sentence and emotion instead, so that
  every sentence-emotion pair has takes on both sides.
- ``ravdess{4,8}_speaker_dependent``: RAVDESS actors 01-12, half/half split stratified by
  actor and emotion, 4 emotions (neutral, happy, sad, angry) or all 8.
- ``ravdess{4,8}_leave_actor_out``: one fold per actor, pooled accuracy.

Each figure for the paper's configuration (the config's ``classify`` section) and, prefixed
``best_``, for its ``classify.best`` block, on the same splits. Descriptors are cached in the
workdir (``classify_cache/``); ``--quick`` uses actors 01-04 and the tiny simulator preset.
"""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import numpy as np

from animepipe.bench._util import shared_data, timer, workdir

log = logging.getLogger(__name__)


def _descriptors(cache: Path, name: str, audios_fn, features: str, n_cepstrum: int):
    from animepipe.emotion.classify import Descriptors, describe
    from animepipe.errors import InputError

    path = cache / f"{name}_{features}{'_' + str(n_cepstrum) if features == 'paper' else ''}.npz"
    if path.exists():
        try:
            return Descriptors.load(path)
        except InputError:  # another feature version: recompute
            pass
    desc = describe(audios_fn(), features=features, n_cepstrum=n_cepstrum)
    desc.save(path)
    return desc


def _demo_corpus(root: Path, *, preset: str, seed: int) -> Path | None:
    """The simulated demo session (made once in the workdir); None when the simulator fails."""
    from animepipe.layout import capture_layout

    sheet = Path(capture_layout(root).capture_sheet())
    if not sheet.exists():
        cmd = [sys.executable, "-m", "animepipe", "simulate", "--preset", preset, "--seed", str(seed),
               "-o", str(root)]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0 or not sheet.exists():
            log.warning("simulate failed (%s): %s", r.returncode, r.stderr.strip()[-400:])
            return None
    return sheet


def run(args) -> dict:
    from animepipe.audio import read_audio
    from animepipe.capture.sheet import read_sheet
    from animepipe.config import load_config
    from animepipe.emotion.classify import EmotionClassifier
    from animepipe.emotion.table1 import (
        RAVDESS_PAPER4,
        evaluate_split,
        half_split,
        leave_one_speaker_out,
        ravdess_table,
        speaker_dependent,
    )

    cfg = load_config(args.config)
    sec, seed = cfg["classify"], cfg["seed"]
    configs = {"": lambda: EmotionClassifier.from_config(sec, seed=seed),
               "best_": lambda: EmotionClassifier.from_config(sec, seed=seed, preset="best")}
    feats = {"": sec["features"], "best_": sec["best"]["features"]}
    n_cep = {"": sec["n_cepstrum"], "best_": sec["best"]["n_cepstrum"]}
    out: dict = {}
    with workdir(args.workdir) as wd:
        cache = wd / "classify_cache"
        cache.mkdir(parents=True, exist_ok=True)

        # --- demo corpus (single speaker, five emotions)
        preset = "tiny" if args.quick else "demo"
        sheet = _demo_corpus(wd / f"demo_{preset}", preset=preset, seed=seed)
        if sheet is None:
            out["demo_error"] = "animepipe simulate failed; see the log"
        else:
            df = read_sheet(sheet)

            def demo_audio(df=df, sheet=sheet):
                return [read_audio(sheet.parent / w).resample(16000) for w in df["wav"]]

            labels = list(df["emotion"])
            train, test = half_split(labels, seed=seed)
            # The same sentence in the same emotion on both sides (the takes split between the
            # halves): whole-utterance features partly recognise the sentence, so this is easier.
            strata = [f"{s}|{e}" for s, e in zip(df["sentence"], df["emotion"])]
            train_s, test_s = half_split(labels, strata=strata, seed=seed)
            for prefix, make in configs.items():
                with timer() as t:
                    desc = _descriptors(cache, f"demo_{preset}", demo_audio, feats[prefix], n_cep[prefix])
                    r = evaluate_split(make, desc, labels, train, test)
                    # needs sentences with several takes per emotion (the demo has one each)
                    r_s = evaluate_split(make, desc, labels, train_s, test_s) if len(test_s) else None
                out[f"{prefix}demo_linear_500_half"] = round(r.accuracy, 4)
                if r_s is not None:
                    out[f"{prefix}demo_linear_500_half_sentence_strata"] = round(r_s.accuracy, 4)
                out[f"{prefix}demo_seconds"] = round(t["seconds"], 1)
            out["demo_clips"] = len(labels)

        # --- RAVDESS
        data = shared_data(args.shared)
        root = None if data is None else data / "real" / "ravdess16k"
        if root is None or not root.is_dir():
            out["ravdess_error"] = f"RAVDESS not found in {args.shared}/real/ravdess16k"
            return out
        actors = list(range(1, 5)) if args.quick else list(range(1, 13))
        tab = ravdess_table(root, actors=actors)
        name = f"ravdess_a{len(actors)}"

        def rav_audio(tab=tab):
            return [read_audio(p) for p in tab["path"]]

        labels8 = np.asarray(tab["emotion"], dtype=object)
        speakers = np.asarray([f"actor{a:02d}" for a in tab["actor"]], dtype=object)
        four = np.isin(labels8, list(RAVDESS_PAPER4))
        for prefix, make in configs.items():
            with timer() as t:
                desc = _descriptors(cache, name, rav_audio, feats[prefix], n_cep[prefix])
                for ncls, sel in ((4, four), (8, np.ones(len(labels8), bool))):
                    d, y, s = desc.subset(sel), labels8[sel], speakers[sel]
                    sd = speaker_dependent(make, d, y, s, seed=seed)
                    lo = leave_one_speaker_out(make, d, y, s)
                    out[f"{prefix}ravdess{ncls}_speaker_dependent"] = round(sd.accuracy, 4)
                    out[f"{prefix}ravdess{ncls}_leave_actor_out"] = round(lo.accuracy, 4)
                    if prefix == "best_":
                        out[f"best_ravdess{ncls}_speaker_dependent_params"] = sd.folds[0]["best_params"]
                    if ncls == 8:
                        cm = sd.confusion()
                        out[f"{prefix}ravdess8_speaker_dependent_confusion"] = {
                            "classes": list(cm.columns), "counts": cm.to_numpy().astype(int).tolist()}
            out[f"{prefix}ravdess_seconds"] = round(t["seconds"], 1)
        out["ravdess_clips"] = int(len(labels8))
        out["ravdess_actors"] = len(actors)
    return out
