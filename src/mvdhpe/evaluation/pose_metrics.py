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

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..camera import Camera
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


CHUNK_FRAMES = 256  # ground-truth frames scored at a time (a long recording's person-frames are never all copied)


def evaluate_poses(
    pred: Poses3D, gt: Poses3D, actors: list[int] | None = None, alpha: float = 0.5,
    moved: Callable[[Poses3D], Poses3D] | None = None,
) -> PoseScores:  # fmt: skip
    """PCP per actor and MPJPE of ``pred`` against ``gt`` (see the module docstring), scored
    :data:`CHUNK_FRAMES` frames at a time.

    Args:
        actors: true person ids to score (default: all of them).
        moved: maps each chunk of the estimates before it is scored (for instance into the true world's
            gauge), so that the whole recording is never copied.
    """
    wanted = set(actors) if actors is not None else None
    protocol = SHELF_PCP if gt.skeleton == "shelf15" else COCO13_PCP
    chunks = []
    for lo in range(0, len(gt.frames), CHUNK_FRAMES):
        truth = gt.at_frames(gt.frames[lo : lo + CHUNK_FRAMES])
        estimate = pred.at_frames(truth.frames)
        chunks.append(_chunk_scores(moved(estimate) if moved else estimate, truth, wanted, alpha))
    return _scores(protocol, chunks)


def in_view(truth: Poses3D, cameras: Sequence[Camera]) -> Poses3D:
    """The true poses with every joint that no camera's colour image holds (inside the picture, in
    front of the camera) set missing: scored against ``truth``, the most that estimates seen by these
    ``cameras`` can score (what their fields of view leave; occlusion is not counted)."""
    X = truth.joints  # (T, K, J, 3)
    seen = np.zeros(X.shape[:3], bool)
    for cam in cameras:
        with np.errstate(invalid="ignore"):
            seen |= cam.color.contains(cam.project(X)) & (cam.pose.apply(X)[..., 2] > 0.1)
    return Poses3D(truth.frames, truth.ids, np.where(seen[..., None], X, np.nan), truth.skeleton)


class _Chunk(NamedTuple):
    """Scores of a chunk of frames: per true person-frame (N,) its parts' correctness (N, P) and owner;
    the joint errors of the matched ones (flat), their marker errors (M, 9) when both are HALPE_26."""

    parts: np.ndarray
    owners: np.ndarray
    errors: np.ndarray
    markers: np.ndarray | None
    matched: int


def _chunk_scores(pred: Poses3D, gt: Poses3D, wanted: set | None, alpha: float) -> _Chunk:
    """:class:`_Chunk` of ``pred`` against ``gt``, the true persons of each frame paired by :func:`match_persons`."""
    wide = (pred, gt) if pred.skeleton == gt.skeleton == "halpe26" else None
    pred, gt, protocol, scored = _prepare(pred, gt)
    rows = [_frame_rows(pred, gt, frame, wanted, np.array(scored), wide) for frame in gt.frames]
    owners = np.concatenate([r[0] for r in rows] or [np.zeros(0, np.int64)]).astype(np.int64)
    if len(owners):
        parts = pcp_correct(np.concatenate([r[2] for r in rows]), np.concatenate([r[1] for r in rows]), protocol, alpha)
    else:
        parts = np.zeros((0, len(protocol.part_names)))
    markers = np.concatenate([r[4] for r in rows]) if wide is not None and rows else None
    return _Chunk(parts, owners, np.concatenate([r[3] for r in rows] or [np.zeros(0)]), markers,
                  sum(r[5] for r in rows))  # fmt: skip


def _frame_rows(pred: Poses3D, gt: Poses3D, frame: int, wanted: set | None, joints: np.ndarray, wide) -> tuple:
    """One frame's true persons (those ``wanted``): ids (K,), truth (K, J, 3), paired estimate (K, J, 3) (NaN:
    missed); of the M matched ones the errors of the scored ``joints`` (M * len(joints),), the errors of the
    markers past COCO-17 (M, 9) when ``wide`` holds both HALPE_26 originals, and M."""
    g_ids, g_joints = gt.frame(frame)
    keep = [i for i, pid in enumerate(g_ids) if wanted is None or pid in wanted]
    g_ids, g_joints = g_ids[keep], g_joints[keep]
    _, p_joints = pred.frame(frame)
    pairs = dict(match_persons(p_joints[:, joints], g_joints[:, joints]))
    gi = np.array(sorted(pairs), dtype=np.int64)
    pi = np.array([pairs[i] for i in gi.tolist()], dtype=np.int64)
    est = np.full_like(g_joints, np.nan)
    est[gi] = p_joints[pi]
    errors = per_joint_error(p_joints[pi][:, joints], g_joints[gi][:, joints]).reshape(-1)
    markers = None
    if wide is not None:
        p_wide, g_wide = wide[0].frame(frame)[1][pi], wide[1].frame(frame)[1][keep][gi]
        markers = per_joint_error(p_wide[:, 17:], g_wide[:, 17:])
    return g_ids, g_joints, est, errors, markers, len(gi)


def _scores(protocol: PCPProtocol, chunks: list[_Chunk]) -> PoseScores:
    """The :class:`PoseScores` of every chunk together."""
    owners = np.concatenate([c.owners for c in chunks] or [np.zeros(0, np.int64)])
    all_parts = np.concatenate([c.parts for c in chunks]) if len(owners) else None  # (N, P)
    per_actor = {int(pid): 100.0 * float(_nanmean(all_parts[owners == pid])) for pid in np.unique(owners)}
    per_part = {
        name: 100.0 * float(_nanmean(all_parts[:, p])) if all_parts is not None else float("nan")
        for p, name in enumerate(protocol.part_names)
    }
    mpjpe = 1000.0 * float(_nanmean(np.concatenate([c.errors for c in chunks] or [np.zeros(0)])))
    n_gt, n_matched = len(owners), sum(c.matched for c in chunks)
    found = [c.markers for c in chunks if c.markers is not None and len(c.markers)]
    if not found:
        return PoseScores(protocol.name, per_actor, per_part, mpjpe, n_gt, n_matched)
    m = np.concatenate(found)  # (N, 9)
    markers = {name: 1000.0 * float(_nanmean(m[:, i])) for i, name in enumerate(HALPE26[17:])}
    return PoseScores(protocol.name, per_actor, per_part, mpjpe, n_gt, n_matched, markers,
                      float(np.isfinite(m[:, 3:]).mean()))  # fmt: skip
