"""Body priors: each person's limb lengths are constant over a sequence.

A limb whose length in a frame departs from the person's median length (over the whole
sequence) by more than ``tolerance`` has a misplaced distal joint (elbow, wrist, knee or
ankle, repaired from the trunk outward); among that joint's pair candidates the one that
restores the length best replaces it, when one does so within the tolerance.

A joint that only one view sees keeps that view's 2D ray, which is reliable, while its
depth pixel may have hit what is behind or in front of the person: when it has no estimate or
breaks its bone length, :func:`place_on_rays` puts it on the ray at the person's bone length
from a neighbouring joint; one whose neighbour is missing, when its depth puts it beyond what the
bones between it and the rest of the body reach, goes to the point of its ray nearest the body;
then the head joints near where the head sits on the trunk. Lengths of a side never measured are
taken from the other side, else from one view's depth when that is plausible, else from the
typical build (:data:`mvdhpe.skeleton.TYPICAL_BONE_SHARES`).
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import shortest_path

from ..skeleton import (
    COCO17,
    COCO17_BONE_ENDS,
    COCO17_BONES,
    COCO17_SYMMETRIC_BONES,
    LIMBS,
    TYPICAL_BONE_SHARES,
)
from ..stats import nanmedian
from .visibility import MissedJoints

_TRUNK = np.isin(np.arange(17), [COCO17.index(n) for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip")])
# limbs ordered from the trunk outward, so a repaired elbow is used to check the wrist
_ORDER = ("upper_arm", "lower_arm", "upper_leg", "lower_leg")
#: Where the nose typically sits from the shoulders' midpoint, over the flank (shoulders' to hips'
#: midpoint): up along the trunk, and forward (medians of CMU Panoptic people 0.25 / 0.42 and of the
#: simulated bodies 0.16-0.39 / 0.15-0.30).
NOSE_UP, NOSE_FORWARD = 0.30, 0.30
HEAD_OFF_M = 0.3  # a lone head joint whose depth puts it this far from where the head is: moved
FALLBACK_TOLERANCE = 0.35  # one view's depth gives a bone length this far from the typical build: not used


def _limbs() -> list[tuple[int, int]]:
    order = sorted(LIMBS, key=lambda limb: _ORDER.index(limb[0].split("_", 1)[1]))
    return [(COCO17.index(a), COCO17.index(b)) for _, a, b in order]


def repair_limbs(
    joints: np.ndarray, candidates: np.ndarray, tolerance: float = 0.2, reference: np.ndarray | None = None
) -> tuple[np.ndarray, int]:
    """Joints (T, K, 17, 3) repaired from candidates (C, T, K, 17, 3); returns them and the repair count.

    ``reference``: known bone lengths (K, len(COCO17_BONES)), NaN where unknown, used instead of
    the median over these frames (a live stream knows the person's earlier frames).
    """
    out = joints.copy()
    repaired = 0
    bone = {(COCO17.index(a), COCO17.index(b)): k for k, (_, a, b) in enumerate(COCO17_BONES)}
    for a, b in _limbs():
        length = np.linalg.norm(out[..., b, :] - out[..., a, :], axis=-1)  # (T, K)
        ref = nanmedian(length, axis=0)  # (K,); NaN for persons never seen whole
        if reference is not None:
            ref = np.where(np.isfinite(reference[:, bone[(a, b)]]), reference[:, bone[(a, b)]], ref)
        bad = np.abs(length / ref - 1.0) > tolerance
        if not bad.any():
            continue
        cand_len = np.linalg.norm(candidates[..., b, :] - out[None, ..., a, :], axis=-1)  # (C, T, K)
        dev = np.abs(cand_len / ref - 1.0)
        dev = np.where(np.isfinite(dev), dev, np.inf)
        best = np.argmin(dev, axis=0)
        ok = bad & (np.take_along_axis(dev, best[None], axis=0)[0] <= tolerance)
        t, k = np.nonzero(ok)
        out[t, k, b] = candidates[best[t, k], t, k, b]
        repaired += len(t)
    return out, repaired


def _bone_chain() -> list[tuple[int, int, int]]:
    """(anchor joint, joint placed from it, bone index) in the order joints are placed: trunk, then outward."""
    index = {name: i for i, (name, _, _) in enumerate(COCO17_BONES)}
    torso = [(a, b, index[n]) for n, a, b in COCO17_BONES[len(LIMBS) :]]
    torso += [(b, a, k) for a, b, k in torso]
    limbs = [(a, b, index[n]) for n, a, b in sorted(LIMBS, key=lambda limb: _ORDER.index(limb[0].split("_", 1)[1]))]
    return [(COCO17.index(a), COCO17.index(b), k) for a, b, k in torso + limbs]


def _median_lengths(joints: np.ndarray, mask: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(K, B) median length of bones ``ends`` (B, 2) over the frames where ``mask`` (T, K, 17) has both ends."""
    length = np.linalg.norm(joints[..., ends[:, 1], :] - joints[..., ends[:, 0], :], axis=-1)  # (T, K, B)
    return nanmedian(np.where(mask[..., ends[:, 0]] & mask[..., ends[:, 1]], length, np.nan), axis=0)


def _flank(ref: np.ndarray, names: list[str]) -> np.ndarray:
    """(K,) the person's flank length from bone lengths (K, B): the mean of both sides' known ones."""
    flanks = ref[:, [names.index("left_flank"), names.index("right_flank")]]
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(flanks).any(axis=1), np.nansum(flanks, axis=1) / np.isfinite(flanks).sum(axis=1),
                        np.nan)  # fmt: skip


