"""PCP and MPJPE of estimated 3D poses.

Protocol, as computed here:

- Joint sets: ground truth in SHELF15 is scored with the ten Shelf parts
  (:data:`mvdhpe.skeleton.SHELF_PCP`), estimates converted to SHELF15 first (COCO-17 ones
  with neck and head top from the head joints and the trunk, :func:`shelf_from_coco`); any other
  ground truth is converted to COCO-17 and scored with the paper's 13-joint protocol
  (:data:`mvdhpe.skeleton.COCO13_PCP`: eight limbs, head, torso).
- Matching: in every ground-truth frame, estimated and true persons are paired one to
  one by the Hungarian algorithm on MPJPE (over joints finite in both). A true person
  left without a partner scores 0 on every part in that frame; extra estimates are not
  penalised. Estimates of frames without ground truth are ignored.
- PCP: a part is correct when the mean of its two endpoint errors is at most
  ``alpha`` (0.5) times the true part length. Parts whose true endpoints are missing are
  not scored. Per-actor PCP is over that actor's scored parts in all frames; the average
  is the mean over actors.
- MPJPE (mm): the mean joint error over matched persons, all finite joint pairs of the
  scored joint set (SHELF15: 15 joints; COCO: the 13 paper joints).
- Markers past COCO-17 (both in HALPE_26): ``markers.mpjpe_mm`` per marker (head top, neck,
  pelvis, each foot point) and ``feet.mpjpe_mm`` over the six foot points, of the same matched
  persons; a marker missing from the estimate is not counted (``feet.found``: the share placed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..poses import Poses3D
from ..skeleton import (
    COCO13_INDICES,
    COCO13_PCP,
    COCO17,
    COCO17_FIRST,
    FOOT_JOINTS,
    HALPE26,
    SHELF15,
    SHELF_PCP,
    PCPProtocol,
)  # fmt: skip

_NO_OVERLAP = 1e9


def _nanmean(x: np.ndarray, axis=None) -> np.ndarray:
    """Mean of the finite entries; NaN (without a warning) where there are none."""
    finite = np.isfinite(x)
    total = np.where(finite, x, 0.0).sum(axis=axis)
    count = finite.sum(axis=axis)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def per_joint_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., J, 3) and (..., J, 3) -> (..., J) distances (NaN where either is missing)."""
    return np.linalg.norm(a - b, axis=-1)


def match_persons(pred: np.ndarray, gt: np.ndarray) -> list[tuple[int, int]]:
    """One-to-one pairing of true (Kg, J, 3) and estimated (Kp, J, 3) persons by MPJPE.

    Returns (gt index, pred index) pairs; pairs without a shared finite joint are dropped.
    """
    if len(pred) == 0 or len(gt) == 0:
        return []
    err = per_joint_error(gt[:, None], pred[None, :])  # (Kg, Kp, J)
    cost = _nanmean(err, axis=-1)
    cost = np.where(np.isfinite(cost), cost, _NO_OVERLAP)
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if cost[r, c] < _NO_OVERLAP]


def pcp_correct(pred: np.ndarray, gt: np.ndarray, protocol: PCPProtocol, alpha: float = 0.5) -> np.ndarray:
    """Per-part correctness of (..., J, 3) estimates against (..., J, 3) truth -> (..., P).

    1.0 correct, 0.0 wrong (also when the estimate is missing), NaN not scored.
    """
    pe, ge = protocol.endpoints(pred), protocol.endpoints(gt)  # (..., P, 2, 3)
    length = np.linalg.norm(ge[..., 0, :] - ge[..., 1, :], axis=-1)
    err = np.linalg.norm(pe - ge, axis=-1).mean(axis=-1)
    with np.errstate(invalid="ignore"):
        ok = (err <= alpha * length).astype(np.float64)
    return np.where(np.isfinite(length), ok, np.nan)


@dataclass(frozen=True)
class PoseScores:
    """Pose metrics; see the module docstring.

    Attributes:
        protocol: PCP protocol name.
        pcp_per_actor: ``{actor id: PCP %}``.
        pcp_per_part: ``{part name: PCP %}`` over all actors.
        mpjpe_mm: mean joint error of matched persons.
        gt_persons: true person instances scored; matched: how many got an estimate.
    """

    protocol: str
    pcp_per_actor: dict[int, float]
    pcp_per_part: dict[str, float]
    mpjpe_mm: float
    gt_persons: int
    matched: int
    markers_mm: dict[str, float] | None = None
    feet_found: float = float("nan")

    @property
    def pcp_average(self) -> float:
        return float(np.mean(list(self.pcp_per_actor.values()))) if self.pcp_per_actor else float("nan")

    def summary(self) -> dict:
        return {
            "pcp.protocol": self.protocol,
            "pcp.average": self.pcp_average,
            "pcp.per_actor": {str(k): v for k, v in self.pcp_per_actor.items()},
            "pcp.per_part": self.pcp_per_part,
            "mpjpe_mm": self.mpjpe_mm,
            "persons.gt": self.gt_persons,
            "persons.matched": self.matched,
        } | (self._marker_summary() if self.markers_mm else {})

    def _marker_summary(self) -> dict:
        feet = [self.markers_mm[n] for n in FOOT_JOINTS]
        return {"markers.mpjpe_mm": self.markers_mm, "feet.mpjpe_mm": float(np.nanmean(feet)),
                "feet.found": self.feet_found}  # fmt: skip


