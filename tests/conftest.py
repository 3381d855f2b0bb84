"""Shared test fixtures: paths to the project and to the reference data beside it."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Keep BLAS single-threaded: tests run two at a time on small machines.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

from helpers import ROOT, SHARED


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data``; tests that need it skip when it is absent."""
    if not SHARED.is_dir():
        pytest.skip(f"reference data not found at {SHARED}")
    return SHARED


@pytest.fixture(scope="session")
def simulated_session(tmp_path_factory):
    """Factory ``(preset="tiny", seed=2005, limit=None) -> capture folder`` of the simulator.

    Each distinct session is simulated once per test run and shared: tests read it and write
    their outputs elsewhere. Skips when the simulator's dependencies are missing.
    """
    made: dict[tuple, Path] = {}

    def make(*, preset: str = "tiny", seed: int = 2005, limit: int | None = None) -> Path:
        key = (preset, seed, limit)
        if key not in made:
            simulate = pytest.importorskip("animepipe.capture.simulate")
            out = tmp_path_factory.mktemp(f"sim_{preset}_{seed}_{limit}") / "capture"
            simulate.simulate_session(out, preset=preset, seed=seed, limit=limit)
            made[key] = out
        return made[key]

    return make