def reference_lengths(
    joints: np.ndarray, good: np.ndarray, known: np.ndarray | None = None, fallback: np.ndarray | None = None
) -> np.ndarray:
    """Median bone lengths (K, B) over frames of joints (T, K, 17, 3) where both ends are ``good`` (T, K, 17),
    or the ``known`` lengths (K, B) where those are finite.

    A bone never measured takes its mirror bone's length (left-right symmetry), else its median
    where both ends are ``fallback`` (T, K, 17; e.g. one view's depth: noisier, but a median over
    the frames) when that is within :data:`FALLBACK_TOLERANCE` of the typical build (depth off an
    occluder gives any length), else the typical share of the flank
    (:data:`mvdhpe.skeleton.TYPICAL_BONE_SHARES`; the flank runs about as long as the torso).
    """
    ends = COCO17_BONE_ENDS
    ref = _median_lengths(joints, good, ends)
    if known is not None:
        ref = np.where(np.isfinite(known), known, ref)
    names = [n for n, _, _ in COCO17_BONES]
    _mirror_fill(ref, names)
    share = np.array([TYPICAL_BONE_SHARES[n.removeprefix("left_").removeprefix("right_")] for n in names])
    if fallback is not None:
        measured = _median_lengths(joints, fallback, ends)
        typical = share[None] * _flank(ref, names)[:, None]
        with np.errstate(invalid="ignore"):
            plausible = ~(np.abs(measured / typical - 1.0) > FALLBACK_TOLERANCE)  # kept when the flank is unknown
        ref = np.where(np.isnan(ref) & plausible, measured, ref)
        _mirror_fill(ref, names)
    return np.where(np.isnan(ref), share[None] * _flank(ref, names)[:, None], ref)


def _mirror_fill(ref: np.ndarray, names: list[str]) -> None:
    """Bones (K, B) without a length take their mirror bone's (in place)."""
    for left, right in COCO17_SYMMETRIC_BONES:
        i, j = names.index(left), names.index(right)
        ref[:, i] = np.where(np.isnan(ref[:, i]), ref[:, j], ref[:, i])
        ref[:, j] = np.where(np.isnan(ref[:, j]), ref[:, i], ref[:, j])


