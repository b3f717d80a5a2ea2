"""Calibration from people: estimators, view graph, bundle adjustment, scale, ICP, floor."""

import warnings

import numpy as np
import pytest

from mvdhpe.calibration.calibrate import CalibrationConfig, calibrate_observations, real_detector_tolerance
from mvdhpe.calibration.essential import eight_point, recover_pose, sampson_distance
from mvdhpe.calibration.floor import cameras_up, fit_floor, floor_frame, to_frame
from mvdhpe.calibration.icp import refine_with_icp
from mvdhpe.calibration.pairwise import PairConfig, relative_pose
from mvdhpe.calibration.scale import scale_from_depth
from mvdhpe.camera import Pose
from mvdhpe.errors import CalibrationError
from mvdhpe.evaluation import evaluate_cameras
from mvdhpe.observations import Observations
from mvdhpe.rigid import rotation_angle_deg
from mvdhpe.skeleton import COCO13_FEET_INDICES, COCO13_INDICES, convert
from mvdhpe.synth.feet import gait_feet
from mvdhpe.synth.procedural import walking_people

NO_SCENE = {"icp": False, "floor": False}


def observe(cameras, joints, rng=None, px_noise=0.0, depth=True, see=None) -> Observations:
    """Exact (or noisy) observations of COCO-17 ``joints`` (T, P, 17, 3) by ``cameras``.

    ``see`` (T, P, V) bool limits which camera sees which person when.
    """
    j = np.asarray(COCO13_INDICES)
    X = joints[:, :, j]
    T, P, J, _ = X.shape
    px = np.stack([c.project(X) for c in cameras], axis=2)  # (T, P, V, J, 2)
    if px_noise:
        px = px + rng.normal(0, px_noise, px.shape)
    inside = np.stack([c.color.contains(px[:, :, v]) for v, c in enumerate(cameras)], axis=2)
    if see is not None:
        inside &= see[..., None]
    px = np.where(inside[..., None], px, np.nan)
    norm = np.stack([c.color.normalize(px[:, :, v]) for v, c in enumerate(cameras)], axis=2)
    pts = np.stack([c.pose.apply(X) for c in cameras], axis=2)
    pts = np.where(inside[..., None] & depth, pts, np.nan)
    unknown = [c.with_pose(Pose()) for c in cameras]
    return Observations(unknown, np.arange(T), np.arange(P), j, px, norm, inside.astype(float), pts)


@pytest.fixture
def people():
    return walking_people(3, 30, rng=np.random.default_rng(2)).joints


def errors(pred, gt):
    return evaluate_cameras(pred, gt).summary()


def test_eight_point_recovers_exact_relative_pose(rig, people):
    obs = observe(rig[:2], people)
    c = obs.pair(0, 1)
    E = eight_point(c.xa, c.xb)
    assert np.max(sampson_distance(E, c.xa, c.xb)) < 1e-9
    R, t, n_front = recover_pose(E, c.xa, c.xb)
    rel = rig[1].pose.compose(rig[0].pose.inverse())
    assert rotation_angle_deg(R, rel.R) < 1e-6
    np.testing.assert_allclose(t, rel.t / np.linalg.norm(rel.t), atol=1e-8)
    assert n_front == len(c)


@pytest.mark.parametrize("method", ["ours", "paper"])
def test_exact_correspondences_recover_true_poses(rig, people, method):
    res = calibrate_observations(observe(rig, people), CalibrationConfig(method=method, **NO_SCENE))
    e = errors(res.cameras, rig)
    assert e["camera.rotation_deg_mean"] < 1e-6
    assert e["camera.position_mm_mean"] < 1e-3  # 1e-6 m
    assert res.report["metric"]


def test_paper_estimator_and_default_agree_on_clean_data(rig, people, rng):
    obs = observe(rig, people, rng, px_noise=0.5)
    paper = calibrate_observations(obs, CalibrationConfig(method="paper", bundle=False, **NO_SCENE))
    ours = calibrate_observations(obs, CalibrationConfig(**NO_SCENE))
    for a, b in zip(paper.cameras, ours.cameras, strict=True):
        assert rotation_angle_deg(a.pose.R, b.pose.R) < 0.3
        assert np.linalg.norm(a.center - b.center) < 0.03
    assert errors(ours.cameras, rig)["camera.rotation_deg_mean"] < 0.05


