"""Camera pose errors.

Protocol, as computed here:

- Cameras are paired by name (by order, with a warning, when no name is shared and the
  counts agree); two or more must pair.
- (a) Reference gauge: the estimated world is moved rigidly so that the reference camera
  (the first ground-truth camera unless chosen) coincides with its true pose; no scale is
  fitted, so scale errors show. Rotation error is the geodesic angle between estimated and
  true world-to-camera rotations; position error is the distance between camera centres.
  Means are over the non-reference cameras (the reference is exact by construction).
- (b) Similarity alignment: the estimated camera centres are mapped onto the true ones by
  Umeyama's least-squares similarity (needs 3 or more cameras); rotation errors after
  applying its rotation, means over all cameras.
- Pairwise: the geodesic error of every relative rotation ``R_j R_i^T`` (gauge free).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from ..camera import Camera, Pose
from ..errors import InputError
from ..rigid import rotation_angle_deg, similarity_transform

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CameraErrors:
    """Per-camera errors (arrays are in the order of ``names``); see the module docstring.

    Attributes:
        names: (V,) camera names.
        reference: name of the reference camera of gauge (a).
        rotation_deg, position_mm: (V,) errors in the reference gauge.
        sim_rotation_deg, sim_position_mm: (V,) errors after similarity alignment (NaN with < 3 cameras).
        sim_scale: scale of that alignment (1 = metric scale right).
        pairwise_rotation_deg: (V (V - 1) / 2,) relative-rotation errors.
    """

    names: tuple[str, ...]
    reference: str
    rotation_deg: np.ndarray
    position_mm: np.ndarray
    sim_rotation_deg: np.ndarray
    sim_position_mm: np.ndarray
    sim_scale: float
    pairwise_rotation_deg: np.ndarray

    def summary(self) -> dict[str, float | int]:
        """Flat ``camera.*`` metrics; ``camera.count`` is the number of cameras compared."""
        others = np.array([n != self.reference for n in self.names])
        return {
            "camera.count": len(self.names),
            "camera.rotation_deg_mean": float(np.mean(self.rotation_deg[others])) if others.any() else 0.0,
            "camera.position_mm_mean": float(np.mean(self.position_mm[others])) if others.any() else 0.0,
            "camera.similarity.rotation_deg_mean": float(np.mean(self.sim_rotation_deg)),
            "camera.similarity.position_mm_mean": float(np.mean(self.sim_position_mm)),
            "camera.similarity.scale": float(self.sim_scale),
            "camera.pairwise_rotation_deg_mean": float(np.mean(self.pairwise_rotation_deg))
            if len(self.pairwise_rotation_deg)
            else 0.0,
        }


def _pair(pred: Sequence[Camera], gt: Sequence[Camera]) -> list[tuple[Camera, Camera]]:
    by_name = {c.name: c for c in pred}
    shared = [g for g in gt if g.name in by_name]
    if shared:
        missing = [g.name for g in gt if g.name not in by_name]
        if missing:
            log.warning("no estimate for cameras %s; they are left out", missing)
        return [(by_name[g.name], g) for g in shared]
    if len(pred) == len(gt):
        log.warning("no camera name is shared; pairing cameras by order")
        return list(zip(pred, gt, strict=True))
    raise InputError(f"cannot pair cameras {[c.name for c in pred]} with {[c.name for c in gt]}")


def evaluate_cameras(pred: Sequence[Camera], gt: Sequence[Camera], reference: str | None = None) -> CameraErrors:
    """Errors of estimated extrinsics against the true ones (see the module docstring)."""
    pairs = _pair(pred, gt)
    if len(pairs) < 2:
        raise InputError(
            f"camera errors need two or more cameras in both sets; {len(pairs)} compared "
            f"(estimated {[c.name for c in pred]}, true {[c.name for c in gt]})"
        )
    names = tuple(g.name for _, g in pairs)
    ref = reference or names[0]
    if ref not in names:
        raise InputError(f"reference camera {ref!r} is not among {names}")
    Rp = np.stack([p.pose.R for p, _ in pairs])
    Rg = np.stack([g.pose.R for _, g in pairs])
    cp = np.stack([p.center for p, _ in pairs])
    cg = np.stack([g.center for _, g in pairs])

    p_ref, g_ref = pairs[names.index(ref)][0].pose, pairs[names.index(ref)][1].pose
    to_pred = p_ref.inverse().compose(g_ref)  # true world -> estimated world
    R_a = Rp @ to_pred.R
    c_a = to_pred.inverse().apply(cp)

    sim_rot = sim_pos = np.full(len(pairs), np.nan)
    scale = float("nan")
    if len(pairs) >= 3:
        try:
            scale, sim = similarity_transform(cp, cg)
            sim_rot = rotation_angle_deg(Rp @ sim.R.T, Rg)
            sim_pos = 1000.0 * np.linalg.norm(scale * cp @ sim.R.T + sim.t - cg, axis=1)
        except InputError:
            log.warning("camera centres are collinear: no similarity alignment")
    pairwise = [rotation_angle_deg(Rp[j] @ Rp[i].T, Rg[j] @ Rg[i].T) for i, j in combinations(range(len(pairs)), 2)]
    return CameraErrors(
        names,
        ref,
        rotation_angle_deg(R_a, Rg),
        1000.0 * np.linalg.norm(c_a - cg, axis=1),
        sim_rot,
        sim_pos,
        scale,
        np.array(pairwise, dtype=np.float64),
    )


def gauge_transform(pred: Sequence[Camera], gt: Sequence[Camera], reference: str | None = None) -> Pose:
    """Transform from the estimate's world to the true world through the reference camera.

    Estimated poses live in the estimate's own world frame (for instance floor-aligned); mapped
    with this transform they are compared in the same camera-0 gauge as the camera errors.
    """
    pairs = _pair(pred, gt)
    names = [g.name for _, g in pairs]
    ref = reference or names[0]
    if ref not in names:
        raise InputError(f"reference camera {ref!r} is not among {names}")
    p_ref, g_ref = pairs[names.index(ref)]
    return g_ref.pose.inverse().compose(p_ref.pose)
