"""A capture session from a folder of talking-face clips: ``{utt}.c3d`` + ``{utt}.wav`` + ``sessions.tsv``.

Transcripts are found beside the clips: ``{stem}.txt`` (plain text, or LRS2's ``Text:`` line), or a
``transcripts.tsv`` in the clip's folder with a ``clip`` column (GRID: one row per clip) or a
``sentence`` column (CREMA-D: the sentence code of ``{actor}_{sentence}_{emotion}_{level}``).
Emotions come from CREMA-D names through a code table (config ``video.emotions``; a code mapped
to null skips its clips); other clips get ``video.default_emotion``. Speakers: a
``speakers.tsv`` (columns clip, speaker) in the clip's folder, else the CREMA-D actor, else each
clip is its own speaker.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from animepipe.errors import InputError
from animepipe.layout import Layout
from animepipe.params import Params, section
from animepipe.progress import progress

log = logging.getLogger(__name__)

#: CREMA-D file names: actor, sentence code, emotion code, intensity
CREMAD_NAME = re.compile(
    r"^(?P<actor>\d{4})_(?P<sentence>[A-Z]{3})_(?P<emotion>[A-Z]{3})_(?P<level>[A-Z]{2})$")

#: CREMA-D emotion codes -> the pipeline's five emotions. Disgust and fear are not among them:
#: they go to "frustrated", the only negative one left (a warning says so); null would skip them.
EMOTION_CODES: dict[str, str | None] = {
    "ANG": "angry", "DIS": "frustrated", "FEA": "frustrated", "HAP": "happy", "NEU": "neutral",
    "SAD": "sad",
}

@section("video")
@dataclass(frozen=True)
class VideoParams(Params):
    """Settings of config section ``video``: the corpus of talking-face clips (rates in Hz,
    ``interocular_mm`` in mm), its speaker normalisation, and the video benchmark's synthesis
    selection (``select``: candidate overrides of ``synthesis``). ``emotions`` adds to or
    changes :data:`EMOTION_CODES` (:meth:`emotion_codes`)."""

    clips: str | None = None
    rate: float | None = 120.0
    audio_rate: int = 48000
    interocular_mm: float = 63.0
    normalise_speakers: bool = True
    rest_quantile: float = 0.15
    heldout_every: int = 5
    default_emotion: str = "neutral"
    emotions: dict[str, str | None] = field(default_factory=dict)
    min_detection_confidence: float = 0.5
    min_tracking_confidence: float = 0.5
    bridge_margin_s: float | None = 0.1
    normalise_articulation: bool = True
    select: tuple[dict, ...] = ({},)
    select_groups: int = 9

    def emotion_codes(self) -> dict[str, str | None]:
        """File-name emotion code -> emotion: :data:`EMOTION_CODES` with ``emotions`` over it."""
        return {**EMOTION_CODES, **self.emotions}


@dataclass
class Clip:
    """One video of the corpus and its sheet facts."""

    path: Path
    utterance: str
    sentence: str
    transcript: str
    emotion: str
    speaker: str


@dataclass
class _Decoded:
    """What :func:`build_capture` keeps of a decoded clip once it is tracked."""

    rate: float
    n_frames: int
    audio: object


def _safe(s: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_.-]+", "_", s).strip("_.-")
    return s or "clip"


def read_transcript_txt(path: Path) -> str | None:
    """A ``.txt`` transcript: LRS2's ``Text:`` line, else the first non-empty line."""
    try:
        lines = [ln.strip() for ln in path.read_text(encoding="utf-8", errors="replace").splitlines()]
    except OSError as exc:
        raise InputError(path, f"cannot read transcript: {exc}") from None
    for ln in lines:
        if ln.lower().startswith("text:"):
            return ln.split(":", 1)[1].strip() or None
    lines = [ln for ln in lines if ln]
    return lines[0] if lines else None


def _table(folder: Path, cache: dict) -> pd.DataFrame | None:
    if folder not in cache:
        p = folder / "transcripts.tsv"
        cache[folder] = pd.read_csv(p, sep="\t", dtype=str, keep_default_na=False) if p.exists() else None
    return cache[folder]


def _speakers(folder: Path, cache: dict) -> dict[str, str]:
    key = ("speakers", folder)
    if key not in cache:
        p = folder / "speakers.tsv"
        if p.exists():
            df = pd.read_csv(p, sep="\t", dtype=str, keep_default_na=False)
            if not {"clip", "speaker"} <= set(df.columns):
                raise InputError(p, "speakers.tsv needs columns clip, speaker")
            cache[key] = dict(zip(df["clip"], df["speaker"]))
        else:
            cache[key] = {}
    return cache[key]


