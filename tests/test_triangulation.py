import numpy as np
import pytest

from mvdhpe.camera import Camera, Intrinsics
from mvdhpe.errors import InputError
from mvdhpe.triangulation import reprojection_error, triangulate, triangulate_dlt


def test_exact_points_are_recovered_from_any_number_of_views(rig, rng):
    pts = rng.normal(scale=0.5, size=(40, 3)) + [0, 0, 1]
    for n in (2, 3, 4):
        cams = rig[:n]
        px = np.stack([c.project(pts) for c in cams], axis=1)  # (40, n, 2)
        np.testing.assert_allclose(triangulate(cams, px), pts, atol=1e-9)


def test_dlt_with_pixel_projection_matrices(rig, rng):
    pts = rng.normal(scale=0.5, size=(2, 5, 3)) + [0, 0, 1]
    P = np.stack([c.projection_matrix for c in rig])
    px = np.stack([c.project(pts) for c in rig], axis=-2)  # (2, 5, V, 2)
    np.testing.assert_allclose(triangulate_dlt(P, px), pts, atol=1e-9)


def test_zero_weight_view_is_ignored_and_one_view_gives_nan(rig, rng):
    pts = rng.normal(scale=0.5, size=(10, 3)) + [0, 0, 1]
    px = np.stack([c.project(pts) for c in rig], axis=1)
    px[:, 0] += 80.0  # a wrong view
    w = np.ones((10, len(rig)))
    w[:, 0] = 0.0
    np.testing.assert_allclose(triangulate(rig, px, w), pts, atol=1e-9)
    w[:, 1:3] = 0.0
    assert np.isnan(triangulate(rig, px, w)).all()
    px[:, 1:] = np.nan
    assert np.isnan(triangulate(rig, px)).all()


def test_lens_distortion_is_removed_before_triangulating(rig, rng):
    dist = np.array([-0.25, 0.07, 0.001, -0.001, 0.0])
    cams = [Camera(c.name, Intrinsics(c.color.K, 1280, 720, dist), c.pose) for c in rig]
    pts = rng.normal(scale=0.5, size=(20, 3)) + [0, 0, 1]
    px = np.stack([c.project(pts) for c in cams], axis=1)
    np.testing.assert_allclose(triangulate(cams, px), pts, atol=1e-8)
    assert reprojection_error(cams, pts, px).max() < 1e-6


def test_noisy_triangulation_error_is_small(rig, rng):
    pts = rng.normal(scale=0.5, size=(200, 3)) + [0, 0, 1]
    px = np.stack([c.project(pts) for c in rig], axis=1) + rng.normal(0, 1.0, (200, len(rig), 2))
    err = np.linalg.norm(triangulate(rig, px) - pts, axis=1)
    assert np.median(err) < 0.01  # 1 px noise at ~3.5 m gives millimetres


def test_shape_errors(rig):
    with pytest.raises(InputError):
        triangulate(rig, np.zeros((5, 3, 2)))
    with pytest.raises(InputError):
        triangulate_dlt(np.zeros((2, 3, 4)), np.zeros((5, 2, 2)), -np.ones((5, 2)))


def test_consensus_triangulation_drops_a_wrong_view(rig, rng):
    from mvdhpe.triangulation import triangulate_consensus

    pts = rng.normal(scale=0.5, size=(30, 3)) + [0, 0, 1]
    P = np.stack([c.projection_matrix for c in rig])
    px = np.stack([c.project(pts) for c in rig], axis=1) + rng.normal(0, 0.5, (30, len(rig), 2))
    px[:10, 2] += 150.0  # another person's keypoint matched into view 2
    w = np.ones((30, len(rig)))
    w[20:, 1:] = 0.0  # seen by one view only
    X, inl = triangulate_consensus(P, px, w, threshold=10.0)
    assert not inl[:10, 2].any() and inl[:10, [0, 1, 3]].all() and inl[10:20].all()
    np.testing.assert_allclose(X[:20], pts[:20], atol=0.01)
    assert np.isnan(X[20:]).all() and not inl[20:].any()
    naive = triangulate_dlt(P, px[:10], w[:10])
    assert np.linalg.norm(naive - pts[:10], axis=1).min() > 0.02
