"""Settings of the ``synthesis`` config section: the only defaults of search, post-processing,
lip refinement, the held-out baselines and the regression.

Nested as the config is: :class:`SynthesisParams` holds :class:`SearchParams` (``search``),
:class:`SmoothingParams` (``smoothing``), :class:`RefineParams` (``refine``),
:class:`BaselinesParams` (``baselines``) and :class:`EvaluateParams` (``evaluate``).
``data_schemas/config.schema.yaml`` repeats these defaults for the workflow; ``tests/test_params.py``
checks that the two agree. Kept apart from the modules that use them so that none of those
has to import another for its settings.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Self

from animepipe.params import Params, section


@dataclass(frozen=True)
class SearchParams(Params):
    """The graph search (:func:`animepipe.synthesis.search.search`; paper 4.2, equation 2).

    ``weights`` weigh jump count, jump cost and audio cost; the ``*_weight`` terms are
    extensions (0: off). See the schema for each key.
    """

    method: str = "exact"
    lookahead: int = 4
    weights: tuple[float, float, float] = (100.0, 1.0, 0.01)
    max_candidates: int | None = None
    group: str = "lips"
    jump_metric: str = "ica"
    duration_weight: float = 0.0
    silence_weight: float = 0.0
    context_weight: float = 0.0
    context_width: int = 1
    context_viseme_cost: float = 0.5
    emotion_weight: float = 0.0
    rank: str = "marginal"
    rank_context_weight: float = 0.0
    rank_duration_weight: float = 0.0

    def search_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :func:`animepipe.synthesis.search.search`."""
        out = self.to_dict()
        out["weights"] = tuple(float(w) for w in self.weights)
        return out


@dataclass(frozen=True)
class SmoothingParams(Params):
    """The learned low-pass filter (:class:`animepipe.synthesis.postprocess.LowPassSmoother`)."""

    energy: float = 0.99
    order: int = 4
    min_cutoff_hz: float = 1.0
    passband_gain: float = 0.95


@dataclass(frozen=True)
class RefineParams(Params):
    """The learned lip refinement (:mod:`animepipe.synthesis.refine`): feature windows in seconds,
    candidate audio windows (``None``: no audio features) and ridge penalties tried by
    ``n_folds``-fold cross-validation over whole sentences.

    ``audio_features``: ``rasta`` (the graph's RASTA-PLP prosody features) or ``rasta_mfcc``
    (those and 13 MFCCs); ``audio_norm``: ``utterance`` standardises every audio column over
    the clip (another voice or microphone than the database's compares like with like) or
    ``none``. Measured on real speech of unseen speakers (``bench lipsync``):
    ``rasta_mfcc`` + ``utterance`` was best.
    """

    enabled: bool = True
    group: str = "lips"
    synth_context_s: float = 0.1
    synth_step_s: float = 0.0333
    viseme_context_s: float = 0.2
    viseme_step_s: float = 0.025
    phone_context_s: float = 0.1
    phone_step_s: float = 0.05
    audio_context_s: tuple[float | None, ...] = (None, 0.2)
    audio_step_s: float = 0.0333
    audio_features: str = "rasta_mfcc"
    audio_norm: str = "utterance"
    alphas: tuple[float, ...] = (10.0, 100.0, 300.0, 1000.0, 3000.0, 10000.0, 30000.0, 100000.0)
    n_folds: int = 5

    def model_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :class:`animepipe.synthesis.refine.LipRefiner` (all but ``rate``)."""
        return {k: v for k, v in self.to_dict().items() if k not in ("enabled", "group")}


@dataclass(frozen=True)
class RidgeBaselineParams(Params):
    """The audio ridge baseline (:class:`animepipe.evaluation.baselines.RidgeBaseline`): frames of
    context each side, every ``stride``-th, penalties tried by leave-utterances-out CV."""

    context: int = 24
    stride: int = 4
    alphas: tuple[float, ...] = (1.0, 10.0, 100.0, 1000.0)
    n_folds: int = 5


@dataclass(frozen=True)
class BaselinesParams(Params):
    """The held-out regression's baselines (:mod:`animepipe.evaluation.baselines`)."""

    ridge: RidgeBaselineParams = field(default_factory=RidgeBaselineParams)


@dataclass(frozen=True)
class EvaluateParams(Params):
    """The held-out regression: ``mouth`` names the two markers of the mouth opening (None: the
    lip pair that varies most in the recording)."""

    mouth: tuple[str, str] | None = None


@section("synthesis")
@dataclass(frozen=True)
class SynthesisParams(Params):
    """Synthesis of a clip (:func:`animepipe.synthesis.synthesize.synthesize`; paper 4.2-4.3).

    Attributes
    ----------
    warp : {"dtw", "linear"}
        Time-warping of each node onto its phoneme (DTW on the prosody curves, paper 4.3).
    blend, examples : bool
        Join jump matches; use a connected pair as the transition example.
    blend_window_s : float or None
        Cross-blend only this long (s) each side of a joint (None: both whole segments).
    cross_emotion, cross_emotion_groups
        Candidates of every emotion moved to the wanted one's statistics (extension) and the
        groups taken from that search.
    average_n, average_groups, average_temperature
        Mean of the n best node sequences (extension; 1: the paper's single path).
    smooth : bool
        Low-pass with the learned cut-offs.
    emotion_classifier : {"real_speech", "database"}
        Without a given emotion, the clip's emotion comes from the shipped real-speech model
        (:func:`animepipe.emotion.real.load_real_speech_classifier`: RAVDESS speakers, level-free
        features, calibrated, "neutral" when no class is confident) or from the database's own
        SVM (``models/svm.h5``: the paper's Table I reproduction, trained on the capture's voice).
    min_gap_s : float
        A gap between phonemes longer than this (s) becomes silence.
    prosody_norm : {"none", "utterance"}
        ``utterance``: the clip's prosody features (RASTA-PLP) are standardised over the clip
        and moved to the database's mean and spread per coefficient before the audio cost,
        the warping and the refinement compare them with the database's (another voice than
        the capture's compares like with like); ``none``: as they are (the paper).
    """

    search: SearchParams = field(default_factory=SearchParams)
    warp: str = "dtw"
    blend: bool = True
    examples: bool = True
    blend_window_s: float | None = None
    cross_emotion: bool = False
    cross_emotion_groups: tuple[str, ...] = ("lips",)
    average_n: int = 1
    average_groups: tuple[str, ...] = ("lips",)
    average_temperature: float | None = None
    smooth: bool = True
    smoothing: SmoothingParams = field(default_factory=SmoothingParams)
    min_gap_s: float = 0.02
    emotion_classifier: str = "real_speech"
    prosody_norm: str = "none"
    refine: RefineParams = field(default_factory=RefineParams)
    baselines: BaselinesParams = field(default_factory=BaselinesParams)
    evaluate: EvaluateParams = field(default_factory=EvaluateParams)

    @classmethod
    def _build(cls, sec: dict, *, source: str, where: str) -> Self:
        # ``refine: false`` / ``true`` is short for ``refine: {enabled: ...}`` (benchmark variants)
        if isinstance(sec, dict) and isinstance(sec.get("refine"), bool):
            sec = {**sec, "refine": {"enabled": sec["refine"]}}
        return super()._build(sec, source=source, where=where)