def test_pairwise_rejects_wrong_matches(rig, people, rng):
    """A third of the matches swapped between people: the depth-guided estimate stays right."""
    obs = observe(rig[:2], people, rng, px_noise=1.0)
    wrong = obs.normalized.copy()
    wrong[::3, :, 1] = wrong[::3, ::-1, 1]  # camera 1 sees the persons in reverse order every third frame
    bad = Observations(obs.cameras, obs.frames, obs.persons, obs.joints, obs.pixels, wrong, obs.weights, obs.points)
    rel = relative_pose(bad.pair(0, 1), 600.0, "ours", PairConfig(), np.random.default_rng(0))
    true = rig[1].pose.compose(rig[0].pose.inverse())
    assert rotation_angle_deg(rel.pose.R, true.R) < 0.5
    assert np.linalg.norm(rel.pose.t - true.t) < 0.1


def test_run_is_deterministic_under_a_seed(rig, people, rng):
    obs = observe(rig, people, rng, px_noise=2.0)
    a = calibrate_observations(obs, CalibrationConfig(seed=3, **NO_SCENE))
    b = calibrate_observations(obs, CalibrationConfig(seed=3, **NO_SCENE))
    assert all(np.array_equal(x.pose.matrix, y.pose.matrix) for x, y in zip(a.cameras, b.cameras, strict=True))


def test_noisy_keypoints_give_accurate_metric_cameras(rig, people, rng):
    obs = observe(rig, people, rng, px_noise=2.0)
    e = errors(calibrate_observations(obs, CalibrationConfig(**NO_SCENE)).cameras, rig)
    assert e["camera.rotation_deg_mean"] < 0.1
    assert e["camera.position_mm_mean"] < 15


def test_rgb_only_is_right_up_to_similarity(rig, people, rng):
    obs = observe(rig, people, rng, px_noise=1.0, depth=False)
    res = calibrate_observations(obs, CalibrationConfig(method="rgb", **NO_SCENE))
    e = errors(res.cameras, rig)
    assert e["camera.similarity.rotation_deg_mean"] < 0.1
    assert e["camera.similarity.position_mm_mean"] < 20
    assert not res.report["metric"]
    assert 0.8 < e["camera.similarity.scale"] < 1.25  # from an assumed stature


def test_wider_tolerances_suit_noisy_real_detector_keypoints(rig, people):
    """10 px keypoint noise (a real network on 1280x720) breaks the simulator-tuned 4 px inlier
    threshold; scaled tolerances keep the cameras right (measured 1.15 vs 0.41 degrees)."""
    obs = observe(rig, people, np.random.default_rng(1), px_noise=10.0, depth=False)
    tight, wide = (errors(calibrate_observations(obs, CalibrationConfig(method="rgb", tolerance_scale=k,
                   **NO_SCENE)).cameras, rig)["camera.similarity.rotation_deg_mean"] for k in (1.0, 3.0))  # fmt: skip
    assert wide < 0.6 and wide < 0.6 * tight
    assert real_detector_tolerance(rig) == pytest.approx(4.0 * 1280 / 1920)
    with pytest.raises(CalibrationError, match="tolerance_scale must be positive"):
        calibrate_observations(obs, CalibrationConfig(method="rgb", tolerance_scale=0.0, **NO_SCENE))


def test_cameras_that_share_no_person_are_named(rig, people):
    T, P = people.shape[:2]
    see = np.ones((T, P, 4), bool)
    see[:, :, 3] = False
    see[:, 0, :] = False
    see[:, 0, 3] = True  # only camera 3 ever sees person 0, and it sees nobody else
    with pytest.raises(CalibrationError, match="kinect_3"):
        calibrate_observations(observe(rig, people, see=see), CalibrationConfig(**NO_SCENE))


