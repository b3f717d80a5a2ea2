"""Procedural scenes that need no data files: an RGBD camera ring and walking people.

World frame: z up, floor at z = 0, metres. Body proportions follow Drillis & Contini
(1966) as fractions of stature; the gait is a sinusoidal hip / knee / shoulder pattern.
"""

from __future__ import annotations

import numpy as np

from ..camera import Camera, Intrinsics, Pose
from ..poses import Poses3D
from ..skeleton import COCO17

#: Azure Kinect-like sensors: 720p colour, NFOV unbinned depth, ~32 mm baseline, 6 deg tilt.
KINECT_COLOR = Intrinsics(np.array([[605.0, 0, 639.5], [0, 605.0, 359.5], [0, 0, 1]]), 1280, 720)
KINECT_DEPTH = Intrinsics(np.array([[504.0, 0, 319.5], [0, 504.0, 287.5], [0, 0, 1]]), 640, 576)
_TILT = np.radians(6.0)
KINECT_DEPTH_TO_COLOR = Pose(
    np.array([[1, 0, 0], [0, np.cos(_TILT), -np.sin(_TILT)], [0, np.sin(_TILT), np.cos(_TILT)]]),
    np.array([-0.032, -0.002, 0.004]),
)


def look_at(center: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> Pose:
    """World-to-camera pose of an OpenCV camera at ``center`` (3,) looking at ``target`` (3,)."""
    z = np.asarray(target, float) - np.asarray(center, float)
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x = x / np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return Pose(R, -R @ center)


def ring_rig(n_cameras: int = 4, radius: float = 3.5, rng: np.random.Generator | None = None) -> list[Camera]:
    """RGBD cameras on a circle, 1.0-2.5 m high, looking at the room centre (1 m above the floor)."""
    rng = rng or np.random.default_rng(0)
    cams = []
    for i in range(n_cameras):
        angle = 2 * np.pi * i / n_cameras + rng.uniform(-0.2, 0.2)
        c = np.array([radius * np.cos(angle), radius * np.sin(angle), rng.uniform(1.0, 2.5)])
        target = np.array([0.0, 0.0, 1.0]) + rng.uniform(-0.3, 0.3, 3) * [1, 1, 0]
        cams.append(Camera(f"kinect_{i}", KINECT_COLOR, look_at(c, target), KINECT_DEPTH, KINECT_DEPTH_TO_COLOR))
    return cams


def _standing_body(h: float) -> dict[str, np.ndarray]:
    """Head and trunk joints (body frame: x forward, y left, z up) of a person of stature h."""
    return {
        "nose": np.array([0.06, 0.0, 0.93]) * h,
        "left_eye": np.array([0.045, 0.018, 0.936]) * h,
        "right_eye": np.array([0.045, -0.018, 0.936]) * h,
        "left_ear": np.array([0.0, 0.045, 0.925]) * h,
        "right_ear": np.array([0.0, -0.045, 0.925]) * h,
        "left_shoulder": np.array([0.0, 0.129, 0.818]) * h,
        "right_shoulder": np.array([0.0, -0.129, 0.818]) * h,
        "left_hip": np.array([0.0, 0.05, 0.53]) * h,
        "right_hip": np.array([0.0, -0.05, 0.53]) * h,
    }


def _swing(root: np.ndarray, upper: float, lower: float, a1: np.ndarray, a2: np.ndarray):
    """Two-segment limb hanging from ``root`` (3,), swung by angles (T,) in the sagittal plane."""
    d1 = np.stack([np.sin(a1), np.zeros_like(a1), -np.cos(a1)], axis=-1)
    d2 = np.stack([np.sin(a2), np.zeros_like(a2), -np.cos(a2)], axis=-1)
    mid = root + upper * d1
    return mid, mid + lower * d2


def gait_cycle(phase: np.ndarray, height: float, amplitude: float = 1.0) -> np.ndarray:
    """COCO-17 joints (T, 17, 3) in the body frame at gait phases (T,) radians.

    ``amplitude`` scales the limb swing (0: standing still).
    """
    body = _standing_body(height)
    T = len(phase)
    out = {k: np.broadcast_to(v, (T, 3)).copy() for k, v in body.items()}
    for side, offset in (("left", 0.0), ("right", np.pi)):
        p = phase + offset
        hip = 0.35 * amplitude * np.sin(p)
        knee = amplitude * 0.55 * np.clip(np.sin(p + 1.2), 0, None) + 0.05
        leg = _swing(body[f"{side}_hip"], 0.245 * height, 0.246 * height, hip, hip - knee)
        out[f"{side}_knee"], out[f"{side}_ankle"] = leg
        arm = -0.3 * amplitude * np.sin(p)
        limb = _swing(body[f"{side}_shoulder"], 0.186 * height, 0.146 * height, arm, arm + 0.35)
        out[f"{side}_elbow"], out[f"{side}_wrist"] = limb
    bob = 0.01 * amplitude * height * np.cos(2 * phase)
    joints = np.stack([out[n] for n in COCO17], axis=1)
    joints[..., 2] += bob[:, None]
    return joints


def yaw_matrices(angle: np.ndarray) -> np.ndarray:
    """Rotations (T, 3, 3) about the vertical z axis by angles (T,) radians."""
    c, s = np.cos(angle), np.sin(angle)
    zero, one = np.zeros_like(angle), np.ones_like(angle)
    return np.stack([np.stack([c, -s, zero], -1), np.stack([s, c, zero], -1), np.stack([zero, zero, one], -1)], 1)


def walking_people(
    n_people: int = 3, n_frames: int = 60, fps: float = 30.0, rng: np.random.Generator | None = None
) -> Poses3D:
    """People walking on concentric circles (radii 0.6 m apart, so they never collide)."""
    rng = rng or np.random.default_rng(0)
    t = np.arange(n_frames) / fps
    joints = np.zeros((n_frames, n_people, 17, 3))
    for k in range(n_people):
        height = rng.uniform(1.55, 1.9)
        radius = 0.5 + 0.6 * k
        speed = rng.uniform(0.8, 1.3) * (1 if k % 2 == 0 else -1)
        start = rng.uniform(0, 2 * np.pi)
        angle = start + speed * t / radius
        heading = angle + np.sign(speed) * np.pi / 2
        phase = 2 * np.pi * (abs(speed) / (0.8 * height)) * t + rng.uniform(0, 2 * np.pi)
        local = gait_cycle(phase, height)
        rot = yaw_matrices(heading)
        pos = np.stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(n_frames)], -1)
        joints[:, k] = np.einsum("tij,tnj->tni", rot, local) + pos[:, None]
    ids = np.tile(np.arange(n_people), (n_frames, 1))
    return Poses3D(np.arange(n_frames), ids, joints, "coco17")
