"""Cameras and poses scored together, metric and after similarity alignment.

Metric figures compare the estimate as it is, in the reference camera's gauge: a wrong metric
scale (colour-only rigs take theirs from an assumed stature) shows in every one of them.
``similarity.*`` figures score the same poses after the similarity (scale included) that maps
the estimated camera centres onto the true ones (Umeyama, 3 or more cameras): what the poses
are worth up to the unknown scale.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from ..camera import Camera
from ..errors import InputError
from ..poses import Poses3D
from ..rigid import similarity_transform
from .camera_metrics import _pair, evaluate_cameras, gauge_transform
from .pose_metrics import evaluate_poses

ALIGNED = "similarity."  # prefix of the pose scores after similarity alignment


def aligned_poses(poses: Poses3D, pred: Sequence[Camera], gt: Sequence[Camera]) -> Poses3D | None:
    """``poses`` mapped by the similarity of the estimated onto the true camera centres (None with fewer
    than 3 cameras in common or collinear ones)."""
    align = _aligner(pred, gt)
    return align(poses) if align is not None else None


def _aligner(pred: Sequence[Camera], gt: Sequence[Camera]) -> Callable[[Poses3D], Poses3D] | None:
    """The map of poses by the similarity of the estimated onto the true camera centres (see :func:`aligned_poses`)."""
    pairs = _pair(pred, gt)
    if len(pairs) < 3:
        return None
    centres = np.stack([p.center for p, _ in pairs]), np.stack([g.center for _, g in pairs])
    try:
        scale, sim = similarity_transform(*centres)
    except InputError:
        return None

    def align(poses: Poses3D) -> Poses3D:
        joints = scale * poses.joints @ sim.R.T + sim.t
        return Poses3D(poses.frames, poses.ids, joints, poses.skeleton, poses.confidence, poses.views)

    return align


def evaluate(
    pred_cams: Sequence[Camera] | None, gt_cams: Sequence[Camera] | None, pred_poses: Poses3D | None = None,
    gt_poses: Poses3D | None = None, reference: str | None = None, actors: list[int] | None = None,
    alpha: float = 0.5,
) -> dict:  # fmt: skip
    """Camera errors and pose scores, the poses in the reference camera's gauge and (with cameras)
    after similarity alignment too (keys prefixed ``similarity.``); empty when nothing compares. The poses
    are moved a chunk of frames at a time as they are scored (:func:`evaluate_poses`)."""
    out: dict = {}
    cams = bool(pred_cams) and bool(gt_cams)
    if cams:
        out.update(evaluate_cameras(pred_cams, gt_cams, reference).summary())
    if pred_poses is None or gt_poses is None:
        return out
    gauge = gauge_transform(pred_cams, gt_cams, reference) if cams else None
    gauged = (lambda poses: poses.transformed(gauge)) if cams else None
    out.update(evaluate_poses(pred_poses, gt_poses, actors, alpha, gauged).summary())
    align = _aligner(pred_cams, gt_cams) if cams else None
    if align is not None:
        scores = evaluate_poses(pred_poses, gt_poses, actors, alpha, align).summary()
        out.update({ALIGNED + k: v for k, v in scores.items() if k.startswith("pcp.") or k == "mpjpe_mm"})
    return out


def time_offset_errors(estimated: dict, true: dict[str, float]) -> dict:
    """Errors (frames) of estimated time offsets (a ``time_offsets.json`` document) against the true ones,
    both relative to the first camera: ``per_camera`` and ``max`` (before rounding), ``applied_max``
    (after rounding to whole frames, as the session is read)."""
    est, applied = estimated["offsets_frames"], estimated["applied_frames"]
    names = list(est)
    ref_true, ref_est = true.get(names[0], 0.0), est[names[0]]
    per = {n: abs((est[n] - ref_est) - (true[n] - ref_true)) for n in names if n in true}
    rounded = {n: abs((applied[n] - applied[names[0]]) - (true[n] - ref_true)) for n in names if n in true}
    return {"per_camera": per, "max": max(per.values(), default=0.0), "applied_max": max(rounded.values(), default=0.0)}
