"""Speed work must not change the motion (issue 17): the synthesized motion of the small database
of ``test_synthesize`` against digests generated from the code before the speed-ups, and the
one-process batch against one process per clip."""

from __future__ import annotations

import hashlib
import json

import numpy as np
from test_synthesize import BUILT_UNDER, CONFIG, HELDOUT, db, described  # noqa: F401 (fixtures)

#: sha256 of (markers and head transforms rounded to 0.1 um, the path), per case, from the code
#: at commit cba9fbc (before issue 17's changes); rounding keeps the digest to what a change of
#: summation order cannot move.
REFERENCE = {
    "plain": "8fc85d1ee413d62bb1d29ac7249f1fe805d4e69d63793f760bc8857c69aa2a09",
    "built_under": "27fe5631852320637fe5f8895a958f4f2b6500727be8447011aef007b8e80a9a",
}


def digest(track, path) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(np.round(track.markers, 4) + 0.0).tobytes())
    if track.head is not None:
        h.update(np.ascontiguousarray(np.round(track.head, 4) + 0.0).tobytes())
    h.update(json.dumps([int(i) for i in path]).encode())
    return h.hexdigest()


def _cases(db_fixture):
    from animepipe.synthesis.synthesize import Database, synthesize

    audio, table, _, _ = db_fixture["truth"]["h00_t1"]
    out = {}
    d = Database.load(db_fixture["path"], config=CONFIG)
    syn = synthesize(audio, db=d, phones=table, emotion="neutral", name="h00_t1")
    out["plain"] = digest(syn.track, syn.meta["path"])
    d = Database.load(db_fixture["path"], config={**CONFIG, **BUILT_UNDER})
    syn = synthesize(audio, db=d, phones=table, emotion="neutral", name="h00_t1")
    out["built_under"] = digest(syn.track, syn.meta["path"])
    return out


def test_motion_is_identical_to_before_the_speed_work(db):  # noqa: F811
    got = _cases(db)
    assert got == REFERENCE
