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

The real-speech classifier (:mod:`animepipe.emotion.real`), leave one actor out on RAVDESS,
each test clip alone (no statistics of the test speaker):

Each figure with a ``_ci95`` companion: the 95 % percentile bootstrap interval over the clips
(2000 resamples). ``previous_...``: the same folds for the model before issue #20's third
round (the 549 hand-written features of :func:`~animepipe.emotion.features.real_features`,
pitch groups, C and class weights chosen on speaker folds, no z-score clipping), and
``..._minus_previous`` (``_ci95``) the paired difference. The model now reads openSMILE's
ComParE 2016 functionals of the speech region (:mod:`animepipe.emotion.smile`).

- ``lao{4,8}_one_file`` / ``..._uar``: accuracy / unweighted average recall (argmax);
  ``lao4_one_file_decided``: accuracy of ``predict`` (with its "neutral" fallback);
- ``lao{4,8}_speaker_adapted`` / ``..._uar``: the test actor's clips as one batch;
- ``ece`` (4 classes, one file), ``ece_lao8``, ``ece_urdu4``: expected calibration error;
- ``urdu4_uar`` / ``urdu4_accuracy``: Urdu (``real2/emotion/urdu``, natural speech) by the
  model trained on all RAVDESS actors of the run; ``urdu4_speaker_adapted_uar`` with each
  Urdu speaker's clips as a batch;
- ``baseline_mfcc_lao4_one_file`` (``_uar``): MFCC mean/std (of the hand-written features) +
  RBF SVC, the same folds, and
  ``lao4_one_file_minus_baseline_mfcc`` the paired difference;
- ``descriptor_peak_rss_mb``: peak memory of a fresh process loading the ``best``
  descriptors (with frames) of every RAVDESS clip of the run;
- ``real_seconds_per_file``: features + prediction of one clip, median of 5 (warm).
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
        out.update(real_speech_figures(cache, name, tab, data, seed=seed))
    return out


def _real_features(cache: Path, name: str, paths: list[str], features: str) -> np.ndarray:
    """:func:`describe_real` of the files, cached in ``cache`` (recomputed for other files or versions)."""
    from animepipe.audio import read_audio
    from animepipe.emotion.real import FEATURE_VERSION, describe_real

    path = cache / f"{name}_real_{features}_v{FEATURE_VERSION}.npz"
    if path.exists():
        with np.load(path, allow_pickle=False) as z:
            if list(z["paths"]) == [Path(p).name for p in paths]:
                return z["x"]
    x = describe_real([read_audio(p) for p in paths], features=features)
    np.savez(path, x=x, paths=np.array([Path(p).name for p in paths]))
    return x


def _descriptor_rss(path: Path) -> float:
    """Peak RSS (MiB) of a fresh interpreter that loads the descriptors at ``path``."""
    code = ("import sys; from animepipe.emotion.classify import Descriptors; "
            "from animepipe.bench._util import peak_rss_mb; d = Descriptors.load(sys.argv[1]); "
            "n = sum(f.shape[0] for f in d.frames); print(peak_rss_mb(), n)")
    r = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True)
    return float(r.stdout.split()[0])


