"""ICP refinement of camera poses on the cameras' static-scene point clouds (small_gicp).

Each camera in turn (reference excluded) is registered to the union of the other cameras'
clouds, starting from its estimated pose. The registration is trimmed by the maximum
correspondence distance; the new pose is kept only when it lowers the overlap residual
(RMS distance of the points that have a neighbour within ``max_distance_m``) by at least
``min_gain`` without shrinking the overlap, moves the camera less than ``max_rotation_deg``
and ``max_translation_m`` (scenes dominated by a floor and far walls let ICP slide: started
from the true poses of the simulated garage it drifts by up to 4 degrees), and passes the
caller's check (calibration requires that the person keypoints still agree).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..camera import Pose
from ..rigid import rotation_angle_deg

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ICPConfig:
    """Settings of the scene ICP."""

    max_distance_m: float = 0.10  # trimming: farther pairs are not correspondences
    min_gain: float = 0.03  # relative drop of the overlap residual needed to keep the ICP pose
    max_rotation_deg: float = 1.0  # a refinement moves a camera less; more means a degenerate scene
    max_translation_m: float = 0.10
    downsample_m: float = 0.04
    iterations: int = 40
    registration: str = "GICP"  # small_gicp: ICP, PLANE_ICP, GICP or VGICP


@dataclass(frozen=True)
class ICPReport:
    """Per camera: overlap fraction and residual before and after, and whether ICP was kept."""

    overlap_before: np.ndarray
    overlap_after: np.ndarray
    rms_before_mm: np.ndarray
    rms_after_mm: np.ndarray
    accepted: np.ndarray


def overlap_residual(source_world: np.ndarray, tree: cKDTree, max_distance: float) -> tuple[float, float]:
    """(fraction of source points with a target neighbour within max_distance, their RMS distance)."""
    if len(source_world) == 0:
        return 0.0, float("inf")
    d, _ = tree.query(source_world, distance_upper_bound=max_distance)
    near = np.isfinite(d)
    return float(near.mean()), float(np.sqrt(np.mean(d[near] ** 2))) if near.any() else float("inf")


def refine_with_icp(
    clouds: list[np.ndarray], poses: list[Pose], order: np.ndarray, reference: int = 0, config: ICPConfig | None = None,
    check: Callable[[int, Pose], bool] | None = None,
) -> tuple[list[Pose], ICPReport]:  # fmt: skip
    """Refine world-to-camera ``poses`` (V,) from camera-frame ``clouds`` (V, each (N, 3)).

    Args:
        order: cameras in the order to refine (the view graph's breadth-first order).
        check: optional veto ``check(camera, new_pose) -> keep?`` (e.g. the keypoints must still agree).
    """
    import small_gicp

    cfg = config or ICPConfig()
    V = len(poses)
    poses = list(poses)
    before, after = np.zeros((2, V)), np.zeros((2, V))
    accepted = np.zeros(V, bool)
    for v in (int(c) for c in order if c != reference):
        others = [poses[o].inverse().apply(clouds[o]) for o in range(V) if o != v and len(clouds[o])]
        if not others or len(clouds[v]) < 10:
            continue
        target = np.concatenate(others)
        tree = cKDTree(target)
        before[:, v] = overlap_residual(poses[v].inverse().apply(clouds[v]), tree, cfg.max_distance_m)
        res = small_gicp.align(target, clouds[v], poses[v].inverse().matrix, registration_type=cfg.registration,
                               downsampling_resolution=cfg.downsample_m, max_correspondence_distance=cfg.max_distance_m,
                               max_iterations=cfg.iterations)  # fmt: skip
        candidate = Pose.from_matrix(res.T_target_source).inverse()
        after[:, v] = overlap_residual(candidate.inverse().apply(clouds[v]), tree, cfg.max_distance_m)
        moved = rotation_angle_deg(candidate.R, poses[v].R), np.linalg.norm(candidate.center - poses[v].center)
        accepted[v] = (
            after[1, v] < (1 - cfg.min_gain) * before[1, v]
            and after[0, v] >= before[0, v] - 0.01
            and moved[0] <= cfg.max_rotation_deg
            and moved[1] <= cfg.max_translation_m
            and (check is None or check(v, candidate))
        )
        if accepted[v]:
            poses[v] = candidate
        else:
            after[:, v] = before[:, v]
        log.info("ICP camera %d: overlap %.3f -> %.3f, residual %.1f -> %.1f mm, %s", v, before[0, v], after[0, v],
                 1000 * before[1, v], 1000 * after[1, v], "kept" if accepted[v] else "rejected")  # fmt: skip
    return poses, ICPReport(before[0], after[0], 1000 * before[1], 1000 * after[1], accepted)
