"""Relative pose of two cameras from matched person keypoints (and their depth points).

Three estimators share one result type:

- ``paper``: MVD-HPE equation 3, faithfully. Seeded random samples of eight matches give an
  eight-point essential matrix; its consensus is re-fitted (twice, as in LO-RANSAC), decomposed
  (cheirality check) and given its metric length from the depth points. The
  selection w is the set of matches that agree with that pose (Sampson distance, and 3D
  distance where depth exists); its objective is ``mean |xb^T E xa| + angle(R_E, R_kabsch)``
  (radians), R_kabsch being the rigid rotation between the selected depth points. Among the
  selections at least half as large as the largest, the largest whose objective stays under
  ``paper_threshold`` (0.01, as in the paper) wins; when none meets it, the largest does (with
  a warning). (Without the half-size floor a handful of matches always meets the bound.)
- ``ours`` (default): two robust hypotheses, OpenCV's RANSAC essential matrix (scaled by depth)
  and a RANSAC rigid transform of the depth points, each scored by the matches that agree with
  it in the image (Sampson distance) and, where both views have depth, in 3D; the better wins,
  unless the depth matches contradict it (it agrees with under half as many of them as the other).
- ``rgb``: essential matrix only, translation of unit length (scale unknown, as in RGB-only
  pipelines such as UncaliPose).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..camera import Pose
from ..errors import CalibrationError, InputError
from ..observations import PairCorrespondences
from ..rigid import rigid_transform, rotation_angle_deg
from .essential import algebraic_residual, eight_point, ransac_essential, recover_pose, sampson_distance

log = logging.getLogger(__name__)

METHODS = ("ours", "paper", "rgb")
DEPTH_VETO = 0.5  # a hypothesis must agree with this share of the best hypothesis's depth matches


@dataclass(frozen=True)
class PairConfig:
    """Settings of the pairwise estimators (pixels are colour-image pixels)."""

    inlier_px: float = 4.0  # Sampson distance of an inlier match
    inlier_m: float = 0.15  # 3D distance of an inlier depth match
    samples: int = 400  # random hypotheses per estimator (eight-point samples: paper_samples)
    paper_samples: int = 2000
    paper_threshold: float = 0.01  # bound on the equation-3 objective
    max_matches: int = 6000  # matches scored per hypothesis (a seeded subset beyond this)
    min_matches: int = 15


@dataclass(frozen=True)
class RelativePose:
    """``Xb = R Xa + t`` for cameras a, b; ``inliers`` (M,) over the pair's matches."""

    a: int
    b: int
    pose: Pose
    inliers: np.ndarray
    metric: bool
    rotation_gap_deg: float  # angle between the pose's rotation and the depth points' Kabsch rotation
    sampson_px: float  # median Sampson distance of the inliers

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


def metric_scale(R: np.ndarray, t_dir: np.ndarray, pa: np.ndarray, pb: np.ndarray) -> float:
    """Length along ``t_dir`` that best maps depth points a onto b (median, robust)."""
    if len(pa) == 0:
        return 1.0
    return float(np.median((pb - pa @ R.T) @ t_dir))


def _kabsch_gap(R: np.ndarray, corr: PairCorrespondences, sel: np.ndarray) -> float:
    d = sel & corr.has_depth
    if d.sum() < 3:
        return float("nan")
    return float(rotation_angle_deg(R, rigid_transform(corr.pa[d], corr.pb[d], corr.weights[d]).R))


def _agreement(corr: PairCorrespondences, R: np.ndarray, t: np.ndarray, f: float, cfg: PairConfig) -> np.ndarray:
    """(M,) matches consistent with ``Xb = R Xa + t`` in the image and, where measured, in depth."""
    E = skew(t) @ R
    ok = sampson_distance(E, corr.xa, corr.xb) * f < cfg.inlier_px
    d = corr.has_depth
    ok[d] &= np.linalg.norm(corr.pb[d] - (corr.pa[d] @ R.T + t), axis=1) < cfg.inlier_m
    return ok


def skew(t: np.ndarray) -> np.ndarray:
    """(3, 3) cross-product matrix of t (3,): ``skew(t) @ v == cross(t, v)``."""
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def _result(corr, R, t, inl, metric, f) -> RelativePose:
    E = skew(t / max(np.linalg.norm(t), 1e-12)) @ R
    sd = sampson_distance(E, corr.xa[inl], corr.xb[inl]) * f
    return RelativePose(corr.a, corr.b, Pose(R, t), inl, metric, _kabsch_gap(R, corr, inl),
                        float(np.median(sd)) if len(sd) else float("nan"))  # fmt: skip


