"""Motion capture from talking-face video (MediaPipe face mesh -> virtual markers -> C3D session).

:mod:`.landmarks` tracks and turns landmarks into mm markers (speaker normalisation, resampling);
:mod:`.corpus` builds a capture folder (``sessions.tsv``, ``{utt}.c3d``, ``{utt}.wav``) from clips.
"""

from animepipe.capture.video.landmarks import MARKERS, marker_groups, mediapipe_available

__all__ = ["MARKERS", "marker_groups", "mediapipe_available"]
