"""Body priors: each person's limb lengths are constant over a sequence.

A limb whose length in a frame departs from the person's median length (over the whole
sequence) by more than ``tolerance`` has a misplaced distal joint (elbow, wrist, knee or
ankle, repaired from the trunk outward); among that joint's pair candidates the one that
restores the length best replaces it, when one does so within the tolerance.
"""

from __future__ import annotations

import warnings

import numpy as np

from ..skeleton import COCO17, LIMBS

# limbs ordered from the trunk outward, so a repaired elbow is used to check the wrist
_ORDER = ("upper_arm", "lower_arm", "upper_leg", "lower_leg")


def _limbs() -> list[tuple[int, int]]:
    order = sorted(LIMBS, key=lambda limb: _ORDER.index(limb[0].split("_", 1)[1]))
    return [(COCO17.index(a), COCO17.index(b)) for _, a, b in order]


def repair_limbs(joints: np.ndarray, candidates: np.ndarray, tolerance: float = 0.2) -> tuple[np.ndarray, int]:
    """Joints (T, K, 17, 3) repaired from candidates (C, T, K, 17, 3); returns them and the repair count."""
    out = joints.copy()
    repaired = 0
    for a, b in _limbs():
        length = np.linalg.norm(out[..., b, :] - out[..., a, :], axis=-1)  # (T, K)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # persons never seen whole
            ref = np.nanmedian(length, axis=0)  # (K,)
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
