"""Body priors: each person's limb lengths are constant over a sequence.

A limb whose length in a frame departs from the person's median length (over the whole
sequence) by more than ``tolerance`` has a misplaced distal joint (elbow, wrist, knee or
ankle, repaired from the trunk outward); among that joint's pair candidates the one that
restores the length best replaces it, when one does so within the tolerance.

A joint that only one view sees keeps that view's 2D ray, which is reliable, while its
depth pixel may have hit what is behind or in front of the person: when it has no estimate or
breaks its bone length, :func:`place_on_rays` puts it on the ray at the person's bone length
from a neighbouring joint (lengths of a side never measured are taken from the other side).
"""

from __future__ import annotations

import numpy as np

from ..skeleton import COCO17, COCO17_BONES, COCO17_SYMMETRIC_BONES, LIMBS, TYPICAL_WIDTHS
from ..stats import nanmedian

_TRUNK = np.isin(np.arange(17), [COCO17.index(n) for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip")])
# limbs ordered from the trunk outward, so a repaired elbow is used to check the wrist
_ORDER = ("upper_arm", "lower_arm", "upper_leg", "lower_leg")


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


def reference_lengths(
    joints: np.ndarray, good: np.ndarray, known: np.ndarray | None = None, fallback: np.ndarray | None = None
) -> np.ndarray:
    """Median bone lengths (K, B) over frames of joints (T, K, 17, 3) where both ends are ``good`` (T, K, 17),
    or the ``known`` lengths (K, B) where those are finite.

    A bone never measured takes its mirror bone's length (left-right symmetry), else its median
    where both ends are ``fallback`` (T, K, 17; e.g. one view's depth: noisier, but a median over
    the frames); shoulder and hip widths still unknown (one side always seen by one view) take
    the typical share of the flank (:data:`mvdhpe.skeleton.TYPICAL_WIDTHS`; the flank runs about
    as long as the torso).
    """
    ends = np.array([(COCO17.index(a), COCO17.index(b)) for _, a, b in COCO17_BONES])
    length = np.linalg.norm(joints[..., ends[:, 1], :] - joints[..., ends[:, 0], :], axis=-1)  # (T, K, B)

    def median(mask: np.ndarray) -> np.ndarray:
        return nanmedian(np.where(mask[..., ends[:, 0]] & mask[..., ends[:, 1]], length, np.nan), axis=0)

    ref = median(good)
    if known is not None:
        ref = np.where(np.isfinite(known), known, ref)
    names = [n for n, _, _ in COCO17_BONES]
    _mirror_fill(ref, names)
    if fallback is not None:
        ref = np.where(np.isnan(ref), median(fallback), ref)
        _mirror_fill(ref, names)
    flank = ref[:, names.index("left_flank")]
    for width, share in zip(("shoulders", "hips"), TYPICAL_WIDTHS, strict=True):
        ref[:, names.index(width)] = np.where(np.isnan(ref[:, names.index(width)]), share * flank,
                                              ref[:, names.index(width)])  # fmt: skip
    return ref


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
    window: int = 5, reference: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Joints seen by one view placed on that view's ray at the person's bone length from a neighbour joint.

    A joint that one view sees (``lone`` (T, K, 17); ray ``origin``/``direction`` (T, K, 17, 3),
    unit direction) and that has no 3D estimate, or one from depth that makes a bone more than
    ``tolerance`` off its median length (the depth pixel hit what is behind or in front of the
    person), is moved to where its ray meets the sphere of that length around an anchor joint
    (trunk first, then outward). Of the two crossings, the one nearer the bone's direction in
    the nearest frame (within ``window``) that sees both joints is taken; without one, the
    point of the ray nearest the anchor. A lone joint that fits its bone anchors the next ones; a
    person-frame that no two views placed starts from its trunk joints as its depth placed them,
    with bone lengths from the frames where one view's depth measured both ends (a person only
    one camera sees). ``reference``: known bone lengths (K, B) as in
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
        pick = np.full(len(t), 0.5)  # midpoint of the crossings: the point nearest the anchor
        for m in range(len(t)):
            pred = _predicted(out, good, t[m], k[m], a, b, window)
            if pred is not None:
                ends = origin[t[m], k[m], b] + s[m][:, None] * direction[t[m], k[m], b]
                pick[m] = float(np.argmin(np.linalg.norm(ends - pred, axis=1)))
        s_best = s[:, 0] + pick * (s[:, 1] - s[:, 0])
        out[t, k, b] = origin[t, k, b] + s_best[:, None] * direction[t, k, b]
        moved[t, k, b] = anchor[t, k, b] = True
    return out, moved
