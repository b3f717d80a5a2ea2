"""Where a detection stands, as a descriptor block: the geometric cue of association with depth.

With the cameras known and registered depth, every detection's shoulders and hips are
lifted with its camera's depth, moved from the body surface to the joint centres and into
the world; the midpoints of the shoulders and of the hips say where the person stands (not
said when the lifted skeleton is too small for a person: its depth was an occluder's).
Appended to an appearance descriptor as two blocks, it joins appearance and geometry in the one distance
that the constrained clustering and the tracker already use: two views of one person stand
within a few centimetres, two people rarely within ``POSITION_SCALE``.
"""

from __future__ import annotations

import numpy as np

from ..camera import Camera
from ..observations import surface_to_centre
from ..skeleton import COCO17
from .descriptors import lift, plausible_body, shape_lengths
from .features import Block, Features, Layout

#: Distance between two positions (metres) that counts as 1 in the descriptor distance.
POSITION_SCALE = 0.25
#: Weight of each position block against the appearance blocks (3D descriptor: about 6.5 in all); 1-3 measured
#: alike on office, garage and classroom-v2, 10 worse.
POSITION_IMPORTANCE = 1.0
_PAIRS = (("shoulders", "left_shoulder", "right_shoulder"), ("hips", "left_hip", "right_hip"))
POSITION_LAYOUT = Layout(
    tuple(
        Block(name, 3 * k, 3 * k + 3, "euclidean", scale=POSITION_SCALE, importance=POSITION_IMPORTANCE)
        for k, (name, _, _) in enumerate(_PAIRS)
    )
)


def describe_position(kps: np.ndarray, depth: np.ndarray | None, camera: Camera) -> Features:
    """Where (N, 17, 3) detections of one view stand, from its registered depth (H, W): world midpoints of the
    shoulders and of the hips (weight 1 with both sides, 0.5 with one, 0 without depth, as for every
    detection of a camera without depth, ``None``); left/right swaps do not change them."""
    values, weights = np.zeros((len(kps), 6)), np.zeros((len(kps), 2))
    if depth is None:
        return Features(POSITION_LAYOUT, values, weights)
    to_world = camera.pose.inverse()
    for n, kp in enumerate(kps):
        joints = lift(kp, depth, camera.color)
        if not plausible_body(shape_lengths(joints)):  # lifted with the depth of something in front
            continue
        joints = surface_to_centre(joints, np.arange(len(COCO17)))
        for k, (_, left, right) in enumerate(_PAIRS):
            ends = joints[[COCO17.index(left), COCO17.index(right)]]
            ends = ends[np.isfinite(ends).all(axis=1)]
            if len(ends):
                values[n, 3 * k : 3 * k + 3] = to_world.apply(ends.mean(axis=0))
                weights[n, k] = len(ends) / 2
    return Features(POSITION_LAYOUT, values, weights)
