"""Joint bundle adjustment of all cameras and the triangulated keypoints (SciPy ``least_squares``).

Residuals per observation: the reprojection error in pixels and, optionally, where the
camera measured depth, the difference between the point's z in that camera and the
(surface-corrected) depth reading, converted to pixel units by ``depth_px_per_m``. The
reference camera is held fixed (the gauge); depth fixes the scale, and without depth one
soft residual keeps the longest baseline's length. Initial points come from a consensus
triangulation with the initial cameras, which drops the views of wrong cross-view matches
before the solve. The loss is robust (soft L1); after each solve, observations with
reprojection error above ``outlier_px`` are dropped, depth readings farther than
``outlier_depth_m`` from their point are ignored, and the problem is solved again.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix
from scipy.spatial.transform import Rotation

from ..camera import Pose
from ..errors import CalibrationError
from ..observations import Observations
from ..triangulation import triangulate_consensus

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BundleConfig:
    """Settings of the bundle adjustment."""

    max_points: int = 3000  # keypoint tracks (frame, person, joint) used, chosen seeded
    use_depth: bool = False  # depth residuals too; off: their surface bias bent the geometry in our benchmarks
    depth_px_per_m: float = 100.0  # 1 cm of depth disagreement weighs as 1 px of reprojection
    loss: str = "soft_l1"  # SciPy robust loss
    loss_scale_px: float = 2.0
    rounds: int = 2  # solves, each followed by dropping the outliers
    outlier_px: float = 12.0
    consensus_px: float = 25.0  # initial points: views farther than this from the best two-view point drop out
    outlier_depth_m: float = 0.2  # depth readings this far from the solved point are dropped after the first solve
    max_nfev: int = 100


@dataclass(frozen=True)
class BundleResult:
    """Refined world-to-camera poses and per-camera residual statistics."""

    poses: list[Pose]
    reprojection_rms_px: np.ndarray  # (V,) over inlier observations
    depth_median_mm: np.ndarray  # (V,) median |z - depth| of inlier observations, NaN without depth
    observations: np.ndarray  # (V,) inlier observations per camera
    points: int


@dataclass
class _Problem:
    q: np.ndarray  # (O,) point index
    v: np.ndarray  # (O,) camera index
    xy: np.ndarray  # (O, 2) normalised observation
    sw: np.ndarray  # (O,) sqrt confidence
    f: np.ndarray  # (O,) focal length, px
    z: np.ndarray  # (O,) depth reading, NaN where none
    free: np.ndarray  # (V,) camera -> parameter block, -1 for the fixed reference
    n_points: int
    baseline: tuple[int, float] | None  # (camera, length) kept when depth gives no scale


def _select_tracks(w: np.ndarray, X: np.ndarray, max_points: int, rng: np.random.Generator) -> np.ndarray:
    views = (w > 0).sum(axis=1)
    ok = np.flatnonzero((views >= 2) & np.isfinite(X).all(axis=1))
    if len(ok) > max_points:
        key = np.lexsort((rng.random(len(ok)), -views[ok]))
        ok = np.sort(ok[key[:max_points]])
    return ok


def _unpack(params: np.ndarray, prob: _Problem, poses0: list[Pose]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    nf = int((prob.free >= 0).sum())
    cam = params[: 6 * nf].reshape(nf, 6)
    R = np.stack([p.R for p in poses0])
    t = np.stack([p.t for p in poses0])
    idx = np.flatnonzero(prob.free >= 0)
    R[idx] = Rotation.from_rotvec(cam[:, :3]).as_matrix()
    t[idx] = cam[:, 3:]
    return R, t, params[6 * nf :].reshape(prob.n_points, 3)


def _camera_coords(params, prob, poses0) -> np.ndarray:
    R, t, X = _unpack(params, prob, poses0)
    return np.einsum("oij,oj->oi", R[prob.v], X[prob.q]) + t[prob.v]


def _residuals(params, prob, poses0, cfg: BundleConfig) -> np.ndarray:
    Xc = _camera_coords(params, prob, poses0)
    z = np.where(np.abs(Xc[:, 2]) > 1e-6, Xc[:, 2], 1e-6)
    reproj = (Xc[:, :2] / z[:, None] - prob.xy) * (prob.sw * prob.f)[:, None]
    d = np.isfinite(prob.z)
    out = [reproj.ravel(), (Xc[d, 2] - prob.z[d]) * prob.sw[d] * cfg.depth_px_per_m]
    if prob.baseline is not None:
        cam, length = prob.baseline
        _, t, _ = _unpack(params, prob, poses0)
        out.append(np.array([100.0 * (np.linalg.norm(t[cam]) - length)]))
    return np.concatenate(out)


def _sparsity(prob: _Problem) -> coo_matrix:
    nf = int((prob.free >= 0).sum())
    rows, cols = [], []
    d = np.flatnonzero(np.isfinite(prob.z))
    every = np.arange(len(prob.q))
    row_groups = [(2 * every, every), (2 * every + 1, every), (2 * len(every) + np.arange(len(d)), d)]
    for r, o in row_groups:
        block = prob.free[prob.v[o]]
        has = block >= 0
        for k in range(6):
            rows.append(r[has]), cols.append(6 * block[has] + k)
        for k in range(3):
            rows.append(r), cols.append(6 * nf + 3 * prob.q[o] + k)
    n_rows = 2 * len(prob.q) + len(d)
    if prob.baseline is not None:
        block = prob.free[prob.baseline[0]]
        rows.append(np.full(3, n_rows)), cols.append(6 * block + 3 + np.arange(3))
        n_rows += 1
    r, c = np.concatenate(rows), np.concatenate(cols)
    return coo_matrix((np.ones(len(r)), (r, c)), shape=(n_rows, 6 * nf + 3 * prob.n_points))


def _build(obs: Observations, poses: list[Pose], cfg: BundleConfig, reference: int, rng) -> tuple[_Problem, np.ndarray]:
    x, _, w, p = obs.flat()
    P = np.stack([np.hstack([q.R, q.t[:, None]]) for q in poses])
    f = np.median([c.color.K[0, 0] for c in obs.cameras])
    X, inliers = triangulate_consensus(P, x, w, cfg.consensus_px / f)
    w = np.where(inliers, w, 0.0)
    tracks = _select_tracks(w, X, cfg.max_points, rng)
    if len(tracks) < 10:
        raise CalibrationError(f"only {len(tracks)} keypoints are seen by two or more cameras; too few to calibrate")
    sub_w = w[tracks]
    qi, vi = np.nonzero(sub_w > 0)
    V = len(poses)
    free = np.full(V, -1)
    free[[v for v in range(V) if v != reference]] = np.arange(V - 1)
    z = p[tracks][qi, vi, 2] if cfg.use_depth else np.full(len(qi), np.nan)
    f = np.array([c.color.K[0, 0] for c in obs.cameras])[vi]
    baseline = None
    if not np.isfinite(z).any():
        far = max((v for v in range(V) if v != reference), key=lambda v: np.linalg.norm(poses[v].t))
        baseline = (far, float(np.linalg.norm(poses[far].t)))
    prob = _Problem(qi, vi, x[tracks][qi, vi], np.sqrt(sub_w[qi, vi]), f, z, free, len(tracks), baseline)
    cams = [np.r_[poses[v].rvec, poses[v].t] for v in range(V) if free[v] >= 0]
    return prob, np.concatenate(cams + [X[tracks].ravel()])


def _subset(prob: _Problem, keep: np.ndarray) -> _Problem:
    return _Problem(prob.q[keep], prob.v[keep], prob.xy[keep], prob.sw[keep], prob.f[keep], prob.z[keep], prob.free,
                    prob.n_points, prob.baseline)  # fmt: skip


def _reprojection_px(params, prob, poses0) -> np.ndarray:
    Xc = _camera_coords(params, prob, poses0)
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.linalg.norm(Xc[:, :2] / Xc[:, 2:3] - prob.xy, axis=1) * prob.f
    return np.where(Xc[:, 2] > 0, err, np.inf)


def bundle_adjust(
    obs: Observations, poses: list[Pose], config: BundleConfig | None = None, reference: int = 0,
    rng: np.random.Generator | None = None,
) -> BundleResult:  # fmt: skip
    """Refine initial world-to-camera ``poses`` (V,) jointly with the keypoints they triangulate."""
    cfg = config or BundleConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    prob, x0 = _build(obs, poses, cfg, reference, rng)
    params = x0
    for _ in range(cfg.rounds):
        sol = least_squares(_residuals, params, jac_sparsity=_sparsity(prob), loss=cfg.loss, f_scale=cfg.loss_scale_px,
                            x_scale="jac", max_nfev=cfg.max_nfev, args=(prob, poses, cfg))  # fmt: skip
        params = sol.x
        log.info("bundle adjustment: %d evaluations, status %d, cost %.4g", sol.nfev, sol.status, sol.cost)
        err = _reprojection_px(params, prob, poses)
        keep = err < cfg.outlier_px
        far = np.abs(_camera_coords(params, prob, poses)[:, 2] - prob.z) > cfg.outlier_depth_m
        prob.z[far] = np.nan
        if keep.all() and not far.any():
            break
        log.info("bundle adjustment: %d of %d observations beyond %.0f px dropped", int((~keep).sum()), len(keep),
                 cfg.outlier_px)  # fmt: skip
        prob = _subset(prob, keep)
    R, t, _ = _unpack(params, prob, poses)
    out = [Pose(R[v], t[v]) for v in range(len(poses))]
    err = _reprojection_px(params, prob, poses)
    Xc = _camera_coords(params, prob, poses)
    V = len(poses)
    rms = np.array([np.sqrt(np.mean(err[prob.v == v] ** 2)) if np.any(prob.v == v) else np.nan for v in range(V)])
    dz = np.abs(Xc[:, 2] - prob.z)
    dmed = np.array([np.nanmedian(dz[prob.v == v]) * 1000 if np.isfinite(dz[prob.v == v]).any() else np.nan
                     for v in range(V)])  # fmt: skip
    counts = np.bincount(prob.v, minlength=V)
    return BundleResult(out, rms, dmed, counts, prob.n_points)
