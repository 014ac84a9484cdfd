"""Shared test set-up: paths, seeded plants, BLAS and viewer settings."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Multithreaded OpenBLAS spins on this 2-core class of machine; tests stay single-threaded.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# Rerun reads no environment variable for analytics (only `rerun analytics disable` opts out):
# scripts/install-test-deps.sh runs that, and the viewer tests give the rerun CLI a private config.

ROOT = Path(__file__).resolve().parents[1]
RECORDINGS = ROOT / "recordings"


@pytest.fixture(scope="session")
def recordings_dir() -> Path:
    return RECORDINGS
