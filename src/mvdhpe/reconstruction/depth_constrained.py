"""Depth-constrained triangulation (MVD-HPE section 3.4, equation 4), batched over joints.

For every pair of views that see a joint, a candidate is triangulated (two-view DLT); a
candidate behind a camera or reprojecting worse than ``max_reprojection_px`` is discarded.
The depth points of the pair (moved to the world with the extrinsics, surface-corrected)
are averaged into ``P_depth``: in ``mode="selected"`` (the paper's selection w) each only when it
lies within ``depth_threshold_m`` of the triangulated candidate (widened along a direction the
two rays leave loose, nearly parallel or opposite ones, by the candidate's own uncertainty
there: ``ray_noise_m`` of lateral error per view), and of two such points more than twice that
threshold apart only the nearer in those units; in ``mode="all_depth"`` whenever they exist, in
``mode="naive"`` never. With depth, the candidate
solves the joint objective ``sum |A X - b|^2 + lambda |X - P_depth|^2`` (inhomogeneous DLT
rows, whose residuals are lateral errors in metres, plus the depth term) in closed form.
The candidates of all pairs within ``candidate_spread_m`` of their median are averaged (a
pair with a wrongly matched or occluded view disagrees with the others). A joint that no pair triangulates but one view
measured by depth takes that depth point (marked single-view).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..errors import InputError
from ..stats import nanmedian

MODES = ("selected", "all_depth", "naive")
PAIR_ROWS = 100_000  # pair candidates solved at once (tens of MB)


@dataclass(frozen=True)
class ReconstructionConfig:
    """Settings of the depth-constrained triangulation."""

    mode: str = "selected"
    depth_threshold_m: float = 0.10  # the paper's threshold of 10 (centimetres)
    depth_weight: float = 1.0  # lambda: weight of the depth term against the DLT rows (both metres)
    max_reprojection_px: float = 25.0
    ray_noise_m: float = 0.03  # lateral error of a view's ray: the depth test widens where two rays leave a joint loose
    candidate_spread_m: float = 0.10  # pair candidates farther than this from their median are left out
    single_view_depth: bool = True
    # body prior: repair limbs this far off their median length, and place joints one view sees on its ray; None: off
    limb_tolerance: float | None = 0.2
    lone_upright: bool = True  # a person one view sees without usable depth is stood upright (lone_people.py)
    fix_swaps: bool = True  # mirror back views whose left and right are swapped (see swaps.py)
    pictorial: bool = False  # choose body joints among the candidates by a pictorial-structure score (pictorial.py)
    swap_error_px: float = 20.0  # ... when mirrored, a view must fit the other views' skeleton this well
    # offline: a joint one view sees takes the depth of its track between frames at most this many apart
    # that two views placed (track_depth.py); 0: off, every frame on its own
    track_gap: int = 0
    track_causal: bool = False  # ... from the last such frame before instead, at most track_gap back (live streams)
    # (and a joint that no view placed keeps its offset from the trunk of its last frame, at most track_gap back)
    # each person's joints then solved together over the frames, as one smoothly moving skeleton of fixed
    # bone lengths that fits every view's detections (skeleton_fit.py); with track_causal, frame by frame
    # from the frames before (skeleton_filter.py)
    skeleton_fit: bool = False


def _rows(P: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inhomogeneous DLT rows of one view: A (Q, 2, 3), b (Q, 2) with A X = b."""
    r = np.stack([x[:, 0:1] * P[2] - P[0], x[:, 1:2] * P[2] - P[1]], axis=1)  # (Q, 2, 4)
    return r[..., :3], -r[..., 3]


def _solve(A: np.ndarray, b: np.ndarray, prior: np.ndarray | None, lam: np.ndarray | None) -> np.ndarray:
    """Least squares X (Q, 3) of stacked rows A (Q, R, 3), b (Q, R) plus lam |X - prior|^2."""
    N = np.einsum("qri,qrj->qij", A, A)
    y = np.einsum("qri,qr->qi", A, b)
    if prior is not None:
        N = N + lam[:, None, None] * np.eye(3)
        y = y + lam[:, None] * prior
    return np.linalg.solve(N + 1e-12 * np.eye(3), y[..., None])[..., 0]


