"""HALPE_26's extra joints for simulated people: head top, neck, pelvis and three points per foot.

Sizes are fractions of stature h, as for the rest of the body (rounded adult anthropometry):
heel to big toe 0.14 h along the sole (21-27 cm for 1.50-1.95 m), heel 0.02 h behind and
0.03 h below the ankle (about 6 cm away), big toe 0.01 h inside the foot's axis, small toe
0.02 h behind and 0.026 h (4-5 cm) outside the big toe. Procedural feet point along the
walking direction, like the shoes :func:`mvdhpe.synth.scene.body_primitives` renders, so
that their keypoints lie on them.
"""

from __future__ import annotations

import numpy as np

from ..skeleton import COCO17, HALPE26

#: HALPE_26 joints after the first 17 (COCO-17): head top, neck, pelvis, then the feet.
EXTRA_JOINTS = HALPE26[17:]

HEEL_BACK = 0.02  # heel behind the ankle, along the sole
HEEL_DOWN = 0.03  # heel below the ankle, across the sole
FOOT_LENGTH = 0.14  # heel to big toe along the sole
TOE_UP = 0.004  # big toe above the heel, across the sole
SMALL_TOE_BACK = 0.02  # small toe behind the big toe
SMALL_TOE_SIDE = 0.026  # small toe outside the big toe
BIG_TOE_IN = 0.01  # big toe inside the foot's axis (heel to the second toe)
HEAD_TOP = 0.075  # head top above the ears' midpoint, along the neck
NECK = 0.2  # neck: this fraction of the way from mid-shoulder to the ears' midpoint

_J = {n: i for i, n in enumerate(COCO17)}
_SIDES = (("left", 1.0), ("right", -1.0))
_POINTS = ("heel", "big_toe", "small_toe")  # the order of foot_points
_PITCHES = np.linspace(-1.2, 1.2, 121)  # candidate foot pitches (radians, toe up > 0)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def _mid(x: np.ndarray, a: str, b: str) -> np.ndarray:
    return (x[..., _J[a], :] + x[..., _J[b], :]) / 2


def head_top_from_ears(joints: np.ndarray, height: float) -> np.ndarray:
    """Head tops (..., 3) of COCO-17 joints (..., 17, 3) of people of stature ``height``."""
    ears, shoulders = _mid(joints, "left_ear", "right_ear"), _mid(joints, "left_shoulder", "right_shoulder")
    return ears + HEAD_TOP * height * _unit(ears - shoulders)


def head_and_trunk(joints: np.ndarray, head_top: np.ndarray) -> np.ndarray:
    """Head top, neck and pelvis (..., 3, 3) of COCO-17 joints (..., 17, 3) with head tops (..., 3)."""
    shoulders = _mid(joints, "left_shoulder", "right_shoulder")
    neck = shoulders + NECK * (_mid(joints, "left_ear", "right_ear") - shoulders)
    return np.stack([head_top, neck, _mid(joints, "left_hip", "right_hip")], axis=-2)


def foot_points(ankle: np.ndarray, sole: np.ndarray, up: np.ndarray, lateral: np.ndarray, h: float) -> np.ndarray:
    """Heel, big toe and small toe (..., 3, 3) of a foot from its ankle and unit axes (..., 3).

    ``sole`` points from heel to toe along the sole, ``up`` out of the instep, ``lateral`` to
    the outside of the foot; ``h`` is the stature.
    """
    heel = ankle - h * (HEEL_BACK * sole + HEEL_DOWN * up)
    big = heel + h * (FOOT_LENGTH * sole + TOE_UP * up - BIG_TOE_IN * lateral)
    small = big + h * (SMALL_TOE_SIDE * lateral - SMALL_TOE_BACK * sole)
    return np.stack([heel, big, small], axis=-2)


def _pitch(ankle_z: np.ndarray, wanted: np.ndarray, h: float) -> np.ndarray:
    """Foot pitches (T,) nearest to ``wanted`` (T,) that keep heel and toe above the floor."""
    s, c = np.sin(_PITCHES), np.cos(_PITCHES)
    heel = -h * (HEEL_BACK * s + HEEL_DOWN * c)
    toe = heel + h * (FOOT_LENGTH * s + TOE_UP * c)
    low = ankle_z[:, None] + np.minimum(heel, toe)  # (T, P) lowest point of the foot
    cost = np.abs(_PITCHES - wanted[:, None]) + np.where(low >= 0.0, 0.0, 10.0 - low)
    return _PITCHES[np.argmin(cost, axis=1)]


def gait_feet(joints: np.ndarray, h: float, flat: bool = False, forward: np.ndarray | None = None) -> np.ndarray:
    """HALPE_26 feet (T, 6, 3) of COCO-17 joints (T, 17, 3) with z up and the floor at z = 0.

    ``forward`` (T, 3): horizontal unit walking directions, by default +x (procedural bodies
    are built facing +x). Each foot points that way; it is pitched perpendicular to the lower
    leg (toe up at heel strike, down at push-off) or, when ``flat``, level with the floor, and
    tilted no further than keeps it above the floor.
    """
    z = np.array([0.0, 0.0, 1.0])
    fwd = np.broadcast_to([1.0, 0.0, 0.0], (len(joints), 3)) if forward is None else forward
    feet = {}
    for side, sign in _SIDES:
        knee, ankle = joints[:, _J[f"{side}_knee"]], joints[:, _J[f"{side}_ankle"]]
        shank = _unit(ankle - knee)
        wanted = np.zeros(len(joints)) if flat else np.arctan2(np.sum(shank * fwd, axis=-1), -shank[:, 2])
        pitch = _pitch(ankle[:, 2], wanted, h)[:, None]
        sole = np.cos(pitch) * fwd + np.sin(pitch) * z
        up = np.cos(pitch) * z - np.sin(pitch) * fwd
        feet[side] = foot_points(ankle, sole, up, sign * np.cross(z, fwd), h)
    return assemble_feet(feet)


def assemble_feet(feet: dict[str, np.ndarray]) -> np.ndarray:
    """{"left": (..., 3, 3), "right": ...} heel, big toe, small toe -> (..., 6, 3) in HALPE_26 order."""
    names = [name.split("_", 1) for name in EXTRA_JOINTS[3:]]  # ("left", "big_toe"), ...
    return np.stack([feet[side][..., _POINTS.index(point), :] for side, point in names], axis=-2)


def gait_extras(joints: np.ndarray, h: float, flat: bool = False) -> np.ndarray:
    """HALPE_26's nine extra joints (T, 9, 3) of procedural COCO-17 joints (T, 17, 3), body frame."""
    top = head_top_from_ears(joints, h)
    return np.concatenate([head_and_trunk(joints, top), gait_feet(joints, h, flat)], axis=-2)
