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
the smoother's cut-offs and, where present, the emotion maps and the emotion classifier, and
the settings it was built under (its manifest, :mod:`animepipe.database.manifest`): a clip is
synthesized with those unless a request overrides a setting by name, and an override of a
setting that an applied model was trained under is refused. The settings of each step are
:class:`animepipe.synthesis.params.SynthesisParams`.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from animepipe.audio import Audio
from animepipe.errors import InputError
from animepipe.layout import DATABASE_FILES
from animepipe.synthesis.params import SmoothingParams, SynthesisParams
from animepipe.synthesis.postprocess import LowPassSmoother, Stitched, stitch
from animepipe.track import Track
from animepipe.vocab import EMOTIONS, SILENCE, normalize_phone

if TYPE_CHECKING:
    import pandas as pd

log = logging.getLogger(__name__)

#: A time span with its own emotion: (start s, end s, emotion, intensity in [0, 1]).
Span = tuple[float, float, str, float]

NEUTRAL = "neutral"


class RealSpeechModel:
    """The shipped real-speech emotion classifier (:mod:`animepipe.emotion.real`), loaded on first
    use: a clip whose emotion is given never pays for it."""

    def __init__(self) -> None:
        self._model = None

    @property
    def model(self):
        if self._model is None:
            from animepipe.emotion.real import load_real_speech_classifier

            self._model = load_real_speech_classifier()
        return self._model

    @property
    def classes_(self):
        return self.model.classes_

    @property
    def neutral_threshold(self) -> float:
        return float(self.model.neutral_threshold)

    def predict_proba(self, audios, speakers=None):
        return self.model.predict_proba(audios, speakers=speakers)