def _paper_candidates(corr: PairCorrespondences, f: float, cfg: PairConfig, rng: np.random.Generator) -> list:
    """(selection size, objective, R, t, selection) for every refitted eight-point sample."""
    M = len(corr)
    probe = rng.choice(M, min(M, 1000), replace=False)  # matches that pre-score the samples
    frac_best, out = 0.0, []
    for _ in range(cfg.paper_samples):
        s = rng.choice(M, 8, replace=False)
        E = eight_point(corr.xa[s], corr.xb[s])
        frac = float(np.mean(sampson_distance(E, corr.xa[probe], corr.xb[probe]) * f < 2 * cfg.inlier_px))
        if frac < 0.8 * frac_best or frac * M < max(8, cfg.min_matches):
            continue
        frac_best = max(frac, frac_best)
        inl = sampson_distance(E, corr.xa, corr.xb) * f < 2 * cfg.inlier_px
        for _ in range(2):  # local refit of the sample's consensus (noisy 8-point samples are rarely exact)
            E = eight_point(corr.xa[inl], corr.xb[inl], corr.weights[inl])
            inl = sampson_distance(E, corr.xa, corr.xb) * f < cfg.inlier_px
            if inl.sum() < 8:
                break
        if inl.sum() < 8:
            continue
        R, t_dir, _ = recover_pose(E, corr.xa[inl], corr.xb[inl])
        d = inl & corr.has_depth
        t = t_dir * metric_scale(R, t_dir, corr.pa[d], corr.pb[d])
        w = _agreement(corr, R, t, f, cfg)  # the selection w of equation 3
        if w.sum() < 8:
            continue
        objective = float(np.mean(algebraic_residual(E, corr.xa[w], corr.xb[w])))
        objective += np.radians(np.nan_to_num(_kabsch_gap(R, corr, w), nan=180.0))
        out.append((int(w.sum()), objective, R, t, w))
    return out


def _paper(corr: PairCorrespondences, f: float, cfg: PairConfig, rng: np.random.Generator) -> RelativePose:
    cands = _paper_candidates(corr, f, cfg, rng)
    if not cands:
        raise CalibrationError(f"cameras {corr.a} and {corr.b}: no eight-point sample found {cfg.min_matches} inliers")
    largest = max(c[0] for c in cands)
    contenders = [c for c in cands if c[0] >= 0.5 * largest]  # a tiny selection meets any bound
    feasible = [c for c in contenders if c[1] <= cfg.paper_threshold]
    if not feasible:
        log.warning("cameras %d-%d: no selection meets the equation-3 bound %.3g; the largest one is kept",
                    corr.a, corr.b, cfg.paper_threshold)  # fmt: skip
    n, _, R, t, w = max(feasible or contenders, key=lambda c: (c[0], -c[1]))
    return _result(corr, R, t, w, bool((w & corr.has_depth).sum() >= 3), f)


def _essential_ransac(corr: PairCorrespondences, f: float, cfg: PairConfig, rng) -> tuple[np.ndarray, np.ndarray]:
    """R and unit t from OpenCV's RANSAC essential matrix (five-point), seeded through ``rng``."""
    found = ransac_essential(corr.xa, corr.xb, cfg.inlier_px / f, int(rng.integers(2**31 - 1)))
    if found is None:
        raise CalibrationError(f"cameras {corr.a} and {corr.b}: the essential matrix could not be estimated")
    E, inl = found
    R, t_dir, _ = recover_pose(E, corr.xa[inl], corr.xb[inl])
    return R, t_dir


