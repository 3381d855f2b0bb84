"""The demo capture corpus: a simulated facial motion-capture session with speech.

:func:`plan` gives the session sheet of a preset (fast, no synthesis; the Snakefile calls it
at parse time, so this module imports nothing heavy). :func:`simulate_session` makes the whole
session: espeak-ng speech with emotion-specific prosody, a procedural face whose markers move
with the speech's own phoneme timing, capture defects, and the files described in
``data_schemas/capture.md``.

Presets: ``tiny`` (tests, 17 short utterances), ``demo`` (90 utterances, the demo DAG),
``paper`` (the paper's 442 sentence-emotion pairs x 3 takes = 1326 utterances).
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from animepipe.capture.simulate.corpus import plan_rows

if TYPE_CHECKING:
    import pandas as pd

PRESETS = ("tiny", "demo", "paper")

__all__ = ["PRESETS", "plan", "simulate_session"]


def plan(*, preset: str, seed: int) -> pd.DataFrame:
    """The session sheet of a preset: one row per utterance.

    Parameters
    ----------
    preset : {"tiny", "demo", "paper"}
    seed : int
        The session seed. The plan itself does not depend on it (only the recordings do), so
        that a workflow's set of jobs is the same for every seed.

    Returns
    -------
    DataFrame
        Columns utterance, sentence, transcript, emotion, take, split (``sheet.COLUMNS``).
    """
    import pandas as pd

    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    int(seed)
    df = pd.DataFrame(plan_rows(preset), columns=["utterance", "sentence", "transcript", "emotion",
                                                  "take", "split"])
    return df


def simulate_session(outdir: str | os.PathLike, *, preset: str, seed: int, threads: int = 1,
                     limit: int | None = None, articulation: str | dict = "hand",
                     only: list[str] | None = None, speaker_variety: bool = False) -> dict:
    """Make the capture session of a preset in ``outdir`` (replaced atomically).

    ``threads`` worker processes; ``limit``: only the plan's first N utterances; ``only``:
    only those utterance ids; ``speaker_variety``: calibrated utterances said by several simulated
    speakers drawn from the real spread;
    ``articulation``: ``hand``, ``calibrated`` (the committed table fitted on real faces) or a
    table (dict). Returns a
    summary dict: utterances, minutes (of audio), markers, seconds.
    """
    from animepipe.capture.simulate.session import simulate_session as _run

    return _run(outdir, preset=preset, seed=seed, threads=threads, limit=limit, articulation=articulation,
                only=only, speaker_variety=speaker_variety)
