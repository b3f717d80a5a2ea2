"""TRC export for OpenSim: Pose2Sim's layout, Y up, one file per person, missing markers NaN."""

from __future__ import annotations

import numpy as np
import pytest

from mvdhpe.camera import Pose
from mvdhpe.errors import DataError
from mvdhpe.io.trc import read_trc, save_trc, trc_markers
from mvdhpe.poses import Poses3D
from mvdhpe.skeleton import convert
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
    assert lines[2].split("\t") == ["30", "30", "12", "19", "m", "30", str(int(people.frames[0])), "12"]
    markers, times, xyz = read_trc(paths[0])
    assert markers == list(trc_markers("coco17")) and np.allclose(np.diff(times), 1 / 30, atol=1e-5)
    k = np.argmax(people.ids[0] == 0)
    np.testing.assert_allclose(xyz[0, :17], people.joints[0, k][:, [1, 2, 0]], atol=1e-6)  # (y, z, x), Y up
    hips = people.joints[0, k, 11:13].mean(axis=0)[[1, 2, 0]]  # Pose2Sim's COCO-17 "Hip": the hips' midpoint
    np.testing.assert_allclose(xyz[0, markers.index("Hip")], hips, atol=1e-6)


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
    people.joints[2, np.argmax(people.ids[2] == 1), 11:13] = np.nan  # no hips: the row's last marker ("Hip") missing
    path = save_trc(tmp_path, people, fps=30.0)[1]
    table = osim.TimeSeriesTableVec3(str(path))
    hip = table.getDependentColumn("Hip")
    assert np.isnan(hip[2].get(0)) and np.isfinite(hip[3].get(0))
    assert table.getNumRows() == 12 and list(table.getColumnLabels()) == list(trc_markers("coco17"))
    assert table.getTableMetaDataAsString("Units") == "m"


#: The markers of Pose2Sim's HALPE_26 OpenSim setup (its Markers_Halpe26.xml, used by its scaling and IK).
POSE2SIM_HALPE26 = {"Nose", "Head", "Neck", "LShoulder", "RShoulder", "LElbow", "RElbow", "LWrist", "RWrist", "Hip",
                    "LHip", "RHip", "LKnee", "RKnee", "LAnkle", "RAnkle", "LBigToe", "LSmallToe", "LHeel", "RBigToe",
                    "RSmallToe", "RHeel"}  # fmt: skip


@pytest.fixture
def feet(people):
    """The walking people as HALPE_26, with feet 6-20 cm off the ankles."""
    joints = convert(people.joints, "coco17", "halpe26")
    for j, off in zip(range(20, 26), ([0.2, 0, -0.05], [0.2, 0, -0.05], [0.18, 0.05, -0.05], [0.18, -0.05, -0.05],
                                      [-0.06, 0, -0.07], [-0.06, 0, -0.07]), strict=True):  # fmt: skip
        joints[..., j, :] = joints[..., 15 + j % 2, :] + off
    return Poses3D(people.frames, people.ids, joints, "halpe26")


def test_feet_carry_pose2sims_names(feet, tmp_path):
    osim = pytest.importorskip("opensim", reason="OpenSim's Python package is not installed")
    path = save_trc(tmp_path, feet, fps=30.0)[0]
    markers, _, xyz = read_trc(path)
    assert POSE2SIM_HALPE26 <= set(markers) and len(markers) == 26
    k = np.argmax(feet.ids[0] == 0)
    np.testing.assert_allclose(xyz[0, markers.index("LHeel")], feet.joints[0, k, 24][[1, 2, 0]], atol=1e-6)
    table = osim.TimeSeriesTableVec3(str(path))
    assert POSE2SIM_HALPE26 <= set(table.getColumnLabels())
    heel = table.getDependentColumn("RHeel")[0]
    np.testing.assert_allclose([heel.get(i) for i in range(3)], feet.joints[0, k, 25][[1, 2, 0]], atol=1e-5)


def test_gaps_are_filled_as_pose2sim_fills_its_own():
    from mvdhpe.io.trc import fill_marker_gaps

    x = np.full((10, 2, 3), np.nan)
    x[[2, 5, 9], 0] = np.array([0.0, 3.0, 9.0])[:, None]
    short = fill_marker_gaps(x, 2)[:, 0, 0]  # the 2-frame gap interpolated, the 3-frame one and the ends nearest
    np.testing.assert_allclose(short, [0, 0, 0, 1, 2, 3, 3, 3, 9, 9])
    np.testing.assert_allclose(fill_marker_gaps(x, 3)[6:9, 0, 0], [4.5, 6, 7.5])
    assert np.isnan(fill_marker_gaps(x, 3)[:, 1]).all()  # never placed: stays missing
