"""Shared fixtures: a small RGBD rig, a small simulated session, one run of it and the location of the real
data sets."""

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


@pytest.fixture(scope="session")
def office_run(office_small, tmp_path_factory) -> Path:
    """The output folder of one complete ``mvdhpe run`` of ``office_small`` (default settings); read-only: copy it
    to change it (a copy of it is up to date)."""
    out = tmp_path_factory.mktemp("run") / "out"
    assert main(["-q", "run", str(office_small), "--out", str(out)]) == 0
    return out


def without_depth(src: Path, dest: Path, cameras: tuple[str, ...] | None = None) -> Path:
    """A copy of session ``src`` at ``dest`` whose ``cameras`` (default: all) are colour-only:
    no depth_* keys in cameras.toml, no depth/ folder."""
    import shutil

    import tomli_w

    from mvdhpe.io.calibration import tomllib

    shutil.copytree(src, dest)
    table = tomllib.loads((dest / "cameras.toml").read_text())
    for cam in (t for t in table.values() if "name" in t and (cameras is None or t["name"] in cameras)):
        for key in [k for k in cam if k.startswith("depth_")]:
            del cam[key]
        shutil.rmtree(dest / cam["name"] / "depth")
    (dest / "cameras.toml").write_text(tomli_w.dumps(table))
    return dest


@pytest.fixture(scope="session")
def office_mixed(office_small, tmp_path_factory) -> Path:
    """``office_small`` with kinect_3 colour-only (3 RGBD cameras + 1 colour camera); read-only."""
    return without_depth(office_small, tmp_path_factory.mktemp("mixed") / "office", ("kinect_3",))


@pytest.fixture(scope="session")
def office_rgb(office_small, tmp_path_factory) -> Path:
    """``office_small`` without any depth (4 colour cameras); read-only."""
    return without_depth(office_small, tmp_path_factory.mktemp("rgb") / "office")


@pytest.fixture(scope="session")
def rgb_run(office_rgb, tmp_path_factory) -> Path:
    """The output folder of one complete ``mvdhpe run`` of ``office_rgb`` (read-only, as ``office_run``)."""
    out = tmp_path_factory.mktemp("rgb_run") / "out"
    assert main(["-q", "run", str(office_rgb), "--out", str(out)]) == 0
    return out
