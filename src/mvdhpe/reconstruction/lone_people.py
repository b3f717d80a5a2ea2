"""People that no two views place and whose depth is missing or wrong, stood upright where they are.

A person whom one camera alone sees has only that camera's depth. Beyond the sensor's range
(Azure Kinect NFOV: 3.86 m) there is none, or the depth pixels hit a nearer or farther
surface. Such a person is stood in an upright plane facing the camera, at a distance from two
cues weighted by their expected errors:

- the floor: the ray of the lower ankle (the stance foot) meets the plane that the
  recording's well-seen ankles lie on (:func:`ankle_floor`; used only when they spread over
  the floor and lie flat); the lower the camera, the weaker this cue;
- the size: the person's upright bones (flanks, thighs, shanks; lengths from the frames where
  two views placed them) over their length in the image.

Every joint the view sees goes where its ray meets that plane, unless the depth already
placed the person at their own size (upright bones within :data:`BODY_SCALE_TOLERANCE`), or,
when the depth shows too few of those bones to tell, at about that distance.
:func:`~.body_priors.place_on_rays` then sets the limbs at the person's bone lengths.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..skeleton import COCO17, COCO17_BONE_ENDS, COCO17_BONES
from ..stats import nanmedian

ANKLES = np.array([COCO17.index("left_ankle"), COCO17.index("right_ankle")])
HIPS = np.array([COCO17.index("left_hip"), COCO17.index("right_hip")])
TRUNK = np.array([COCO17.index(n) for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip")])
SIZE_BONES = np.array([i for i, b in enumerate(COCO17_BONES) if b[0].endswith(("flank", "upper_leg", "lower_leg"))])

MIN_ANKLES = 40  # well-seen ankles needed to fit the floor
MIN_SPREAD_M = 0.5  # their standard deviation along the floor's narrower axis
MAX_UNEVEN_M = 0.08  # median deviation of the stance ankles from the plane
MIN_DOWNWARD = np.sin(np.radians(3.0))  # an ankle ray flatter than this meets the floor too far to tell
MIN_LEVEL = np.cos(np.radians(60.0))  # a line of sight steeper than 60 degrees down is not levelled
SIZE_ERROR = 0.08  # relative error of the distance from the upright bones' size in the image
FOOT_LIFT_M = 0.06  # how far the stance ankle strays from the floor's plane
RAY_ERROR_RAD = 0.006  # angular error of a keypoint's ray (about 4 pixels at 700 px focal length)
BODY_SCALE_TOLERANCE = 0.2  # depth whose trunk is this much larger or smaller than the person's is wrong
DEPTH_AGREES_M = 0.3  # ... and without trunk bones to tell, depth this near the estimated distance is kept


class Floor(NamedTuple):
    """The plane n . X = height that stance ankles lie on: unit normal (3,) pointing up, height (metres)."""

    normal: np.ndarray
    height: float


def ankle_floor(joints: np.ndarray, good: np.ndarray) -> Floor | None:
    """The plane of the stance ankles among joints (T, K, 17, 3) where ``good`` (T, K, 17) says two views
    placed them; None when too few ankles, spread too little or lie unevenly."""
    ok = good[..., ANKLES] & good[..., HIPS].any(axis=-1, keepdims=True)
    pts = joints[..., ANKLES, :][ok]
    if len(pts) < MIN_ANKLES:
        return None
    centre = pts.mean(axis=0)
    _, s, vt = np.linalg.svd(pts - centre, full_matrices=False)
    if s[1] / np.sqrt(len(pts)) < MIN_SPREAD_M:
        return None
    normal = vt[2]
    hips = joints[..., HIPS, :][good[..., HIPS]]
    if np.median((hips - centre) @ normal) < 0:
        normal = -normal
    heights = np.where(ok, (joints[..., ANKLES, :] - centre) @ normal, np.inf).min(axis=-1)  # the lower ankle
    stance = heights[np.isfinite(heights)]
    offset = float(np.median(stance))
    if float(np.median(np.abs(stance - offset))) > MAX_UNEVEN_M:
        return None
    return Floor(normal, float(centre @ normal) + offset)


def stand_lone_people(
    joints: np.ndarray, lone: np.ndarray, origin: np.ndarray, direction: np.ndarray, floor: Floor | None,
    lengths: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Person-frames of joints (T, K, 17, 3) that no two views placed, stood upright (module docstring).

    ``lone`` (T, K, 17): joints one view sees, with that view's ray ``origin`` and unit ``direction``
    (T, K, 17, 3); ``floor``: the ankles' plane, or None (the size alone then tells); ``lengths``
    (K, len(COCO17_BONES)): each person's bone lengths (NaN: unknown). The plane stands at
    distance s along the line of sight to the trunk (level when the floor is known). Returns the
    joints and a (T, K, 17) mask of those placed.
    """
    out = joints.copy()
    good = np.isfinite(out).all(axis=-1) & ~lone
    t, k = np.nonzero(~good.any(axis=-1) & (lone[..., TRUNK].sum(axis=-1) >= 2))
    placed = np.zeros(lone.shape, bool)
    if not len(t):
        return out, placed
    starts, rays, seen = origin[t, k], direction[t, k], lone[t, k]  # (M, 17, 3), (M, 17, 3), (M, 17)
    facing = _facing(rays, seen, floor)
    along = np.einsum("mjc,mc->mj", rays, facing)
    seen &= along > 0.2
    with np.errstate(divide="ignore", invalid="ignore"):
        unit = rays / along[..., None]  # a joint at distance s along the facing lies at start + s * unit
    s, sigma = _distance(unit, seen, starts, rays, facing, floor, lengths[k])
    X = starts + s[:, None, None] * unit
    depth_s = nanmedian(np.einsum("mjc,mc->mj", out[t, k][:, TRUNK] - starts[:, TRUNK], facing), axis=1)
    scale = _depth_scale(out[t, k], lengths[k])
    with np.errstate(invalid="ignore"):
        near = np.abs(depth_s - s) <= np.maximum(DEPTH_AGREES_M, 2.0 * sigma)  # NaN: no depth, no agreement
        keep = np.where(np.isfinite(scale), np.abs(np.log(scale)) <= np.log(1.0 + BODY_SCALE_TOLERANCE), near)
    r = np.flatnonzero(np.isfinite(s) & ~keep)
    ok = seen[r]
    out[t[r], k[r]] = np.where(ok[..., None], X[r], out[t[r], k[r]])
    placed[t[r], k[r]] = ok
    return out, placed