def _kabsch_batch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid transforms of S point samples a, b (S, n, 3): R (S, 3, 3), t (S, 3) with b ≈ R a + t."""
    ca, cb = a.mean(axis=1, keepdims=True), b.mean(axis=1, keepdims=True)
    u, _, vt = np.linalg.svd(np.einsum("sni,snj->sij", a - ca, b - cb))
    d = np.sign(np.linalg.det(np.einsum("sji,skj->sik", vt, u)))
    fix = np.ones((len(a), 3))
    fix[:, 2] = d
    R = np.einsum("sji,sj,skj->sik", vt, fix, u)
    return R, cb[:, 0] - np.einsum("sij,sj->si", R, ca[:, 0])


def _rigid_ransac(corr: PairCorrespondences, cfg: PairConfig, rng) -> Pose | None:
    """RANSAC rigid transform of the depth points (3-point Kabsch samples, scored together)."""
    idx = np.flatnonzero(corr.has_depth)
    if len(idx) < 3:
        return None
    pa, pb = corr.pa[idx], corr.pb[idx]
    samples = np.stack([rng.choice(len(idx), 3, replace=False) for _ in range(cfg.samples)])
    R, t = _kabsch_batch(pa[samples], pb[samples])
    counts = np.zeros(len(samples), int)
    for s in range(0, len(samples), 50):  # chunks bound the (S, N) distance table
        d = np.linalg.norm(pb[None] - (np.einsum("sij,nj->sni", R[s : s + 50], pa) + t[s : s + 50, None]), axis=-1)
        counts[s : s + 50] = (d < cfg.inlier_m).sum(axis=1)
    best = int(np.argmax(counts))
    if counts[best] < 3:
        return None
    inl = np.linalg.norm(pb - (pa @ R[best].T + t[best]), axis=1) < cfg.inlier_m
    try:
        return rigid_transform(pa[inl], pb[inl], corr.weights[idx][inl])
    except InputError:  # the inliers are collinear
        return None


def _best_candidate(corr: PairCorrespondences, candidates: list, f: float, cfg: PairConfig) -> tuple:
    """The (R, t) with the most agreeing matches among those the depth does not contradict.

    A pose is contradicted when it agrees with fewer than ``DEPTH_VETO`` times as many depth
    matches as the best candidate does: image agreement alone cannot tell a wrong essential
    matrix from the right one when the people span little of the image (low resolution, few
    people), but the depth points can.
    """
    agree = [_agreement(corr, R, t, f, cfg) for R, t in candidates]
    n_depth = np.array([int((a & corr.has_depth).sum()) for a in agree])
    allowed = n_depth >= DEPTH_VETO * n_depth.max()
    best = max((int(a.sum()), i) for i, a in enumerate(agree) if allowed[i])[1]
    if not allowed.all():
        log.debug("cameras %d-%d: %d pose hypothesis/es vetoed by the depth matches (%s of %d agree)", corr.a,
                  corr.b, int((~allowed).sum()), n_depth.tolist(), int(corr.has_depth.sum()))  # fmt: skip
    return candidates[best]


def _ours(corr: PairCorrespondences, f: float, cfg: PairConfig, rng: np.random.Generator) -> RelativePose:
    R_e, t_dir = _essential_ransac(corr, f, cfg, rng)
    inl_2d = sampson_distance(skew(t_dir) @ R_e, corr.xa, corr.xb) * f < cfg.inlier_px
    d = inl_2d & corr.has_depth
    candidates = [(R_e, t_dir * metric_scale(R_e, t_dir, corr.pa[d], corr.pb[d]))]
    rigid = _rigid_ransac(corr, cfg, rng)
    if rigid is not None:
        candidates.append((rigid.R, rigid.t))
    R, t = _best_candidate(corr, candidates, f, cfg)
    return _result(corr, R, t, _agreement(corr, R, t, f, cfg), bool(corr.has_depth.sum() >= 3), f)


def _rgb(corr: PairCorrespondences, f: float, cfg: PairConfig, rng: np.random.Generator) -> RelativePose:
    R, t_dir = _essential_ransac(corr, f, cfg, rng)
    inl = sampson_distance(skew(t_dir) @ R, corr.xa, corr.xb) * f < cfg.inlier_px
    return _result(corr, R, t_dir, inl, False, f)


def relative_pose(
    corr: PairCorrespondences, focal_px: float, method: str = "ours", config: PairConfig | None = None,
    rng: np.random.Generator | None = None,
) -> RelativePose:  # fmt: skip
    """Pose of camera b relative to camera a from their matches.

    Args:
        corr: the pair's matches.
        focal_px: focal length that converts normalised distances to pixels for thresholds.
        method: "ours", "paper" or "rgb" (see the module docstring).
    Raises:
        CalibrationError: fewer than ``min_matches`` matches or no consistent hypothesis.
    """
    cfg = config or PairConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    if len(corr) < cfg.min_matches:
        raise CalibrationError(f"cameras {corr.a} and {corr.b} share only {len(corr)} keypoint matches")
    if len(corr) > cfg.max_matches:
        keep = np.sort(rng.choice(len(corr), cfg.max_matches, replace=False))
        corr = PairCorrespondences(corr.a, corr.b, corr.xa[keep], corr.xb[keep], corr.weights[keep], corr.pa[keep],
                                   corr.pb[keep], corr.track[keep])  # fmt: skip
    estimators = {"ours": _ours, "paper": _paper, "rgb": _rgb}
    if method not in estimators:
        raise CalibrationError(f"unknown pairwise method {method!r}; choose one of {', '.join(METHODS)}")
    return estimators[method](corr, focal_px, cfg, rng)
