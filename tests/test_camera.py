import numpy as np
import pytest

from mvdhpe.camera import Camera, Intrinsics, Pose
from mvdhpe.errors import InputError

K = np.array([[600.0, 0, 320], [0, 590.0, 240], [0, 0, 1]])


def random_points(rng, n=200):
    return np.column_stack([rng.uniform(-1, 1, (n, 2)), rng.uniform(1.0, 5.0, n)])


@pytest.mark.parametrize(
    "dist,fisheye",
    [((), False), ((-0.2, 0.05, 1e-3, -5e-4, 0.01), False), ((0.1, -0.02, 0.003, -0.001), True)],
)
def test_project_then_backproject_recovers_points(rng, dist, fisheye):
    intr = Intrinsics(K, 640, 480, np.array(dist), fisheye)
    pts = random_points(rng)
    px = intr.project(pts)
    back = intr.backproject(px, pts[:, 2])
    np.testing.assert_allclose(back, pts, atol=1e-9)


def test_pinhole_projection_matches_formula():
    intr = Intrinsics(K, 640, 480)
    np.testing.assert_allclose(intr.project(np.array([0.5, -0.2, 2.0])), [320 + 150, 240 - 59], atol=1e-9)


def test_points_behind_camera_are_nan():
    intr = Intrinsics(K, 640, 480, np.array([0.1, 0, 0, 0, 0]))
    out = intr.project(np.array([[0, 0, -1.0], [0, 0, 1.0]]))
    assert np.isnan(out[0]).all() and np.isfinite(out[1]).all()


def test_batched_shapes(rng):
    intr = Intrinsics(K, 640, 480)
    pts = random_points(rng, 24).reshape(2, 3, 4, 3)
    assert intr.project(pts).shape == (2, 3, 4, 2)
    assert intr.backproject(intr.project(pts), pts[..., 2]).shape == (2, 3, 4, 3)


def test_zero_depth_backprojects_to_nan():
    intr = Intrinsics(K, 640, 480)
    assert np.isnan(intr.backproject(np.array([10.0, 10.0]), 0.0)).all()


def test_pose_inverse_compose_and_rvec(rng):
    pose = Pose.from_rvec(rng.normal(size=3), rng.normal(size=3))
    pts = rng.normal(size=(10, 3))
    np.testing.assert_allclose(pose.inverse().apply(pose.apply(pts)), pts, atol=1e-12)
    other = Pose.from_rvec(rng.normal(size=3), rng.normal(size=3))
    np.testing.assert_allclose(other.compose(pose).apply(pts), other.apply(pose.apply(pts)), atol=1e-12)
    np.testing.assert_allclose(Pose.from_rvec(pose.rvec, pose.t).R, pose.R, atol=1e-12)
    np.testing.assert_allclose(pose.apply(pose.center), 0, atol=1e-12)


def test_camera_world_projection_and_backprojection(rng):
    intr = Intrinsics(K, 640, 480, np.array([-0.1, 0.01, 0, 0, 0]))
    cam = Camera("c", intr, Pose.from_rvec([0.1, -0.2, 0.05], [0.1, 0, 2]))
    world = rng.normal(scale=0.3, size=(50, 3))
    z = cam.pose.apply(world)[:, 2]
    np.testing.assert_allclose(cam.backproject(cam.project(world), z), world, atol=1e-9)
    P = cam.projection_matrix
    h = np.column_stack([world, np.ones(50)]) @ P.T
    cam0 = Camera("d", Intrinsics(K, 640, 480), cam.pose)
    np.testing.assert_allclose(h[:, :2] / h[:, 2:], cam0.project(world), atol=1e-9)


def test_rounded_rotation_is_snapped_to_nearest_rotation():
    R = np.round(Pose.from_rvec([0.3, 0.2, -0.1], [0, 0, 0]).R, 5)
    pose = Pose(R, [0, 0, 0])
    np.testing.assert_allclose(pose.R @ pose.R.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(pose.R, R, atol=1e-5)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"K": np.eye(2), "width": 10, "height": 10}, "3x3"),
        ({"K": K, "width": 0, "height": 10}, "size"),
        ({"K": K, "width": 10, "height": 10, "dist": np.zeros(3)}, "distortion"),
    ],
)
def test_bad_intrinsics_raise(kwargs, match):
    with pytest.raises(InputError, match=match):
        Intrinsics(**kwargs)


def test_bad_rotation_raises():
    with pytest.raises(InputError, match="rotation"):
        Pose(np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    with pytest.raises(InputError, match="rotation"):
        Pose(np.eye(3) * 1.1, np.zeros(3))
