"""TRC export for OpenSim: Pose2Sim's layout, Y up, one file per person, missing markers empty."""

from __future__ import annotations

import numpy as np
import pytest

from mvdhpe.camera import Pose
from mvdhpe.errors import DataError
from mvdhpe.io.trc import TRC_MARKERS, read_trc, save_trc
from mvdhpe.synth.procedural import walking_people


@pytest.fixture
def people():
    poses = walking_people(n_people=2, n_frames=12, rng=np.random.default_rng(3))
    poses.joints[4, 1, 15] = np.nan  # person 1's left ankle unseen in frame 4
    return poses


def test_z_up_world_maps_like_pose2sim(people, tmp_path):
    paths = save_trc(tmp_path, people, fps=30.0)
    assert [p.name for p in paths] == ["person_0.trc", "person_1.trc"]
    lines = paths[0].read_text().splitlines()
    assert lines[0] == "PathFileType\t4\t(X/Y/Z)\tperson_0.trc"
    assert lines[2].split("\t") == ["30", "30", "12", "17", "m", "30", str(int(people.frames[0])), "12"]
    markers, times, xyz = read_trc(paths[0])
    assert markers == list(TRC_MARKERS) and np.allclose(np.diff(times), 1 / 30, atol=1e-5)
    k = np.argmax(people.ids[0] == 0)
    np.testing.assert_allclose(xyz[0], people.joints[0, k][:, [1, 2, 0]], atol=1e-6)  # (y, z, x), Y up


def test_up_comes_from_the_people_in_any_world(people, tmp_path):
    """Poses in a camera's frame (y down, tilted) still come out standing upright along +Y."""
    tilt = Pose.from_rvec(np.array([-1.9, 0.2, 0.1]), np.array([0.1, 1.2, 3.0]))
    seen_from_camera = type(people)(people.frames, people.ids, tilt.apply(people.joints), people.skeleton)
    _, _, xyz = read_trc(save_trc(tmp_path, seen_from_camera, fps=30.0)[1])
    head_above_ankles = xyz[:, 0, 1] - np.nanmean(xyz[:, 15:17, 1], axis=1)
    assert np.all(head_above_ankles > 1.2)
    assert np.isnan(xyz[4, 15]).all() and np.isfinite(xyz[4, 16]).all()


def test_no_pose_to_tell_up_from(tmp_path):
    poses = walking_people(n_people=1, n_frames=3)
    poses.joints[:] = np.nan
    with pytest.raises(DataError, match="which way is up"):
        save_trc(tmp_path, poses, fps=30.0)
    assert not list(tmp_path.iterdir())


def test_opensim_reads_the_file(people, tmp_path):
    osim = pytest.importorskip("opensim", reason="OpenSim's Python package is not installed")
    path = save_trc(tmp_path, people, fps=30.0)[1]
    table = osim.TimeSeriesTableVec3(str(path))
    assert table.getNumRows() == 12 and list(table.getColumnLabels()) == list(TRC_MARKERS)
    assert table.getTableMetaDataAsString("Units") == "m"