def real_speech_figures(cache: Path, name: str, tab, data: Path, *, seed: int = 0) -> dict:
    """The real-speech classifier's figures (see the module notes) on the RAVDESS clips of ``tab``."""
    import time

    import pandas as pd

    from animepipe.audio import read_audio
    from animepipe.emotion.evaluate_real import (
        cross_corpus,
        leave_one_speaker_out_both,
        mfcc_baseline_lao,
        paired_bootstrap,
    )
    from animepipe.emotion.real import REAL_CLASSES, RealSpeechClassifier, describe_real, shipped_params
    from animepipe.emotion.table1 import RAVDESS_EMOTIONS

    out: dict = {}
    best = cache / f"{name}_best.npz"
    if best.exists():
        out["descriptor_peak_rss_mb"] = round(_descriptor_rss(best), 1)
    with timer() as t:
        xh = _real_features(cache, name, list(tab["path"]), "hand")  # the previous model, the MFCC baseline
        x = np.hstack([_real_features(cache, name, list(tab["path"]), "compare"), xh])  # "compare+hand"
    out["real_features_seconds"] = round(t["seconds"], 1)
    labels = np.asarray(tab["emotion"], dtype=object)
    spk = np.asarray([f"actor{a:02d}" for a in tab["actor"]], dtype=object)

    def make():  # the shipped model
        return RealSpeechClassifier(**shipped_params("compare"), seed=seed)

    def make_previous():  # the model before openSMILE and the z-score clipping
        return RealSpeechClassifier(**shipped_params("hand"), seed=seed)

    four = np.isin(labels, list(REAL_CLASSES))
    for ncls, sel, classes in ((4, four, list(REAL_CLASSES)), (8, np.ones(len(labels), bool),
                                                               list(RAVDESS_EMOTIONS.values()))):
        with timer() as t:
            one, ada = leave_one_speaker_out_both(make, x[sel], labels[sel], spk[sel], classes=classes)
        out[f"lao{ncls}_seconds"] = round(t["seconds"], 1)
        out.update(one.figures(f"lao{ncls}_one_file", ci=True))
        out.update(ada.figures(f"lao{ncls}_speaker_adapted", ci=True))
        out["ece" if ncls == 4 else "ece_lao8"] = round(one.ece(), 4)
        out["ece_ci95" if ncls == 4 else "ece_lao8_ci95"] = one.bootstrap("ece")
        prev, _ = leave_one_speaker_out_both(make_previous, xh[sel], labels[sel], spk[sel], classes=classes)
        out.update(prev.figures(f"previous_lao{ncls}_one_file", ci=True))
        d = paired_bootstrap(one, prev)
        out[f"lao{ncls}_one_file_minus_previous"] = d["mean"]
        out[f"lao{ncls}_one_file_minus_previous_ci95"] = d["ci95"]
        if ncls == 4:
            out["previous_ece"] = round(prev.ece(), 4)
            m = make()
            m.classes_ = classes
            decided = np.array(m.decide(one.proba), dtype=object)
            out["lao4_one_file_decided"] = round(float(np.mean(decided == labels[sel])), 4)
            out["lao4_one_file_neutral_fallbacks"] = int(np.sum(one.proba.max(1) < m.neutral_threshold))
            base = mfcc_baseline_lao(xh[sel], labels[sel], spk[sel])
            out.update(base.figures("baseline_mfcc_lao4_one_file", ci=True))
            d = paired_bootstrap(one, base)
            out["lao4_one_file_minus_baseline_mfcc"] = d["mean"]
            out["lao4_one_file_minus_baseline_mfcc_ci95"] = d["ci95"]

    urdu = data / "real2" / "emotion" / "urdu"
    if (urdu / "labels.tsv").exists():
        ut = pd.read_csv(urdu / "labels.tsv", sep="\t")
        upaths = [str(urdu / f) for f in ut["file"]]
        uxc, uxh = (_real_features(cache, "urdu", upaths, f) for f in ("compare", "hand"))
        ux = np.hstack([uxc, uxh])
        model = make().fit(x[four], labels[four], spk[four], classes=list(REAL_CLASSES))
        cc = cross_corpus(model, ux, ut["emotion"])
        out["urdu4_uar"], out["urdu4_accuracy"] = round(cc.uar(), 4), round(cc.accuracy(), 4)
        out["urdu4_uar_ci95"] = cc.bootstrap("uar")
        out["ece_urdu4"] = round(cc.ece(), 4)
        prev = make_previous().fit(xh[four], labels[four], spk[four], classes=list(REAL_CLASSES))
        pc = cross_corpus(prev, uxh, ut["emotion"])
        out["previous_urdu4_uar"], out["previous_urdu4_uar_ci95"] = round(pc.uar(), 4), pc.bootstrap("uar")
        d = paired_bootstrap(cc, pc, "uar")
        out["urdu4_uar_minus_previous"], out["urdu4_uar_minus_previous_ci95"] = d["mean"], d["ci95"]
        out["urdu4_speaker_adapted_uar"] = round(cross_corpus(model, ux, ut["emotion"],
                                                              speakers=ut["speaker"]).uar(), 4)
        out["urdu_clips"] = int(len(ut))
        # time per file: read, features and prediction of one clip, warm
        times = []
        for f in ut["file"][:5]:
            t0 = time.perf_counter()
            model.predict_proba_features(describe_real([read_audio(urdu / f)], features=model.features))
            times.append(time.perf_counter() - t0)
        out["real_seconds_per_file"] = round(float(np.median(times)), 3)
    else:
        out["urdu_error"] = f"Urdu corpus not found in {urdu}"
    return out
