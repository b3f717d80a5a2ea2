"""Keypoints of labelled persons across cameras and frames, lifted to 3D with each camera's depth.

Depth measures the body surface. With ``surface_correction`` every depth point is pushed
along its viewing ray by the joint's typical surface-to-centre distance
(:data:`mvdhpe.skeleton.SURFACE_TO_JOINT_M`), so that the same joint seen from two sides
gives two points near one centre instead of two points on opposite sides of the body.
"""

from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .camera import Camera
from .depth import depth_at_color_pixels
from .errors import DataError
from .io.keypoints2d import Detections2D
from .io.labels import Labels
from .io.session import Session
from .progress import progress
from .skeleton import COCO13_INDICES, COCO17, SURFACE_TO_JOINT_M

log = logging.getLogger(__name__)

MIN_SCORE = 0.3  # keypoints below this confidence are not used


@dataclass(frozen=True)
class PairCorrespondences:
    """Matched keypoints of cameras a and b (M matches).

    ``xa``, ``xb`` (M, 2) undistorted normalised coordinates; ``weights`` (M,);
    ``pa``, ``pb`` (M, 3) depth points in each camera's frame (NaN rows where either view lacks
    depth); ``track`` (M,) index of the (frame, person, joint) point each match comes from.
    """

    a: int
    b: int
    xa: np.ndarray
    xb: np.ndarray
    weights: np.ndarray
    pa: np.ndarray
    pb: np.ndarray
    track: np.ndarray

    @property
    def has_depth(self) -> np.ndarray:
        """(M,) bool, both views measured depth."""
        return np.isfinite(self.pa).all(axis=1) & np.isfinite(self.pb).all(axis=1)

    def __len__(self) -> int:
        return len(self.weights)