def discover_clips(folder: str | os.PathLike, *, config: dict | None = None) -> list[Clip]:
    """Every clip under ``folder`` that has a transcript, with its sheet facts.

    Raises
    ------
    InputError
        No clip with a transcript, or two clips with the same utterance id.
    """
    from animepipe.io.video import find_videos

    opts = VideoParams.from_config(config, whole=True)
    folder = Path(folder)
    cache: dict = {}
    clips: list[Clip] = []
    for path in find_videos(folder):
        stem = path.stem
        m = CREMAD_NAME.match(stem)
        transcript = None
        txt = path.with_suffix(".txt")
        if txt.exists():
            transcript = read_transcript_txt(txt)
        table = _table(path.parent, cache)
        if transcript is None and table is not None and "transcript" in table:
            if "clip" in table and stem in set(table["clip"]):
                transcript = table.loc[table["clip"] == stem, "transcript"].iloc[0]
            elif m and "sentence" in table and m["sentence"] in set(table["sentence"]):
                transcript = table.loc[table["sentence"] == m["sentence"], "transcript"].iloc[0]
        if not transcript or not transcript.strip():
            log.warning("%s: no transcript found (.txt beside it or transcripts.tsv); skipped", path)
            continue
        rel = path.parent.relative_to(folder)
        prefix = _safe("_".join(rel.parts)) if rel.parts else _safe(folder.name)
        utt = f"{prefix}_{_safe(stem)}"
        emotion = opts.default_emotion
        speaker = _speakers(path.parent, cache).get(stem)
        sentence = utt
        if m:
            code = m["emotion"]
            if code not in opts.emotion_codes():
                log.warning("%s: unknown emotion code %s; skipped", path, code)
                continue
            emotion = opts.emotion_codes()[code]
            if emotion is None:
                log.info("%s: emotion %s is mapped to null; skipped", path, code)
                continue
            if code in ("DIS", "FEA") and emotion == "frustrated":
                log.warning("%s: CREMA-D %s has no counterpart among the five emotions; taken as "
                            "frustrated", path, code)
            speaker = speaker or f"{prefix}_{m['actor']}"
            sentence = f"{prefix}_{m['sentence']}"
        clips.append(Clip(path=path, utterance=utt, sentence=sentence,
                          transcript=" ".join(transcript.split()), emotion=str(emotion),
                          speaker=str(speaker or utt)))
    if not clips:
        raise InputError(folder, "no video clip with a transcript here")
    dup = pd.Series([c.utterance for c in clips])
    if dup.duplicated().any():
        raise InputError(folder, f"two clips give utterance id {dup[dup.duplicated()].iloc[0]!r}")
    return clips


# --------------------------------------------------------------------------- tracking
def clip_landmarks(path: str | os.PathLike, *, cache: str | os.PathLike | None = None,
                   config: dict | None = None):
    """Decode a clip and track it (or read the cached landmarks).

    Returns
    -------
    landmarks : ndarray, shape (n_frames, 468, 3)
        Pixels, NaN rows for missed frames.
    video : animepipe.io.video.Video
        The decoded clip (frames, rate, audio).
    """
    from animepipe.atomic import atomic_path
    from animepipe.capture.video.landmarks import N_LANDMARKS, track_landmarks
    from animepipe.io.video import read_video

    opts = VideoParams.from_config(config, whole=True)
    video = read_video(path, audio_rate=int(opts.audio_rate))
    if cache is not None and Path(cache).exists():
        with np.load(cache) as z:
            lm = z["landmarks"]
        if lm.shape == (video.n_frames, N_LANDMARKS, 3):
            return lm, video
        log.warning("%s: cached landmarks do not match %s; tracking again", cache, path)
    lm = track_landmarks(video.frames, min_detection_confidence=float(opts.min_detection_confidence),
                         min_tracking_confidence=float(opts.min_tracking_confidence))
    if cache is not None:
        Path(cache).parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(cache, suffix=".npz") as tmp:
            np.savez_compressed(tmp, landmarks=lm, rate=video.rate, source=str(path))
    return lm, video