def observe_with_feet(cameras, people, rng, px_noise: float) -> Observations:
    """Noisy observations of the 13 joints and the six foot points (2D only, as a calibration gathers
    them) of COCO-17 ``people`` (T, P, 17, 3) given simulated feet; depth with 1 cm noise."""
    joints = convert(people, "coco17", "halpe26")
    for p in range(people.shape[1]):
        joints[:, p, 20:] = gait_feet(people[:, p], 1.7)
    j = np.asarray(COCO13_FEET_INDICES)
    X = joints[:, :, j]
    px = np.stack([c.project(X) for c in cameras], axis=2)
    px = px + rng.normal(0, px_noise, px.shape)
    inside = np.stack([c.color.contains(px[:, :, v]) for v, c in enumerate(cameras)], axis=2)
    px = np.where(inside[..., None], px, np.nan)
    norm = np.stack([c.color.normalize(px[:, :, v]) for v, c in enumerate(cameras)], axis=2)
    pts = np.stack([c.pose.apply(X) for c in cameras], axis=2) + rng.normal(0, 0.01, px.shape[:-1] + (3,))
    pts = np.where(inside[..., None] & (j < 17)[:, None], pts, np.nan)
    unknown = [c.with_pose(Pose()) for c in cameras]
    return Observations(unknown, np.arange(len(X)), np.arange(X.shape[1]), j, px, norm, inside.astype(float), pts)


def test_feet_join_the_bundle_adjustment_and_leave_the_depth_guided_pairwise_poses_alone(rig, people):
    """Toes and heels, when asked for, are 2D matches of the bundle adjustment only: matches without depth
    would outvote the depth points in the pairwise choice (with them there, the pairwise rotation error of
    ten such two-camera draws grew from 0.12 to 0.57 degrees on average)."""
    obs = observe_with_feet(rig[:3], people[:5, :2], np.random.default_rng(5), px_noise=3.0)
    core = obs.with_joints(obs.joints < 17)
    assert obs.weights[..., 13:].sum() > 0 and np.isnan(obs.points[..., 13:, :]).all()
    pairwise = [calibrate_observations(o, CalibrationConfig(bundle=False, **NO_SCENE)) for o in (obs, core)]
    for a, b in zip(pairwise[0].cameras, pairwise[1].cameras, strict=True):
        np.testing.assert_allclose(a.pose.matrix, b.pose.matrix, atol=1e-3)
    full = calibrate_observations(obs, CalibrationConfig(**NO_SCENE))
    assert {"left_heel", "right_big_toe", "nose"} <= set(full.report["joints"])
    assert "left_heel" not in full.report["scale"]["surface_offset_mm"]  # no depth: no surface offset
    assert full.report["bundle"]["points"] > calibrate_observations(core, CalibrationConfig(**NO_SCENE)).report[
        "bundle"]["points"]  # fmt: skip
    assert errors(full.cameras, rig[:3])["camera.rotation_deg_mean"] < 2.0


def test_scale_from_depth_separates_scale_and_surface_offset(rig, people):
    obs = observe(rig, people)
    offset = 0.05
    pts = obs.points * (1 - offset / np.linalg.norm(obs.points, axis=-1, keepdims=True))  # surface 5 cm nearer
    obs = Observations(obs.cameras, obs.frames, obs.persons, obs.joints, obs.pixels, obs.normalized, obs.weights, pts)
    half = [c.with_pose(Pose(c.pose.R, 0.5 * c.pose.t)) for c in rig]  # reconstruction at half size
    s, offsets = scale_from_depth(obs, half)
    assert s == pytest.approx(2.0, rel=1e-4)
    np.testing.assert_allclose(offsets, offset, atol=1e-3)