# --------------------------------------------------------------------------- database
@dataclass
class Database:
    """A built database (the results folder of a workflow run, or a copy of its model files).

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
    config : dict
        The effective settings: the database's own (its manifest's) with the load's overrides.
    trained : dict or None
        The config the database was built under, from its manifest (None without one: then
        nothing is known to check overrides against).
    info : dict
        Load facts: time, node count, which optional models, where the settings came from.
    """

    graph: Any
    model: Any
    smoother: LowPassSmoother
    template: Track
    emotion_maps: Any = None
    classifier: Any = None
    refiner: Any = None
    path: Path | None = None
    config: dict = field(default_factory=dict)
    trained: dict | None = None
    info: dict = field(default_factory=dict)
    _views: dict = field(default_factory=dict, repr=False)

    def emotion_view(self, emotion: str) -> Any:
        """The graph with every node moved to ``emotion``'s statistics (:func:`emotion_view`);
        the last one is kept, so a batch of one emotion builds it once."""
        if emotion not in self._views:
            self._views.clear()
            self._views[emotion] = emotion_view(self.graph, emotion)
        return self._views[emotion]

    def settings(self, config: dict | None = None) -> dict:
        """The effective config of a request: :attr:`config` with ``config``'s keys merged over
        it; refused (InputError naming the model file and the setting) when it changes a
        setting a model it applies was trained under (:func:`animepipe.database.manifest.check_overrides`)."""
        from animepipe.database.manifest import check_overrides, merge

        cfg = merge(self.config, config) if config else self.config
        if self.trained is not None:
            check_overrides(self.trained, cfg, applied=self._applied(cfg))
        return cfg

    def _applied(self, cfg: dict) -> dict[str, str]:
        """The learned models a request with config ``cfg`` applies, with their files."""
        from animepipe.layout import Layout

        lay = Layout(self.path or ".")
        p = SynthesisParams.from_config(cfg, whole=True)
        out = {"curves": lay.db("curves")}
        if p.smooth and self.info.get("smoother_file"):
            out["smoother"] = lay.db("smoother")
        if p.refine.enabled and self.refiner is not None:
            out["refiner"] = lay.db("refiner")
        return out

    @classmethod
    def load(
        cls,
        db_dir: str | os.PathLike,
        *,
        config: dict | None = None,
        emotion_maps: bool = True,
        classifier: bool = True,
        refiner_model: bool = True,
        manifest: bool = True,
    ) -> Database:
        """Load ``db_dir/graph``, ``db_dir/models/pca_ica.npz`` and the optional models.

        The settings are the database's own: its manifest's (every listed file's sha256 is
        checked first), else ``db_dir/config.yaml``, else the code's defaults (both with a
        warning; :func:`animepipe.database.manifest.database_settings`). With a manifest, only
        the optional models it lists are loaded.

        Parameters
        ----------
        db_dir : path-like
            The results folder R.
        config : dict, optional
            Overrides, merged key by key over the database's settings (a whole config, or only
            the settings to change). Its marker groups name the head markers of the template
            and its ``synthesis.smoothing`` settings are used when the smoother is fitted here.
        emotion_maps, classifier, refiner_model : bool
            Load these optional models when their files exist.
        manifest : bool
            Read the manifest. False: ``config`` alone are the settings and no file is checked
            (the stages that build the database, whose manifest is being rewritten).

        Raises
        ------
        InputError
            No graph or motion model; a manifest of another format, or a listed file missing,
            changed or damaged; an override of a setting a loaded model was trained under.
        """
        from animepipe.database.graph import AnimeGraph
        from animepipe.database.manifest import database_settings, merge, read_manifest, verify
        from animepipe.layout import Layout

        db, lay = Path(db_dir), Layout(db_dir)
        t0 = time.perf_counter()
        man = None
        if manifest:
            man = read_manifest(db)
            if man is not None:
                verify(db, man)
            base, source = database_settings(db, man)
        else:
            base, source = {}, "config"
        cfg = merge(base, config) if config else base
        listed = set(man["files"]) if man is not None else set(DATABASE_FILES)

        def present(key: str) -> bool:
            ok = Path(lay.db(key)).exists()
            if ok and key not in listed:
                log.warning("%s is not in the database's manifest: not used", lay.db(key))
            return ok and key in listed

        model_path, graph_dir = Path(lay.db("model")), Path(lay.db("nodes")).parent
        if not graph_dir.is_dir():
            raise InputError(graph_dir, "no Anime Graph here (build the database first)")
        # the motion model is read once: the database's own file, else the copy in the graph
        graph = AnimeGraph.load(graph_dir, model_path=model_path if model_path.exists() else None)
        model = graph.model
        if model is None:
            raise InputError(model_path, "missing: the database has no motion model")
        sm_file = present("smoother")
        if sm_file:
            smoother = LowPassSmoother.load(lay.db("smoother"))
        else:
            log.info("%s missing: learning the smoothing cut-offs from the graph", lay.db("smoother"))
            smoother = fit_smoother(graph, config=cfg)
        maps = clf = refiner = None
        if emotion_maps and present("emotion_maps"):
            from animepipe.emotion.maps import EmotionMapper

            maps = EmotionMapper.load(lay.db("emotion_maps"))
        clf_source = SynthesisParams.from_config(cfg, whole=True).emotion_classifier if classifier else None
        if clf_source == "real_speech":
            clf = RealSpeechModel()  # loaded when a clip first needs its emotion classified
        elif clf_source == "database" and present("classifier"):
            from animepipe.emotion.classify import EmotionClassifier

            clf = EmotionClassifier.load(lay.db("classifier"))
        if refiner_model and present("refiner"):
            from animepipe.synthesis.refine import LipRefiner

            refiner = LipRefiner.load(lay.db("refiner"))
        info = {
            "load_seconds": time.perf_counter() - t0,
            "nodes": len(graph),
            "emotion_maps": maps is not None,
            "classifier": None if clf is None else clf_source,
            "refiner": refiner is not None,
            "smoother_file": sm_file,
            "settings_from": source,
            "format": None if man is None else man["format"],
            "version": None if man is None else man["version"],
        }
        out = cls(graph=graph, model=model, smoother=smoother, template=_template(model, cfg),
                  emotion_maps=maps, classifier=clf, refiner=refiner, path=db, config=cfg,
                  trained=None if man is None else dict(man["config"]), info=info)
        out.settings()  # an override of a trained-under setting is refused here, not mid-synthesis
        info["load_seconds"] = time.perf_counter() - t0
        return out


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
    # integer codes of the emotions (comparing a million-row object array per emotion is slow)
    names = [str(e) for e in np.unique(emo)]
    code = {e: i for i, e in enumerate(names)}
    node_code = np.array([code[str(e)] for e in emo], dtype=np.int64)
    rows = np.repeat(node_code, np.diff(graph.offsets))
    utt_emo = dict(zip(graph.nodes["utterance"], node_code))
    ctx_emo = np.repeat(np.array([utt_emo.get(u, -1) for u in graph.utterances], dtype=np.int64),
                        np.diff(graph.context_offsets))
    lo, hi = int(graph.context_offsets[0]), int(graph.context_offsets[-1])  # every utterance, in order
    curves = {PROSODY: graph.curve(PROSODY)}
    context = {PROSODY: np.array(graph._ctx(PROSODY)[lo:hi])}
    want = code[emotion]
    for g in graph.groups:
        x = graph.curve(g)
        c = graph._ctx(g)[lo:hi]
        mt, st = x[rows == want].mean(axis=0), x[rows == want].std(axis=0)
        nx, nc = x.copy(), c.copy()
        for e in range(len(names)):
            if e == want:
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


