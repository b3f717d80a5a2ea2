"""Linear (DLT) triangulation from any number of views with per-view weights.

Reference: Hartley & Zisserman, Multiple View Geometry, 2nd ed., section 12.2.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .camera import Camera
from .errors import InputError


def triangulate_dlt(projections: np.ndarray, points2d: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Triangulate (..., V, 2) image points seen through (V, 3, 4) projection matrices.

    Each view contributes two rows of the homogeneous system ``A X = 0``; every row is
    normalised to unit length (for conditioning) and multiplied by the view's weight.
    A view with weight 0 or a non-finite point is ignored.

    Args:
        projections: (V, 3, 4) or (..., V, 3, 4) matrices mapping world to the image
            coordinates of ``points2d`` (pixels with ``K[R|t]``, or normalised with ``[R|t]``).
        points2d: (..., V, 2).
        weights: (..., V) non-negative, default 1.
    Returns:
        (..., 3) world points; NaN where fewer than two views have positive weight.
    """
    x = np.asarray(points2d, dtype=np.float64)
    P = np.asarray(projections, dtype=np.float64)
    if x.ndim < 2 or x.shape[-1] != 2 or P.shape[-2:] != (3, 4) or P.shape[-3] != x.shape[-2]:
        raise InputError(f"need projections (V, 3, 4) and points (..., V, 2), got {P.shape} and {x.shape}")
    w = np.ones(x.shape[:-1]) if weights is None else np.broadcast_to(np.asarray(weights, float), x.shape[:-1])
    if np.any(w < 0):
        raise InputError("triangulation weights must be non-negative")
    usable = np.all(np.isfinite(x), axis=-1) & (w > 0)
    w = np.where(usable, w, 0.0)
    x = np.where(usable[..., None], x, 0.0)
    rows = np.stack(
        [x[..., 0:1] * P[..., 2, :] - P[..., 0, :], x[..., 1:2] * P[..., 2, :] - P[..., 1, :]], axis=-2
    )  # (..., V, 2, 4)
    norm = np.linalg.norm(rows, axis=-1, keepdims=True)
    rows = rows / np.where(norm > 0, norm, 1.0) * w[..., None, None]
    A = rows.reshape(rows.shape[:-3] + (-1, 4))
    _, _, vt = np.linalg.svd(A)
    X = vt[..., -1, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = X[..., :3] / X[..., 3:4]
    out[usable.sum(axis=-1) < 2] = np.nan
    return out


def triangulate_linear(projections: np.ndarray, points2d: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Fast least-squares triangulation of (..., V, 2) normalised points through (V, 3, 4) ``[R|t]``
    (or (..., V, 3, 4), broadcast against the points: other views for each batch).

    The inhomogeneous DLT rows (their residuals are lateral errors in metres at the point's
    depth), weighted by ``weights`` (..., V) and solved through 3x3 normal equations: for large
    batches several times faster than :func:`triangulate_dlt`'s SVD, the same answer for
    consistent views. Returns (..., 3); NaN where fewer than two views have positive weight.
    """
    x = np.asarray(points2d, dtype=np.float64)
    P = np.asarray(projections, dtype=np.float64)
    usable = np.all(np.isfinite(x), axis=-1) & (np.asarray(weights) > 0)
    w = np.where(usable, weights, 0.0)
    x = np.where(usable[..., None], x, 0.0)
    rows = np.stack(
        [x[..., 0:1] * P[..., 2, :] - P[..., 0, :], x[..., 1:2] * P[..., 2, :] - P[..., 1, :]], axis=-2
    )  # (..., V, 2, 4)
    A = (rows[..., :3] * w[..., None, None]).reshape(rows.shape[:-3] + (-1, 3))  # (..., 2V, 3)
    b = (-rows[..., 3] * w[..., None]).reshape(rows.shape[:-3] + (-1, 1))
    At = A.swapaxes(-1, -2)
    out = np.linalg.solve(At @ A + 1e-12 * np.eye(3), At @ b)[..., 0]
    out[np.broadcast_to(usable.sum(axis=-1) < 2, out.shape[:-1])] = np.nan
    return out


def triangulate(cameras: Sequence[Camera], pixels: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Triangulate distorted colour-image pixels (..., V, 2) of V cameras -> (..., 3) world points.

    Pixels are undistorted to normalised coordinates with each camera's intrinsics first,
    so lens distortion is handled and the system is well conditioned.
    """
    px = np.asarray(pixels, dtype=np.float64)
    if px.ndim < 2 or px.shape[-2] != len(cameras) or px.shape[-1] != 2:
        raise InputError(f"pixels must be (..., {len(cameras)}, 2) for {len(cameras)} cameras, got {px.shape}")
    norm = np.stack([cam.color.normalize(px[..., v, :]) for v, cam in enumerate(cameras)], axis=-2)
    P = np.stack([np.hstack([c.pose.R, c.pose.t[:, None]]) for c in cameras])
    return triangulate_dlt(P, norm, weights)


def reprojection_error(cameras: Sequence[Camera], points3d: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Pixel distance between (..., V, 2) observations and projected (..., 3) points -> (..., V)."""
    proj = np.stack([cam.project(points3d) for cam in cameras], axis=-2)
    return np.linalg.norm(proj - np.asarray(pixels, dtype=np.float64), axis=-1)


def triangulate_consensus(
    projections: np.ndarray, points2d: np.ndarray, weights: np.ndarray, threshold: float
) -> tuple[np.ndarray, np.ndarray]:
    """Outlier-robust triangulation: the pair of views whose point most other views agree with.

    For every pair of views that both see a point, the two-view DLT point is reprojected into
    all views; the pair with the most views within ``threshold`` (units of ``points2d``) wins
    and the point is re-triangulated from those views. A view that sees a different person
    (a wrong cross-view match) or a misplaced keypoint drops out.

    Args:
        projections: (V, 3, 4); points2d: (Q, V, 2); weights: (Q, V), 0 = unseen.
    Returns:
        points (Q, 3), NaN where no two views agree, and the inlier views (Q, V) bool.
    """
    x = np.asarray(points2d, float)
    w = np.asarray(weights, float)
    Q, V = w.shape
    best_n = np.zeros(Q, int)
    best_in = np.zeros((Q, V), bool)
    for a in range(V):
        for b in range(a + 1, V):
            both = (w[:, a] > 0) & (w[:, b] > 0)
            if not both.any():
                continue
            idx = np.flatnonzero(both)
            pw = np.zeros((len(idx), V))
            pw[:, [a, b]] = 1.0
            X = triangulate_dlt(projections, x[idx], pw)
            h = np.einsum("vij,qj->qvi", projections, np.c_[X, np.ones(len(X))])
            with np.errstate(divide="ignore", invalid="ignore"):
                err = np.linalg.norm(h[..., :2] / h[..., 2:] - x[idx], axis=-1)
            inl = (err < threshold) & (w[idx] > 0) & (h[..., 2] > 0)
            n = inl.sum(axis=1)
            better = n > best_n[idx]
            best_n[idx[better]] = n[better]
            best_in[idx[better]] = inl[better]
    ok = best_n >= 2
    out = np.full((Q, 3), np.nan)
    if ok.any():
        out[ok] = triangulate_dlt(projections, x[ok], np.where(best_in[ok], w[ok], 0.0))
    best_in[~ok] = False
    return out, best_in
