import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mvdhpe.camera import Pose
from mvdhpe.evaluation import evaluate_cameras, evaluate_poses, match_persons, pcp_correct
from mvdhpe.poses import Poses3D
from mvdhpe.skeleton import COCO13_PCP, COCO17, SHELF15
from mvdhpe.synth.procedural import walking_people


@pytest.fixture
def truth():
    return walking_people(3, 20, rng=np.random.default_rng(3))


def test_truth_against_itself_is_perfect(truth):
    s = evaluate_poses(truth, truth)
    assert s.pcp_average == 100.0 and s.mpjpe_mm == 0.0 and s.matched == s.gt_persons == 60
    assert s.protocol == "coco13" and set(s.pcp_per_part.values()) == {100.0}


def test_one_wrong_wrist_costs_one_part_in_one_frame(truth):
    pred_joints = truth.joints.copy()
    wrist = COCO17.index("left_wrist")
    pred_joints[0, 0, wrist] += [0.5, 0, 0]  # far off: left lower arm wrong
    s = evaluate_poses(Poses3D(truth.frames, truth.ids, pred_joints), truth)
    assert s.pcp_per_actor[0] == pytest.approx(100 * (1 - 1 / (20 * 10)))
    assert s.pcp_per_actor[1] == 100.0
    assert s.pcp_per_part["left_lower_arm"] == pytest.approx(100 * (1 - 1 / 60))
    assert s.mpjpe_mm == pytest.approx(500.0 / (60 * 13))


def test_threshold_is_half_the_part_length():
    gt = np.zeros((17, 3))
    gt[COCO17.index("left_shoulder")] = [0, 0, 0]
    gt[COCO17.index("left_elbow")] = [0, 0, -0.3]
    pred = gt.copy()
    pred[COCO17.index("left_elbow")] = [0.29, 0, -0.3]  # mean endpoint error 0.145 <= 0.15
    assert pcp_correct(pred, gt, COCO13_PCP)[0] == 1.0
    pred[COCO17.index("left_elbow")] = [0.31, 0, -0.3]
    assert pcp_correct(pred, gt, COCO13_PCP)[0] == 0.0


def test_unmatched_person_scores_zero_and_ids_are_matched_by_position(truth):
    # swap the persons' slots and drop person 2 from every frame
    joints = truth.joints[:, [1, 0, 2]].copy()
    ids = np.tile([7, 8, -1], (truth.num_frames, 1))
    s = evaluate_poses(Poses3D(truth.frames, ids, joints), truth)
    assert s.pcp_per_actor == {0: 100.0, 1: 100.0, 2: 0.0}
    assert s.pcp_average == pytest.approx(200 / 3) and s.matched == 40 and s.mpjpe_mm == 0.0
    assert evaluate_poses(Poses3D(truth.frames, ids, joints), truth, actors=[0]).pcp_average == 100.0


def test_match_persons_hungarian():
    a = np.zeros((2, 17, 3))
    a[1] += 1.0
    b = np.stack([a[1] + 0.01, a[0] + 0.3, a[0]])
    assert sorted(match_persons(b, a)) == [(0, 2), (1, 0)]
    assert match_persons(np.zeros((0, 17, 3)), a) == []


def test_shelf_protocol_on_converted_estimates(truth):
    gt = truth.to_skeleton("shelf15")
    s = evaluate_poses(truth, gt)  # COCO estimates are converted to SHELF15
    assert s.protocol == "shelf10" and s.pcp_average == 100.0
    assert 0.0 < s.mpjpe_mm < 15.0  # only neck and head top follow the published Shelf head convention
    assert len(SHELF15) == 15


def test_camera_errors(rig):
    s = evaluate_cameras(rig, rig).summary()
    assert all(abs(v) < 1e-9 for k, v in s.items() if k not in ("camera.similarity.scale", "camera.count"))
    assert s["camera.count"] == len(rig)
    # the same rig in another world frame, scaled x2: gauge errors show the scale, similarity does not
    T = Pose(Rotation.from_rotvec([0.3, -0.2, 1.0]).as_matrix(), [1.0, 2.0, 0.5])
    moved = [c.with_pose(Pose(c.pose.R @ T.R.T, 2.0 * (c.pose.t - c.pose.R @ T.R.T @ T.t))) for c in rig]
    s = evaluate_cameras(moved, rig).summary()
    assert s["camera.rotation_deg_mean"] == pytest.approx(0.0, abs=1e-9)
    ref = rig[0].center
    expected = np.mean([1000 * np.linalg.norm(c.center - ref) for c in rig[1:]])  # distances doubled
    assert s["camera.position_mm_mean"] == pytest.approx(expected, rel=1e-9)
    assert s["camera.similarity.scale"] == pytest.approx(0.5)
    assert s["camera.similarity.position_mm_mean"] == pytest.approx(0.0, abs=1e-6)
    assert s["camera.pairwise_rotation_deg_mean"] == pytest.approx(0.0, abs=1e-9)


