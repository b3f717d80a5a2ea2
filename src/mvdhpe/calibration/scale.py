"""Metric scale of a reconstruction: from depth readings, from the people's body height (assumed or
given), or from a known distance between two cameras.

Depth sees the body surface, a joint-dependent distance in front of the joint centre that
the 2D keypoints triangulate to. A robust linear fit of ``depth = s * range - offset_j``
over all keypoints (range = distance of the triangulated joint along the viewing ray) gives
the scale ``s`` together with one surface offset per joint type, so neither biases the
other; the spread of the people's distances to the cameras separates the two. The readings
near each camera's far limit are left out (:func:`near_far_limit`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import least_squares

from ..camera import Camera
from ..errors import CalibrationError
from ..observations import Observations
from ..skeleton import joint_names
from ..triangulation import triangulate_dlt

ASSUMED_STATURE_M = 1.70  # adult average used when no depth exists
NOSE_TO_ANKLE_PER_STATURE = 0.89  # nose height minus ankle height standing, as a fraction of stature
# limb length as a fraction of stature (Winter, Biomechanics and Motor Control of Human Movement)
LIMB_PER_STATURE = {("shoulder", "elbow"): 0.186, ("elbow", "wrist"): 0.146, ("hip", "knee"): 0.245,
                    ("knee", "ankle"): 0.246}  # fmt: skip
MIN_HEIGHTS = 5  # straightened body lengths needed to scale from them
INCONSISTENT_OVER_MEDIAN = 3.0  # a joint's worst reprojection error over the median joint's: a wrong match
MIN_LIMBS = 10  # lengths of one limb needed for it to count in implied_stature
CONSISTENT_PX = 10.0
#: Readings farther than this from the densest depth/range ratio's line are left out of the scale fit.
#: Occluders (an arm, a desk, another person) read short by any amount, so a wide window leaves a
#: one-sided tail that pulls the scale low (0.3 m: a 6-camera classroom 0.58 % low, camera pairs
#: facing each other up to 2.5 %; 0.1 m: 0.11 % and 0.8 %, with the true cameras).
DEPTH_WINDOW_M = 0.1
#: Near a time-of-flight camera's far limit (Azure Kinect NFOV: 3.86 m) only the readings that come out
#: short stay valid, so each joint's farthest readings in a camera read short and pull the scale low
#: (4-camera office with the true cameras: 0.29 % low with them, 0.02 % without). Readings whose
#: triangulated depth comes within FAR_MARGIN_M of the FAR_QUANTILE of the joint's depth readings in
#: that camera are left out; where the camera has no such limit this drops only its farthest readings.
FAR_QUANTILE = 0.99
FAR_MARGIN_M = 0.05


def triangulate_tracks(obs: Observations, cameras: Sequence[Camera]) -> np.ndarray:
    """(Q, 3) every (frame, person, joint) track triangulated from all cameras that saw it."""
    x, _, w, _ = obs.flat()
    P = np.stack([np.hstack([c.pose.R, c.pose.t[:, None]]) for c in cameras])
    return triangulate_dlt(P, x, w)  # (Q, 3)


def track_reprojection_px(obs: Observations, cameras: Sequence[Camera], X: np.ndarray) -> np.ndarray:
    """(Q, V) pixel error of triangulated tracks X (Q, 3) in every view that saw them (NaN elsewhere)."""
    x, _, w, _ = obs.flat()
    err = np.full(w.shape, np.nan)
    for v, c in enumerate(cameras):
        Xc = X @ c.pose.R.T + c.pose.t
        ok = (w[:, v] > 0) & np.isfinite(Xc).all(axis=1) & (Xc[:, 2] > 0)
        err[ok, v] = np.linalg.norm(Xc[ok, :2] / Xc[ok, 2:] - x[ok, v], axis=1) * c.color.K[0, 0]
    return err


def keypoint_error_px(obs: Observations, cameras: Sequence[Camera]) -> np.ndarray:
    """(V,) median reprojection error in pixels of the keypoints triangulated from all cameras."""
    err = track_reprojection_px(obs, cameras, triangulate_tracks(obs, cameras))
    return np.array([np.nanmedian(e) if np.isfinite(e).any() else np.nan for e in err.T])


def joint_ranges(obs: Observations, cameras: Sequence[Camera]) -> tuple[np.ndarray, ...]:
    """Per keypoint with depth (K,): triangulated and measured distance from the camera, joint, camera,
    and the track's index in ``obs.flat()`` order.

    Only tracks that reproject within ``CONSISTENT_PX`` in every view count: a wrong cross-view
    match triangulates to a point that no view agrees with.
    """
    X = triangulate_tracks(obs, cameras)
    _, _, w, p = obs.flat()
    with np.errstate(invalid="ignore"):
        consistent = ~(np.nan_to_num(track_reprojection_px(obs, cameras, X), nan=0.0) > CONSISTENT_PX).any(axis=1)
    joint = np.tile(np.arange(len(obs.joints)), len(X) // len(obs.joints))
    out: list[list[np.ndarray]] = [[], [], [], [], []]
    for v, c in enumerate(cameras):
        Xc = X @ c.pose.R.T + c.pose.t
        ok = np.isfinite(Xc).all(axis=1) & np.isfinite(p[:, v]).all(axis=1) & (w[:, v] > 0) & (Xc[:, 2] > 0)
        ok &= consistent
        for lst, val in zip(out, (np.linalg.norm(Xc[ok], axis=1), np.linalg.norm(p[ok, v], axis=1), joint[ok],
                                  np.full(int(ok.sum()), v), np.flatnonzero(ok)), strict=True):  # fmt: skip
            lst.append(val)
    return tuple(np.concatenate(lst) for lst in out)


def densest(values: np.ndarray, share: float = 0.25) -> float:
    """Centre (median) of the shortest interval holding ``share`` of ``values`` (N,): the mode of a
    tight cluster among values spread to one side, such as depth readings of the body among
    readings of whatever stands in front of it."""
    x = np.sort(values[np.isfinite(values)])
    k = max(1, int(round(share * len(x))))
    if len(x) <= k:
        return float(np.median(x)) if len(x) else float("nan")
    i = int(np.argmin(x[k:] - x[:-k]))
    return float(np.median(x[i : i + k + 1]))


def depth_residual_mm(obs: Observations, cameras: Sequence[Camera], offsets: np.ndarray) -> np.ndarray:
    """(V,) median |measured - triangulated distance + surface offset| per camera, millimetres."""
    r_tri, r_dep, jid, view, _ = joint_ranges(obs, cameras)
    res = np.abs(r_dep - (r_tri - offsets[jid])) * 1000
    return np.array([np.median(res[view == v]) if np.any(view == v) else np.nan for v in range(len(cameras))])


def near_far_limit(z_pred: np.ndarray, z_dep: np.ndarray, jid: np.ndarray, view: np.ndarray) -> np.ndarray:
    """(K,) readings whose expected depth ``z_pred`` (K,) comes within :data:`FAR_MARGIN_M` of the
    :data:`FAR_QUANTILE` of the measured depths ``z_dep`` (K,) of the same joint ``jid`` in the same
    camera ``view``. The test is on the expected depth, not the measured one, so that it does not
    select readings by their own noise."""
    group = view.astype(np.int64) * (int(jid.max(initial=0)) + 1) + jid
    far = np.zeros(len(z_dep), dtype=bool)
    for g in np.unique(group):
        m = group == g
        far[m] = z_pred[m] > np.quantile(z_dep[m], FAR_QUANTILE) - FAR_MARGIN_M
    return far


def scale_from_depth(
    obs: Observations, cameras: Sequence[Camera], loss_scale_m: float = 0.03
) -> tuple[float, np.ndarray]:
    """Scale ``s`` and per-joint surface offsets (J,) metres such that metric = s * current.

    Raises:
        CalibrationError: fewer than 50 keypoints have both depth and a triangulation.
    """
    r_tri, r_dep, jid, view, track = joint_ranges(obs, cameras)
    J = len(obs.joints)
    if len(r_tri) < 50:
        raise CalibrationError(f"only {len(r_tri)} keypoints have depth readings; too few to fix the metric scale")
    s0 = densest(r_dep / r_tri)  # not the median: occluders (desks, other people) all read short
    keep = np.abs(r_dep - s0 * r_tri) < DEPTH_WINDOW_M
    _, _, _, p = obs.flat()
    z_dep = p[track[keep], view[keep], 2]
    far = near_far_limit(s0 * r_tri[keep] * z_dep / r_dep[keep], z_dep, jid[keep], view[keep])
    if np.count_nonzero(~far) >= 50:
        keep[keep] = ~far
    r_tri, r_dep, jid = r_tri[keep], r_dep[keep], jid[keep]

    def residual(params):
        return r_dep - (params[0] * r_tri - params[1:][jid])

    sol = least_squares(residual, np.r_[s0, np.zeros(J)], loss="soft_l1", f_scale=loss_scale_m)
    return float(sol.x[0]), sol.x[1:]


def implied_stature(skel: np.ndarray, names: list[str], min_lengths: int = MIN_LIMBS) -> float:
    """Median over limbs of (median limb length / its share of stature) of skeletons (T, P, J, 3);
    NaN without a limb measured ``min_lengths`` times."""
    estimates = []
    for (a, b), share in LIMB_PER_STATURE.items():
        for side in ("left", "right"):
            if f"{side}_{a}" not in names or f"{side}_{b}" not in names:
                continue
            d = np.linalg.norm(skel[:, :, names.index(f"{side}_{a}")] - skel[:, :, names.index(f"{side}_{b}")], axis=-1)
            d = d[np.isfinite(d)]
            if len(d) >= min_lengths:
                estimates.append(float(np.median(d)) / share)
    return float(np.median(estimates)) if estimates else float("nan")


def straightened_lengths(X: np.ndarray, names: list[str]) -> np.ndarray:
    """Nose-to-ankle length of skeletons (T, P, J, 3) with the body straightened, (T, P): nose to mid-hip
    plus the leg's thigh and shank (the mean of the sides measured). Unlike the nose-to-ankle distance
    it does not shrink as knees bend and legs stride (walking people: 2 % shorter, simulated gait) or
    people sit. NaN where unmeasured; (T, 0) without those joints."""
    if not {"nose", "left_hip", "right_hip"} <= set(names):
        return np.zeros((len(X), 0))
    i = names.index
    top = np.linalg.norm(X[:, :, i("nose")] - 0.5 * (X[:, :, i("left_hip")] + X[:, :, i("right_hip")]), axis=-1)
    legs = [np.linalg.norm(X[:, :, i(f"{s}_hip")] - X[:, :, i(f"{s}_knee")], axis=-1)
            + np.linalg.norm(X[:, :, i(f"{s}_knee")] - X[:, :, i(f"{s}_ankle")], axis=-1)
            for s in ("left", "right") if {f"{s}_knee", f"{s}_ankle"} <= set(names)]  # fmt: skip
    if not legs:
        return np.zeros((len(X), 0))
    leg = np.stack(legs)
    seen = np.isfinite(leg)
    with np.errstate(invalid="ignore"):
        return top + np.where(seen, leg, 0.0).sum(axis=0) / seen.sum(axis=0)


def scale_from_stature(
    obs: Observations, cameras: Sequence[Camera], stature_m: float = ASSUMED_STATURE_M,
    consistent_px: float = CONSISTENT_PX,
) -> tuple[float, str]:  # fmt: skip
    """Scale that gives people of mean stature ``stature_m``, and the lengths it came from: the mean over
    every (frame, person) of the straightened nose-to-ankle length ("nose to ankle, straightened",
    :func:`straightened_lengths`), :data:`NOSE_TO_ANKLE_PER_STATURE` of the stature; else (no ankles:
    upper-body detections) the limbs ("limbs", :func:`implied_stature`). A label need only join one
    person's detections within a frame (a person seen longer counts more). Only joints that reproject
    in every view within ``consistent_px``, or within :data:`INCONSISTENT_OVER_MEDIAN` times the median
    joint's worst error when that is more (noisy keypoints), count: a label that joins two people in
    different views triangulates to a body no view agrees with.

    Raises:
        CalibrationError: neither enough straightened lengths nor limbs triangulated.
    """
    names = joint_names(obs.joints)
    T, P, _, J = obs.weights.shape
    X = triangulate_tracks(obs, cameras)
    worst = np.nanmax(np.nan_to_num(track_reprojection_px(obs, cameras, X), nan=0.0), axis=1)  # (Q,)
    seen = worst[np.isfinite(X).all(axis=1) & (worst > 0)]
    limit = max(consistent_px, INCONSISTENT_OVER_MEDIAN * float(np.median(seen))) if len(seen) else consistent_px
    X = np.where((worst > limit)[:, None], np.nan, X).reshape(T, P, J, 3)
    h = straightened_lengths(X, names)
    if np.isfinite(h).sum() >= MIN_HEIGHTS:
        return stature_m * NOSE_TO_ANKLE_PER_STATURE / float(np.nanmean(h)), "nose to ankle, straightened"
    stature = implied_stature(X, names)
    if np.isfinite(stature):
        return stature_m / stature, "limbs"
    raise CalibrationError("too few people with nose and ankles, or with whole limbs, triangulated to fix the scale "
                           "from their height; give the scale: --baseline CAM_A CAM_B METRES")  # fmt: skip


def scale_from_baseline(cameras: Sequence[Camera], baseline: tuple[str, str, float]) -> float:
    """Scale that puts cameras ``baseline[0]`` and ``baseline[1]`` ``baseline[2]`` metres apart.

    Raises:
        CalibrationError: an unknown camera, or two cameras at one place.
    """
    a, b, metres = baseline
    centres = {c.name: c.center for c in cameras}
    unknown = [n for n in (a, b) if n not in centres]
    if unknown:
        raise CalibrationError(f"baseline: no camera named {', '.join(unknown)}; cameras: {', '.join(centres)}")
    distance = float(np.linalg.norm(centres[a] - centres[b]))
    if a == b or distance <= 0:
        raise CalibrationError(f"baseline: cameras {a} and {b} are at one place; give two different cameras")
    return metres / distance
