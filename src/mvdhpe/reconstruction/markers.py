"""Markers beyond COCO-17: HALPE_26's head top, neck, pelvis and feet (big toe, small toe, heel).

The COCO-17 core of each person is reconstructed first (depth, swaps, body priors); every further
marker is then triangulated from the same labelled detections, with the views the core found
swapped left for right mirrored the same way, and with the core's outlier rules (reprojection
error of each pair candidate, candidates that agree). A marker takes no depth: a foot's depth
pixel mostly hits the floor.

Body prior: each marker hangs from an anchor of the core (the ankle for the foot points, the
shoulders' midpoint for the neck, ...). A marker whose distance to its anchor departs from the
person's median over the sequence by more than the limb tolerance (relative), and by more than
:data:`MIN_DEVIATION_M`, is dropped, and so is one whose anchor is missing in that frame.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from ..camera import Camera
from ..io.keypoints2d import Detections2D
from ..io.labels import Labels
from ..observations import observations_from_detections
from ..skeleton import COCO17, HALPE26, mirror_indices
from ..stats import nanmedian
from .depth_constrained import ReconstructionConfig, triangulate_with_depth

log = logging.getLogger(__name__)

MIN_DEVIATION_M = 0.05  # a marker this near its usual distance to its anchor is kept (short segments)

#: HALPE_26 indices of the markers triangulated after the core.
MARKERS = tuple(range(17, len(HALPE26)))
#: Per marker, the core joints whose mean it hangs from.
ANCHORS = {
    "head_top": ("nose",),
    "neck": ("left_shoulder", "right_shoulder"),
    "pelvis": ("left_hip", "right_hip"),
    **{f"{side}_{part}": (f"{side}_ankle",) for side in ("left", "right") for part in ("big_toe", "small_toe", "heel")},
}


def _mirror() -> np.ndarray:
    """Per marker, the index (into MARKERS) of its other side's marker."""
    mirror = mirror_indices("halpe26")
    return np.array([list(MARKERS).index(mirror[j]) for j in MARKERS])


def triangulate_markers(
    cameras: Sequence[Camera], frames: np.ndarray, det: Detections2D, labels: Labels, persons: np.ndarray,
    core: np.ndarray, flips: np.ndarray | None, config: ReconstructionConfig | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Markers (T, P, M, 3) of ``persons`` (P,) over ``frames`` (T,), their confidence (T, P, M) and views (T, P, M).

    Args:
        det: detections with the markers (HALPE_26, or a set converted to it by name).
        core: the persons' COCO-17 joints (T, P, 17, 3), for the body prior.
        flips: (T, P, V) views found swapped left for right by the core (None: none).
    """
    cfg = config or ReconstructionConfig()
    obs = observations_from_detections(list(cameras), frames, det, labels, None, MARKERS, skeleton="halpe26")
    keep = np.isin(obs.persons, persons)
    x, w = obs.normalized[:, keep], obs.weights[:, keep]
    if flips is not None and flips.any():
        f = flips[..., None]
        x = np.where(f[..., None], x[:, :, :, _mirror()], x)
        w = np.where(f, w[:, :, :, _mirror()], w)
    T, P, V, M = w.shape
    xq = x.transpose(0, 1, 3, 2, 4).reshape(-1, V, 2)
    wq = w.transpose(0, 1, 3, 2).reshape(-1, V)
    naive = replace(cfg, mode="naive", single_view_depth=False)
    X, views, _ = triangulate_with_depth(cameras, xq, wq, np.full(xq.shape[:2] + (3,), np.nan), naive)
    X, views = X.reshape(T, P, M, 3), views.reshape(T, P, M)
    if cfg.limb_tolerance is not None:
        X = _anchored(X, core, cfg.limb_tolerance)
    placed = np.isfinite(X).all(axis=-1)
    return X, np.where(placed, w.max(axis=2), 0.0), np.where(placed, views, 0)


def _anchored(X: np.ndarray, core: np.ndarray, tolerance: float) -> np.ndarray:
    """Markers (T, P, M, 3) with those too far from (or too near) their anchor, for the person, set to NaN, and
    those whose anchor is missing (nothing to check them against)."""
    out = X.copy()
    dropped = 0
    for m, j in enumerate(MARKERS):
        anchor = core[..., [COCO17.index(n) for n in ANCHORS[HALPE26[j]]], :].mean(axis=-2)  # (T, P, 3)
        length = np.linalg.norm(X[..., m, :] - anchor, axis=-1)  # (T, P)
        ref = nanmedian(length, axis=0)  # (P,)
        placed = np.isfinite(X[..., m, :]).all(axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):  # no anchor or no median: it cannot be checked
            bad = placed & ~(np.abs(length - ref) <= np.maximum(tolerance * ref, MIN_DEVIATION_M))
        out[..., m, :][bad] = np.nan
        dropped += int(bad.sum())
    log.info("markers beyond COCO-17: %d dropped by their distance to the body", dropped)
    return out