def _ray_sphere(origin: np.ndarray, direction: np.ndarray, centre: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Ray parameters (M, 2) where rays (M, 3) + s (M, 3) meet spheres; the nearest point twice when they miss."""
    s0 = np.einsum("mi,mi->m", centre - origin, direction)
    d2 = np.sum((origin + s0[:, None] * direction - centre) ** 2, axis=1)
    half = np.sqrt(np.maximum(radius**2 - d2, 0.0))
    return np.stack([s0 - half, s0 + half], axis=1)


def _predicted(joints: np.ndarray, good: np.ndarray, t: int, k: int, a: int, b: int, window: int) -> np.ndarray | None:
    """Joint b of person k at frame t from its offset to joint a in the nearest frame (within ``window``) with both."""
    T = joints.shape[0]
    for dt in range(1, window + 1):
        for u in (t - dt, t + dt):
            if 0 <= u < T and good[u, k, a] and good[u, k, b]:
                return joints[t, k, a] + joints[u, k, b] - joints[u, k, a]
    return None


def place_on_rays(
    joints: np.ndarray, lone: np.ndarray, origin: np.ndarray, direction: np.ndarray, tolerance: float = 0.2,
    window: int = 5, reference: np.ndarray | None = None, missed: MissedJoints | None = None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Joints seen by one view placed on that view's ray at the person's bone length from a neighbour joint.

    A joint that one view sees (``lone`` (T, K, 17); ray ``origin``/``direction`` (T, K, 17, 3),
    unit direction) and that has no 3D estimate, or one from depth that makes a bone more than
    ``tolerance`` off its median length (the depth pixel hit what is behind or in front of the
    person), is moved to where its ray meets the sphere of that length around an anchor joint
    (trunk first, then outward). Of the two crossings, the one nearer the bone's
    direction in the nearest frame (within ``window``) that sees both joints is taken; without
    one, the only crossing outside the image of every view that detects the person but not the
    joint (``missed``); else the point of the ray nearest the anchor. A lone joint that fits its
    bone anchors the next ones; a person-frame that no two views placed starts from its trunk
    joints as its depth placed them, with bone lengths from the frames where one view's depth
    measured both ends (a person only one camera sees). A lone joint with no anchor next to it
    whose depth lies beyond its bones' reach from an anchor goes to its ray's point nearest that
    anchor (:func:`_bring_within_reach`). The head joints go last
    (:func:`place_head_on_rays`). ``reference``: known bone lengths (K, B) as in
    :func:`repair_limbs`. Returns the joints and a (T, K, 17) mask of those moved.
    """
    out = joints.copy()
    finite = np.isfinite(out).all(axis=-1)
    good = finite & ~lone
    ref = reference_lengths(out, good, reference, fallback=finite)
    # a person-frame no two views placed starts from its trunk as one view's depth placed it
    anchor = good | (finite & lone & _TRUNK & ~good.any(axis=-1, keepdims=True))
    moved = np.zeros(lone.shape, bool)
    checked = ~lone
    for a, b, bone in _bone_chain():
        L = np.broadcast_to(ref[None, :, bone], lone.shape[:2])
        length = np.linalg.norm(out[..., b, :] - out[..., a, :], axis=-1)
        with np.errstate(invalid="ignore"):
            off = ~(np.abs(length / L - 1.0) <= tolerance)
        now = ~checked[..., b] & anchor[..., a] & np.isfinite(L)
        checked[..., b] |= now
        anchor[..., b] |= now & ~off  # a lone joint that fits its bone anchors the next ones
        t, k = np.nonzero(now & off)
        if len(t) == 0:
            continue
        s = _ray_sphere(origin[t, k, b], direction[t, k, b], out[t, k, a], L[t, k])  # (M, 2)
        ends = origin[t, k, b][:, None] + s[:, :, None] * direction[t, k, b][:, None]  # (M, 2, 3)
        pick = _pick_crossing(out, good, t, k, a, b, ends, window, missed)
        s_best = s[:, 0] + pick * (s[:, 1] - s[:, 0])
        out[t, k, b] = origin[t, k, b] + s_best[:, None] * direction[t, k, b]
        moved[t, k, b] = anchor[t, k, b] = True
    out, beyond = _bring_within_reach(out, lone & ~checked, origin, direction, anchor, ref, tolerance)
    out, head = place_head_on_rays(out, lone, origin, direction, good, window)
    return out, moved | beyond | head


def _reach_lengths(ref: np.ndarray) -> np.ndarray:
    """(K, 17, 17) the length of the shortest chain of bones (lengths ``ref`` (K, B)) between two
    joints: as far apart as a person can hold them; inf where no known bones join them (the head)."""
    ends = COCO17_BONE_ENDS
    out = np.full((len(ref), 17, 17), np.inf)
    for k, lengths in enumerate(ref):
        ok = np.isfinite(lengths) & (lengths > 0)
        graph = sparse.csr_matrix((lengths[ok], (ends[ok, 0], ends[ok, 1])), shape=(17, 17))
        out[k] = shortest_path(graph, directed=False)
    return out


def _bring_within_reach(
    joints: np.ndarray, unchecked: np.ndarray, origin: np.ndarray, direction: np.ndarray, anchor: np.ndarray,
    ref: np.ndarray, tolerance: float,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Lone body joints that no bone checked (``unchecked`` (T, K, 17): the joint next to them on the
    body is missing) whose depth puts them farther from an ``anchor`` joint of their person than the
    bones between them reach (lengths ``ref`` (K, B)), by more than the share ``tolerance``: the depth pixel hit
    something in front of or behind the person. Each is moved to the point of its ray nearest the
    anchor joint with the shortest reach. Returns the joints and a (T, K, 17) mask of those moved."""
    out = joints.copy()
    moved = np.zeros(unchecked.shape, bool)
    t, k, b = np.nonzero(unchecked & np.isfinite(joints).all(-1) & np.isfinite(direction).all(-1))
    if not len(t):
        return out, moved
    reach = _reach_lengths(ref)[k, b] * (1.0 + tolerance)  # (M, 17)
    dist = np.linalg.norm(joints[t, k] - joints[t, k, b][:, None], axis=-1)  # (M, 17)
    valid = anchor[t, k] & np.isfinite(reach) & np.isfinite(dist)
    beyond = (valid & (dist > reach)).any(axis=1)
    t, k, b = t[beyond], k[beyond], b[beyond]
    nearest = np.argmin(np.where(valid, reach, np.inf)[beyond], axis=1)
    o, d = origin[t, k, b], direction[t, k, b]
    s = np.maximum(np.einsum("mi,mi->m", joints[t, k, nearest] - o, d), 0.0)
    out[t, k, b] = o + s[:, None] * d
    moved[t, k, b] = True
    return out, moved


def _pick_crossing(
    joints: np.ndarray, good: np.ndarray, t: np.ndarray, k: np.ndarray, a: int, b: int, ends: np.ndarray,
    window: int, missed: MissedJoints | None,
) -> np.ndarray:  # fmt: skip
    """(M,) 0 or 1: the crossing (of ``ends`` (M, 2, 3)) that joint b of persons (t, k) takes, or 0.5: the
    midpoint of both (see :func:`place_on_rays`)."""
    pick = np.full(len(t), 0.5)
    for m in range(len(t)):
        pred = _predicted(joints, good, t[m], k[m], a, b, window)
        if pred is not None:
            pick[m] = float(np.argmin(np.linalg.norm(ends[m] - pred, axis=1)))
    if missed is not None:
        todo = pick == 0.5
        inside = missed.seen_inside(ends[todo], t[todo], k[todo], b)  # (M', 2)
        one = (inside[:, 0] == 0) != (inside[:, 1] == 0)
        pick[np.nonzero(todo)[0][one]] = np.argmin(inside[one], axis=1)
    return pick


_HEAD = [COCO17.index(n) for n in ("nose", "left_eye", "right_eye", "left_ear", "right_ear")]
_LS, _RS, _LH, _RH = (COCO17.index(n) for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip"))


def _trunk_frame(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shoulders' midpoint (..., 3) and the trunk's axes (..., 3, 3): up (hips to shoulders), forward,
    left, each scaled by the flank length, of joints (..., 17, 3); NaN where the trunk is incomplete."""
    neck = (joints[..., _LS, :] + joints[..., _RS, :]) / 2
    up = neck - (joints[..., _LH, :] + joints[..., _RH, :]) / 2
    flank = np.linalg.norm(up, axis=-1, keepdims=True)
    side = joints[..., _LS, :] - joints[..., _RS, :]
    forward = np.cross(side, up)
    with np.errstate(invalid="ignore", divide="ignore"):
        forward *= flank / np.linalg.norm(forward, axis=-1, keepdims=True)
    return neck, np.stack([up, forward, np.cross(up, forward) / flank], axis=-2)


def place_head_on_rays(
    joints: np.ndarray, lone: np.ndarray, origin: np.ndarray, direction: np.ndarray, good: np.ndarray,
    window: int = 5,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Head joints one view sees set on that view's ray, at its point nearest where the head is.

    A lone head joint (nose, eyes, ears; ``lone`` (T, K, 17), rays (T, K, 17, 3)) without an
    estimate, or whose depth puts it more than :data:`HEAD_OFF_M` from there: its place relative to
    the trunk (shoulders' midpoint, axes up, forward and left scaled by the flank) is taken from the
    nearest frame within ``window`` where two views placed it and the trunk (``good``), else, for the
    nose, the typical build (:data:`NOSE_UP`, :data:`NOSE_FORWARD`), for the eyes and ears, the nose.
    Returns the joints and a (T, K, 17) mask of those moved.
    """
    out = joints.copy()
    moved = np.zeros(lone.shape, bool)
    neck, axes = _trunk_frame(out)  # (T, K, 3), (T, K, 3, 3)
    trunk_good = good[..., [_LS, _RS, _LH, _RH]].all(axis=-1)
    for j in _HEAD:
        if j == _HEAD[0]:
            base, typical = neck, neck + NOSE_UP * axes[..., 0, :] + NOSE_FORWARD * axes[..., 1, :]
        else:
            base, typical = neck, out[..., _HEAD[0], :]
        local = np.einsum("tkij,tkj->tki", axes, out[..., j, :] - base) / np.einsum("tkij,tkij->tki", axes, axes)
        near = _nearest_frames(good[..., j] & trunk_good, window)  # (T, K)
        person = np.broadcast_to(np.arange(near.shape[1]), near.shape)
        offset = np.einsum("tki,tkij->tkj", local[np.maximum(near, 0), person], axes)
        target = np.where((near >= 0)[..., None], base + offset, typical)
        with np.errstate(invalid="ignore"):
            far = ~(np.linalg.norm(out[..., j, :] - target, axis=-1) <= HEAD_OFF_M)
        todo = lone[..., j] & far & np.isfinite(target).all(axis=-1)
        s = np.einsum("tki,tki->tk", target - origin[..., j, :], direction[..., j, :])
        out[..., j, :] = np.where(todo[..., None], origin[..., j, :] + s[..., None] * direction[..., j, :],
                                  out[..., j, :])  # fmt: skip
        moved[..., j] = todo
    return out, moved


def _nearest_frames(ok: np.ndarray, window: int) -> np.ndarray:
    """(T, K) for each frame and person, the nearest frame within ``window`` where ``ok`` (T, K) (the
    earlier of two as near), -1 where none."""
    T = len(ok)
    near = np.full(ok.shape, -1)
    for dt in range(window, 0, -1):  # nearer frames overwrite farther ones
        for u in (np.arange(T) + dt, np.arange(T) - dt):  # ... and the earlier one the later
            inside = (u >= 0) & (u < T)
            hit = np.zeros(ok.shape, bool)
            hit[inside] = ok[u[inside]]
            near = np.where(hit, u[:, None], near)
    return near
