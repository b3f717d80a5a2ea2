"""Shared fixtures: a small RGBD rig, a small simulated session and the location of the real data sets."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from mvdhpe.cli import main
from mvdhpe.synth.procedural import ring_rig

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("MVDHPE_SHARED_DATA", ROOT.parent / "shared" / "data"))


def shared(*parts: str) -> Path:
    """Path under the shared data folder; skips the test when it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared data not available: {path}")
    return path


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture
def rig():
    return ring_rig(4, rng=np.random.default_rng(7))


@pytest.fixture(scope="session")
def office_small(tmp_path_factory) -> Path:
    """A simulated office session (4 RGBD cameras, 4 people, 24 frames at 320x180, ground truth); read-only:
    copy it to damage it."""
    root = tmp_path_factory.mktemp("cal") / "office"
    assert main(["-q", "synth", "--preset", "office", "--frames", "24", "--size", "small", "--out", str(root)]) == 0
    return root