def test_camera_rotation_error_of_one_camera(rig):
    off = Rotation.from_rotvec([0, np.radians(2.0), 0]).as_matrix()
    bad = [rig[0], rig[1].with_pose(Pose(off @ rig[1].pose.R, off @ rig[1].pose.t)), *rig[2:]]
    e = evaluate_cameras(bad, rig)
    np.testing.assert_allclose(e.rotation_deg, [0, 2.0, 0, 0], atol=1e-9)
    assert np.isclose(e.pairwise_rotation_deg, 2.0).sum() == 3  # the three pairs with camera 1


def test_shelf_head_from_the_ears_along_the_trunk(truth):
    from mvdhpe.evaluation.pose_metrics import SHELF_HEAD_TOP_ABOVE_EARS_M, shelf_from_coco
    from mvdhpe.skeleton import COCO17, SHELF15

    j = truth.joints
    idx = COCO17.index
    m = (j[..., idx("left_shoulder"), :] + j[..., idx("right_shoulder"), :]) / 2
    hips = (j[..., idx("left_hip"), :] + j[..., idx("right_hip"), :]) / 2
    ears = (j[..., idx("left_ear"), :] + j[..., idx("right_ear"), :]) / 2
    up = (m - hips) / np.linalg.norm(m - hips, axis=-1, keepdims=True)
    shelf = shelf_from_coco(truth)
    np.testing.assert_allclose(shelf.joints[..., SHELF15.index("neck"), :], (m + j[..., idx("nose"), :]) / 2, atol=1e-9)
    np.testing.assert_allclose(
        shelf.joints[..., SHELF15.index("head_top"), :], ears + SHELF_HEAD_TOP_ABOVE_EARS_M * up, atol=1e-9
    )
    np.testing.assert_allclose(shelf.joints[..., SHELF15.index("left_knee"), :], j[..., idx("left_knee"), :], atol=1e-9)
    one_ear = truth.joints.copy()
    one_ear[..., idx("right_ear"), :] = np.nan  # the other ear stands in
    top = shelf_from_coco(type(truth)(truth.frames, truth.ids, one_ear)).joints[..., SHELF15.index("head_top"), :]
    np.testing.assert_allclose(top, j[..., idx("left_ear"), :] + SHELF_HEAD_TOP_ABOVE_EARS_M * up, atol=1e-9)


def test_poses_are_scored_metric_and_after_similarity_alignment(rig, truth):
    from mvdhpe.evaluation import evaluate

    # the rig and the poses in another world frame, scaled x2 (a wrong metric scale)
    T = Pose(Rotation.from_rotvec([0.3, -0.2, 1.0]).as_matrix(), [1.0, 2.0, 0.5])
    moved = [c.with_pose(Pose(c.pose.R @ T.R.T, 2.0 * (c.pose.t - c.pose.R @ T.R.T @ T.t))) for c in rig]
    est = Poses3D(truth.frames, truth.ids, 2.0 * T.apply(truth.joints), truth.skeleton)
    m = evaluate(moved, rig, est, truth)
    assert m["similarity.pcp.average"] == 100.0 and m["similarity.mpjpe_mm"] == pytest.approx(0.0, abs=1e-6)
    assert m["pcp.average"] < 50 and m["mpjpe_mm"] > 100  # the metric figures show the scale
    assert evaluate(rig, rig, truth, truth)["pcp.average"] == 100.0
    assert "similarity.pcp.average" not in evaluate(rig[:2], rig[:2], truth, truth)  # 2 cameras: no similarity
    assert set(evaluate(None, None, truth, truth)) == set(evaluate_poses(truth, truth).summary())  # poses alone


def test_in_view_keeps_the_joints_some_camera_pictures_and_nothing_else(truth, rig):
    from mvdhpe.evaluation import in_view
    from mvdhpe.synth.procedural import look_at

    centre = np.nanmean(truth.joints.reshape(-1, 3), axis=0)
    back = centre + [0.0, -12.0, 0.5]
    whole = rig[0].with_pose(look_at(back, centre))  # 12 m back: everyone in the picture
    away = rig[0].with_pose(look_at(back, back + [0.0, -1.0, 0.0]))  # everyone behind it
    hip = truth.joints[0, 0, COCO17.index("left_hip")]
    close = rig[0].with_pose(look_at(hip + [0.0, -0.5, 0.0], hip))  # half a metre from one hip
    assert evaluate_poses(in_view(truth, [whole]), truth).pcp_average == 100.0
    assert evaluate_poses(in_view(truth, [away]), truth).pcp_average == 0.0
    part = in_view(truth, [close])
    inside = close.color.contains(close.project(truth.joints[0, 0]))
    assert 0 < inside.sum() < 17  # the picture cuts through that person
    np.testing.assert_array_equal(np.isfinite(part.joints[0, 0]).all(-1), inside)
    np.testing.assert_array_equal(part.joints[0, 0][inside], truth.joints[0, 0][inside])
    assert 0.0 < evaluate_poses(part, truth).pcp_average < 100.0
    assert evaluate_poses(in_view(truth, [close, whole]), truth).pcp_average == 100.0