def build_capture(
    clips: list[Clip],
    out_dir: str | os.PathLike,
    *,
    config: dict | None = None,
    cache_dir: str | os.PathLike | None = None,
) -> pd.DataFrame:
    """Track the clips and write a capture folder the workflow reads like a C3D session.

    Parameters
    ----------
    clips : list of Clip
        From :func:`discover_clips`.
    out_dir : path-like
        Written atomically: ``sessions.tsv``, ``{utt}.c3d`` (world markers in mm at
        ``video.rate`` Hz, NaN gaps, audio channel), ``{utt}.wav`` (mono 16-bit at
        ``video.audio_rate``), ``video.tsv`` (per clip: source, speaker, frame rate, frames,
        tracked share, mm per pixel, speaker scale) and ``video.json`` (speaker normalisation).
    config : dict, optional
        Its ``video`` section (:class:`VideoParams`).
    cache_dir : path-like, optional
        Landmarks are cached here as ``{utt}.npz`` (tracking is the slow step).

    Returns
    -------
    DataFrame
        The session sheet written.
    """
    import json

    from animepipe.atomic import atomic_dir
    from animepipe.audio import Audio, write_wav
    from animepipe.capture.sheet import COLUMNS
    from animepipe.capture.video.landmarks import (
        POSE_LANDMARKS,
        landmarks_to_markers,
        marker_groups,
        normalise_speakers,
        resample_markers,
        to_pipeline_axes,
    )
    from animepipe.io.c3d import write_c3d
    from animepipe.track import Track

    opts = VideoParams.from_config(config, whole=True)
    markers, pose_points, videos, rows, facts = {}, {}, {}, [], {}
    names: list[str] = []
    for c in progress(clips, desc="video corpus", unit="clips"):
        cache = Path(cache_dir) / f"{c.utterance}.npz" if cache_dir else None
        lm, video = clip_landmarks(c.path, cache=cache, config=config)
        m, names, mm_per_px = landmarks_to_markers(lm, interocular_mm=float(opts.interocular_mm))
        ok = np.isfinite(m).all(axis=(1, 2))
        if not ok.any():
            raise InputError(c.path, "no face found in any frame")
        markers[c.utterance] = m
        pose_points[c.utterance] = to_pipeline_axes(lm[:, list(POSE_LANDMARKS)]) * mm_per_px
        facts[c.utterance] = {"video_rate": video.rate, "video_frames": video.n_frames,
                              "tracked_share": float(ok.mean()), "mm_per_pixel": mm_per_px}
        # the frames are not needed past tracking: a 1080p clip of 20 s holds gigabytes
        videos[c.utterance] = _Decoded(rate=video.rate, n_frames=video.n_frames, audio=video.audio)
        del lm, video
    norm_info: dict = {}
    if opts.normalise_speakers:
        markers, norm_info = normalise_speakers(markers, speakers={c.utterance: c.speaker for c in clips},
                                                names=names, rest_quantile=float(opts.rest_quantile),
                                                pose_points=pose_points)
    groups = marker_groups(names)
    every = int(opts.heldout_every or 0)
    with atomic_dir(out_dir) as tmp:
        at = Layout(tmp, capture_folder=tmp)
        for k, c in enumerate(clips):
            video = videos[c.utterance]
            rate = float(opts.rate) if opts.rate else video.rate
            m = resample_markers(markers[c.utterance], rate_from=video.rate, rate_to=rate)
            meta = {"utterance": c.utterance, "source": os.fspath(c.path), "speaker": c.speaker,
                    **facts[c.utterance]}
            track = Track(markers=m, rate=rate, names=names, groups=groups, meta=meta)
            audio = video.audio
            if audio is None:
                raise InputError(c.path, "the clip has no audio track")
            audio = Audio(audio.samples, audio.rate)
            write_c3d(at.capture_c3d(c.utterance), track, audio=audio)
            write_wav(at.capture_wav(c.utterance), audio)
            split = "heldout" if every and (k % every) == every - 1 else "train"
            rows.append({"utterance": c.utterance, "sentence": c.sentence, "transcript": c.transcript,
                         "emotion": c.emotion, "take": 1, "split": split})
            spk = norm_info.get("speakers", {}).get(c.speaker, {})
            facts[c.utterance].update({"source": os.fspath(c.path), "speaker": c.speaker,
                                       "speaker_scale": spk.get("scale", 1.0)})
        sheet = pd.DataFrame(rows, columns=COLUMNS)
        # takes: repeated (sentence, emotion) pairs are takes 1, 2, ...
        sheet["take"] = sheet.groupby(["sentence", "emotion"]).cumcount() + 1
        sheet.to_csv(at.capture_sheet(), sep="\t", index=False)
        pd.DataFrame([{"utterance": u, **f} for u, f in facts.items()]).to_csv(
            at.speakers(), sep="\t", index=False, float_format="%.6g")
        (tmp / "video.json").write_text(json.dumps(
            {"settings": {**opts.to_dict(), "emotions": opts.emotion_codes()}, "normalisation": norm_info,
             "markers": len(names)}, indent=1, sort_keys=True, default=str) + "\n")
    return sheet