def fit_smoother(graph: Any, *, config: dict | SmoothingParams | None = None) -> LowPassSmoother:
    """Learn the per-component cut-offs from every training utterance in the graph (``config``: a
    whole config, or its :class:`SmoothingParams`)."""
    opts = config if isinstance(config, SmoothingParams) else (
        SynthesisParams.from_config(config, whole=True).smoothing)
    sm = LowPassSmoother(**opts.to_dict())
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
    import pandas as pd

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
        probabilities), joins, smoothing cut-offs used. The same input gives the same meta.
    curves : dict of str to ndarray
        The smoothed coefficient curves (n_frames, k) per group.
    timings : dict of str to float
        Seconds per step (logged; kept out of meta so that reruns are byte-identical).
    """

    track: Track
    search: Any
    meta: dict
    curves: dict[str, np.ndarray] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)


def _majority(labels: Sequence[str], weights: Sequence[int]) -> str:
    acc: dict[str, float] = {}
    for lab, w in zip(labels, weights):
        acc[lab] = acc.get(lab, 0.0) + float(w)
    return max(sorted(acc), key=acc.__getitem__)


def _check_spans(spans: Sequence[Sequence[Any]] | None, *, duration_s: float = np.inf) -> list[Span] | None:
    from animepipe.checks import emotion_spans

    return emotion_spans(spans, duration_s=duration_s, source=None)


@dataclass(frozen=True)
class _Emotion:
    """The emotion step's decisions (see :func:`_choose_emotion`)."""

    emotion: str | None  # wanted (given or classified)
    source: str  # given, classifier or none
    probabilities: dict | None
    search_emotion: str | None  # the base motion's: neutral when the maps add the emotion
    cross: bool  # cross-emotion candidates for this clip
    graph: Any  # the graph searched (an emotion view when cross)


