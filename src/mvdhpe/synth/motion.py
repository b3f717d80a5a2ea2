"""Motion for simulated people: mocap clips in metres, resampled and placed in a room.

Clips come from BVH files (CMU motion capture) or, where none are available, from the
procedural gait of :mod:`mvdhpe.synth.procedural`. Each person gets a clip, a playback
speed, a time window, a heading and a position such that the whole path stays inside the
walkable area and no two people come closer than a minimum distance.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..skeleton import COCO17
from .bvh import coco_from_bvh, feet_from_bvh, global_transforms, load_bvh, to_z_up
from .feet import gait_extras, gait_feet, head_and_trunk
from .procedural import gait_cycle, yaw_matrices

log = logging.getLogger(__name__)

_HIPS = [COCO17.index("left_hip"), COCO17.index("right_hip")]
#: Joint sets a simulated person can be written in.
SKELETONS = ("coco17", "halpe26")


@dataclass(frozen=True)
class Clip:
    """COCO-17 or HALPE_26 joints of one performer.

    Attributes:
        name: where the clip came from.
        joints: (T, J, 3) metres, z up, feet on z = 0, stature 1 m (scale per person);
            J = 17 (COCO-17) or 26 (HALPE_26, whose first 17 joints are COCO-17's).
        fps: frames per second.
    """

    name: str
    joints: np.ndarray
    fps: float

    @property
    def skeleton(self) -> str:
        """The joint set of ``joints``: "coco17" or "halpe26"."""
        return "halpe26" if self.joints.shape[1] == 26 else "coco17"


def _check_skeleton(skeleton: str) -> None:
    if skeleton not in SKELETONS:
        raise InputError(f"simulated people come as {' or '.join(SKELETONS)}, not {skeleton!r}")


def clip_from_bvh(path: str | Path, skeleton: str = "coco17") -> Clip:
    """Load a BVH file as a clip of unit stature (head top 1.0 above the floor).

    HALPE_26 feet follow the BVH toe joints (:func:`mvdhpe.synth.bvh.feet_from_bvh`); a
    skeleton without toes gets procedural feet along the body's facing direction.
    """
    _check_skeleton(skeleton)
    motion = load_bvh(path)
    raw, rotations = global_transforms(motion)
    positions = to_z_up(raw)
    joints, top = coco_from_bvh(motion, positions)
    floor = positions[..., 2].min()
    stature = float(np.median(top[:, 2]) - floor)
    joints = (joints - [0.0, 0.0, floor]) / stature
    if skeleton == "halpe26":
        positions = (positions - [0.0, 0.0, floor]) / stature
        feet = feet_from_bvh(motion, positions, rotations, 1.0 / stature)
        if feet is None:
            feet = gait_feet(joints, 1.0, forward=_facing(joints))
        extras = head_and_trunk(joints, (top - [0.0, 0.0, floor]) / stature)
        joints = np.concatenate([joints, extras, feet], axis=1)
    return Clip(Path(path).stem, joints, motion.fps)


def _facing(joints: np.ndarray) -> np.ndarray:
    """Horizontal unit directions (T, 3) COCO-17 bodies (T, 17, 3) face."""
    x = {n: joints[:, COCO17.index(n)] for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip")}
    left = x["left_shoulder"] - x["right_shoulder"] + x["left_hip"] - x["right_hip"]
    fwd = np.cross(left, [0.0, 0.0, 1.0])
    return fwd / np.maximum(np.linalg.norm(fwd, axis=-1, keepdims=True), 1e-9)


def procedural_clip(
    seconds: float = 20.0, fps: float = 30.0, speed: float = 0.65, radius: float = 0.6, skeleton: str = "coco17"
) -> Clip:
    """Walking round a circle (fallback when no mocap files exist).

    Unit stature: ``speed`` and ``radius`` are in statures (0.65 and 0.6 give about 1.1 m/s
    on a 1 m circle for a 1.75 m person).
    """
    _check_skeleton(skeleton)
    t = np.arange(int(seconds * fps)) / fps
    local = gait_cycle(2 * np.pi * speed / 0.8 * t, 1.0)
    angle = speed * t / radius
    rot = yaw_matrices(angle + np.pi / 2)
    pos = np.stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros_like(t)], -1)
    joints = np.einsum("tij,tnj->tni", rot, local) + pos[:, None]
    if skeleton == "halpe26":  # the extras apart, so the COCO-17 joints stay bit for bit those of "coco17"
        extras = np.einsum("tij,tnj->tni", rot, gait_extras(local, 1.0)) + pos[:, None]
        joints = np.concatenate([joints, extras], axis=1)
    return Clip("procedural-circle", joints, fps)


def standing_clip(rng: np.random.Generator, seconds: float = 12.0, fps: float = 30.0, skeleton: str = "coco17") -> Clip:
    """Someone standing and talking (unit stature, facing +x): weight shifts, sway, gestures.

    HALPE_26 feet stand flat on the floor; no extra random numbers are drawn for them.
    """
    _check_skeleton(skeleton)
    t = np.arange(int(seconds * fps)) / fps
    joints = gait_cycle(0.6 * np.sin(2 * np.pi * 0.15 * t + rng.uniform(0, 6)), 1.0, amplitude=0.25)
    joints[..., 1] += 0.015 * np.sin(2 * np.pi * 0.2 * t + rng.uniform(0, 6))[:, None]
    for side in ("left", "right"):
        lift = np.clip(np.sin(2 * np.pi * rng.uniform(0.1, 0.3) * t + rng.uniform(0, 6)), 0, None) ** 2
        elbow, wrist = COCO17.index(f"{side}_elbow"), COCO17.index(f"{side}_wrist")
        forearm = joints[:, wrist] - joints[:, elbow]
        raised = np.stack([np.full_like(t, 0.14), np.zeros_like(t), np.full_like(t, 0.03)], axis=-1)
        joints[:, wrist] = joints[:, elbow] + (1 - lift[:, None]) * forearm + lift[:, None] * raised
    if skeleton == "halpe26":
        joints = np.concatenate([joints, gait_extras(joints, 1.0, flat=True)], axis=1)
    return Clip("standing", joints, fps)


def place_groups(
    sizes: tuple[int, ...],
    heights: np.ndarray,
    n_frames: int,
    fps: float,
    area: tuple[float, float, float, float],
    rng: np.random.Generator,
    spacing: float = 2.2,
    obstacles: list[tuple[np.ndarray, np.ndarray]] = (),
    skeleton: str = "coco17",
) -> np.ndarray:
    """Tracks (T, K, J, 3) of people standing in chatting groups, facing each group's centre.

    Group centres keep ``spacing`` apart and 0.7 m inside ``area``; no one stands in an obstacle.
    J is 17 for ``skeleton`` "coco17", 26 for "halpe26".
    """
    centres = _group_centres(len(sizes), area, rng, spacing, obstacles)
    tracks, k = [], 0
    for centre, size in zip(centres, sizes, strict=True):
        for m in range(size):
            angle = 2 * np.pi * m / size + rng.uniform(-0.3, 0.3)
            radius = rng.uniform(0.5, 0.65)
            joints = standing_clip(rng, n_frames / fps + 1, fps, skeleton).joints * heights[k]
            joints = _window(joints, n_frames, rng)
            joints = _rotate_z(joints, angle + np.pi)  # face the centre
            pos = centre + radius * np.array([np.cos(angle), np.sin(angle)])
            tracks.append(joints + np.append(pos, 0.0))
            k += 1
    return np.stack(tracks, axis=1)


def _group_centres(n: int, area, rng: np.random.Generator, spacing: float, obstacles, restarts: int = 50):
    """n points ``spacing`` apart, 0.7 m inside ``area``, whose 0.65 m ring misses every obstacle."""
    circle = 0.65 * np.stack([np.cos(np.linspace(0, 2 * np.pi, 12)), np.sin(np.linspace(0, 2 * np.pi, 12))], 1)
    for _ in range(restarts):
        centres: list[np.ndarray] = []
        for _ in range(200):
            c = rng.uniform([area[0] + 0.7, area[2] + 0.7], [area[1] - 0.7, area[3] - 0.7])
            if all(np.linalg.norm(c - o) >= spacing for o in centres) and not _hits_obstacle(c + circle, obstacles):
                centres.append(c)
                if len(centres) == n:
                    return centres
    raise InputError(f"cannot fit {n} groups {spacing} m apart in the area {area}")


def load_clips(folder: str | Path | None, skeleton: str = "coco17") -> list[Clip]:
    """Every ``*.bvh`` below ``folder``; the procedural walk when there are none."""
    files = sorted(Path(folder).rglob("*.bvh")) if folder is not None and Path(folder).is_dir() else []
    if not files:
        log.info("no BVH files found; using the procedural gait")
        return [procedural_clip(skeleton=skeleton)]
    return [clip_from_bvh(f, skeleton) for f in files]


def resample(clip: Clip, fps: float, speed: float = 1.0) -> np.ndarray:
    """Clip joints at ``fps`` played ``speed`` times faster (linear interpolation) -> (T', J, 3)."""
    duration = (len(clip.joints) - 1) / clip.fps
    t = np.arange(0.0, duration / speed, 1.0 / fps) * speed * clip.fps
    i0 = np.clip(np.floor(t).astype(int), 0, len(clip.joints) - 2)
    w = (t - i0)[:, None, None]
    return (1 - w) * clip.joints[i0] + w * clip.joints[i0 + 1]


def _window(joints: np.ndarray, n_frames: int, rng: np.random.Generator) -> np.ndarray:
    """n_frames consecutive frames; a short clip is played forth and back to fill them."""
    while len(joints) < n_frames:
        joints = np.concatenate([joints, joints[::-1][1:]])
    start = int(rng.integers(0, len(joints) - n_frames + 1))
    return joints[start : start + n_frames]


def _rotate_z(points: np.ndarray, angle: float) -> np.ndarray:
    """Joints (..., J, 3) turned by ``angle`` about z. The first 17 (COCO-17) are turned apart
    from the rest, so that they come out bit for bit as they do without them."""
    R = yaw_matrices(np.array([angle]))[0]
    if points.shape[-2] <= len(COCO17):
        return points @ R.T
    body, extra = np.ascontiguousarray(points[..., :17, :]), np.ascontiguousarray(points[..., 17:, :])
    return np.concatenate([body @ R.T, extra @ R.T], axis=-2)


def _try_place(track: np.ndarray, area: tuple[float, float, float, float], rng: np.random.Generator):
    """Rotate and move a track so its hips stay in ``area``; None if it cannot fit."""
    hips = track[:, _HIPS, :2].mean(axis=1)
    track = track - np.append(hips.mean(axis=0), 0.0)
    track = _rotate_z(track, rng.uniform(0, 2 * np.pi))
    hips = track[:, _HIPS, :2].mean(axis=1)
    lo = np.array([area[0], area[2]]) - hips.min(axis=0)
    hi = np.array([area[1], area[3]]) - hips.max(axis=0)
    if np.any(lo > hi):
        return None
    return track + np.append(rng.uniform(lo, hi), 0.0)


def place_people(
    clips: list[Clip],
    heights: np.ndarray,
    n_frames: int,
    fps: float,
    area: tuple[float, float, float, float],
    rng: np.random.Generator,
    min_distance: float = 0.7,
    attempts: int = 300,
    obstacles: list[tuple[np.ndarray, np.ndarray]] = (),
) -> np.ndarray:
    """Tracks (T, K, J, 3) for K = len(heights) people inside ``area`` (x0, x1, y0, y1); J as the clips'.

    ``obstacles`` are floor rectangles (lo (2,), hi (2,)) that pelvis paths stay out of.
    Pelvises stay ``min_distance`` apart; a person for whom no such walking path is found
    stands and talks in a free spot instead. Raises InputError when not even that fits.
    """
    tracks: list[np.ndarray] = []
    for k, height in enumerate(heights):
        track = _place_one(clips, height, n_frames, fps, area, rng, tracks, min_distance, attempts, obstacles)
        if track is None:  # no free path left: this person stands somewhere instead
            stand = [standing_clip(rng, n_frames / fps + 1, fps, clips[0].skeleton)]
            track = _place_one(stand, height, n_frames, fps, area, rng, tracks, min_distance, attempts, obstacles)
            log.info("person %d stands still: no collision-free walking path was found", k)
        if track is None:
            raise InputError(
                f"could not place person {k + 1} of {len(heights)} in the area {area} without collisions; "
                "use fewer people or a larger room"
            )
        tracks.append(track)
    return np.stack(tracks, axis=1)


def _place_one(clips, height, n_frames, fps, area, rng, others, min_distance, attempts, obstacles):
    for _ in range(attempts):
        clip = clips[int(rng.integers(len(clips)))]
        joints = resample(clip, fps, rng.uniform(0.85, 1.15)) * height
        track = _try_place(_window(joints, n_frames, rng), area, rng)
        if track is None or _hits_obstacle(track, obstacles):
            continue
        if all(_min_gap(track, other) >= min_distance for other in others):
            return track
    return None


def _hits_obstacle(track: np.ndarray, obstacles) -> bool:
    hips = track[:, _HIPS, :2].mean(axis=1) if track.ndim == 3 else track
    return any(np.any(np.all((hips > lo) & (hips < hi), axis=-1)) for lo, hi in obstacles)


def _min_gap(a: np.ndarray, b: np.ndarray) -> float:
    pa, pb = a[:, _HIPS, :2].mean(axis=1), b[:, _HIPS, :2].mean(axis=1)
    return float(np.linalg.norm(pa - pb, axis=1).min())
