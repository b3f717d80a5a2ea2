"""Joint candidates chosen by a pictorial-structure score (an option of the reconstruction).

Instead of keeping each joint's averaged candidate, every person's body joints (shoulders,
elbows, wrists, hips, knees, ankles) take one state each among the averaged estimate and the
pair candidates, so that the whole body minimises

    sum over joints of   sum_v w_v min((e_v / reprojection_px)^2, 1)           (data term)
  + sum over bones  of   min(((|X_a - X_b| - L) / (length_tolerance L))^2, 9)  (body prior)

where e_v is the state's reprojection error in view v (pixels) against that view's keypoint
of confidence w_v, and L is the person's median length of that bone over the sequence (the
mirror bone's where it was never measured). The bones form a tree (hips, flanks, upper and
lower limbs; the shoulder bar would close a loop and is left out), so the minimum is exact
by dynamic programming over the tree (min-sum belief propagation). Face joints keep their
estimates.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..skeleton import COCO17, COCO17_BONES
from .body_priors import reference_lengths

BONE_CAP = 9.0  # a bone's prior cost saturates here (3 tolerances off), so one bad length cannot dominate


@dataclass(frozen=True)
class PictorialConfig:
    """Scales of the two terms: ``reprojection_px`` costs 1 per view, ``length_tolerance`` (share
    of the bone's length; the limb repair's tolerance) costs 1 per bone."""

    reprojection_px: float = 10.0
    length_tolerance: float = 0.2


def _tree() -> tuple[list[tuple[int, int]], list[int]]:
    """(parent, child) edges in top-down order, rooted at the left hip, and their COCO17_BONES index."""
    names = [
        ("left_hip", "right_hip"), ("left_hip", "left_shoulder"), ("right_hip", "right_shoulder"),
        ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
        ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
        ("left_hip", "left_knee"), ("left_knee", "left_ankle"),
        ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
    ]  # fmt: skip
    bones = [{a, b} for _, a, b in COCO17_BONES]
    return [(COCO17.index(a), COCO17.index(b)) for a, b in names], [bones.index({a, b}) for a, b in names]


TREE, TREE_BONES = _tree()
ROOT = COCO17.index("left_hip")


def _data_cost(cams: Sequence[Camera], states: np.ndarray, x: np.ndarray, w: np.ndarray, scale: float) -> np.ndarray:
    """Data term (S, P, B) of states (S, P, B, 3) against normalised keypoints x (P, B, V, 2) of weight w (P, B, V)."""
    cost = np.zeros(states.shape[:3])
    for v, cam in enumerate(cams):
        Xc = states @ cam.pose.R.T + cam.pose.t
        with np.errstate(divide="ignore", invalid="ignore"):
            d = Xc[..., :2] / Xc[..., 2:3] - x[None, ..., v, :]
            err2 = np.einsum("...i,...i->...", d, d) * (cam.color.K[0, 0] / scale) ** 2
        err2 = np.where(Xc[..., 2] > 0, err2, np.inf)
        wv = w[None, ..., v]
        cost += np.where(wv > 0, wv * np.minimum(err2, 1.0), 0.0)
    return cost


def select_pictorial(
    joints: np.ndarray, candidates: np.ndarray, cameras: Sequence[Camera], x: np.ndarray, w: np.ndarray,
    config: PictorialConfig | None = None,
) -> tuple[np.ndarray, int]:  # fmt: skip
    """Body joints (T, K, 17, 3) chosen among themselves and the pair candidates (C, T, K, 17, 3).

    ``x`` (T, K, 17, V, 2) are the views' undistorted normalised keypoints and ``w`` (T, K, 17, V)
    their weights. Returns the joints and how many were changed.
    """
    cfg = config or PictorialConfig()
    T, K = joints.shape[:2]
    states = np.concatenate([joints[None], candidates], axis=0).reshape(len(candidates) + 1, T * K, 17, 3)
    S, P = states.shape[:2]
    valid = np.isfinite(states).all(axis=-1)  # (S, P, 17)
    xs, ws = x.reshape(P, 17, *x.shape[-2:]), w.reshape(P, 17, -1)
    body = sorted({j for edge in TREE for j in edge})
    u = _data_cost(cameras, states[:, :, body], xs[:, body], ws[:, body], cfg.reprojection_px)  # (S, P, B)
    u = np.where(valid[:, :, body], u, np.inf)
    u[0][~valid[:, :, body].any(axis=0)] = 0.0  # a joint nobody placed: one free state, no constraint
    unary = {j: u[:, :, i].T for i, j in enumerate(body)}  # (P, S) each
    ref = reference_lengths(joints, np.isfinite(joints).all(axis=-1))[:, TREE_BONES]  # (K, E)
    ref = np.repeat(ref[None], T, axis=0).reshape(P, len(TREE))
    choice = _min_sum(states, valid, unary, ref, cfg.length_tolerance)
    out = states[0].copy()
    for j, c in choice.items():
        out[:, j] = states[c, np.arange(P), j]
    changed = int(sum((c > 0).sum() for c in choice.values()))
    return out.reshape(T, K, 17, 3), changed


def _edge_cost(states: np.ndarray, valid: np.ndarray, a: int, b: int, ref: np.ndarray, tol: float) -> np.ndarray:
    """Bone prior (P, S_a, S_b) between every state of parent ``a`` and child ``b``."""
    Xa = np.nan_to_num(np.moveaxis(states[:, :, a], 0, 1))  # (P, S, 3); missing states are masked below
    Xb = np.nan_to_num(np.moveaxis(states[:, :, b], 0, 1))
    sq = (Xa**2).sum(-1)[:, :, None] + (Xb**2).sum(-1)[:, None, :] - 2.0 * np.einsum("psi,pti->pst", Xa, Xb)
    length = np.sqrt(np.maximum(sq, 0.0))  # (P, S, S)
    with np.errstate(invalid="ignore", divide="ignore"):
        cost = np.minimum(((length - ref[:, None, None]) / (tol * ref[:, None, None])) ** 2, BONE_CAP)
    both = valid[:, :, a].T[:, :, None] & valid[:, :, b].T[:, None, :]
    return np.where(both & np.isfinite(cost), cost, 0.0)  # unknown length or a missing end: no constraint


def _min_sum(states, valid, unary: dict, ref: np.ndarray, tol: float) -> dict[int, np.ndarray]:
    """Exact minimum over the tree: the chosen state (P,) of every body joint."""
    P = states.shape[1]
    belief = {j: u.copy() for j, u in unary.items()}  # (P, S): own cost plus the subtrees below
    best_child: dict[tuple[int, int], np.ndarray] = {}
    for e, (a, b) in reversed(list(enumerate(TREE))):  # children before parents
        total = _edge_cost(states, valid, a, b, ref[:, e], tol) + belief[b][:, None, :]  # (P, S_a, S_b)
        best_child[(a, b)] = np.argmin(total, axis=2)
        belief[a] = belief[a] + np.min(total, axis=2)
    choice = {ROOT: np.argmin(belief[ROOT], axis=1)}
    rows = np.arange(P)
    for a, b in TREE:  # parents before children
        choice[b] = best_child[(a, b)][rows, choice[a]]
    return choice
