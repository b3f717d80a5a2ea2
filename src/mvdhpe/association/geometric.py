"""Cross-view association from geometry alone, once the cameras are known.

Greedy triangulation, in the spirit of mvpose and Pose2Sim: every pair of detections in two
views is triangulated (13 joints, DLT) and scored by its mean reprojection error; from the
best-agreeing pair on (median error over joints, so that a swapped limb does not decide), a
person grows by the detection of each further view that fits the person's triangulated
skeleton best, re-triangulating after each addition. Two persons with no view in common whose
union still fits are merged at the end (a person split by one poor detection). A detection
never joins a person that already has one from its view; detections that fit nobody stay
alone. It is the only cue where no images exist (Shelf ships detections without video).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..io.keypoints2d import Detections2D
from ..progress import progress
from ..skeleton import COCO13_INDICES
from ..triangulation import triangulate_dlt


@dataclass(frozen=True)
class GeometricConfig:
    """Thresholds of the geometric association (colour-image pixels)."""

    max_error_px: float = 40.0  # median reprojection error for a detection to belong to a person
    min_joints: int = 2  # joints two detections must share (fragments of a person count too)
    min_score: float = 0.1  # keypoints below this confidence are not used


def _prepare(cameras: Sequence[Camera], keypoints: Sequence[np.ndarray], cfg: GeometricConfig):
    j = list(COCO13_INDICES)
    views, norm, conf, pixels = [], [], [], []
    for v, (cam, kp) in enumerate(zip(cameras, keypoints, strict=True)):
        kp = np.asarray(kp, float).reshape(-1, 17, 3)[:, j]
        good = np.isfinite(kp[..., :2]).all(-1) & (kp[..., 2] >= cfg.min_score)
        views += [v] * len(kp)
        pixels.append(kp[..., :2])
        norm.append(cam.color.normalize(kp[..., :2]))
        conf.append(np.where(good, kp[..., 2], 0.0))
    if not views:
        return np.zeros(0, int), np.zeros((0, len(j), 2)), np.zeros((0, len(j))), np.zeros((0, len(j), 2))
    return np.array(views), np.concatenate(norm), np.concatenate(conf), np.concatenate(pixels)


def _errors(cameras, P, X: np.ndarray, pixels: np.ndarray, conf: np.ndarray, views: np.ndarray, cfg) -> np.ndarray:
    """Median reprojection error (D,) of skeletons X (D, J, 3) against detections (D, J, 2) of their views."""
    out = np.full(len(X), np.inf)
    for v, cam in enumerate(cameras):
        sel = np.flatnonzero(views == v)
        if len(sel) == 0:
            continue
        err = np.linalg.norm(cam.project(X[sel]) - pixels[sel], axis=-1)
        ok = np.isfinite(err) & (conf[sel] > 0)
        n = ok.sum(-1)
        with warnings.catch_warnings():  # all-NaN rows are expected; median: one bad limb does not decide
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(np.where(ok, err, np.nan), axis=-1) if err.size else np.zeros(len(sel))
        out[sel] = np.where(n >= cfg.min_joints, med, np.inf)
    return out


def _triangulate(P, norm, conf, views, members: list[int]) -> np.ndarray:
    V = len(P)
    x = np.full((norm.shape[1], V, 2), np.nan)
    w = np.zeros((norm.shape[1], V))
    for m in members:
        x[:, views[m]] = norm[m]
        w[:, views[m]] = conf[m]
    return triangulate_dlt(P, x, w)  # (J, 3)


def associate_geometric(
    cameras: Sequence[Camera], keypoints: Sequence[np.ndarray], config: GeometricConfig | None = None
) -> list[np.ndarray]:
    """Person labels of one frame's detections from known cameras.

    Args:
        cameras: V calibrated cameras.
        keypoints: per view an (N_v, 17, 3) COCO-17 array of pixels and scores.
    Returns:
        per view (N_v,) labels; detections with the same label show the same person.
    """
    cfg = config or GeometricConfig()
    views, norm, conf, pixels = _prepare(cameras, keypoints, cfg)
    P = np.stack([np.hstack([c.pose.R, c.pose.t[:, None]]) for c in cameras])
    N = len(views)
    label = np.full(N, -1)
    ia, ib = np.triu_indices(N, k=1)
    cross = views[ia] != views[ib]
    ia, ib = ia[cross], ib[cross]
    if len(ia):
        x = np.full((len(ia), norm.shape[1], len(cameras), 2), np.nan)
        w = np.zeros((len(ia), norm.shape[1], len(cameras)))
        r = np.arange(len(ia))
        x[r, :, views[ia]], w[r, :, views[ia]] = norm[ia], conf[ia]
        x[r, :, views[ib]], w[r, :, views[ib]] = norm[ib], conf[ib]
        X = triangulate_dlt(P, x, w)  # (D, J, 3)
        shared_a, shared_b = conf[ia] * (conf[ib] > 0), conf[ib] * (conf[ia] > 0)
        pair_err = np.maximum(_errors(cameras, P, X, pixels[ia], shared_a, views[ia], cfg),
                              _errors(cameras, P, X, pixels[ib], shared_b, views[ib], cfg))  # fmt: skip
        for k in np.argsort(pair_err, kind="stable"):
            if pair_err[k] > cfg.max_error_px:
                break
            a, b = ia[k], ib[k]
            if label[a] >= 0 or label[b] >= 0:
                continue
            members = [int(a), int(b)]
            _grow(cameras, P, norm, conf, pixels, views, label, members, cfg)
            label[members] = label.max(initial=-1) + 1
    _merge(cameras, P, norm, conf, pixels, views, label, cfg)
    alone = label < 0
    label[alone] = label.max(initial=-1) + 1 + np.arange(alone.sum())
    return [label[views == v] for v in range(len(cameras))]


def _fits(cameras, P, norm, conf, pixels, views, members: list[int], cfg) -> float:
    """Worst member's median reprojection error against the members' joint triangulation."""
    X = _triangulate(P, norm, conf, views, members)
    m = np.array(members)
    return float(_errors(cameras, P, np.broadcast_to(X, (len(m),) + X.shape), pixels[m], conf[m], views[m], cfg).max())


def _merge(cameras, P, norm, conf, pixels, views, label, cfg) -> None:
    """Merge persons with disjoint views while some union fits within ``max_error_px`` (best first)."""
    while True:
        groups = {int(g): np.flatnonzero(label == g).tolist() for g in np.unique(label[label >= 0])}
        best, pair = cfg.max_error_px, None
        keys = sorted(groups)
        for i, a in enumerate(keys):
            for b in keys[i + 1 :]:
                if set(views[groups[a]].tolist()) & set(views[groups[b]].tolist()):
                    continue
                err = _fits(cameras, P, norm, conf, pixels, views, groups[a] + groups[b], cfg)
                if err <= best:
                    best, pair = err, (a, b)
        if pair is None:
            return
        label[label == pair[1]] = pair[0]


def _grow(cameras, P, norm, conf, pixels, views, label, members: list[int], cfg) -> None:
    """Add, view by view, the free detection that fits the person's skeleton best."""
    while True:
        X = _triangulate(P, norm, conf, views, members)
        taken = set(views[members].tolist())
        free = np.flatnonzero((label < 0) & ~np.isin(views, list(taken)))
        free = np.setdiff1d(free, members)
        if len(free) == 0:
            return
        err = _errors(cameras, P, np.broadcast_to(X, (len(free),) + X.shape), pixels[free], conf[free], views[free],
                      cfg)  # fmt: skip
        best = int(np.argmin(err))
        if err[best] > cfg.max_error_px:
            return
        members.append(int(free[best]))