@dataclass(frozen=True)
class Observations:
    """Keypoints of P labelled persons over T frames in V cameras, J joints.

    ``pixels`` (T, P, V, J, 2) colour pixels and ``normalized`` the same undistorted to the
    z = 1 plane (NaN where unseen); ``weights`` (T, P, V, J) confidence, 0 where unusable;
    ``points`` (T, P, V, J, 3) camera-frame depth points (NaN without depth);
    ``frames`` (T,), ``persons`` (P,) labels, ``joints`` (J,) indices into the joint set (COCO-17 unless
    made otherwise).
    """

    cameras: list[Camera]
    frames: np.ndarray
    persons: np.ndarray
    joints: np.ndarray
    pixels: np.ndarray
    normalized: np.ndarray
    weights: np.ndarray
    points: np.ndarray

    def flat(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per track (frame, person, joint), Q = T*P*J.

        Returns normalised (Q, V, 2), pixels (Q, V, 2), weights (Q, V), points (Q, V, 3).
        """
        T, P, V, J = self.weights.shape
        tr = (0, 1, 3, 2)
        return (
            self.normalized.transpose(tr + (4,)).reshape(T * P * J, V, 2),
            self.pixels.transpose(tr + (4,)).reshape(T * P * J, V, 2),
            self.weights.transpose(tr).reshape(T * P * J, V),
            self.points.transpose(tr + (4,)).reshape(T * P * J, V, 3),
        )

    def pair(self, a: int, b: int) -> PairCorrespondences:
        """All keypoints that cameras a and b both saw (same frame, person and joint)."""
        x, _, w, p = self.flat()
        both = (w[:, a] > 0) & (w[:, b] > 0)
        idx = np.flatnonzero(both)
        return PairCorrespondences(
            a, b, x[idx, a], x[idx, b], np.sqrt(w[idx, a] * w[idx, b]), p[idx, a], p[idx, b], idx
        )

    def window(self, start: int, stop: int) -> Observations:
        """The frames ``start:stop`` only."""
        t = slice(start, stop)
        return Observations(self.cameras, self.frames[t], self.persons, self.joints, self.pixels[t],
                            self.normalized[t], self.weights[t], self.points[t])  # fmt: skip

    def with_joints(self, keep: np.ndarray) -> Observations:
        """The joints where ``keep`` (J,) is true only."""
        k = np.asarray(keep, bool)
        return Observations(self.cameras, self.frames, self.persons, self.joints[k], self.pixels[..., k, :],
                            self.normalized[..., k, :], self.weights[..., k], self.points[..., k, :])  # fmt: skip

    def without_depth(self) -> Observations:
        """The same keypoints with every depth point removed (the RGB-only setting)."""
        return Observations(self.cameras, self.frames, self.persons, self.joints, self.pixels, self.normalized,
                            self.weights, np.full_like(self.points, np.nan))  # fmt: skip


LIFT_RADIUS = 2
LIFT_QUANTILE = 0.5


def lift_keypoints(
    cam: Camera, depth: np.ndarray, keypoints: np.ndarray, joints: tuple[int, ...], surface_correction: bool = True
) -> np.ndarray:
    """Colour-frame depth points (N, J, 3) of the ``joints`` of COCO-17 detections (N, 17, 3) of an RGBD
    camera, from its depth image (millimetres); moved from the skin to the joint centres with
    ``surface_correction``."""
    px = keypoints[:, list(joints), :2]
    z = depth_at_color_pixels(depth, cam.depth, cam.depth_to_color, cam.color, px, LIFT_RADIUS, LIFT_QUANTILE)
    pts = cam.color.backproject(px, z)
    return surface_to_centre(pts, np.asarray(joints)) if surface_correction else pts


def surface_to_centre(points: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Move camera-frame surface points (..., J, 3) along their rays by the joints' body radius."""
    r = np.asarray(SURFACE_TO_JOINT_M)[np.asarray(joints)]
    dist = np.linalg.norm(points, axis=-1, keepdims=True)
    return points * (1.0 + r[:, None] / np.where(dist > 0, dist, np.nan))


Lifted = dict[tuple[str, int], np.ndarray]  # (camera, frame) -> (N, J, 3) colour-frame depth points per detection


def observations_from_detections(
    cameras: list[Camera],
    frames: np.ndarray,
    det: Detections2D,
    labels: Labels,
    lifted: Lifted | None = None,
    joints: tuple[int, ...] = COCO13_INDICES,
    min_score: float = MIN_SCORE,
    skeleton: str = "coco17",
) -> Observations:
    """Keypoints (and, with ``lifted``, depth points) of every labelled detection.

    ``joints`` index the joint set ``skeleton`` (the detections are converted to it). ``lifted``
    holds the depth points of the first of them (COCO-17 joints); joints after those (feet) get none.

    Raises:
        DataError: no labelled person.
    """
    persons = np.unique(np.concatenate([ids[ids >= 0] for ids in labels.values()] or [np.zeros(0, int)]))
    if len(persons) == 0:
        raise DataError("no labelled person: association found nobody to calibrate from")
    T, P, V, J = len(frames), len(persons), len(cameras), len(joints)
    px = np.full((T, P, V, J, 2), np.nan)
    w = np.zeros((T, P, V, J))
    points = np.full((T, P, V, J, 3), np.nan)
    jl = list(joints)
    for t, frame in enumerate(frames):
        for v, cam in enumerate(cameras):
            key = (cam.name, int(frame))
            kp, ids = det.get(*key, skeleton), labels.get(key, np.zeros(0, int))  # only these frames converted
            ids = np.asarray(ids[: len(kp)], int)
            person, n = np.unique(ids, return_index=True)  # the first detection per view wins
            n = n[person >= 0]
            if len(n) == 0:
                continue
            slots = np.searchsorted(persons, ids[n])
            kj = kp[n][:, jl]
            good = np.isfinite(kj[..., :2]).all(axis=-1) & (kj[..., 2] >= min_score)
            px[t, slots, v] = np.where(good[..., None], kj[..., :2], np.nan)
            w[t, slots, v] = np.where(good, kj[..., 2], 0.0)
            if lifted is not None and key in lifted:
                lp = lifted[key][n]  # the first joints' depth points; the later ones (feet) have none
                points[t, slots, v, : lp.shape[1]] = np.where(good[:, : lp.shape[1], None], lp, np.nan)
    norm = np.stack([cam.color.normalize(px[:, :, v]) for v, cam in enumerate(cameras)], axis=2)
    return Observations(list(cameras), np.asarray(frames), persons, np.asarray(joints), px, norm, w, points)


def lift_detections(
    session: Session, surface_correction: bool = True, joints: tuple[int, ...] = COCO13_INDICES, workers: int = 2
) -> Lifted:
    """Depth points of every detection's joints in every RGBD camera and frame (read once, reused)."""
    det = session.load_keypoints_cached()
    if det is None:
        raise DataError(f"{session.root} has no 2D detections (keypoints2d.json per camera); run detection first")
    jobs = [(c, int(f)) for f in session.frames for c in session.cameras if c.is_rgbd and len(det.get(c.name, int(f)))]

    def lift(job):
        cam, frame = job
        between = session.sub_frames.between(cam.name, frame, "coco17") if session.sub_frames else None
        if between is not None:
            return lift_between(session, cam, frame, between, joints, surface_correction)
        kp = det.get(cam.name, frame, "coco17")  # the session's frames only, not the whole recording
        return lift_keypoints(cam, session.depth_image(cam.name, frame), kp, joints, surface_correction)

    with ThreadPoolExecutor(max(1, workers)) as pool:
        lifted = progress(pool.map(lift, jobs), "depth lifting", total=len(jobs))
        return {(c.name, f): pts for (c, f), pts in zip(jobs, lifted, strict=True)}


def lift_between(
    session: Session, cam: Camera, frame: int, between: tuple, joints: tuple[int, ...], surface_correction: bool
) -> np.ndarray:
    """Depth points (N, J, 3) at the true instant of keypoints blended between two frames
    (:meth:`~mvdhpe.io.session.SubFrames.between`): each frame's depth read at that frame's own
    keypoints, blended with the keypoints' weights; the nearest frame's alone where the other has none."""
    own, other, partner, weight = between
    near = lift_keypoints(cam, session.depth_image(cam.name, frame), own, joints, surface_correction)
    try:
        far = lift_keypoints(cam, session.depth_image(cam.name, other), partner, joints, surface_correction)
    except DataError:  # the other frame's depth is not in the recording
        return near
    return np.where(np.isfinite(far), (1 - weight) * near + weight * far, near)


def gather_observations(
    session: Session,
    labels: Labels,
    use_depth: bool = True,
    surface_correction: bool = True,
    lifted: Lifted | None = None,
    joints: tuple[int, ...] = COCO13_INDICES,
    min_score: float = MIN_SCORE,
    skeleton: str = "coco17",
) -> Observations:
    """Collect every labelled detection's keypoints (and depth points) of a session.

    Args:
        labels: ``{(camera, frame): (N,)}`` person label per detection (association output or
            true ids); negative labels are ignored.
        lifted: depth points from :func:`lift_detections` to reuse (computed when needed) of the
            COCO-17 joints among ``joints``, which come first; the feet of ``COCO13_FEET_INDICES``
            (``skeleton`` "halpe26") are 2D only.
    Raises:
        DataError: the session has no 2D detections or no labelled person.
    """
    det = session.load_keypoints_cached()
    if det is None:
        raise DataError(f"{session.root} has no 2D detections (keypoints2d.json per camera); run detection first")
    if use_depth and lifted is None:
        lifted = lift_detections(session, surface_correction, tuple(j for j in joints if j < len(COCO17)))
    try:
        obs = observations_from_detections(list(session.cameras), np.asarray(session.frames), det, labels,
                                           lifted if use_depth else None, joints, min_score, skeleton)  # fmt: skip
    except DataError as exc:
        raise DataError(f"{session.root}: {exc}") from None
    log.info("observations: %d frames, %d persons, %d cameras, %d keypoints", *obs.weights.shape[:3],
             int((obs.weights > 0).sum()))  # fmt: skip
    return obs
