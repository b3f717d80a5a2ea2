"""Joints that one view sees, set on their ray at the depth their own track gives (offline or causal).

With two or three cameras, many joints are seen by one view only: hidden from the others, or
on a person that only one camera sees. That view's 2D ray is reliable, but the depth along it
comes from one depth pixel (which may have hit an occluder or the body's front) or from a bone
length (two crossings, or none). The joint's own track often knows better: when two or more
views placed it in frames before and after, at most ``max_gap`` frames apart, its position is
interpolated linearly in time between those two frames, and the joint takes the depth of that
position along its ray and, across the ray, the point halfway between the two
(:data:`ACROSS_RAY_BLEND`): a detector's 2D error moves the ray sideways (three times as much
for a joint hidden behind someone), the interpolation is off by the motion between the
frames, and neither is the smaller in general. Joints that several views place are never moved.

This uses later frames, so it is for recordings, not live streams; the paper scores per-frame
estimates, and the benchmarks show both. The causal variant uses earlier frames only, so a live
stream can run it: the point of the joint's ray nearest its position in the last frame, at most
``max_gap`` before, that two or more views placed it (held, not extrapolated: a velocity from
frames a few centimetres noisy adds more error than a walking person's motion along one ray
over a few frames; a held position is off across the ray by all the motion since, so the ray
keeps that direction).
"""

from __future__ import annotations

import numpy as np

#: Offline: the share of the way from a joint's ray to its interpolated track, across the ray. On
#: the 200-frame mocap classroom's 15 camera pairs (true cameras) the joints moved were 37 mm off
#: (median) on their rays and 29 mm at the track's own place for 1-frame gaps, 78 and 89 mm for
#: 10-15 frames; halfway they were 29 and 78 mm. Joints whose own estimate lay within 10 cm of the
#: ray's point (once kept as they were) were 40 mm off as they were, 23 mm halfway.
ACROSS_RAY_BLEND = 0.5


def place_from_track(
    joints: np.ndarray, lone: np.ndarray, origin: np.ndarray, direction: np.ndarray, good: np.ndarray,
    max_gap: int, causal: bool = False,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Joints (T, K, J, 3) with their lone ones (``lone`` (T, K, J); rays ``origin`` and unit
    ``direction`` (T, K, J, 3)) moved to the depth of their track between the ``good`` ones
    (T, K, J: placed by two or more views), halfway across the ray to it; with ``causal``, on
    the ray at the depth of the last good one before. Returns the joints and a (T, K, J) mask of
    those moved (every lone joint that such frames bracket or precede)."""
    out = joints.copy()
    moved = np.zeros(lone.shape, bool)
    if max_gap < (1 if causal else 2):
        return out, moved
    todo = lone & ~good & np.isfinite(direction).all(axis=-1)
    for k, j in zip(*np.nonzero(todo.any(axis=0) & (good.sum(axis=0) >= (1 if causal else 2))), strict=True):
        frames, anchors = np.flatnonzero(todo[:, k, j]), np.flatnonzero(good[:, k, j])
        if causal:
            t, before = _after(frames, anchors, max_gap)
            track = joints[before, k, j]
        else:
            t, before, after = _bracketed(frames, anchors, max_gap)
            w = ((t - before) / (after - before))[:, None]
            track = (1 - w) * joints[before, k, j] + w * joints[after, k, j]
        if not len(t):
            continue
        o, d = origin[t, k, j], direction[t, k, j]
        on_ray = o + np.maximum(np.einsum("mi,mi->m", track - o, d), 0.0)[:, None] * d
        out[t, k, j] = on_ray if causal else on_ray + ACROSS_RAY_BLEND * (track - on_ray)
        moved[t, k, j] = True
    return out, moved


def _bracketed(frames: np.ndarray, anchors: np.ndarray, max_gap: int) -> tuple[np.ndarray, ...]:
    """The ``frames`` (M,) that lie between two ``anchors`` (sorted) at most ``max_gap`` apart, with the
    anchor just before and just after each."""
    i = np.searchsorted(anchors, frames)
    inside = (i > 0) & (i < len(anchors))
    frames, i = frames[inside], i[inside]
    before, after = anchors[i - 1], anchors[i]
    near = after - before <= max_gap
    return frames[near], before[near], after[near]


def _after(frames: np.ndarray, anchors: np.ndarray, max_gap: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``frames`` (M,) at most ``max_gap`` after one of the ``anchors`` (sorted), with the last anchor
    before each."""
    i = np.searchsorted(anchors, frames)
    frames, i = frames[i > 0], i[i > 0]
    before = anchors[i - 1]
    near = frames - before <= max_gap
    return frames[near], before[near]
