"""The results folder's layout: the one place that spells where each stage writes.

The rules and the code ask a :class:`Layout` for paths instead of spelling them, so a folder
is renamed in one line. Per-item paths take the item's name and default to a Snakemake
wildcard (``Layout("results").track()`` is ``"results/tracks/{utt}.h5"``), so a rule file and
a stage's code use the same call.

Stages, in the order data flows::

    capture/        the capture session (simulate), or a folder of the user's captures
    video_landmarks/ video_capture/   track-video, video-corpus (a capture folder from video)
    tracks/ audio/ qc/        clean (per utterance)
    phones/ prosody/          align (per utterance)
    tracks_db/                normalise-articulation (video corpora with several speakers)
    models/ graph/            the database: decompose, graph, smoother, refiner, classifier, maps
    clips/{clip}/             synthesize, render, export (per clip)
    regression/ classify/ emotion_map/ report/   evaluation

Paths inside a capture folder (the sheet, C3D/WAV, truth, face, demo clips) take ``capture=``
for a folder other than the simulated ``capture/`` (config ``capture.folder``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

#: a built database's model files, relative to its folder: key -> path
DATABASE_FILES: dict[str, str] = {
    "nodes": "graph/nodes.parquet",
    "curves": "graph/curves.h5",
    "model": "models/pca_ica.npz",
    "smoother": "models/smoother.json",
    "refiner": "models/refiner.npz",
    "emotion_maps": "models/emotion_maps.h5",
    "classifier": "models/svm.h5",
    "baselines": "models/baselines.npz",
    "articulation": "models/articulation.json",
    "rig_binding": "models/rig_binding.json",
}

#: the manifest a built database describes itself with
MANIFEST = "manifest.json"


def capture_layout(folder: str | os.PathLike) -> Layout:
    """The paths inside one capture folder (sheet, C3D/WAV, truth, face, demo clips) alone."""
    return Layout(folder, capture_folder=folder)


@dataclass(frozen=True)
class Layout:
    """Paths inside one results folder (``root``), as strings.

    Parameters
    ----------
    root : str or os.PathLike
        The results folder (the config's ``results``), relative or absolute.
    capture_folder : str or os.PathLike, optional
        A capture folder elsewhere (config ``capture.folder``, or one a stage writes); default
        ``root/capture``, the simulated session.
    """

    root: str | os.PathLike
    capture_folder: str | os.PathLike | None = None

    def _p(self, *parts: str) -> str:
        return str(Path(self.root, *parts)) if str(self.root) not in ("", ".") else str(Path(*parts))

    # ------------------------------------------------------------------ whole-run files
    @property
    def config(self) -> str:
        """The effective config of the last run (``config.yaml``)."""
        return self._p("config.yaml")

    @property
    def manifest(self) -> str:
        """The database's manifest (:mod:`animepipe.database.manifest`)."""
        return self._p(MANIFEST)

    # ------------------------------------------------------------------ capture
    @property
    def capture(self) -> str:
        """The capture folder: ``capture_folder``, else the simulated session's ``root/capture``."""
        return str(self.capture_folder) if self.capture_folder is not None else self._p("capture")

    def capture_sheet(self, *, capture: str | os.PathLike | None = None) -> str:
        """A capture folder's session sheet (``sessions.tsv``); default the simulated one."""
        return str(Path(capture or self.capture, "sessions.tsv"))

    @property
    def session(self) -> str:
        """The session as built (``session.tsv``): the capture sheet's usable rows, which the
        stages after cleaning read (:func:`animepipe.capture.sheet.write_session`)."""
        return self._p("session.tsv")

    def capture_c3d(self, utt: str = "{utt}", *, capture: str | os.PathLike | None = None) -> str:
        return str(Path(capture or self.capture, f"{utt}.c3d"))

    def capture_wav(self, utt: str = "{utt}", *, capture: str | os.PathLike | None = None) -> str:
        return str(Path(capture or self.capture, f"{utt}.wav"))

    def speakers(self, *, capture: str | os.PathLike | None = None) -> str:
        """A video corpus's speaker table (``video.tsv``, written by ``video-corpus``)."""
        return str(Path(capture or self.capture, "video.tsv"))

    def truth(self, utt: str = "{utt}", ext: str = "h5", *, capture: str | os.PathLike | None = None) -> str:
        """A simulated take's ground truth: ``h5`` (world), ``head.h5`` or ``phones.tsv``."""
        return str(Path(capture or self.capture, "truth", f"{utt}.{ext}"))

    def face(self, name: str, *, capture: str | os.PathLike | None = None) -> str:
        """The demo face: ``face.obj``, ``face_markers.json`` or ``rest.h5``."""
        return str(Path(capture or self.capture, "face", name))

    def demo(self, name: str, *, capture: str | os.PathLike | None = None) -> str:
        """The demo sentences: the batch sheet ``clips.tsv`` and ``{clip}.wav``."""
        return str(Path(capture or self.capture, "demo", name))

    # ------------------------------------------------------------------ video capture
    def video_landmarks(self, vclip: str = "{vclip}") -> str:
        """A video clip's tracked face landmarks (``track-video``), npz."""
        return self._p("video_landmarks", f"{vclip}.npz")

    @property
    def video_landmarks_dir(self) -> str:
        return self._p("video_landmarks")

    @property
    def video_capture(self) -> str:
        """The capture folder ``video-corpus`` makes from the clips (read like a C3D session)."""
        return self._p("video_capture")

    # ------------------------------------------------------------------ clean, align
    def track(self, utt: str = "{utt}") -> str:
        """A cleaned track (head coordinates), HDF5."""
        return self._p("tracks", f"{utt}.h5")

    def track_db(self, utt: str = "{utt}") -> str:
        """A training track with its speaker's articulation normalised (video corpora)."""
        return self._p("tracks_db", f"{utt}.h5")

    @property
    def tracks_dir(self) -> str:
        return self._p("tracks")

    @property
    def tracks_db_dir(self) -> str:
        return self._p("tracks_db")

    def audio(self, utt: str = "{utt}") -> str:
        """An utterance's audio, 16 kHz mono WAV."""
        return self._p("audio", f"{utt}.wav")

    def qc(self, utt: str = "{utt}", ext: str = "tsv") -> str:
        """An utterance's QC row (``tsv``) or plot (``png``)."""
        return self._p("qc", f"{utt}.{ext}")

    @property
    def qc_table(self) -> str:
        """All utterances' QC rows in one table."""
        return self._p("qc", "qc.tsv")

    def phones(self, utt: str = "{utt}", ext: str = "parquet") -> str:
        """An utterance's phoneme table (``parquet``) or its ``TextGrid``."""
        return self._p("phones", f"{utt}.{ext}")

    def prosody(self, utt: str = "{utt}") -> str:
        """An utterance's RASTA-PLP prosody features, HDF5."""
        return self._p("prosody", f"{utt}.h5")

    # ------------------------------------------------------------------ the database
    def db(self, key: str) -> str:
        """A model file of the database by key (:data:`DATABASE_FILES`)."""
        return self._p(DATABASE_FILES[key])

    @property
    def graph_dir(self) -> str:
        """The Anime Graph's folder (its nodes and curves, :class:`AnimeGraph.save`)."""
        return str(Path(self.db("nodes")).parent)

    # ------------------------------------------------------------------ clips
    def clip_dir(self, clip: str = "{clip}") -> str:
        return self._p("clips", clip)

    def clip(self, name: str, clip: str = "{clip}") -> str:
        """A file of a synthesized clip: ``motion.h5``, ``meta.json``, ``clip.mp4``, ..."""
        return self._p("clips", clip, name)

    # ------------------------------------------------------------------ evaluation
    def emotion_map(self, name: str) -> str:
        """The emotion mapping's report files (``split.tsv``)."""
        return self._p("emotion_map", name)

    def regression(self, name: str) -> str:
        return self._p("regression", name)

    def classify(self, name: str) -> str:
        return self._p("classify", name)

    def report(self, name: str) -> str:
        return self._p("report", name)
