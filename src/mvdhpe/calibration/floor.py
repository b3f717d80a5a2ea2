"""Floor-aligned world frame: z up, the floor at z = 0, origin under the reference camera.

The floor is the plane with most support among near-horizontal planes (normal within
``max_tilt_deg`` of the cameras' mean "up", their image -y axis) that have almost no scene
point below them; it is found by seeded RANSAC over the cameras' static-scene clouds and
refined by a least-squares fit to its inliers.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..camera import Camera, Pose


def cameras_up(cameras: Sequence[Camera]) -> np.ndarray:
    """(3,) mean world direction of the cameras' image "up" (-y) axes, unit length."""
    up = np.sum([-c.pose.R[1] for c in cameras], axis=0)
    return up / np.linalg.norm(up)


def fit_floor(
    points: np.ndarray, up: np.ndarray, rng: np.random.Generator, iterations: int = 500, inlier_m: float = 0.02,
    max_tilt_deg: float = 30.0, max_below: float = 0.02,
) -> tuple[np.ndarray, float, int] | None:  # fmt: skip
    """Floor plane ``n . x + d = 0`` (n (3,) toward ``up``) of (N, 3) world points, with its inlier count.

    Returns None when no near-horizontal plane with points on it exists.
    """
    if len(points) < 3:
        return None
    best, best_n = None, 0
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    for _ in range(iterations):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-9:
            continue
        n /= np.linalg.norm(n)
        n = n if n @ up >= 0 else -n
        if n @ up < cos_tilt:
            continue
        h = points @ n - n @ a
        inl = int((np.abs(h) < inlier_m).sum())
        if inl > best_n and np.mean(h < -5 * inlier_m) < max_below:
            best, best_n = (n, -float(n @ a)), inl
    if best is None:
        return None
    n, d = best
    near = np.abs(points @ n + d) < inlier_m
    centre = points[near].mean(axis=0)
    n = np.linalg.svd(points[near] - centre, full_matrices=False)[2][-1]
    n = n if n @ up >= 0 else -n
    return n, -float(n @ centre), int(near.sum())


def floor_frame(normal: np.ndarray, offset: float, reference: Camera) -> Pose:
    """Transform from the current world to the floor frame (z = normal, origin under the reference camera)."""
    z = normal / np.linalg.norm(normal)
    c = reference.center
    origin = c - (z @ c + offset) * z
    forward = reference.pose.R[2] - (reference.pose.R[2] @ z) * z  # optical axis along the floor
    if np.linalg.norm(forward) < 1e-6:  # camera looks straight down: use its image x axis
        forward = reference.pose.R[0] - (reference.pose.R[0] @ z) * z
    x = forward / np.linalg.norm(forward)
    R = np.stack([x, np.cross(z, x), z])  # rows: world-to-floor rotation
    return Pose(R, -R @ origin)


def to_frame(cameras: Sequence[Camera], world_to_new: Pose) -> list[Camera]:
    """Re-express camera extrinsics in a new world frame (``X_new = world_to_new(X_world)``)."""
    back = world_to_new.inverse()
    return [c.with_pose(c.pose.compose(back)) for c in cameras]
