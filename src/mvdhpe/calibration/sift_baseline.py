"""Baseline: camera poses from SIFT features of the colour images (no people needed).

For every camera pair: SIFT keypoints (OpenCV) on one frame, brute-force matching with
Lowe's ratio test, RANSAC essential matrix and cheirality check, metric translation from
the depth readings at the inlier matches. Pairs are chained along the view graph's
strongest edges like the person-based estimators. This is the geometric baseline of the
MVD-HPE paper's Table 1; wide baselines between cameras make it fail often, as the paper
reports.
"""

from __future__ import annotations

import logging
import time

import cv2
import numpy as np

from ..camera import Pose
from ..depth import depth_at_color_pixels
from ..io.session import Session
from .calibrate import CalibrationResult
from .essential import ransac_essential, recover_pose, sampson_distance
from .pairwise import PairConfig, RelativePose, metric_scale, skew
from .view_graph import cameras_with_poses, chain_poses, span_tree

log = logging.getLogger(__name__)

RATIO = 0.75  # Lowe's ratio test


def _features(session: Session, frame: int) -> list[tuple[np.ndarray, np.ndarray]]:
    sift = cv2.SIFT_create(nfeatures=4000)
    out = []
    for cam in session.cameras:
        gray = cv2.cvtColor(session.color_image(cam.name, frame), cv2.COLOR_RGB2GRAY)
        kps, desc = sift.detectAndCompute(gray, None)
        out.append((np.array([k.pt for k in kps], np.float64).reshape(-1, 2), desc))
    return out


def _match(da: np.ndarray | None, db: np.ndarray | None) -> np.ndarray:
    """(M, 2) index pairs passing the ratio test."""
    if da is None or db is None or len(da) < 2 or len(db) < 2:
        return np.zeros((0, 2), int)
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    good = [(m.queryIdx, m.trainIdx) for m, n in (p for p in pairs if len(p) == 2) if m.distance < RATIO * n.distance]
    return np.array(good, int).reshape(-1, 2)


def _depth_points(session: Session, v: int, frame: int, px: np.ndarray) -> np.ndarray:
    cam = session.cameras[v]
    if not cam.is_rgbd:
        return np.full((len(px), 3), np.nan)
    z = depth_at_color_pixels(session.depth_image(cam.name, frame), cam.depth, cam.depth_to_color, cam.color, px)
    return cam.color.backproject(px, z)


def _pair(session, feats, a, b, frame, cfg: PairConfig, rng) -> RelativePose | None:
    m = _match(feats[a][1], feats[b][1])
    if len(m) < cfg.min_matches:
        return None
    ca, cb = session.cameras[a], session.cameras[b]
    pxa, pxb = feats[a][0][m[:, 0]], feats[b][0][m[:, 1]]
    xa, xb = ca.color.normalize(pxa), cb.color.normalize(pxb)
    f = 0.5 * (ca.color.K[0, 0] + cb.color.K[0, 0])
    found = ransac_essential(xa, xb, cfg.inlier_px / f, int(rng.integers(2**31 - 1)))
    if found is None:
        return None
    E, inl = found
    R, t_dir, _ = recover_pose(E, xa[inl], xb[inl])
    pa, pb = _depth_points(session, a, frame, pxa[inl]), _depth_points(session, b, frame, pxb[inl])
    ok = np.isfinite(pa).all(axis=1) & np.isfinite(pb).all(axis=1)
    scale = metric_scale(R, t_dir, pa[ok], pb[ok]) if ok.sum() >= 3 else 1.0
    sd = sampson_distance(skew(t_dir) @ R, xa[inl], xb[inl]) * f
    return RelativePose(a, b, Pose(R, t_dir * scale), inl, bool(ok.sum() >= 3), float("nan"), float(np.median(sd)))


def calibrate_sift(session: Session, frame: int | None = None, seed: int = 0, reference: int = 0) -> CalibrationResult:
    """Cameras from SIFT matches of one frame (default: the first); world = reference camera.

    Raises:
        CalibrationError: some camera matches no other (the view graph is not connected).
    """
    t0 = time.perf_counter()
    frame = session.frames[0] if frame is None else frame
    rng = np.random.default_rng(seed)
    feats = _features(session, frame)
    edges = {}
    V = len(session.cameras)
    for a in range(V):
        for b in range(a + 1, V):
            rel = _pair(session, feats, a, b, frame, PairConfig(), rng)
            if rel is not None:
                edges[(a, b)] = rel
                log.info("SIFT pair %d-%d: %d inliers", a, b, rel.n_inliers)
    graph = span_tree(edges, list(session.cameras), reference, shared="SIFT matches")
    cams = cameras_with_poses(list(session.cameras), chain_poses(graph, V))
    report = {"method": "sift", "pairs": {f"{a}-{b}": {"inliers": e.n_inliers} for (a, b), e in edges.items()}}
    return CalibrationResult(cams, report, {"sift": time.perf_counter() - t0}, graph.order)