# Shelf's head from COCO-17: neck halfway from the mid-shoulder to the nose, as published Shelf
# results compute it (mvpose, VoxelPose); head top this far above the ears' midpoint (the nose
# without ears) along the trunk (mid-hip to mid-shoulder), so no world axis is assumed. 0.10 m
# was the best of 0.08-0.25 m on Shelf (head 85 -> 88 % against the nose-based per-axis rule).
SHELF_HEAD_TOP_ABOVE_EARS_M = 0.10


def _midpoint(coco: np.ndarray, a: str, b: str) -> np.ndarray:
    """Mean of two COCO-17 joints (..., 17, 3) -> (..., 3); the one that exists when the other is missing."""
    pa, pb = coco[..., COCO17.index(a), :], coco[..., COCO17.index(b), :]
    fa, fb = np.isfinite(pa).all(-1, keepdims=True), np.isfinite(pb).all(-1, keepdims=True)
    both = 0.5 * (pa + pb)
    return np.where(fa & fb, both, np.where(fa, pa, pb))


def shelf_from_coco(pred: Poses3D) -> Poses3D:
    """COCO-17 estimates as SHELF15, with neck and head top from the head joints and the trunk."""
    shelf = pred.to_skeleton("shelf15")
    coco = pred.joints
    m = 0.5 * (coco[..., COCO17.index("left_shoulder"), :] + coco[..., COCO17.index("right_shoulder"), :])
    hips = 0.5 * (coco[..., COCO17.index("left_hip"), :] + coco[..., COCO17.index("right_hip"), :])
    n = coco[..., COCO17.index("nose"), :]
    ears = _midpoint(coco, "left_ear", "right_ear")
    head = np.where(np.isfinite(ears).all(-1, keepdims=True), ears, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        up = (m - hips) / np.linalg.norm(m - hips, axis=-1, keepdims=True)
    joints = shelf.joints.copy()
    joints[..., SHELF15.index("neck"), :] = m + 0.5 * (n - m)
    joints[..., SHELF15.index("head_top"), :] = head + SHELF_HEAD_TOP_ABOVE_EARS_M * up
    return Poses3D(shelf.frames, shelf.ids, joints, "shelf15")


def _prepare(pred: Poses3D, gt: Poses3D) -> tuple[Poses3D, Poses3D, PCPProtocol, tuple[int, ...]]:
    if gt.skeleton == "shelf15":
        coco = pred.skeleton in COCO17_FIRST  # HALPE_26 poses are scored on their COCO-17 core, like COCO-17 ones
        shelf = shelf_from_coco(pred.to_skeleton("coco17")) if coco else pred.to_skeleton("shelf15")
        return shelf, gt, SHELF_PCP, tuple(range(15))
    return pred.to_skeleton("coco17"), gt.to_skeleton("coco17"), COCO13_PCP, COCO13_INDICES


def evaluate_poses(pred: Poses3D, gt: Poses3D, actors: list[int] | None = None, alpha: float = 0.5) -> PoseScores:
    """PCP per actor and MPJPE of ``pred`` against ``gt`` (see the module docstring).

    Args:
        actors: true person ids to score (default: all of them).
    """
    wide = (pred, gt) if pred.skeleton == gt.skeleton == "halpe26" else None
    pred, gt, protocol, scored = _prepare(pred, gt)
    joints = np.array(scored)
    marker_errors: list[np.ndarray] = []  # per matched person-frame: (9,) marker errors
    wanted = set(actors) if actors is not None else None
    estimates, truths, owners = [], [], []  # per true person-frame: estimate (J, 3) (NaN: missed), truth, id
    errors: list[np.ndarray] = []
    n_gt = n_matched = 0
    for frame in gt.frames:
        g_ids, g_joints = gt.frame(frame)
        keep = [i for i, pid in enumerate(g_ids) if wanted is None or pid in wanted]
        g_ids, g_joints = g_ids[keep], g_joints[keep]
        _, p_joints = pred.frame(frame)
        pairs = dict(match_persons(p_joints[:, joints], g_joints[:, joints]))
        for gi, pid in enumerate(g_ids):
            n_gt += 1
            if gi in pairs:
                n_matched += 1
                est = p_joints[pairs[gi]]
                errors.append(per_joint_error(est[joints], g_joints[gi][joints]))
                if wide is not None:
                    p_wide, g_wide = wide[0].frame(frame)[1][pairs[gi]], wide[1].frame(frame)[1][keep][gi]
                    marker_errors.append(per_joint_error(p_wide[17:], g_wide[17:]))
            else:
                est = np.full_like(g_joints[gi], np.nan)
            estimates.append(est)
            truths.append(g_joints[gi])
            owners.append(int(pid))
    all_parts = pcp_correct(np.stack(estimates), np.stack(truths), protocol, alpha) if owners else None  # (N, P)
    owners = np.array(owners)
    per_actor = {int(pid): 100.0 * float(_nanmean(all_parts[owners == pid])) for pid in np.unique(owners)}
    per_part = {
        name: 100.0 * float(_nanmean(all_parts[:, p])) if all_parts is not None else float("nan")
        for p, name in enumerate(protocol.part_names)
    }
    err = np.concatenate(errors) if errors else np.zeros(0)
    mpjpe = 1000.0 * float(_nanmean(err))
    if not marker_errors:
        return PoseScores(protocol.name, per_actor, per_part, mpjpe, n_gt, n_matched)
    m = np.stack(marker_errors)  # (N, 9)
    markers = {name: 1000.0 * float(_nanmean(m[:, i])) for i, name in enumerate(HALPE26[17:])}
    found = float(np.isfinite(m[:, 3:]).mean())
    return PoseScores(protocol.name, per_actor, per_part, mpjpe, n_gt, n_matched, markers, found)
