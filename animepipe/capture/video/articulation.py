"""Per-speaker articulation amplitude of a motion database from video.

Speakers move their lips by different amounts (here: CREMA-D's actor 6-7 mm standard deviation
of the inner-lip gap, most GRID and LRS2 speakers 1.5-5 mm), beyond what face size explains. A
database mixing them puts an actor's wide opening next to a broadcaster's small one, so a
synthesized phrase jumps between speaking styles. :class:`ArticulationNormaliser` learns, on
the training clips only, each speaker's RMS lip-marker distance from their rest pose and scales
their expression (every marker's offset from that rest, in head coordinates) to the median
speaker's. A clip to be synthesized or evaluated is never scaled: the database's motion has the
typical amplitude, the recording keeps its own.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from animepipe.atomic import atomic_path
from animepipe.capture.video.landmarks import rest_pose
from animepipe.track import Track


class ArticulationNormaliser:
    """Scale each speaker's expression to the median speaker's articulation amplitude.

    Parameters
    ----------
    rest_quantile : float
        A speaker's rest pose: median of this share of their frames, mouth most closed
        (:func:`animepipe.capture.video.landmarks.rest_pose`).
    group : str
        Motion group whose markers measure the amplitude.
    mouth : (str, str)
        Markers whose distance is the mouth opening that picks the rest frames.

    Attributes
    ----------
    rests_ : dict speaker -> ndarray, shape (n_markers, 3)
        Rest pose in head coordinates, mm.
    amplitude_ : dict speaker -> float
        RMS distance (mm) of the group's markers from the rest pose over the speaker's frames.
    common_ : float
        Median of ``amplitude_`` (mm): the amplitude every speaker is scaled to.
    names_ : list of str
        Marker labels the rests refer to.
    """

    def __init__(self, *, rest_quantile: float = 0.15, group: str = "lips",
                 mouth: tuple[str, str] = ("LIP_UI_0", "LIP_LI_0")) -> None:
        self.rest_quantile = float(rest_quantile)
        self.group = group
        self.mouth = tuple(mouth)

    def fit(self, tracks: Mapping[str, Track], *, speakers: Mapping[str, str]) -> ArticulationNormaliser:
        """Learn rests and amplitudes from cleaned tracks (head coordinates) of the training clips.

        Parameters
        ----------
        tracks : mapping clip -> Track
            Markers (n_frames, n_markers, 3) in head coordinates, mm, the same marker names.
        speakers : mapping clip -> speaker id
        """
        if not tracks:
            raise ValueError("no tracks to learn articulation amplitudes from")
        first = next(iter(tracks.values()))
        self.names_ = list(first.names)
        iu, il = (self.names_.index(n) for n in self.mouth)
        cols = first.index(first.groups[self.group])
        by: dict[str, list[str]] = {}
        for clip in tracks:
            by.setdefault(str(speakers[clip]), []).append(clip)
        self.rests_, self.amplitude_ = {}, {}
        for spk in sorted(by):
            stack = np.concatenate([tracks[c].markers[:, tracks[c].index(self.names_)] for c in by[spk]])
            opening = np.linalg.norm(stack[:, iu] - stack[:, il], axis=-1)
            rest = rest_pose(stack, opening=opening, quantile=self.rest_quantile)
            d = stack[:, cols] - rest[cols]
            self.rests_[spk] = rest
            self.amplitude_[spk] = float(np.sqrt(np.nanmean(np.sum(d**2, axis=-1))))
        self.common_ = float(np.median(list(self.amplitude_.values())))
        return self

    def gain(self, speaker: str) -> float:
        """``common_ / amplitude_[speaker]``."""
        return self.common_ / self.amplitude_[str(speaker)] if self.amplitude_[str(speaker)] > 0 else 1.0

    def transform(self, track: Track, *, speaker: str) -> Track:
        """The track with every marker's offset from the speaker's rest scaled by :meth:`gain`.

        Returns
        -------
        Track
            Same shape; ``head`` kept; ``meta["articulation_gain"]`` set.
        """
        if not hasattr(self, "common_"):
            raise RuntimeError("ArticulationNormaliser is not fitted")
        rest = self.rests_[str(speaker)]
        g = self.gain(speaker)
        m = track.markers[:, track.index(self.names_)]
        out = track.markers.copy()
        out[:, track.index(self.names_)] = rest + g * (m - rest)
        return track.with_markers(out, meta={**track.meta, "articulation_gain": round(g, 6)})

    def to_dict(self) -> dict:
        return {"rest_quantile": self.rest_quantile, "group": self.group, "mouth": list(self.mouth),
                "names": self.names_, "common_mm": self.common_,
                "speakers": {s: {"amplitude_mm": self.amplitude_[s], "gain": self.gain(s),
                                 "rest": np.round(self.rests_[s], 6).tolist()} for s in self.rests_}}

    def save(self, path: str | os.PathLike) -> None:
        """JSON (atomic)."""
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(self.to_dict(), indent=1, sort_keys=True) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> ArticulationNormaliser:
        d = json.loads(open(path, encoding="utf-8").read())
        self = cls(rest_quantile=d["rest_quantile"], group=d["group"], mouth=tuple(d["mouth"]))
        self.names_ = list(d["names"])
        self.common_ = float(d["common_mm"])
        self.amplitude_ = {s: float(v["amplitude_mm"]) for s, v in d["speakers"].items()}
        self.rests_ = {s: np.asarray(v["rest"], dtype=np.float64) for s, v in d["speakers"].items()}
        return self


def normalise_tracks(tracks: Mapping[str, Track], *, speakers: Mapping[str, str], rest_quantile: float = 0.15,
                     ) -> tuple[ArticulationNormaliser, dict[str, Track]]:
    """Fit the normaliser on a database's training tracks and scale each to the median speaker.

    The one step the workflow (``animepipe normalise-articulation``) and ``animepipe bench video``
    share, so that both build their databases from the same tracks.

    Parameters
    ----------
    tracks : mapping clip -> Track
        Training tracks (n_frames, n_markers, 3), head coordinates, mm, the same marker names.
        Never a clip that is synthesized or evaluated: those keep their own amplitude.
    speakers : mapping clip -> speaker id
        Every clip of ``tracks``.
    rest_quantile : float
        Config ``video.rest_quantile``.

    Returns
    -------
    (ArticulationNormaliser, dict clip -> Track)
        The fitted normaliser and the scaled tracks (same keys, order and shapes).
    """
    norm = ArticulationNormaliser(rest_quantile=float(rest_quantile)).fit(tracks, speakers=speakers)
    return norm, {u: norm.transform(t, speaker=speakers[u]) for u, t in tracks.items()}


def read_speaker_table(path: str | os.PathLike) -> dict[str, str]:
    """Utterance -> speaker from a TSV with columns ``utterance`` and ``speaker``.

    A video corpus's capture writes one (``video.tsv``,
    :func:`~animepipe.capture.video.corpus.build_capture`).
    """
    import pandas as pd

    from animepipe.errors import InputError

    try:
        df = pd.read_csv(path, sep="\t", dtype=str, keep_default_na=False)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise InputError(path, f"cannot read speaker table: {exc}") from None
    missing = [c for c in ("utterance", "speaker") if c not in df.columns]
    if missing:
        raise InputError(path, f"speaker table lacks columns {missing}")
    blank = df.loc[df["speaker"] == "", "utterance"]
    if len(blank):
        raise InputError(path, f"utterance {blank.iloc[0]!r} has no speaker")
    dup = df["utterance"][df["utterance"].duplicated()]
    if len(dup):
        raise InputError(path, f"utterance {dup.iloc[0]!r} appears twice")
    return dict(zip(df["utterance"], df["speaker"]))


def normalise_track_files(track_paths: Sequence[str | os.PathLike], *, speakers: str | os.PathLike,
                          out_dir: str | os.PathLike, model_out: str | os.PathLike,
                          rest_quantile: float = 0.15, train: Sequence[str] | None = None,
                          captures: Sequence[str | os.PathLike] | None = None,
                          bridge_margin_s: float | None = None,
                          ) -> ArticulationNormaliser:
    """:func:`normalise_tracks` from files: ``{out_dir}/{utt}.h5`` and the normaliser's JSON.

    With ``captures`` and ``bridge_margin_s``, each track's frames without a face (no marker
    at all in its raw capture) are first bridged linearly, as ``animepipe bench video`` does
    (:func:`animepipe.capture.video.repair.bridge_capture_gaps`), and the normaliser learns from
    and scales the bridged tracks.

    Parameters
    ----------
    track_paths : sequence of path-like
        Training tracks ``R/tracks/{utt}.h5`` (the utterance is the file stem).
    speakers : path-like
        Speaker table (:func:`read_speaker_table`) naming every utterance.
    out_dir : path-like
        Folder of the scaled tracks (never the input tracks' folder).
    model_out : path-like
        Normaliser JSON (``R/models/articulation.json``).
    rest_quantile : float
        Config ``video.rest_quantile``.
    train : sequence of str, optional
        The session's training utterances; a track outside them is refused (a held-out
        recording is never rescaled).
    captures : sequence of path-like, optional
        The raw capture C3D of each track, in the order of ``track_paths`` (``CAPTURE/{utt}.c3d``,
        the one the cleaning stage read); read only when ``bridge_margin_s`` is set.
    bridge_margin_s : float or None
        Config ``video.bridge_margin_s``: tracked seconds bridged too each side of a run of
        frames without a face (needs ``captures``); None: no bridging.

    Raises
    ------
    InputError
        Unreadable or inconsistent input; nothing is written then. All outputs are renamed
        into place only once every one is complete.
    """
    import contextlib

    from animepipe.errors import InputError

    paths = [Path(p) for p in track_paths]
    if not paths:
        raise InputError(None, "no training tracks")
    if bridge_margin_s is not None and captures is None:
        raise ValueError("bridge_margin_s needs the raw captures")
    if captures is not None and len(captures) != len(paths):
        raise InputError(Path(captures[0]).parent if captures else None,
                         f"{len(captures)} captures for {len(paths)} tracks: give one per track, in order")
    out = Path(out_dir)
    stems = [p.stem for p in paths]
    if len(set(stems)) < len(stems):
        raise InputError(paths[0].parent, "two tracks of the same utterance")
    for p in paths:
        if p.parent.resolve() == out.resolve():
            raise InputError(p, "the output folder would overwrite the input tracks")
        if train is not None and p.stem not in set(train):
            raise InputError(p, f"utterance {p.stem!r} is not a training utterance")
    who = read_speaker_table(speakers)
    lost = [u for u in stems if u not in who]
    if lost:
        raise InputError(speakers, f"no speaker for utterance {lost[0]!r} ({len(lost)} missing)")
    tracks = {p.stem: Track.load(p) for p in paths}
    first = tracks[stems[0]]
    for p in paths:
        t = tracks[p.stem]
        if list(t.names) != list(first.names):
            raise InputError(p, f"marker names differ from {paths[0].name}'s")
    need = ArticulationNormaliser()
    if need.group not in first.groups or any(n not in first.names for n in need.mouth):
        raise InputError(paths[0], f"needs motion group {need.group!r} and markers {list(need.mouth)}")
    if bridge_margin_s is not None:  # as the bench's database: bridged first, then scaled
        tracks = _bridged(tracks, paths, [Path(c) for c in captures], margin_s=float(bridge_margin_s))
    try:
        norm, scaled = normalise_tracks(tracks, speakers=who, rest_quantile=rest_quantile)
    except ValueError as exc:  # a speaker without a tracked frame
        raise InputError(paths[0].parent, str(exc)) from None
    # Every output goes to a temporary name first; renamed only when all are written (the
    # normaliser last), so a failure leaves none of them.
    with contextlib.ExitStack() as stack:
        model_tmp = stack.enter_context(atomic_path(model_out))
        for u, t in scaled.items():
            t.save(stack.enter_context(atomic_path(out / f"{u}.h5")))
        norm.save(model_tmp)
    return norm


def _bridged(tracks: dict[str, Track], paths: Sequence[Path], captures: Sequence[Path], *,
             margin_s: float) -> dict[str, Track]:
    """Each track with its frames without a face bridged from its raw capture (nothing written)."""
    from animepipe.capture.video.repair import bridge_capture_gaps
    from animepipe.errors import InputError
    from animepipe.io.c3d import read_c3d

    out = {}
    for p, c in zip(paths, captures):
        t = tracks[p.stem]
        raw = read_c3d(c).track  # InputError naming the file when it is no C3D
        if not np.isclose(raw.rate, t.rate):
            raise InputError(c, f"capture at {raw.rate:g} Hz, its track {p.name} at {t.rate:g} Hz")
        try:
            out[p.stem] = bridge_capture_gaps(t, raw.markers, margin_s=margin_s)
        except ValueError as exc:  # no frame with a face at all
            raise InputError(c, f"{exc} (no frame of the capture has a marker)") from None
    return out
