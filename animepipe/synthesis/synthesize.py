"""Speech-driven synthesis of one clip from a built database (paper sections 4.2-4.3).

``synthesize(audio, db=...)`` runs the whole chain for new speech:

1. phonemes: given, or forced alignment of the transcript (phone recognition without one);
2. prosody: the nine RASTA-PLP trajectories at the motion frame rate;
3. emotion: given, or the classifier's most probable class (its probabilities go into meta);
4. graph search (:func:`animepipe.synthesis.search.search`) over the lip motion of the Anime Graph;
5. post-processing (:mod:`animepipe.synthesis.postprocess`): time-warping, blending and the learned
   low-pass smoothing of every group (lips from the search; upper face and head taken along
   with the chosen nodes);
   *extension* ``synthesis.average_n`` = n > 1 (1, the paper's single path, by default):
   the search also ranks every phoneme's candidates by min-marginal cost (the best complete
   path through each, :func:`animepipe.synthesis.search.min_marginals`); the n sequences made of each
   phoneme's 1st, 2nd, ... n-th candidate (the first is the searched path) are each
   time-warped and blended like the path and their lip curves averaged (equal weights, or
   ``exp(-(min-marginal - path cost) / average_temperature)`` per phoneme) before
   smoothing (``average_groups``; upper face and head follow the path). One recorded take
   is one noisy sample of how a phoneme can look in that context; the mean of several good
   ones is closer to the expected motion;
   *extension* ``synthesis.cross_emotion``: candidates of every emotion, each node moved to
   the wanted emotion's per-coefficient mean and spread (:func:`emotion_view`; with
   ``search.emotion_weight`` preferring the wanted emotion's own nodes), five times the
   candidates on a five-emotion database; the groups outside ``cross_emotion_groups``
   (default: upper face and head, the expression) come from the paper's search among the
   wanted emotion's own nodes (``meta["expression_path"]``). Both were chosen by leave-one-sentence-out
   synthesis of the training utterances (``python -m animepipe.bench.synth R VARIANTS``);
   *extension* ``synthesis.refine``: when the database has ``models/refiner.npz``
   (:mod:`animepipe.synthesis.refine`), the smoothed lip curves go through a ridge regression learned
   from leave-one-sentence-out synthesis of the training takes (the synthesized lips in a
   window of frames, the phone and viseme labels around each frame, the emotion -> the
   recorded lips), then through the smoother again;
6. back to markers (head coordinates + the head transforms), then, when emotion maps exist
   and another emotion, an intensity below 1 or time spans are asked for, emotion mapping.

:class:`Database` bundles what a built results folder holds: the graph, the motion model,
the smoother's cut-offs and, where present, the emotion maps and the emotion classifier.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from animepipe.audio import Audio
from animepipe.errors import InputError
from animepipe.synthesis.postprocess import LowPassSmoother, Stitched, stitch
from animepipe.synthesis.refine import settings as refine_settings
from animepipe.track import Track
from animepipe.vocab import EMOTIONS, SILENCE, normalize_phone

log = logging.getLogger(__name__)

#: A time span with its own emotion: (start s, end s, emotion, intensity in [0, 1]).
Span = tuple[float, float, str, float]

NEUTRAL = "neutral"


# --------------------------------------------------------------------------- settings
def settings(config: dict | None) -> dict:
    """The ``synthesis`` section of a config (or that section itself) with defaults filled."""
    s = dict(config.get("synthesis", config) if config else {})
    out = {
        "blend": True,
        "blend_window_s": None,
        "examples": True,
        "smooth": True,
        "smoothing": {"energy": 0.99, "order": 4, "min_cutoff_hz": 1.0, "passband_gain": 0.95},
        "search": {},
        "min_gap_s": 0.02,
        "warp": "dtw",
        "average_n": 1,
        "average_temperature": None,
        "cross_emotion": False,
        "average_groups": ["lips"],
        "cross_emotion_groups": ["lips"],
    }
    for k, v in s.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **v}
        else:
            out[k] = v
    return out


# --------------------------------------------------------------------------- database
@dataclass
class Database:
    """A built database (the results folder of a workflow run).

    Attributes
    ----------
    graph : AnimeGraph
        Nodes and curves (``R/graph``).
    model : MotionModel
        PCA + ICA per group (``R/models/pca_ica.npz``).
    smoother : LowPassSmoother
        Learned cut-offs (``R/models/smoother.json``, or fitted from the graph at load).
    template : Track
        One frame giving the marker names, groups, units and rate of synthesized tracks.
    emotion_maps : EmotionMapper or None
        ``R/models/emotion_maps.h5`` when present.
    classifier : EmotionClassifier or None
        ``R/models/svm.h5`` when present.
    refiner : LipRefiner or None
        ``R/models/refiner.npz`` when present (:mod:`animepipe.synthesis.refine`).
    path : Path
        The folder.
    """

    graph: Any
    model: Any
    smoother: LowPassSmoother
    template: Track
    emotion_maps: Any = None
    classifier: Any = None
    refiner: Any = None
    path: Path | None = None
    info: dict = field(default_factory=dict)
    _views: dict = field(default_factory=dict, repr=False)

    def emotion_view(self, emotion: str) -> Any:
        """The graph with every node moved to ``emotion``'s statistics (:func:`emotion_view`);
        the last one is kept, so a batch of one emotion builds it once."""
        if emotion not in self._views:
            self._views.clear()
            self._views[emotion] = emotion_view(self.graph, emotion)
        return self._views[emotion]

    @classmethod
    def load(
        cls,
        db_dir: str | os.PathLike,
        *,
        config: dict | None = None,
        emotion_maps: bool = True,
        classifier: bool = True,
        refiner_model: bool = True,
    ) -> Database:
        """Load ``db_dir/graph``, ``db_dir/models/pca_ica.npz`` and the optional models.

        Parameters
        ----------
        db_dir : path-like
            The results folder R.
        config : dict, optional
            The workflow config: its marker groups name the head markers of the template and
            its ``synthesis.smoothing`` settings are used when the smoother is fitted here.
        emotion_maps, classifier, refiner_model : bool
            Load these optional models when their files exist.
        """
        from animepipe.database.decompose import MotionModel
        from animepipe.database.graph import AnimeGraph

        db = Path(db_dir)
        model_path = db / "models" / "pca_ica.npz"
        graph_dir = db / "graph"
        if not graph_dir.is_dir():
            raise InputError(graph_dir, "no Anime Graph here (build the database first)")
        t0 = time.perf_counter()
        model = MotionModel.load(model_path) if model_path.exists() else None
        graph = AnimeGraph.load(graph_dir, model_path=model_path if model_path.exists() else None)
        model = model or graph.model
        if model is None:
            raise InputError(model_path, "missing: the database has no motion model")
        sm_path = db / "models" / "smoother.json"
        if sm_path.exists():
            smoother = LowPassSmoother.load(sm_path)
        else:
            log.info("%s missing: learning the smoothing cut-offs from the graph", sm_path)
            smoother = fit_smoother(graph, config=config)
        maps = clf = None
        maps_path, clf_path = db / "models" / "emotion_maps.h5", db / "models" / "svm.h5"
        if emotion_maps and maps_path.exists():
            from animepipe.emotion.maps import EmotionMapper

            maps = EmotionMapper.load(maps_path)
        if classifier and clf_path.exists():
            try:
                from animepipe.emotion.classify import EmotionClassifier
            except ImportError:  # the classifier stage is optional
                log.warning("%s exists but animepipe.emotion.classify is not available", clf_path)
            else:
                clf = EmotionClassifier.load(clf_path)
        refiner = None
        ref_path = db / "models" / "refiner.npz"
        if refiner_model and ref_path.exists():
            from animepipe.synthesis.refine import LipRefiner

            refiner = LipRefiner.load(ref_path)
        template = _template(model, config)
        info = {
            "load_seconds": time.perf_counter() - t0,
            "nodes": len(graph),
            "emotion_maps": maps is not None,
            "classifier": clf is not None,
            "refiner": refiner is not None,
        }
        return cls(
            graph=graph,
            model=model,
            smoother=smoother,
            template=template,
            emotion_maps=maps,
            classifier=clf,
            refiner=refiner,
            path=db,
            info=info,
        )


def emotion_view(graph: Any, emotion: str, *, max_gain: float = 4.0) -> Any:
    """A copy of the graph whose motion of every emotion is moved to ``emotion``'s statistics.

    Per motion group and coefficient, a node of emotion e gets ``mu_t + (x - mu_e) * sd_t / sd_e``
    (mean and standard deviation over the node frames of each emotion; the gain clipped to
    [1 / max_gain, max_gain]); its context frames (joins) alike, prosody untouched. Every node
    becomes a candidate whatever its emotion (``min_candidates`` is unbounded): the emotion's
    level shift (expression) and spread (jaw amplitude) are taken out, so a sad take of the
    right phoneme in the right context can stand for an angry one. An extension; the paper
    draws candidates from the wanted emotion only.

    Parameters
    ----------
    graph : AnimeGraph
    emotion : str
        The target emotion; must have nodes in the graph.

    Returns
    -------
    AnimeGraph
        Same nodes, edges and prosody; normalised lips / upper / head curves.
    """
    from animepipe.database.graph import PROSODY, AnimeGraph

    emo = np.asarray(graph.emotion_, dtype=object)
    if not np.any(emo == emotion):
        raise InputError(None, f"the database has no {emotion!r} nodes to normalise to")
    rows = np.repeat(emo, np.diff(graph.offsets))
    utt_emo = dict(zip(graph.nodes["utterance"], graph.nodes["emotion"]))
    ctx_emo = np.repeat(
        np.array([utt_emo.get(u, "") for u in graph.utterances], dtype=object), np.diff(graph.context_offsets)
    )
    curves = {PROSODY: graph.curve(PROSODY)}
    context = {PROSODY: np.concatenate([graph.utterance_curve(u, PROSODY) for u in graph.utterances])}
    for g in graph.groups:
        x = graph.curve(g)
        c = np.concatenate([graph.utterance_curve(u, g) for u in graph.utterances])
        mt, st = x[rows == emotion].mean(axis=0), x[rows == emotion].std(axis=0)
        nx, nc = x.copy(), c.copy()
        for e in np.unique(emo):
            if e == emotion:
                continue
            sel, csel = rows == e, ctx_emo == e
            m, sd = x[sel].mean(axis=0), x[sel].std(axis=0)
            gain = np.clip(st / np.maximum(sd, 1e-12), 1.0 / max_gain, max_gain)
            nx[sel] = mt + (x[sel] - m) * gain
            nc[csel] = mt + (c[csel] - m) * gain
        curves[g], context[g] = nx, nc
    return AnimeGraph(
        nodes=graph.nodes,
        curves=curves,
        offsets=graph.offsets,
        context=context,
        context_offsets=graph.context_offsets,
        utterances=graph.utterances,
        rate=graph.rate,
        model=graph.model,
        min_candidates=np.iinfo(np.int64).max,
    )


def _template(model: Any, config: dict | None) -> Track:
    names = list(model.names_)
    groups = None
    if config and "markers" in config:
        from animepipe.config import marker_groups

        try:
            groups = marker_groups(config, names)
        except KeyError as exc:
            log.warning("config marker groups do not fit the model's markers (%s); using the model's", exc)
    if groups is None:
        lips, upper = list(model.groups_["lips"].names_), list(model.groups_["upper"].names_)
        used = set(lips) | set(upper)
        groups = {"head": [n for n in names if n not in used], "upper": upper, "lips": lips}
        groups = {g: v for g, v in groups.items() if v}
    return Track(
        np.asarray(model.rest_mean_, dtype=np.float64)[None].copy(),
        float(model.rate_),
        names,
        groups,
        meta={},
    )


def graph_curves(graph: Any, group: str) -> list[np.ndarray]:
    """Every training utterance's curve (T_u, k) of one group, from the graph's context frames."""
    return [np.asarray(graph.utterance_curve(u, group)) for u in graph.utterances]


def fit_smoother(graph: Any, *, config: dict | None = None) -> LowPassSmoother:
    """Learn the per-component cut-offs from every training utterance in the graph."""
    opts = settings(config)["smoothing"]
    sm = LowPassSmoother(
        energy=float(opts["energy"]),
        order=int(opts["order"]),
        min_cutoff_hz=float(opts["min_cutoff_hz"]),
        passband_gain=float(opts["passband_gain"]),
    )
    return sm.fit({g: graph_curves(graph, g) for g in graph.groups}, rate=graph.rate)


# --------------------------------------------------------------------------- phonemes
def segment(phones: pd.DataFrame, *, n_frames: int, rate: float, min_gap_s: float = 0.02) -> pd.DataFrame:
    """A phoneme table that tiles the clip: one row per phoneme with whole frames.

    Silence is inserted where the table leaves a gap longer than ``min_gap_s`` (also before the
    first and after the last phoneme); each phoneme gets at least one frame.

    Returns
    -------
    DataFrame
        Columns phone, start, end (seconds), word, start_frame, end_frame (half-open; the first
        starts at 0, the last ends at ``n_frames``, each follows the previous one).
    """
    if n_frames < 1:
        raise InputError(None, "the audio is shorter than one motion frame")
    need = {"phone", "start", "end"}
    if not need <= set(phones.columns):
        raise InputError(None, f"phoneme table lacks columns {sorted(need - set(phones.columns))}")
    ph = phones.sort_values("start", kind="stable").reset_index(drop=True)
    dur = n_frames / rate
    rows: list[dict] = []
    t = 0.0
    for _, r in ph.iterrows():
        s, e = max(float(r["start"]), 0.0), min(float(r["end"]), dur)
        if e <= s:
            continue
        if s - t > min_gap_s:
            rows.append({"phone": SILENCE, "start": t, "end": s, "word": ""})
        rows.append(
            {
                "phone": normalize_phone(str(r["phone"])),
                "start": max(s, t),
                "end": e,
                "word": "" if pd.isna(r.get("word", "")) else str(r.get("word", "")),
            }
        )
        t = e
    if dur - t > min_gap_s or not rows:
        rows.append({"phone": SILENCE, "start": t, "end": dur, "word": ""})
    out = pd.DataFrame(rows)
    if len(out) > n_frames:
        raise InputError(None, f"{len(out)} phonemes do not fit into {n_frames} frames")
    # merge consecutive silences
    keep = ~((out["phone"] == SILENCE) & (out["phone"].shift() == SILENCE))
    if not keep.all():
        grp = keep.cumsum()
        out = (
            out.groupby(grp, sort=False)
            .agg(
                phone=("phone", "first"),
                start=("start", "first"),
                end=("end", "last"),
                word=("word", "first"),
            )
            .reset_index(drop=True)
        )
    b = np.rint(out["start"].to_numpy(float) * rate).astype(np.int64)
    b[0] = 0
    b = np.append(b, n_frames)
    n = len(out)
    for i in range(1, n + 1):  # at least one frame each, forwards ...
        b[i] = max(b[i], b[i - 1] + 1)
    b[n] = n_frames
    for i in range(n - 1, 0, -1):  # ... and backwards from the end
        b[i] = min(b[i], b[i + 1] - 1)
    out["start_frame"], out["end_frame"] = b[:-1], b[1:]
    return out


# --------------------------------------------------------------------------- synthesis
@dataclass
class Synthesis:
    """The result of :func:`synthesize`.

    Attributes
    ----------
    track : Track
        All markers (n_frames, n_markers, 3) in head coordinates, mm, with ``head`` (n_frames, 4, 4).
    search : SearchResult
        The graph search's result (path, costs).
    meta : dict
        JSON-serialisable: phones, path node ids, costs, emotion used (and classifier
        probabilities), joins, smoothing cut-offs used, timings in seconds.
    curves : dict of str to ndarray
        The smoothed coefficient curves (n_frames, k) per group.
    """

    track: Track
    search: Any
    meta: dict
    curves: dict[str, np.ndarray] = field(default_factory=dict)


def _majority(labels: Sequence[str], weights: Sequence[int]) -> str:
    acc: dict[str, float] = {}
    for lab, w in zip(labels, weights):
        acc[lab] = acc.get(lab, 0.0) + float(w)
    return max(sorted(acc), key=acc.__getitem__)


def _check_spans(spans: Sequence[Sequence[Any]] | None) -> list[Span] | None:
    if spans is None:
        return None
    out = []
    for s in spans:
        if len(s) != 4:
            raise InputError(None, f"a span is (start_s, end_s, emotion, intensity), got {list(s)!r}")
        start, end, emo, level = float(s[0]), float(s[1]), str(s[2]), float(s[3])
        if emo not in EMOTIONS:
            raise InputError(None, f"unknown emotion {emo!r} in a span; known: {', '.join(EMOTIONS)}")
        if not end > start or not 0 <= level <= 1:
            raise InputError(None, f"bad span {list(s)!r}: need end > start and intensity in [0, 1]")
        out.append((start, end, emo, level))
    return out


def synthesize(
    audio: Audio,
    *,
    db: Database,
    transcript: str | None = None,
    phones: pd.DataFrame | None = None,
    emotion: str | None = None,
    intensity: float = 1.0,
    spans: Sequence[Sequence[Any]] | None = None,
    config: dict | None = None,
    progress: bool = False,
    name: str = "clip",
) -> Synthesis:
    """Synthesize facial motion for speech.

    Parameters
    ----------
    audio : Audio
        The speech (any rate, mono or stereo).
    db : Database
        A loaded database.
    transcript : str, optional
        Words, for forced alignment (phone recognition without one). Ignored with ``phones``.
    phones : DataFrame, optional
        A phoneme table (phone, start, end in seconds[, word]) to use instead of aligning.
    emotion : str, optional
        One of :data:`animepipe.vocab.EMOTIONS`; default: the classifier's most probable class
        (no emotion preference when the database has no classifier).
    intensity : float
        In [0, 1]: how strongly the emotion is applied through the emotion maps (1 = fully).
    spans : list of (start_s, end_s, emotion, intensity), optional
        Emotion per time span, applied through the emotion maps to neutral motion.
    config : dict, optional
        The workflow config (its ``synthesis`` section).
    progress : bool
        Show a tqdm progress bar (on stderr).
    name : str
        Utterance id used for the alignment and in meta.

    Returns
    -------
    Synthesis
    """
    from animepipe.synthesis.search import search as graph_search

    opts = settings(config)
    sopts = dict(opts.get("search") or {})
    graph, rate = db.graph, float(db.graph.rate)
    if emotion is not None and emotion not in EMOTIONS:
        raise InputError(None, f"unknown emotion {emotion!r}; known: {', '.join(EMOTIONS)}")
    if not 0.0 <= float(intensity) <= 1.0:
        raise InputError(None, f"intensity must lie in [0, 1], got {intensity}")
    spans = _check_spans(spans)
    steps = ["phonemes", "prosody", "emotion", "search", "post-processing", "markers"]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(steps), desc=name, unit="step", leave=False)
    timings: dict[str, float] = {}

    def tick(step: str, t0: float) -> float:
        timings[step] = time.perf_counter() - t0
        if bar is not None:
            bar.set_postfix_str(step)
            bar.update(1)
        return time.perf_counter()

    t = time.perf_counter()
    mono = audio.mono()
    n_frames = int(round(mono.duration * rate))
    # 1. phonemes
    if phones is None:
        from animepipe.speech.align import align

        phones = align(mono.resample(16000), transcript, utterance=name, config=config)
    table = segment(phones, n_frames=n_frames, rate=rate, min_gap_s=float(opts["min_gap_s"]))
    t = tick("phonemes", t)
    # 2. prosody at the motion frame rate
    from animepipe.speech.prosody import prosody_features

    feats = prosody_features(mono, frame_rate=rate, n_frames=n_frames, config=config)
    targets = [feats[s:e] for s, e in zip(table["start_frame"], table["end_frame"])]
    t = tick("prosody", t)
    # 3. emotion
    probs = None
    source_of_emotion = "given" if emotion is not None else None
    if emotion is None and db.classifier is not None:
        p = np.asarray(db.classifier.predict_proba([mono]))[0]
        classes = [str(c) for c in db.classifier.classes_]
        probs = {c: float(v) for c, v in zip(classes, p)}
        emotion = classes[int(np.argmax(p))]
        source_of_emotion = "classifier"
    elif emotion is None:
        log.info("no emotion given and no classifier in the database: no emotion preference")
        source_of_emotion = "none"
    mapping = db.emotion_maps is not None and emotion is not None and (spans is not None or intensity < 1.0)
    if spans is not None and db.emotion_maps is None:
        log.warning("emotion spans given but the database has no emotion maps: spans ignored")
    # With spans or a partial intensity the base motion is neutral and the maps add the emotion.
    search_emotion = NEUTRAL if mapping else emotion
    cross = bool(opts["cross_emotion"]) and search_emotion is not None
    if cross and not np.any(np.asarray(graph.emotion_, dtype=object) == search_emotion):
        log.warning("no %s nodes in the database: cross_emotion off for this clip", search_emotion)
        cross = False
    if cross:
        graph = db.emotion_view(search_emotion)
    t = tick("emotion", t)
    # 4. search
    kwargs = {
        k: sopts[k]
        for k in (
            "method",
            "lookahead",
            "weights",
            "max_candidates",
            "group",
            "jump_metric",
            "duration_weight",
            "silence_weight",
            "context_weight",
            "context_width",
            "context_viseme_cost",
            "rank",
            "rank_context_weight",
            "rank_duration_weight",
            "emotion_weight",
        )
        if sopts.get(k) is not None
    }
    if "weights" in kwargs:
        kwargs["weights"] = tuple(float(w) for w in kwargs["weights"])
    n_avg = 1 if opts["average_n"] is None else int(opts["average_n"])
    if n_avg < 1:
        raise InputError(None, f"synthesis.average_n must be >= 1, got {n_avg}")
    result = graph_search(
        graph,
        phones=list(table["phone"]),
        prosody=targets,
        emotion=search_emotion,
        **kwargs,
        **({"n_best": n_avg} if n_avg > 1 else {}),
    )
    path = [int(i) for i in result.path]
    t = tick("search", t)
    # 5. post-processing
    def stitched(nodes: Sequence[int], source: Any = None) -> Stitched:
        return stitch(
            graph if source is None else source,
            nodes,
            targets,
            groups=graph.groups,
            examples=bool(opts["examples"]),
            blend=bool(opts["blend"]),
            warp=str(opts["warp"]),
            blend_frames=_frames(opts["blend_window_s"], rate),
        )

    st = stitched(path)
    raw = st.curves
    if n_avg > 1:
        raw = _average_paths(
            result, stitched, st, temperature=opts["average_temperature"], groups=opts["average_groups"]
        )
    own = [g for g in graph.groups if g not in (opts["cross_emotion_groups"] or [])] if cross else []
    own_path = None
    if own:
        # These groups (by default upper face and head: the expression) come from the wanted
        # emotion's own nodes: the paper's search on the graph as it is, its path stitched.
        plain = graph_search(db.graph, phones=list(table["phone"]), prosody=targets, emotion=search_emotion,
                             **kwargs)
        own_path = [int(i) for i in plain.path]
        st_own = stitched(own_path, db.graph)
        raw = {g: (st_own.curves[g] if g in own else c) for g, c in raw.items()}
    curves = db.smoother.transform(raw) if opts["smooth"] else raw
    refined = None
    ropts = refine_settings(config)
    if ropts["enabled"] and db.refiner is not None and ropts["group"] in curves:
        from animepipe.synthesis.refine import frame_labels

        g = ropts["group"]
        phone, viseme = frame_labels(table, len(curves[g]))
        fine = {g: db.refiner.predict(curves[g], phone, viseme, search_emotion, feats[: len(curves[g])])}
        # the regression's output keeps to the database's band like every other curve
        curves = {**curves, g: (db.smoother.transform(fine) if opts["smooth"] else fine)[g]}
        refined = {"group": g, "alpha": db.refiner.alpha_, "audio_context_s": db.refiner.audio_context_s_,
                   "identity": db.refiner.identity_}
    t = tick("post-processing", t)
    # 6. markers (+ emotion mapping)
    template = db.template
    meta_track = {"utterance": name, "method": "anime", "source": "animepipe.synthesis.synthesize"}
    tmpl = Track(
        template.markers, template.rate, template.names, template.groups, template.units, meta=meta_track
    )
    track = db.model.inverse_transform({g: curves[g] for g in graph.groups}, template=tmpl)
    lengths = (table["end_frame"] - table["start_frame"]).to_numpy()
    # Across emotions the nodes were moved to the searched emotion: that is the motion's emotion.
    path_emotion = search_emotion if cross else _majority([str(graph.emotion_[i]) for i in path], lengths)
    applied = None
    maps = db.emotion_maps
    if maps is not None and emotion is not None:
        if spans is not None:
            track = maps.apply(track, source=path_emotion, spans=spans, intensity=1.0)
            applied = {"source": path_emotion, "spans": [list(s) for s in spans]}
        elif path_emotion != emotion or intensity < 1.0:
            track = maps.apply(track, source=path_emotion, target=emotion, intensity=float(intensity))
            applied = {"source": path_emotion, "target": emotion, "intensity": float(intensity)}
    track.meta["emotion"] = emotion if emotion is not None else path_emotion
    t = tick("markers", t)
    if bar is not None:
        bar.close()

    nodes = graph.nodes
    meta = {
        "utterance": name,
        "n_frames": n_frames,
        "rate": rate,
        "duration_s": mono.duration,
        "phones": [
            {
                "phone": str(r.phone),
                "start": float(r.start),
                "end": float(r.end),
                "word": str(r.word),
                "start_frame": int(r.start_frame),
                "end_frame": int(r.end_frame),
            }
            for r in table.itertuples(index=False)
        ],
        "path": path,
        "path_nodes": [
            {
                "node_id": int(i),
                "utterance": str(nodes["utterance"].iat[i]),
                "phone": str(nodes["phone"].iat[i]),
                "emotion": str(nodes["emotion"].iat[i]),
            }
            for i in path
        ],
        "cost": {
            k: _num(getattr(result, k, None))
            for k in ("cost", "n_jumps", "jump_cost", "audio_cost", "extra_cost")
        },
        "search": {
            "emotion": search_emotion,
            **{k: (list(v) if isinstance(v, tuple) else v) for k, v in kwargs.items()},
        },
        "emotion": track.meta["emotion"],
        "emotion_source": source_of_emotion,
        "emotion_probabilities": probs,
        "path_emotion": path_emotion,
        "intensity": float(intensity),
        "emotion_map": applied,
        "joins": {k: sum(j.kind == k for j in st.joins) for k in ("edge", "example", "extend")},
        "cross_emotion": cross,
        "expression_path": own_path,
        "average": {"n": n_avg, "temperature": opts["average_temperature"]} if n_avg > 1 else None,
        "refine": refined,
        "smoothing": (
            {g: [float(c) for c in db.smoother.cutoffs_.get(g, [])] for g in graph.groups}
            if opts["smooth"]
            else None
        ),
        "timings_s": timings,
    }
    return Synthesis(track=track, search=result, meta=meta, curves=curves)


def _average_paths(result: Any, stitched: Any, first: Stitched, *, temperature: float | None,
                   groups: Sequence[str] = ("lips",)) -> dict:
    """Mean curves of the n-best node sequences (an extension; see :func:`synthesize`).

    Column j of ``result.alternatives`` (n, J) is a node sequence (the path for j = 0), each
    stitched like the path; weights are uniform, or ``exp(-(c_j - c_0) / temperature)`` per
    step from the min-marginal costs, spread over each phone's frames. Only ``groups`` are
    averaged (the lips, which the search chose for); the others keep the path's curves, so the
    upper face and head keep their recorded dynamics (brow accents, blinks).
    """
    alts, costs = result.alternatives, result.alternative_costs
    lengths = np.diff(first.bounds)
    if temperature is None:
        w = np.ones(alts.shape)
    else:
        w = np.exp(-np.maximum(costs - costs[:, :1], 0.0) / float(temperature))
    wf = np.repeat(w, lengths, axis=0)  # (T, J)
    acc = {g: c * wf[:, :1] for g, c in first.curves.items() if g in groups}
    for j in range(1, alts.shape[1]):
        st = stitched([int(x) for x in alts[:, j]])
        for g in acc:
            acc[g] += st.curves[g] * wf[:, j : j + 1]
    total = wf.sum(axis=1, keepdims=True)
    return {g: (acc[g] / total if g in acc else c) for g, c in first.curves.items()}


def _frames(seconds: float | None, rate: float) -> int | None:
    """A duration in seconds as whole frames (at least one); None stays None."""
    return None if seconds is None else max(1, int(round(float(seconds) * rate)))


def _num(v: Any) -> Any:
    if v is None:
        return None
    v = float(v)
    return int(v) if v.is_integer() and abs(v) < 2**53 else v


def write_synthesis(outdir: str | os.PathLike, syn: Synthesis, *, audio: Audio) -> None:
    """Write ``outdir/motion.h5`` (Track), ``outdir/motion.c3d`` (with the audio) and ``meta.json``.

    All three are written to temporary names first and renamed together at the end, so a
    failure leaves none of them.
    """
    import contextlib
    import json

    from animepipe.atomic import atomic_path
    from animepipe.io.c3d import write_c3d

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(syn.meta, indent=1, sort_keys=True, default=_json_default) + "\n"
    with contextlib.ExitStack() as stack:
        t_track = stack.enter_context(atomic_path(out / "motion.h5"))
        t_c3d = stack.enter_context(atomic_path(out / "motion.c3d"))
        t_meta = stack.enter_context(atomic_path(out / "meta.json"))
        syn.track.save(t_track)
        write_c3d(t_c3d, syn.track, audio=audio.mono())
        t_meta.write_text(text, encoding="utf-8")


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON-serialisable: {type(o)!r}")


# --------------------------------------------------------------------------- workflow helpers
def database_files(
    db: str | os.PathLike, *, emotion_maps: bool = False, classifier: bool = False, refiner: bool = False
) -> dict[str, str]:
    """The files of a database that :meth:`Database.load` reads (the synthesis rules' inputs)."""
    r = Path(db)
    out = {
        "nodes": r / "graph" / "nodes.parquet",
        "curves": r / "graph" / "curves.h5",
        "model": r / "models" / "pca_ica.npz",
        "smoother": r / "models" / "smoother.json",
    }
    if emotion_maps:
        out["emotion_maps"] = r / "models" / "emotion_maps.h5"
    if classifier:
        out["svm"] = r / "models" / "svm.h5"
    if refiner:
        out["refiner"] = r / "models" / "refiner.npz"
    return {k: os.fspath(v) for k, v in out.items()}


def batch_table(
    *, sheet: str | os.PathLike | None, default_sheet: str | os.PathLike, demo_clips: Sequence[str] = ()
) -> pd.DataFrame:
    """Clips of a batch sheet with their audio paths, known before any job runs.

    Parameters
    ----------
    sheet : path-like, optional
        A batch sheet (TSV: clip, audio[, transcript, emotion, intensity, spans]) that exists
        now; audio paths are relative to its folder.
    default_sheet : path-like
        The simulator's demo sheet (written by a job, so not read here): used with ``demo_clips``.
    demo_clips : sequence of str
        The demo clips' names (their audio is ``{clip}.wav`` beside ``default_sheet``).

    Returns
    -------
    DataFrame
        Columns clip, audio (paths usable from the workflow's folder).
    """
    if sheet:
        try:
            df = pd.read_csv(sheet, sep="\t", dtype=str, keep_default_na=False)
        except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
            raise InputError(sheet, f"cannot read batch sheet: {exc}") from None
        if not {"clip", "audio"} <= set(df.columns):
            raise InputError(sheet, "a batch sheet needs columns 'clip' and 'audio'")
        if df["clip"].duplicated().any():
            raise InputError(sheet, f"clip {df['clip'][df['clip'].duplicated()].iloc[0]!r} appears twice")
        base = Path(sheet).parent
        audio = [a if Path(a).is_absolute() else os.fspath(base / a) for a in df["audio"]]
        return pd.DataFrame({"clip": list(df["clip"]), "audio": audio})
    base = Path(default_sheet).parent
    clips = list(demo_clips)
    return pd.DataFrame({"clip": clips, "audio": [os.fspath(base / f"{c}.wav") for c in clips]})