def _reprojection_px(cam: Camera, X: np.ndarray, x_norm: np.ndarray) -> np.ndarray:
    Xc = X @ cam.pose.R.T + cam.pose.t
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.linalg.norm(Xc[:, :2] / Xc[:, 2:3] - x_norm, axis=1) * cam.color.K[0, 0]
    return np.where(Xc[:, 2] > 0, err, np.inf)


def triangulate_with_depth(
    cameras: Sequence[Camera], normalized: np.ndarray, weights: np.ndarray, depth_world: np.ndarray,
    config: ReconstructionConfig | None = None, return_candidates: bool = False,
) -> tuple[np.ndarray, ...]:  # fmt: skip
    """Joints (Q, 3) from undistorted normalised points (Q, V, 2), weights (Q, V) and world depth points (Q, V, 3).

    Returns the joints (NaN where nothing supports them), the number of views used (Q,), a
    (Q,) flag for joints estimated from one view's depth alone and, with ``return_candidates``,
    the pair candidates (pairs, Q, 3).
    """
    cfg = config or ReconstructionConfig()
    if cfg.mode not in MODES:
        raise InputError(f"unknown reconstruction mode {cfg.mode!r}; choose one of {', '.join(MODES)}")
    Q, V = weights.shape
    P = np.stack([np.hstack([c.pose.R, c.pose.t[:, None]]) for c in cameras])
    pairs = [(a, b) for a in range(V) for b in range(a + 1, V)]
    cand = np.full((len(pairs), Q, 3), np.nan)
    has_d = np.isfinite(depth_world).all(axis=-1) & (weights > 0)
    step = max(1, PAIR_ROWS // max(1, len(pairs)))
    for lo in range(0, Q if pairs else 0, step):
        q = slice(lo, lo + step)
        _pair_candidates(cameras, P, pairs, normalized[q], weights[q], depth_world[q], has_d[q], cfg, cand[:, q])
    out, agree = _combine(cand, cfg.candidate_spread_m)
    pair_views = np.zeros((len(pairs), V), bool)
    for k, (a, b) in enumerate(pairs):
        pair_views[k, [a, b]] = True
    used = np.einsum("kq,kv->qv", agree.astype(int), pair_views.astype(int)) > 0
    single = np.zeros(Q, bool)
    if cfg.single_view_depth:
        lone = ~np.isfinite(out).all(axis=1) & has_d.any(axis=1)
        first = np.argmax(has_d, axis=1)
        out[lone] = depth_world[lone, first[lone]]
        single[lone] = True
        used[lone, first[lone]] = True
    if return_candidates:
        return out, used.sum(axis=1), single, cand
    return out, used.sum(axis=1), single


def _pair_candidates(cameras: Sequence[Camera], P: np.ndarray, pairs: list[tuple[int, int]], normalized: np.ndarray,
                     weights: np.ndarray, depth_world: np.ndarray, has_d: np.ndarray, cfg: ReconstructionConfig,
                     cand: np.ndarray) -> None:  # fmt: skip
    """Fill ``cand`` (pairs, Q, 3) with every pair's candidate of the joints both its views see, all pairs
    in one solve (normalized (Q, V, 2), weights (Q, V), depth_world (Q, V, 3), has_d (Q, V))."""
    pa, pb = np.array(pairs).T
    k, q = np.nonzero(((weights[:, pa] > 0) & (weights[:, pb] > 0)).T)  # candidate rows, pair by pair
    if not len(k):
        return
    a, b = pa[k], pb[k]
    rows = [_rows(P[v], normalized[:, v]) for v in range(len(P))]  # each view's rows of every joint
    A_v, y_v = np.stack([r[0] for r in rows]), np.stack([r[1] for r in rows])  # (V, Q, 2, 3), (V, Q, 2)
    A = np.concatenate([A_v[a, q], A_v[b, q]], axis=1)
    y = np.concatenate([y_v[a, q], y_v[b, q]], axis=1)
    X = _solve(A, y, None, None)
    if cfg.mode != "naive":
        ends = np.stack([a, b], axis=1)
        X = _with_depth(X, A, y, depth_world[q[:, None], ends], has_d[q[:, None], ends], cfg)
    ok = np.ones(len(k), bool)
    for v, cam in enumerate(cameras):
        for end in (a, b):
            r = np.flatnonzero(end == v)
            ok[r] &= _reprojection_px(cam, X[r], normalized[q[r], v]) < cfg.max_reprojection_px
    cand[k[ok], q[ok]] = X[ok]


def _combine(cand: np.ndarray, spread: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean of the pair candidates (K, Q, 3) within ``spread`` of their median -> (Q, 3) and which agreed (K, Q)."""
    finite = np.isfinite(cand).all(axis=-1)
    out = np.full(cand.shape[1:], np.nan)
    any_ = finite.any(axis=0)
    if not any_.any():
        return out, finite
    med = np.full(cand.shape[1:], np.nan)
    med[any_] = nanmedian(cand[:, any_], axis=0)
    agree = finite & (np.linalg.norm(cand - med[None], axis=-1) < spread)
    n = agree.sum(axis=0)
    out[n > 0] = np.where(agree[..., None], cand, 0).sum(axis=0)[n > 0] / n[n > 0, None]
    return out, agree


def _depth_score(offset: np.ndarray, A: np.ndarray, threshold: float, noise: float) -> np.ndarray:
    """How far depth points lie from their pair candidates, offsets (M, K, 3), in units of the test's reach
    (M, K) (< 1: within), counting the candidates' uncertainty along the directions their rows A (M, R, 3)
    leave loose (``noise``: metres of lateral error); NaN offsets score inf.

    The score is offset' S^-1 offset with S = noise^2 N^-1 + threshold^2 I (N = A'A), computed as
    offset' (noise^2 I + threshold^2 N)^-1 N offset; offsets within ``threshold`` score below 1 either way.
    """
    score = np.einsum("mki,mki->mk", offset, offset) / threshold**2
    score = np.where(np.isfinite(score), score, np.inf)
    check = np.flatnonzero(((score >= 1.0) & np.isfinite(score)).any(axis=1))
    if noise <= 0 or not len(check):
        return score
    N = np.einsum("mri,mrj->mij", A[check], A[check])
    off = np.nan_to_num(offset[check])  # (C, K, 3)
    scaled = np.linalg.solve(noise**2 * np.eye(3) + threshold**2 * N, np.einsum("mij,mkj->mik", N, off))  # (C, 3, K)
    widened = np.einsum("mki,mik->mk", off, scaled)
    score[check] = np.where(np.isfinite(score[check]), np.minimum(score[check], widened), np.inf)
    return score


def _with_depth(X, A, y, depth: np.ndarray, has: np.ndarray, cfg: ReconstructionConfig) -> np.ndarray:
    """Re-solve pair candidates X (M, 3) with the mean of their views' depth points (M, 2, 3) that are used:
    in ``mode="selected"`` those within the test's reach, and of two that pass but lie more than twice the
    threshold apart (one hit something else) the nearer in its units."""
    if cfg.mode == "selected":
        score = _depth_score(depth - X[:, None], A, cfg.depth_threshold_m, cfg.ray_noise_m)  # (M, 2)
        has = has & (score < 1.0)
        apart = has.all(axis=1) & (np.linalg.norm(depth[:, 0] - depth[:, 1], axis=1) > 2 * cfg.depth_threshold_m)
        has[apart] = np.eye(2, dtype=bool)[np.argmin(score[apart], axis=1)]
    n = has.sum(axis=1)
    mean = np.where(n[:, None] > 0, np.where(has[..., None], depth, 0).sum(axis=1) / np.maximum(n, 1)[:, None], np.nan)
    use = n > 0
    if not use.any():
        return X
    X = X.copy()
    X[use] = _solve(A[use], y[use], mean[use], np.full(int(use.sum()), cfg.depth_weight))
    return X