def far_limited(points, limit, rng, spread=0.06, sigma=0.015, pixels=25):
    """Depth points (..., 3) as a time-of-flight camera with a far ``limit`` (m) reads them: the median
    of ``pixels`` readings spread ``spread`` m over the body's curved surface, each with ``sigma`` m of
    noise and lost beyond ``limit``; NaN where all are lost."""
    z = points[..., 2:]
    shape = z.shape[:-1] + (pixels,)
    reads = z + rng.uniform(0, spread, shape) + rng.normal(0, sigma, shape)
    reads = np.where(reads < limit, reads, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # readings all lost: NaN
        zm = np.nanmedian(reads, axis=-1, keepdims=True) - spread / 2
    return points * zm / z


def test_scale_from_depth_is_not_pulled_low_by_the_far_limit(rig, people):
    """Near the far limit only short readings survive (people here at 1.8-5.7 m, the limit at 4 m): with
    every reading the scale came out 0.43 % low, without those near each joint's farthest 0.01 %."""
    obs = observe(rig, people)
    pts = far_limited(obs.points, 4.0, np.random.default_rng(0))
    assert np.nanmax(pts[..., 2]) < 4.0 < np.nanmax(obs.points[..., 2])
    obs = Observations(obs.cameras, obs.frames, obs.persons, obs.joints, obs.pixels, obs.normalized, obs.weights, pts)
    half = [c.with_pose(Pose(c.pose.R, 0.5 * c.pose.t)) for c in rig]
    s, _ = scale_from_depth(obs, half)
    assert s == pytest.approx(2.0, rel=5e-4)


def room_points(rng):
    """Floor (z = 0), two walls and a table top, (N, 3)."""
    n = 4000
    floor = np.c_[rng.uniform(-3, 3, (n, 2)), np.zeros(n)]
    wall1 = np.c_[np.full(n, -3.0), rng.uniform(-3, 3, n), rng.uniform(0, 2.5, n)]
    wall2 = np.c_[rng.uniform(-3, 3, n), np.full(n, 3.0), rng.uniform(0, 2.5, n)]
    table = np.c_[rng.uniform(0.5, 1.5, (n // 4, 2)), np.full(n // 4, 0.75)]
    box = np.c_[rng.uniform(-2, -1, n // 4), rng.uniform(-2.2, -1.6, n // 4), rng.uniform(0, 1.0, n // 4)]
    return np.concatenate([floor, wall1, wall2, table, box])


def test_floor_frame_puts_the_floor_at_zero(rig, rng):
    pts = room_points(rng)
    tilt = Pose.from_rvec([0.3, -0.2, 1.0], [0.4, -1.0, 2.0])  # an arbitrary reference frame
    cams = to_frame(rig, tilt)
    n, d, inliers = fit_floor(tilt.apply(pts), cameras_up(cams), np.random.default_rng(0))
    assert inliers > 3500
    floored = to_frame(cams, floor_frame(n, d, cams[0]))
    heights = [c.center[2] for c in floored]
    np.testing.assert_allclose(heights, [c.center[2] for c in rig], atol=0.01)
    np.testing.assert_allclose(floored[0].center[:2], 0.0, atol=1e-9)


def test_icp_repairs_a_perturbed_camera(rig, rng):
    pts = room_points(rng)
    clouds = [c.pose.apply(pts) for c in rig]  # each camera sees the whole room (ideal overlap)
    wrong = rig[1].pose.compose(Pose.from_rvec(np.radians([0.5, -0.3, 0.4]), [0.04, -0.03, 0.02]))
    poses = [c.pose for c in rig]
    poses[1] = wrong
    refined, report = refine_with_icp(clouds, poses, np.array([0, 1, 2, 3]))
    assert report.accepted[1]
    assert rotation_angle_deg(refined[1].R, rig[1].pose.R) < 0.1
    assert np.linalg.norm(refined[1].center - rig[1].center) < 0.01
    assert not report.accepted[2]  # exact poses are left alone
    assert refined[2] == poses[2]
    poses[1] = rig[1].pose.compose(Pose.from_rvec(np.radians([3.0, 0.0, 0.0]), [0.0, 0.0, 0.0]))
    _, report = refine_with_icp(clouds, poses, np.array([0, 1, 2, 3]))
    assert not report.accepted[1]  # more than a refinement: refused


def test_shelf_cameras_from_real_openpose_detections_without_depth():
    from conftest import shared
    from mvdhpe.bench.calibration import bench_calibration_shelf

    out = bench_calibration_shelf(shared("shelf"))
    assert out["cameras"] == 5 and out["labelled_detections"] > 2000
    assert out["camera.similarity.rotation_deg_mean"] < 0.8  # measured 0.53 (0.89 with the simulator's tolerances)
    assert out["camera.similarity.position_mm_mean"] < 60  # measured 35
    assert 0.9 < out["camera.similarity.scale"] < 1.1  # from the assumed stature; measured 1.01


def _without(obs: Observations, names: tuple[str, ...]) -> Observations:
    """``obs`` with the joints ``names`` unseen (an upper-body detector's skeleton)."""
    from dataclasses import replace

    from mvdhpe.skeleton import COCO17

    keep = np.array([COCO17[j] not in names for j in obs.joints])
    return replace(obs, weights=obs.weights * keep)


def test_the_scale_without_depth_or_ankles_comes_from_the_limbs_or_what_the_user_gives(rig, people, rng):
    legs = ("left_ankle", "right_ankle", "left_knee", "right_knee")
    obs = _without(observe(rig, people, rng, px_noise=1.0, depth=False), legs)
    res = calibrate_observations(obs, CalibrationConfig(method="rgb", **NO_SCENE))
    assert res.report["scale"]["lengths"] == "limbs"  # arms (and hips' absence) are enough
    assert 0.8 < errors(res.cameras, rig)["camera.similarity.scale"] < 1.25
    true_m = float(np.linalg.norm(rig[0].center - rig[2].center))
    cfg = CalibrationConfig(method="rgb", baseline=(rig[0].name, rig[2].name, true_m), **NO_SCENE)
    given = calibrate_observations(obs, cfg)
    assert given.report["scale"]["source"].startswith("given baseline")
    assert errors(given.cameras, rig)["camera.similarity.scale"] == pytest.approx(1.0, abs=0.01)
    tall = calibrate_observations(obs, CalibrationConfig(method="rgb", stature_m=2 * 1.7, **NO_SCENE))
    assert tall.report["scale"]["factor"] == pytest.approx(2 * res.report["scale"]["factor"])
    arms = ("left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip")
    with pytest.raises(CalibrationError, match="--baseline"):
        calibrate_observations(_without(obs, arms), CalibrationConfig(method="rgb", **NO_SCENE))
    with pytest.raises(CalibrationError, match="no camera named nope"):
        calibrate_observations(obs, CalibrationConfig(method="rgb", baseline=("nope", rig[0].name, 1.0), **NO_SCENE))


def test_scale_from_stature_measures_the_straightened_body_and_not_a_label_that_joins_two(rig, people):
    """Three walking people seen for different lengths: the straightened nose-to-ankle length stays put
    as knees bend and legs stride, where the nose-to-ankle distance shrinks; every (frame, person) seen
    counts. In two cameras two of them carry each other's label for half the frames (a cross-view
    mix-up): their joints triangulate to no body any view agrees with and are left out."""
    from mvdhpe.calibration.scale import NOSE_TO_ANKLE_PER_STATURE, scale_from_stature, straightened_lengths
    from mvdhpe.skeleton import COCO17

    T, P = people.shape[:2]
    straight = straightened_lengths(people, list(COCO17))  # (T, P)
    ankles = 0.5 * (people[:, :, COCO17.index("left_ankle")] + people[:, :, COCO17.index("right_ankle")])
    nose_to_ankle = np.linalg.norm(people[:, :, COCO17.index("nose")] - ankles, axis=-1)
    spread = [(np.ptp(h, axis=0) / h.mean(axis=0)).max() for h in (straight, nose_to_ankle)]
    assert spread[0] < 1e-6 and spread[1] > 0.015, spread  # walking: constant against 1.9 % up and down
    see = np.ones((T, P, len(rig)), bool)
    see[10:, 2] = False  # person 2 seen for a third of the frames only
    obs = observe(rig, people, see=see)
    obs = Observations(rig, obs.frames, obs.persons, obs.joints, obs.pixels, obs.normalized, obs.weights, obs.points)
    truth = straight[see.any(axis=2)].mean() / NOSE_TO_ANKLE_PER_STATURE  # their mean stature, as seen
    s, source = scale_from_stature(obs, rig, truth)
    assert source == "nose to ankle, straightened" and s == pytest.approx(1.0, abs=1e-9)
    mixed = [a.copy() for a in (obs.pixels, obs.normalized)]
    for a in mixed:
        a[: T // 2, :2, 2:] = a[: T // 2, 1::-1, 2:]  # cameras 2 and 3 swap persons 0 and 1
    obs = Observations(rig, obs.frames, obs.persons, obs.joints, mixed[0], mixed[1], obs.weights, obs.points)
    assert scale_from_stature(obs, rig, truth)[0] == pytest.approx(1.0, abs=0.01)
