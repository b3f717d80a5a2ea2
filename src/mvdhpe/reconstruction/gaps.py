"""Short gaps in a person's joint tracks, filled from the frames around them (offline) or before them (causal).

A joint that no view saw for a few frames (hidden behind the body or someone else, or below
the detector's confidence) is missing there although the person is reconstructed. When the
gap is at most ``max_gap`` frames and the joint was placed in the frames just before and just
after it, it is interpolated linearly in time: as an offset from the person's trunk centre (the
mean of shoulders and hips) when the trunk is placed in every frame from one end to the other
(the person walks on while an arm is hidden), else as a position. Filled joints get ``views``
0. It uses the frame after the gap, so it is for recordings, not for live use.

:func:`hold_missing` is the causal form, which the causal track runs (``ReconstructionConfig(track_gap=N,
track_causal=True)``, live streams): a joint missing in a frame of its person, placed at most N
frames before, keeps its offset from the trunk centre of that frame (its position, when either
frame lacks the trunk).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..poses import Poses3D
from ..skeleton import COCO17, COCO17_FIRST, joint_set

TRUNK = [COCO17.index(n) for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip")]


def fill_gaps(poses: Poses3D, max_gap: int = 5) -> tuple[Poses3D, int]:
    """``poses`` (COCO-17, or a set that starts with it: HALPE_26) with gaps of at most ``max_gap``
    frames filled; returns them and how many joints were."""
    if max_gap < 0:
        raise InputError(f"max_gap must be 0 or more frames, got {max_gap}")
    if poses.skeleton not in COCO17_FIRST:
        raise InputError(f"gap filling works on poses of {', '.join(COCO17_FIRST)}, got {poses.skeleton}")
    J = len(joint_set(poses.skeleton))
    if max_gap == 0 or poses.num_frames < 3:
        return poses, 0
    _, tracks, slot = poses.tracks()
    T, P = tracks.shape[:2]
    present = np.zeros((T, P), bool)
    t, k = np.nonzero(slot >= 0)
    present[t, slot[t, k]] = True
    finite = np.isfinite(tracks).all(axis=-1)  # (T, P, J)
    centre = tracks[:, :, TRUNK].mean(axis=2)  # (T, P, 3), NaN unless the whole trunk is placed
    filled = tracks.copy()
    n = 0
    for p in range(P):
        for j in range(J):
            for start, stop in _gaps(finite[:, p, j], present[:, p], max_gap):
                filled[start:stop, p, j] = _interpolate(tracks[:, p, j], centre[:, p], start, stop)
                n += stop - start
    marked = np.isfinite(filled).all(axis=-1) & ~finite
    base = poses.views if poses.views is not None else np.zeros(poses.ids.shape + (J,), np.int64)
    views_now = np.zeros((T, P, J), np.int64)
    views_now[t, slot[t, k]] = base[t, k]
    views = np.where(marked, 0, views_now)
    return poses.with_tracks(filled, slot, views), n


def hold_missing(joints: np.ndarray, max_gap: int, before: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Joints (T, K, J, 3) (slot k: the same person in every frame) with each joint that is missing where
    its person has others placed, but was placed at most ``max_gap`` frames before, held there (see the
    module); ``before`` (G, K, J, 3): the frames just before the first (NaN: unknown). Returns the joints
    and which were held (T, K, J). Earlier frames only: no frame depends on a later one."""
    G = 0 if before is None else len(before)
    X = joints if before is None else np.concatenate([np.asarray(before, float), joints])
    placed = np.isfinite(X).all(axis=-1)  # (G + T, K, J)
    centre = X[:, :, TRUNK].mean(axis=2)  # (G + T, K, 3), NaN unless the whole trunk is placed
    out, held = X.copy(), np.zeros(placed.shape, bool)
    last = np.full(placed.shape[1:], -(max_gap + 1))  # (K, J) frame index each joint was last placed in
    for t in range(len(X)):
        hold = ~placed[t] & placed[t].any(axis=-1)[:, None] & (t - last <= max_gap) & (t >= G)
        k, j = np.nonzero(hold)
        s = last[k, j]
        offset = np.isfinite(centre[t, k]).all(-1) & np.isfinite(centre[s, k]).all(-1)
        out[t, k, j] = np.where(offset[:, None], centre[t, k] + X[s, k, j] - centre[s, k], X[s, k, j])
        held[t, k, j] = True
        last = np.where(placed[t], t, last)
    return out[G:], held[G:]


def _gaps(finite: np.ndarray, present: np.ndarray, max_gap: int) -> list[tuple[int, int]]:
    """[start, stop) runs of frames (T,) where the person is present but the joint is not placed, at most
    ``max_gap`` long, with the joint placed in the frames just before and after."""
    missing = present & ~finite
    edges = np.flatnonzero(np.diff(np.concatenate([[0], missing.astype(int), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)
            if b - a <= max_gap and a > 0 and b < len(finite) and finite[a - 1] and finite[b]]  # fmt: skip


def _interpolate(joint: np.ndarray, centre: np.ndarray, start: int, stop: int) -> np.ndarray:
    """Joint positions (stop - start, 3) between frames start - 1 and stop of a track (T, 3)."""
    w = (np.arange(start, stop) - (start - 1))[:, None] / (stop - start + 1)
    span = centre[start - 1 : stop + 1]
    if np.isfinite(span).all():
        before, after = joint[start - 1] - centre[start - 1], joint[stop] - centre[stop]
        return centre[start:stop] + (1 - w) * before + w * after
    return (1 - w) * joint[start - 1] + w * joint[stop]