def label_frames(
    det: Detections2D, cameras: Sequence[Camera], frames: Sequence[int], config: GeometricConfig | None = None
) -> dict[tuple[str, int], np.ndarray]:
    """:func:`associate_geometric` for every frame: ``{(camera, frame): (N,)}`` labels, unique per frame."""
    coco = det.to_skeleton("coco17")
    out = {}
    for frame in frames:
        labels = associate_geometric(cameras, [coco.get(c.name, int(frame)) for c in cameras], config)
        out.update({(c.name, int(frame)): lab for c, lab in zip(cameras, labels, strict=True)})
    return out


@dataclass(frozen=True)
class TrackConfig:
    """Linking per-frame persons into tracks by their triangulated 3D position."""

    max_step_m: float = 0.5  # largest move of a person's centre between two frames it is seen in
    max_gap: int = 15  # frames a track may go unseen before it ends


def _centres(
    cameras, P, det_kps: list[np.ndarray], labels: list[np.ndarray], cfg: GeometricConfig
) -> dict[int, np.ndarray]:
    """Triangulated centre (3,) (median of the joints) of every label seen by two or more views."""
    views, norm, conf, _ = _prepare(cameras, det_kps, cfg)
    lab = np.concatenate(labels) if labels else np.zeros(0, int)
    out = {}
    for g in np.unique(lab):
        members = np.flatnonzero(lab == g).tolist()
        if len(members) < 2:
            continue
        X = _triangulate(P, norm, conf, views, members)
        if np.isfinite(X).all(axis=1).sum() >= 3:
            out[int(g)] = np.nanmedian(X, axis=0)
    return out


def track_frames(
    det: Detections2D, cameras: Sequence[Camera], frames: Sequence[int], config: GeometricConfig | None = None,
    track: TrackConfig | None = None,
) -> dict[tuple[str, int], np.ndarray]:  # fmt: skip
    """Geometric association of every frame, linked over time into stable track ids.

    Each frame's persons seen by two or more views are matched to the live tracks by the
    distance of their triangulated centres (Hungarian, gated at ``max_step_m``); unmatched
    persons start tracks. Detections seen by one view only get -1 (no 3D position to follow).
    """
    from scipy.optimize import linear_sum_assignment

    tcfg = track or TrackConfig()
    coco = det.to_skeleton("coco17")
    P = np.stack([np.hstack([c.pose.R, c.pose.t[:, None]]) for c in cameras])
    live: dict[int, tuple[np.ndarray, int]] = {}  # track -> (last centre, last frame index)
    out, next_id = {}, 0
    for t, frame in progress(enumerate(frames), "reassociate", total=len(frames)):
        kps = [coco.get(c.name, int(frame)) for c in cameras]
        labels = associate_geometric(cameras, kps, config)
        centres = _centres(cameras, P, kps, labels, config or GeometricConfig())
        live = {k: v for k, v in live.items() if t - v[1] <= tcfg.max_gap}
        keys, tracks = list(centres), list(live)
        assign: dict[int, int] = {}
        if keys and tracks:
            now, last = np.stack([centres[k] for k in keys]), np.stack([live[k][0] for k in tracks])
            cost = np.linalg.norm(now[:, None] - last[None], axis=-1)
            for r, c in zip(*linear_sum_assignment(cost), strict=True):
                if cost[r, c] < tcfg.max_step_m:
                    assign[keys[r]] = tracks[c]
        for k in keys:
            if k not in assign:
                assign[k], next_id = next_id, next_id + 1
            live[assign[k]] = (centres[k], t)
        for c, lab in zip(cameras, labels, strict=True):
            out[(c.name, int(frame))] = np.array([assign.get(int(g), -1) for g in lab], dtype=np.int64)
    return out
