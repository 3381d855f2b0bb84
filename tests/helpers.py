"""Helpers shared by the test folders: the project's root and the reference data beside it."""

from __future__ import annotations

import os
from pathlib import Path

#: The checkout under test.
ROOT = Path(__file__).resolve().parents[1]

#: The reference data (``../shared/data`` beside the checkout; ``ANIMEPIPE_SHARED_DATA`` names
#: another place, e.g. for a second worktree). Tests that need a part of it skip when it is absent.
SHARED = Path(os.environ.get("ANIMEPIPE_SHARED_DATA") or ROOT.parent / "shared" / "data")
