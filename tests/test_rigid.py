import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mvdhpe.errors import InputError
from mvdhpe.rigid import rigid_transform, rotation_angle_deg, similarity_transform


def test_rotation_angle_known_values():
    R = Rotation.from_rotvec([0, 0, np.radians(30)]).as_matrix()
    assert rotation_angle_deg(np.eye(3), R) == pytest.approx(30.0, abs=1e-9)
    tiny = Rotation.from_rotvec([1e-7, 0, 0]).as_matrix()
    assert rotation_angle_deg(np.eye(3), tiny) == pytest.approx(np.degrees(1e-7), rel=1e-6)
    batch = rotation_angle_deg(np.stack([np.eye(3)] * 2), np.stack([R, np.eye(3)]))
    np.testing.assert_allclose(batch, [30.0, 0.0], atol=1e-9)


def test_kabsch_recovers_random_rigid_transform(rng):
    R = Rotation.random(random_state=3).as_matrix()
    t = rng.normal(size=3)
    src = rng.normal(size=(30, 3))
    pose = rigid_transform(src, src @ R.T + t)
    np.testing.assert_allclose(pose.R, R, atol=1e-9)
    np.testing.assert_allclose(pose.t, t, atol=1e-9)


def test_weights_and_nan_rows_ignore_outliers(rng):
    R = Rotation.random(random_state=5).as_matrix()
    src = rng.normal(size=(20, 3))
    dst = src @ R.T
    dst[0] += 100.0
    dst[1] = np.nan
    w = np.ones(20)
    w[0] = 0.0
    np.testing.assert_allclose(rigid_transform(src, dst, w).R, R, atol=1e-9)


def test_umeyama_recovers_scale(rng):
    R = Rotation.random(random_state=9).as_matrix()
    src = rng.normal(size=(15, 3))
    s, pose = similarity_transform(src, 2.5 * src @ R.T + [1, 2, 3])
    assert s == pytest.approx(2.5, abs=1e-9)
    np.testing.assert_allclose(pose.R, R, atol=1e-9)
    np.testing.assert_allclose(pose.t, [1, 2, 3], atol=1e-9)


def test_degenerate_alignment_raises():
    line = np.column_stack([np.arange(5.0), np.zeros(5), np.zeros(5)])
    with pytest.raises(InputError, match="collinear"):
        rigid_transform(line, line)
    with pytest.raises(InputError, match="at least 3"):
        rigid_transform(line[:2], line[:2])