def _depth_scale(joints: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Median ratio (M,) of the upright bones of depth-placed joints (M, 17, 3) to the person's ``lengths``
    (M, len(COCO17_BONES)); NaN when fewer than two bones tell. Depth off a nearer or farther surface
    shrinks or stretches them across the line of sight by the ratio of the distances."""
    ends = COCO17_BONE_ENDS[SIZE_BONES]
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.linalg.norm(joints[:, ends[:, 1]] - joints[:, ends[:, 0]], axis=-1) / lengths[:, SIZE_BONES]
    ratio = np.where(np.isfinite(ratio) & (ratio > 0), ratio, np.nan)
    return np.where(np.isfinite(ratio).sum(axis=1) >= 2, nanmedian(ratio, axis=1), np.nan)


def _facing(rays: np.ndarray, seen: np.ndarray, floor: Floor | None) -> np.ndarray:
    """Unit line of sight (M, 3) to each person's trunk (mean of its seen trunk rays), level when the floor is
    known and the camera does not look down on the person steeply (an overhead camera keeps its own line)."""
    trunk = np.where(seen[:, TRUNK, None], rays[:, TRUNK], 0.0).sum(axis=1)
    trunk /= np.linalg.norm(trunk, axis=1, keepdims=True)
    if floor is not None:
        level = trunk - np.outer(trunk @ floor.normal, floor.normal)
        norm = np.linalg.norm(level, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            trunk = np.where(norm >= MIN_LEVEL, level / norm, trunk)
    return trunk


def _distance(
    unit: np.ndarray, seen: np.ndarray, starts: np.ndarray, rays: np.ndarray, facing: np.ndarray,
    floor: Floor | None, lengths: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Distance (M,) along ``facing`` of each person's upright plane and its expected error (M,): NaN when
    neither the feet nor the size tell."""
    ends = COCO17_BONE_ENDS[SIZE_BONES]
    span = np.linalg.norm(unit[:, ends[:, 1]] - unit[:, ends[:, 0]], axis=-1)  # (M, bones): length at distance 1
    both = seen[:, ends[:, 0]] & seen[:, ends[:, 1]] & np.isfinite(lengths[:, SIZE_BONES]) & (span > 1e-4)
    with np.errstate(divide="ignore", invalid="ignore"):
        s_size = nanmedian(np.where(both, lengths[:, SIZE_BONES] / span, np.nan), axis=1)
    var_size = (SIZE_ERROR * s_size) ** 2
    s_foot, var_foot = np.full(len(unit), np.nan), np.full(len(unit), np.nan)
    if floor is not None:
        n, h = floor
        o, d = starts[:, ANKLES], rays[:, ANKLES]
        down = d @ n
        above = o @ n - h  # the camera's height over the ankles' plane
        with np.errstate(divide="ignore", invalid="ignore"):
            along = (h - o @ n) / down * np.einsum("mac,mc->ma", d, facing)
        valid = seen[:, ANKLES] & (down < -MIN_DOWNWARD) & (along > 0)
        s_foot = np.where(valid, along, np.inf).min(axis=1)  # the stance foot is the nearer
        s_foot[~np.isfinite(s_foot)] = np.nan
        height = np.where(valid, above, np.nan).max(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            var_foot = (s_foot / height) ** 2 * (FOOT_LIFT_M**2 + (s_foot * RAY_ERROR_RAD) ** 2)
    w_size = np.where(np.isfinite(s_size) & (var_size > 0), 1.0 / var_size, 0.0)
    w_foot = np.where(np.isfinite(s_foot) & (var_foot > 0), 1.0 / var_foot, 0.0)
    total = w_size + w_foot
    with np.errstate(invalid="ignore", divide="ignore"):
        s = (w_size * np.nan_to_num(s_size) + w_foot * np.nan_to_num(s_foot)) / total
        return np.where(total > 0, s, np.nan), np.where(total > 0, 1.0 / np.sqrt(total), np.nan)