@dataclass(frozen=True)
class _Post:
    """The post-processing step's results (see :func:`_post_process`)."""

    curves: dict
    stitched: Stitched
    own_path: list[int] | None
    refined: dict | None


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
        Overrides of the database's settings (:meth:`Database.settings`: its ``synthesis``,
        ``align`` and ``prosody`` sections); default: the database's own.
    progress : bool
        Show a tqdm progress bar (on stderr).
    name : str
        Utterance id used for the alignment and in meta.

    Returns
    -------
    Synthesis
        Its meta records the settings used (``settings``) and where they came from (``database``).
    """
    cfg = db.settings(config)
    params = SynthesisParams.from_config(cfg, whole=True)
    rate = float(db.graph.rate)
    if emotion is not None and emotion not in EMOTIONS:
        raise InputError(None, f"unknown emotion {emotion!r}; known: {', '.join(EMOTIONS)}")
    if not 0.0 <= float(intensity) <= 1.0:
        raise InputError(None, f"intensity must lie in [0, 1], got {intensity}")
    if params.average_n < 1:
        raise InputError(None, f"synthesis.average_n must be >= 1, got {params.average_n}")
    from animepipe.checks import speech_audio

    speech_audio(audio.samples, path=None)
    spans = _check_spans(spans, duration_s=audio.duration)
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
    table = _phonemes(mono, phones=phones, transcript=transcript, name=name, config=cfg, n_frames=n_frames,
                      rate=rate, min_gap_s=params.min_gap_s)
    t = tick("phonemes", t)
    from animepipe.speech.prosody import prosody_features

    feats = prosody_features(mono, frame_rate=rate, n_frames=n_frames, config=cfg)
    if params.prosody_norm == "utterance":
        feats = normalise_prosody(feats, db.graph)
    targets = [feats[s:e] for s, e in zip(table["start_frame"], table["end_frame"])]
    t = tick("prosody", t)
    emo = _choose_emotion(db, mono, emotion=emotion, intensity=float(intensity), spans=spans, params=params)
    t = tick("emotion", t)
    result = _search(emo.graph, table, targets, emotion=emo.search_emotion, params=params)
    path = [int(i) for i in result.path]
    t = tick("search", t)
    post = _post_process(db, emo, table, targets, feats, result, params=params, mono=mono)
    t = tick("post-processing", t)
    track, path_emotion, applied = _markers(db, emo, post.curves, table, path, intensity=float(intensity),
                                            spans=spans, name=name)
    t = tick("markers", t)
    if bar is not None:
        bar.close()
    meta = _meta(db, emo, table, result, post, params=params, config=cfg, name=name, n_frames=n_frames,
                 rate=rate, duration_s=mono.duration, path_emotion=path_emotion, applied=applied,
                 intensity=float(intensity), emotion=track.meta["emotion"])
    # run times go to the log (and the rule's benchmark file), not meta.json: reruns give the same bytes
    log.info("%s: step times %s", name, ", ".join(f"{k} {v:.2f} s" for k, v in timings.items()))
    return Synthesis(track=track, search=result, meta=meta, curves=post.curves, timings=timings)


def normalise_prosody(feats: np.ndarray, graph: Any) -> np.ndarray:
    """The clip's prosody features standardised over the clip, then moved to the database's
    mean and standard deviation per coefficient (``synthesis.prosody_norm: utterance``).

    feats : ndarray, shape (n_frames, n_coeffs); returns the same shape.
    """
    from animepipe.database.graph import PROSODY

    ref = np.asarray(graph.curve(PROSODY), dtype=np.float64)
    x = np.asarray(feats, dtype=np.float64)
    if len(x) < 2 or len(ref) < 2:
        return feats
    sd = x.std(0)
    z = (x - x.mean(0)) / np.where(sd > 1e-12, sd, 1.0)
    return (z * ref.std(0) + ref.mean(0)).astype(np.asarray(feats).dtype)


def _phonemes(mono: Audio, *, phones: pd.DataFrame | None, transcript: str | None, name: str, config: dict,
              n_frames: int, rate: float, min_gap_s: float) -> pd.DataFrame:
    """Step 1: the phoneme table tiling the clip (:func:`segment`), aligned when not given."""
    if phones is None:
        from animepipe.speech.align import align

        phones = align(mono.resample(16000), transcript, utterance=name, config=config)
    return segment(phones, n_frames=n_frames, rate=rate, min_gap_s=min_gap_s)


def _choose_emotion(db: Database, mono: Audio, *, emotion: str | None, intensity: float,
                    spans: list[Span] | None, params: SynthesisParams) -> _Emotion:
    """Step 3: the wanted emotion (given, else the classifier's), the base motion's, and the graph."""
    probs = None
    source = "given" if emotion is not None else None
    if emotion is None and db.classifier is not None:
        p = np.asarray(db.classifier.predict_proba([mono]))[0]
        classes = [str(c) for c in db.classifier.classes_]
        probs = {c: float(v) for c, v in zip(classes, p)}
        emotion = classes[int(np.argmax(p))]
        # the real-speech model answers neutral when no class is confident
        threshold = getattr(db.classifier, "neutral_threshold", None)
        if threshold is not None and max(probs.values()) < float(threshold):
            emotion = NEUTRAL
        source = "classifier"
    elif emotion is None:
        log.info("no emotion given and no classifier in the database: no emotion preference")
        source = "none"
    mapping = db.emotion_maps is not None and emotion is not None and (spans is not None or intensity < 1.0)
    if spans is not None and db.emotion_maps is None:
        log.warning("emotion spans given but the database has no emotion maps: spans ignored")
    # With spans or a partial intensity the base motion is neutral and the maps add the emotion.
    search_emotion = NEUTRAL if mapping else emotion
    graph = db.graph
    cross = bool(params.cross_emotion) and search_emotion is not None
    if cross and not np.any(np.asarray(graph.emotion_, dtype=object) == search_emotion):
        log.warning("no %s nodes in the database: cross_emotion off for this clip", search_emotion)
        cross = False
    if cross:
        graph = db.emotion_view(search_emotion)
    return _Emotion(emotion=emotion, source=source, probabilities=probs, search_emotion=search_emotion,
                    cross=cross, graph=graph)


def _search(graph: Any, table: pd.DataFrame, targets: list[np.ndarray], *, emotion: str | None,
            params: SynthesisParams, n_best: int | None = None) -> Any:
    """Step 4: the graph search (:func:`animepipe.synthesis.search.search`) with the n-best
    alternatives when ``average_n`` > 1."""
    from animepipe.synthesis.search import search as graph_search

    n = params.average_n if n_best is None else n_best
    return graph_search(graph, phones=list(table["phone"]), prosody=targets, emotion=emotion,
                        **params.search.search_kwargs(), **({"n_best": n} if n > 1 else {}))


def _post_process(db: Database, emo: _Emotion, table: pd.DataFrame, targets: list[np.ndarray],
                  feats: np.ndarray, result: Any, *, params: SynthesisParams,
                  mono: Audio | None = None) -> _Post:
    """Step 5: time-warping and blending (:func:`stitch`), the n-best average, the expression
    groups from the wanted emotion's own nodes, smoothing and the lip refinement."""
    graph, rate = emo.graph, float(db.graph.rate)

    def stitched(nodes: Sequence[int], source: Any = None) -> Stitched:
        return stitch(
            graph if source is None else source,
            nodes,
            targets,
            groups=graph.groups,
            examples=bool(params.examples),
            blend=bool(params.blend),
            warp=str(params.warp),
            blend_frames=_frames(params.blend_window_s, rate),
        )

    st = stitched([int(i) for i in result.path])
    raw = st.curves
    if params.average_n > 1:
        raw = _average_paths(result, stitched, st, temperature=params.average_temperature,
                             groups=params.average_groups)
    own = [g for g in graph.groups if g not in (params.cross_emotion_groups or [])] if emo.cross else []
    own_path = None
    if own:
        # These groups (by default upper face and head: the expression) come from the wanted
        # emotion's own nodes: the paper's search on the graph as it is, its path stitched.
        plain = _search(db.graph, table, targets, emotion=emo.search_emotion, params=params, n_best=1)
        own_path = [int(i) for i in plain.path]
        st_own = stitched(own_path, db.graph)
        raw = {g: (st_own.curves[g] if g in own else c) for g, c in raw.items()}
    curves = db.smoother.transform(raw) if params.smooth else raw
    refined = None
    ropts = params.refine
    if ropts.enabled and db.refiner is not None and ropts.group in curves:
        from animepipe.synthesis.refine import frame_labels

        g = ropts.group
        phone, viseme = frame_labels(table, len(curves[g]))
        n = len(curves[g])
        fine = {g: db.refiner.predict(curves[g], phone, viseme, emo.search_emotion,
                                      db.refiner.audio(feats[:n], audio=mono))}
        # the regression's output keeps to the database's band like every other curve
        curves = {**curves, g: (db.smoother.transform(fine) if params.smooth else fine)[g]}
        refined = {"group": g, "alpha": db.refiner.alpha_, "audio_context_s": db.refiner.audio_context_s_,
                   "identity": db.refiner.identity_}
    return _Post(curves=curves, stitched=st, own_path=own_path, refined=refined)


def _markers(db: Database, emo: _Emotion, curves: dict, table: pd.DataFrame, path: list[int], *,
             intensity: float, spans: list[Span] | None, name: str) -> tuple[Track, str, dict | None]:
    """Step 6: back to markers (head coordinates + head transforms), then emotion mapping.

    Returns the track, the path's emotion and what the emotion maps applied (or None).
    """
    graph, emotion = emo.graph, emo.emotion
    template = db.template
    meta_track = {"utterance": name, "method": "anime", "source": "animepipe.synthesis.synthesize"}
    tmpl = Track(
        template.markers, template.rate, template.names, template.groups, template.units, meta=meta_track
    )
    track = db.model.inverse_transform({g: curves[g] for g in graph.groups}, template=tmpl)
    lengths = (table["end_frame"] - table["start_frame"]).to_numpy()
    # Across emotions the nodes were moved to the searched emotion: that is the motion's emotion.
    path_emotion = (emo.search_emotion if emo.cross
                    else _majority([str(graph.emotion_[i]) for i in path], lengths))
    applied = None
    maps = db.emotion_maps
    if maps is not None and emotion is not None:
        if spans is not None:
            track = maps.apply(track, source=path_emotion, spans=spans, intensity=1.0)
            applied = {"source": path_emotion, "spans": [list(s) for s in spans]}
        elif path_emotion != emotion or intensity < 1.0:
            track = maps.apply(track, source=path_emotion, target=emotion, intensity=intensity)
            applied = {"source": path_emotion, "target": emotion, "intensity": intensity}
    track.meta["emotion"] = emotion if emotion is not None else path_emotion
    return track, path_emotion, applied


def _meta(db: Database, emo: _Emotion, table: pd.DataFrame, result: Any, post: _Post, *,
          params: SynthesisParams, config: dict, name: str, n_frames: int, rate: float, duration_s: float,
          path_emotion: str, applied: dict | None, intensity: float, emotion: str | None) -> dict:
    """The clip's meta.json: phones, path, costs, emotion, joins, and the settings used."""
    from animepipe.database.manifest import changed_settings

    nodes = emo.graph.nodes
    path = [int(i) for i in result.path]
    n_avg = params.average_n
    return {
        "utterance": name,
        "n_frames": n_frames,
        "rate": rate,
        "duration_s": duration_s,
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
        "search": {"emotion": emo.search_emotion, **params.search.to_dict()},
        "emotion": emotion,
        "emotion_source": emo.source,
        "emotion_probabilities": emo.probabilities,
        "path_emotion": path_emotion,
        "intensity": intensity,
        "emotion_map": applied,
        "joins": {k: sum(j.kind == k for j in post.stitched.joins) for k in ("edge", "example", "extend")},
        "cross_emotion": emo.cross,
        "expression_path": post.own_path,
        "average": {"n": n_avg, "temperature": params.average_temperature} if n_avg > 1 else None,
        "refine": post.refined,
        "smoothing": (
            {g: [float(c) for c in db.smoother.cutoffs_.get(g, [])] for g in emo.graph.groups}
            if params.smooth
            else None
        ),
        # what produced this motion: the settings used and where the database's came from
        "settings": {"synthesis": params.to_dict(),
                     **{k: config[k] for k in ("align", "prosody") if k in config}},
        "database": {
            "path": None if db.path is None else str(db.path),
            "settings_from": db.info.get("settings_from"),
            "format": db.info.get("format"),
            "version": db.info.get("version"),
            "overrides": (sorted(changed_settings(db.trained, config)) if db.trained is not None else None),
        },
    }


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

    The clip folder is the unit: a new folder is built under a temporary name and renamed into
    place complete; into an existing folder (which may hold a render or an export) the three
    are written to temporary names and renamed together under a lock of the folder, so a
    failure leaves none of them and two writers finishing at once leave one writer's set.
    """
    import fcntl
    import json
    import shutil
    import tempfile

    from animepipe.atomic import _DIR_MODE
    from animepipe.io.c3d import write_c3d

    out = Path(outdir)
    if out.exists() and not out.is_dir():
        raise FileExistsError(17, "exists and is not a folder", str(out))
    text = json.dumps(syn.meta, indent=1, sort_keys=True, default=_json_default) + "\n"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmpdir", dir=out.parent))
    try:
        syn.track.save(tmp / "motion.h5")
        write_c3d(tmp / "motion.c3d", syn.track, audio=audio.mono())
        (tmp / "meta.json").write_text(text, encoding="utf-8")
        os.chmod(tmp, _DIR_MODE)
        try:
            os.rename(tmp, out)  # a new clip folder appears complete
            return
        except OSError:
            if not out.is_dir():
                raise
        fd = os.open(out, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)  # writers finishing at once: one set, not a mix
            for name in ("motion.h5", "motion.c3d", "meta.json"):
                os.replace(tmp / name, out / name)
        finally:
            os.close(fd)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON-serialisable: {type(o)!r}")


# --------------------------------------------------------------------------- workflow helpers
def database_files(
    db: str | os.PathLike, *, emotion_maps: bool = False, classifier: bool = False, refiner: bool = False,
    manifest: bool = False,
) -> dict[str, str]:
    """The files of a database that :meth:`Database.load` reads (the synthesis rules' inputs):
    keys nodes, curves, model, smoother, and emotion_maps, svm, refiner, manifest when asked for."""
    from animepipe.layout import Layout

    lay = Layout(db)
    out = {k: lay.db(k) for k in ("nodes", "curves", "model", "smoother")}
    if emotion_maps:
        out["emotion_maps"] = lay.db("emotion_maps")
    if classifier:
        out["svm"] = lay.db("classifier")
    if refiner:
        out["refiner"] = lay.db("refiner")
    if manifest:
        out["manifest"] = lay.manifest
    return out
