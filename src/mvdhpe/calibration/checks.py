"""Self-checks of a calibration that need no ground truth: is the result physically plausible?

Every check compares one figure with two bounds, ``ok`` and ``failed``; a figure between them
is ``doubtful``. A camera's verdict is its worst check; the rig's verdict is the worst of its
cameras and of the rig-wide checks. The bounds come from the sensor and detector models, not
from any one recording:

Per camera
- ``keypoints_in_image``: share of its keypoints inside its colour image (a detector never
  reports pixels outside it: keypoints written for another image size fall out). ok >= 0.98,
  failed < 0.8.
- ``epipolar_px``: median Sampson distance of the camera's keypoint matches with every other
  camera under the calibrated epipolar geometry, in units of the keypoints' expected precision:
  ``tolerance_scale`` pixels, or more for people who stand tall in the image, as a 2D
  detector's error grows with the person's size (the simulated one's is 1.2 % of the person's
  height, so 1 pixel at ``PRECISION_HEIGHT_PX`` = 83 px; the unit is the larger of the two, with
  the median keypoint height of the camera's matched people). The pairwise estimator's inliers
  lie within 4 units, so the median stays near that while most matches fit (one wrong
  cross-view label spoils only its own match; correct calibrations of the sweeps reach 4.7
  colour-only; a camera with shuffled labels 17): ok <= 6, failed > 10. Without the height
  unit, right cameras at 1280x720 with people 240-340 px tall read 5.3-6.4 px.
- ``depth_coverage`` (RGBD cameras): share of its keypoints with a depth reading; the depth
  image covers less than the colour image (Azure Kinect NFOV: about half; 0.3-0.85 seen), but a
  person inside it has depth on most joints. ok >= 0.1, failed < 0.02 (depth in other units, or
  empty).
- ``depth_agreement``, ``depth_behind``, ``depth_residual``, ``depth_scale_error`` compare each
  depth reading with the range of its triangulated joint (plus the fitted surface offset), in
  units of the residual expected at the camera's median range z: ``hypot(30 mm body surface,
  1 % of z (ToF error), z * 2 px / f (keypoint error along the ray))``. A reading more than
  ``OCCLUDER_UNITS`` (3) of them in front of its joint sees an occluder (a desk, another person,
  the body's far side turned away), which is normal: in a classroom half of a camera's readings
  can be such. A reading as far behind it would see through the body, which only a few
  readings at the silhouette's edge do.
  ``depth_agreement``: share of readings within 3 units either way; wrong depth units or a
  scale far below 1 put every reading "in front". ok >= 0.1, failed < 0.03 (correct
  calibrations of the sweep: 0.18 and up).
  ``depth_behind``: share of readings more than 3 units behind. ok <= 0.15, failed > 0.3.
  ``depth_residual``: median |residual| of the readings not in front, in those units (about 1
  when all is right). ok <= 3, failed > 6.
  ``depth_scale_error``: |the camera's median (depth + surface offset) / triangulated range
  over the rig's - 1| on those readings (a depth image scaled or in other units), over the
  difference expected: ``hypot(1 % (sensor scale), 4 px / f (triangulated range))``, 1.2 % at a
  605 px focal length, 2.8 % at 151 px. ok <= 4, failed > 8.
- ``rotation_gap``: median over the camera's pairs of the angle between the calibrated
  relative rotation and the rigid (Kabsch) rotation of that pair's depth points (readings of
  occluders left out), over the angle that Kabsch fit resolves (its residual over the points'
  spread across the weakest axis, one sample per person and frame; at least 2 degrees: the
  surface-to-joint correction of opposite views differs by centimetres over a spread of a
  metre or two): people in a line leave one axis loose. It judges gross errors only: ok <= 8,
  failed > 20 (a wrong camera is tens of degrees off).
- ``pose_from_others_deg``, ``pose_from_others_range`` (3 cameras or more): the camera's pose
  against the one PnP (RANSAC, inliers within the pairwise tolerance) gives it from the people
  that a pair of the other cameras triangulates, the pair whose points most of its keypoints
  agree with (so that another wrong camera does not spoil its figure): the rotation between the
  two in degrees, and the distance of their centres over the median range to the people. It
  finds one camera that bundle adjustment bent to fit wrong matches, which the image checks do
  not see because the adjustment spread the error. Right cameras agree within 0.9 degrees and
  1.6 % on simulated recordings, and 1.6 degrees and 2.5 % on the five CMU Panoptic photographs
  (MoveNet keypoints; four of their cameras have too few points for the check); one bent by
  wrong matches was 6 degrees off. ok <= 2.5 degrees and 5 %, failed > 6 degrees and 15 %.
- ``bone_length_gap`` (4 cameras or more, so that most pairs hold no given camera): how much
  longer or shorter the people's limbs come out from the camera's pairs than from all pairs:
  each pair's limb length is its median over the frames (with rays that meet, as above), the
  camera's the median over its pairs, and the figure the median over persons and limbs of
  |log| of the camera's over all pairs'. Right cameras of the sweep's sessions stay within
  0.015 (30 frames of 8 cameras) and 0.005 (24 or 150 frames of 4); one turned 8 degrees
  reaches 0.03-0.11, and a limb 8 % off a person's other views is not measurement noise. ok <= 0.03,
  failed > 0.08.
- ``in_front``: share of its triangulated keypoints in front of it (a few wrong cross-view
  labels triangulate anywhere). ok >= 0.97, failed < 0.8.
- ``keypoint_lag``: are its keypoints of the same moments as the others'? Per camera pair, the
  slope of the signed epipolar distance over the image velocity across the epipolar line is
  the time lag in frames (:mod:`.keypoint_lag`); the figure is |the median over the camera's
  pairs of how late it is against the other camera|, each pair's lag shrunk by two standard
  errors (pairs that disagree in sign cancel: a 30-frame garage of the calibration sweep read
  1.14 on right cameras as a median of |lag|, 0.17 so). Synchronised simulated sessions read
  0-0.01, and 0.26 for a camera left half a frame out by offsets rounded to whole frames; a
  camera two frames late reads 1.7 (people walking past a ring of cameras; keypoint noise makes
  it read low), and a garage whose cameras started 4-10 frames apart, calibrated as if
  synchronised, 0.33-1.51 although the calibration absorbed part of it. ok <= 0.6 (rounding to
  whole frames leaves up to half a frame), failed > 2 frames.

Rig
- ``scale_factor_error``: |s - 1| of the metric scale from depth; the first camera pair is
  already metric (its translation comes from depth), so the rest of the chain only corrects
  small drifts. ok <= 0.05, failed > 0.2. Left out when the first pair was scale-free (a camera
  without depth, or depth for the scale only).
- ``surface_offset_mm``: largest |surface-to-joint offset| of the scale fit; depth points of
  joints are already moved from the skin to the joint centre, what remains is clothing and
  model error; the nose is a point of the skin, read on the face from the front and on the back
  of the head from behind, so its offset reaches part of a head's depth (80-100 mm seen on
  correct calibrations). ok <= 150 mm, failed > 300 mm.
- ``stature_m``: median stature implied by the people's limb lengths (anthropometric ratios,
  Winter 2009); children of 1 m to tall adults. ok 1.0-2.2 m, failed outside 0.6-3.0 m.
- ``feet_above_floor_m``: median ankle height above the fitted floor. ok -0.15..0.35 m,
  failed outside -0.5..1.0 m.

Checks whose inputs are missing (no depth, no floor, too few points) are left out.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..camera import Camera, Pose
from ..errors import CalibrationRejected
from ..io.calibration import save_calibration
from ..io.keypoints2d import Detections2D
from ..observations import Observations
from ..rigid import rigid_transform, rotation_angle_deg
from ..skeleton import LIMBS, joint_names
from ..triangulation import triangulate_dlt
from .essential import sampson_distance
from .keypoint_lag import camera_lags
from .pairwise import skew
from .scale import CONSISTENT_PX, implied_stature, joint_ranges, track_reprojection_px, triangulate_tracks
from .view_graph import PNP_INLIER_PX

VERDICTS = ("ok", "doubtful", "failed")
MIN_POINTS = 30  # a check needs this many measurements
OCCLUDER_UNITS = 3.0  # a depth reading this many expected residuals in front of its joint sees an occluder
MIN_BONE_CAMERAS = 4  # the bone check needs most pairs to hold no given camera
MIN_BONE_FRAMES = 5  # a pair's limb length is a median over this many frames at least
MIN_RESOLVABLE_DEG = 2.0  # the rotation gap is never judged finer than this (systematic surface error)


@dataclass(frozen=True)
class Bound:
    """``ok`` / ``failed`` limits of a figure; ``upper``: large values are bad (else small ones are)."""

    ok: float
    failed: float
    upper: bool = True

    def verdict(self, value: float) -> str:
        if not np.isfinite(value):
            return "failed"
        bad = (lambda lim: value > lim) if self.upper else (lambda lim: value < lim)
        return "failed" if bad(self.failed) else "doubtful" if bad(self.ok) else "ok"


PRECISION_HEIGHT_PX = 1 / 0.012  # person height (px) at which the simulated detector errs by 1 px (1.2 %)

CAMERA_BOUNDS = {
    "keypoints_in_image": Bound(0.98, 0.8, upper=False),
    "epipolar_px": Bound(6.0, 10.0),
    "depth_coverage": Bound(0.1, 0.02, upper=False),
    "depth_agreement": Bound(0.1, 0.03, upper=False),
    "depth_behind": Bound(0.15, 0.3),
    "depth_residual": Bound(3.0, 6.0),
    "depth_scale_error": Bound(4.0, 8.0),
    "rotation_gap": Bound(8.0, 20.0),
    "in_front": Bound(0.97, 0.8, upper=False),
    "pose_from_others_deg": Bound(2.5, 6.0),
    "pose_from_others_range": Bound(0.05, 0.15),
    "bone_length_gap": Bound(0.03, 0.08),
    "keypoint_lag": Bound(0.6, 2.0),
}
RIG_BOUNDS = {
    "scale_factor_error": Bound(0.05, 0.2),
    "surface_offset_mm": Bound(150.0, 300.0),
    "stature_low_m": Bound(1.0, 0.6, upper=False),
    "stature_high_m": Bound(2.2, 3.0),
    "feet_low_m": Bound(-0.15, -0.5, upper=False),
    "feet_high_m": Bound(0.35, 1.0),
}


def _entry(value: float, bound: Bound) -> dict:
    return {"value": float(value), "ok": bound.ok, "failed": bound.failed, "verdict": bound.verdict(value)}


def worst(verdicts) -> str:
    """The worst of some verdicts ("ok" when there are none)."""
    return max(verdicts, key=VERDICTS.index, default="ok")


def check_calibration(
    obs: Observations, cameras: Sequence[Camera], report: dict, tolerance_scale: float = 1.0, use_depth: bool = True,
    detections: Detections2D | None = None,
) -> dict:  # fmt: skip
    """Verdicts of the checks above for calibrated ``cameras`` (the observations' order).

    Args:
        obs: the observations the calibration was fitted to (depth points, if any, included).
        report: the calibration report (metric scale, surface offsets, floor).
        use_depth: the calibration was meant to use the depth of the RGBD cameras.
        detections: the session's 2D detections (for ``keypoint_lag``: the frames next to the
            observed ones); None leaves that check out.
    Returns:
        ``{"verdict", "cameras": {name: {"verdict", "checks": {check: {value, ok, failed,
        verdict}}}}, "rig": {"verdict", "checks"}}``
    """
    X = triangulate_tracks(obs, cameras)  # (Q, 3)
    err = track_reprojection_px(obs, cameras, X)  # (Q, V)
    per_cam: dict[str, dict] = {c.name: {} for c in cameras}
    _image_checks(obs, cameras, X, tolerance_scale, per_cam)
    _pose_checks(obs, cameras, tolerance_scale, per_cam)
    if use_depth:
        _coverage_checks(obs, cameras, per_cam)
    if np.isfinite(obs.points).any() and report.get("scale", {}).get("source") == "depth":
        occluded = _depth_checks(obs, cameras, report, per_cam)
        _rotation_checks(obs, cameras, err, occluded, per_cam)
    if detections is not None:
        for c, lag in zip(cameras, camera_lags(obs, cameras, detections), strict=True):
            if np.isfinite(lag):
                per_cam[c.name]["keypoint_lag"] = lag
    rig = _rig_checks(obs, cameras, X, err, report)
    out_cams = {}
    for name, checks in per_cam.items():
        entries = {k: _entry(v, CAMERA_BOUNDS[k]) for k, v in checks.items()}
        out_cams[name] = {"verdict": worst(e["verdict"] for e in entries.values()), "checks": entries}
    rig_entries = {k: _entry(v, RIG_BOUNDS[k]) for k, v in rig.items()}
    rig_verdict = worst(e["verdict"] for e in rig_entries.values())
    overall = worst([rig_verdict] + [c["verdict"] for c in out_cams.values()])
    return {"verdict": overall, "cameras": out_cams, "rig": {"verdict": rig_verdict, "checks": rig_entries}}


def _image_checks(obs, cameras, X, tolerance_scale, per_cam) -> None:
    """Keypoints inside the image, epipolar error over the detector precision, people in front."""
    _, px, w, _ = obs.flat()
    for v, c in enumerate(cameras):
        seen = w[:, v] > 0
        if seen.sum() < MIN_POINTS:
            continue
        u, y = px[seen, v, 0], px[seen, v, 1]
        per_cam[c.name]["keypoints_in_image"] = float(np.mean((u >= 0) & (u < c.color.width) & (y >= 0)
                                                             & (y < c.color.height)))  # fmt: skip
        e, height = _epipolar_px(obs, cameras, v)
        if len(e) >= MIN_POINTS:
            unit = max(tolerance_scale, float(np.nanmedian(height)) / PRECISION_HEIGHT_PX)
            per_cam[c.name]["epipolar_px"] = float(np.median(e)) / unit
        tri = seen & np.isfinite(X).all(axis=1)
        if tri.sum() >= MIN_POINTS:
            z = (X[tri] @ c.pose.R.T + c.pose.t)[:, 2]
            per_cam[c.name]["in_front"] = float(np.mean(z > 0))


def _epipolar_px(obs: Observations, cameras, v: int) -> tuple[np.ndarray, np.ndarray]:
    """Sampson distances (pixels of camera v) of every keypoint match of camera v with another
    camera, under the calibrated epipolar geometry, and the image height (px) of the person each
    match belongs to in camera v. One wrong cross-view label spoils only its own match, so the
    median stays with the cameras."""
    heights = _person_heights(obs, v)
    J = len(obs.joints)
    out, tall = [], []
    for b in range(len(cameras)):
        if b == v:
            continue
        corr = obs.pair(v, b)
        if len(corr) == 0:
            continue
        R = cameras[b].pose.R @ cameras[v].pose.R.T
        t = cameras[b].pose.t - R @ cameras[v].pose.t
        E = skew(t / max(np.linalg.norm(t), 1e-12)) @ R
        out.append(sampson_distance(E, corr.xa, corr.xb) * float(cameras[v].color.K[0, 0]))
        tall.append(heights[corr.track // J])
    return (np.concatenate(out), np.concatenate(tall)) if out else (np.zeros(0), np.zeros(0))


def _person_heights(obs: Observations, v: int) -> np.ndarray:
    """(T * P,) height (px) of each person's keypoints in camera v, NaN where fewer than two are seen."""
    y = np.where(obs.weights[:, :, v] > 0, obs.pixels[:, :, v, :, 1], np.nan)  # (T, P, J)
    h = np.fmax.reduce(y, axis=-1) - np.fmin.reduce(y, axis=-1)
    return np.where(np.isfinite(y).sum(axis=-1) >= 2, h, np.nan).reshape(-1)


def _pose_checks(obs: Observations, cameras, tolerance_scale: float, per_cam) -> None:
    """Each camera's pose against the poses PnP gives it from the people triangulated by each pair
    of the other cameras: the pose with the most inliers counts (a pair with a wrong camera
    triangulates points that few keypoints agree with), so one wrong camera spoils no other's
    figure (3 cameras or more)."""
    V = len(cameras)
    if V < 3:
        return
    x, _, w, _ = obs.flat()
    pairs = {(a, b): _pair_points(obs, cameras, a, b, tolerance_scale) for a in range(V) for b in range(a + 1, V)}
    for v, c in enumerate(cameras):
        found = [_pnp_gap(X, x[:, v], w[:, v], c, tolerance_scale) for (a, b), X in pairs.items() if v not in (a, b)]
        found = [f for f in found if f is not None]
        if found:
            deg, rel, _ = max(found, key=lambda f: f[2])
            per_cam[c.name]["pose_from_others_deg"] = deg
            per_cam[c.name]["pose_from_others_range"] = rel
    if V >= MIN_BONE_CAMERAS:
        _bone_checks(obs, cameras, pairs, per_cam)


def _bone_checks(obs: Observations, cameras, pairs: dict, per_cam) -> None:
    """Each camera's ``bone_length_gap``: median over persons and limbs of |log| of the ratio of the limb's
    length as the camera's pairs triangulate it (median over those pairs of each pair's median over the
    frames) to its length as all pairs do. ``pairs``: (a, b) -> (Q, 3) points of :func:`_pair_points`."""
    names = joint_names(obs.joints)
    limbs = [(names.index(a), names.index(b)) for _, a, b in LIMBS if a in names and b in names]
    if not limbs:
        return
    T, P, _, J = obs.weights.shape
    length = {}
    for k, X in pairs.items():
        S = X.reshape(T, P, J, 3)
        L = np.stack([np.linalg.norm(S[:, :, a] - S[:, :, b], axis=-1) for a, b in limbs], axis=-1)  # (T, P, B)
        enough = np.isfinite(L).sum(axis=0) >= MIN_BONE_FRAMES
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            length[k] = np.where(enough, np.nanmedian(L, axis=0), np.nan)  # (P, B)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ref = np.nanmedian(np.stack(list(length.values())), axis=0)
        for v, c in enumerate(cameras):
            mine = np.nanmedian(np.stack([L for k, L in length.items() if v in k]), axis=0)
            gap = np.abs(np.log(mine / ref))
            gap = gap[np.isfinite(gap)]
            if len(gap) >= MIN_POINTS // 3:
                per_cam[c.name]["bone_length_gap"] = float(np.median(gap))


def _pair_points(obs: Observations, cameras, a: int, b: int, tolerance_scale: float) -> np.ndarray:
    """(Q, 3) tracks triangulated by cameras a and b alone; NaN where they do not both see it or
    where the two rays miss each other by more than the PnP tolerance (a wrong cross-view label)."""
    x, _, w, _ = obs.flat()
    P = np.stack([np.hstack([cameras[v].pose.R, cameras[v].pose.t[:, None]]) for v in (a, b)])
    X = triangulate_dlt(P, x[:, [a, b]], w[:, [a, b]])
    worst = np.zeros(len(X))
    for v in (a, b):
        Xc = X @ cameras[v].pose.R.T + cameras[v].pose.t
        with np.errstate(invalid="ignore", divide="ignore"):
            err = np.linalg.norm(Xc[:, :2] / Xc[:, 2:] - x[:, v], axis=1) * float(cameras[v].color.K[0, 0])
        worst = np.maximum(worst, np.where(Xc[:, 2] > 0, err, np.inf))
    X[~(worst <= PNP_INLIER_PX * tolerance_scale)] = np.nan
    return X


def _pnp_gap(X: np.ndarray, x: np.ndarray, w: np.ndarray, cam: Camera, tolerance_scale: float):
    """(rotation in degrees, centre distance over the median range to the points, inliers) between
    ``cam``'s pose and the PnP pose of its keypoints x (Q, 2) (normalised; weights w (Q,)) of
    points X (Q, 3); None with fewer than MIN_POINTS inliers."""
    ok = np.isfinite(X).all(axis=1) & (w > 0)
    if ok.sum() < MIN_POINTS:
        return None
    cv2.setRNGSeed(0)  # the same calibration always gets the same verdict
    tol = PNP_INLIER_PX * tolerance_scale / float(cam.color.K[0, 0])
    found, rvec, tvec, inliers = cv2.solvePnPRansac(X[ok], x[ok], np.eye(3), None, reprojectionError=tol,
                                                    iterationsCount=200)  # fmt: skip
    if not found or inliers is None or len(inliers) < MIN_POINTS:
        return None
    alone = Pose.from_rvec(rvec.ravel(), tvec.ravel())
    span = float(np.median(np.linalg.norm(X[ok] - cam.pose.center, axis=1)))
    gap = float(np.linalg.norm(alone.center - cam.pose.center)) / span
    return rotation_angle_deg(alone.R, cam.pose.R), gap, len(inliers)


def _coverage_checks(obs, cameras, per_cam) -> None:
    """Share of each RGBD camera's keypoints that found a depth reading."""
    _, _, w, p = obs.flat()
    for v, c in enumerate(cameras):
        seen = w[:, v] > 0
        if c.is_rgbd and seen.sum() >= MIN_POINTS:
            per_cam[c.name]["depth_coverage"] = float(np.mean(np.isfinite(p[seen, v]).all(axis=1)))


def expected_depth_residual_mm(range_m: float, focal_px: float) -> float:
    """Median depth residual (mm) expected at a range: body surface, ToF error, keypoint error along the ray."""
    return float(np.hypot(np.hypot(30.0, 10.0 * range_m), 1000.0 * range_m * 2.0 / focal_px))


def _depth_checks(obs, cameras, report, per_cam) -> np.ndarray:
    """Depth agreement, residual and scale of each camera (in place); returns the (Q, V) mask of
    depth readings in front of their triangulated joint by more than ``OCCLUDER_UNITS`` expected
    residuals: an occluder (a desk, another person, the body's other side) seen instead."""
    r_tri, r_dep, jid, view, q = joint_ranges(obs, cameras)
    offsets = np.array([report["scale"]["surface_offset_mm"].get(n, 0.0) for n in joint_names(obs.joints)]) / 1000
    signed = r_dep + offsets[jid] - r_tri  # the scale fit's model: depth = range - offset
    expected = np.full(len(cameras), np.nan)
    for v, c in enumerate(cameras):
        if np.any(view == v):
            expected[v] = expected_depth_residual_mm(float(np.median(r_dep[view == v])), float(c.color.K[0, 0]))
    tol = OCCLUDER_UNITS * expected[view] / 1000
    occluded = signed < -tol
    ratio = (r_dep + offsets[jid]) / r_tri
    rig_ratio = float(np.median(ratio[~occluded])) if np.any(~occluded) else np.nan
    for v, c in enumerate(cameras):
        sel = view == v
        if sel.sum() < MIN_POINTS:
            continue
        per_cam[c.name]["depth_agreement"] = float(np.mean(np.abs(signed[sel]) <= tol[sel]))
        per_cam[c.name]["depth_behind"] = float(np.mean(signed[sel] > tol[sel]))
        seen = sel & ~occluded
        if seen.sum() < MIN_POINTS // 3:
            continue
        per_cam[c.name]["depth_residual"] = 1000 * float(np.median(np.abs(signed[seen]))) / expected[v]
        error = abs(float(np.median(ratio[seen])) / rig_ratio - 1.0)
        per_cam[c.name]["depth_scale_error"] = error / expected_scale_error(float(c.color.K[0, 0]))
    T, P, V, J = obs.weights.shape
    mask = np.zeros((T * P * J, V), bool)
    mask[q[occluded], view[occluded]] = True
    return mask


def expected_scale_error(focal_px: float) -> float:
    """Relative depth-scale difference expected between a camera and the rig: the sensor's 1 % and
    the triangulated range's error (4 px over the focal length: two views' keypoint errors)."""
    return float(np.hypot(0.01, 4.0 / focal_px))


def _pair_gap(obs: Observations, cameras, usable: np.ndarray, a: int, b: int) -> tuple[float, float]:
    """Angle (degrees) between the calibrated rotation of b relative to a and the Kabsch rotation of
    their depth points (trimmed twice to the best 80 %), and the angle that Kabsch fit can resolve:
    its residual over the points' spread across the weakest axis, one independent sample per person
    and frame. NaNs with fewer than MIN_POINTS points."""
    T, P, _, J = obs.weights.shape
    _, _, w, p = obs.flat()
    ok = usable[:, a] & usable[:, b] & (w[:, a] > 0) & (w[:, b] > 0)
    ok &= np.isfinite(p[:, a]).all(1) & np.isfinite(p[:, b]).all(1)
    pa, pb = p[ok, a], p[ok, b]
    if len(pa) < MIN_POINTS:
        return float("nan"), float("nan")
    keep = np.ones(len(pa), bool)
    for _ in range(3):
        fit = rigid_transform(pa[keep], pb[keep])
        d = np.linalg.norm(pb - fit.apply(pa), axis=1)
        keep = d <= np.quantile(d, 0.8)
    lam = np.linalg.eigvalsh(np.cov(pa[keep].T))  # ascending
    samples = len(np.unique(np.flatnonzero(ok)[keep] // J))  # (frame, person) groups
    resolvable = np.degrees(np.sqrt(np.mean(d[keep] ** 2) / (samples * (lam[0] + lam[1]))))
    R = cameras[b].pose.R @ cameras[a].pose.R.T
    return float(rotation_angle_deg(R, fit.R)), float(resolvable)


def _rotation_checks(obs, cameras, err, occluded, per_cam) -> None:
    """Rotation gap of each camera, from the (Q, V) depth readings of consistent tracks not ``occluded``."""
    usable = ~(np.nan_to_num(err, nan=0.0) > CONSISTENT_PX).any(axis=1)[:, None] & ~occluded
    V = len(cameras)
    gaps: dict[int, list[float]] = {v: [] for v in range(V)}
    for a in range(V):
        for b in range(a + 1, V):
            gap, resolvable = _pair_gap(obs, cameras, usable, a, b)
            if np.isfinite(gap):
                g = gap / max(resolvable, MIN_RESOLVABLE_DEG)
                gaps[a].append(g)
                gaps[b].append(g)
    for v, c in enumerate(cameras):
        if gaps[v]:
            per_cam[c.name]["rotation_gap"] = float(np.median(gaps[v]))


def _rig_checks(obs, cameras, X, err, report) -> dict[str, float]:
    out: dict[str, float] = {}
    scale = report.get("scale", {})
    if scale.get("source") == "depth":
        if scale.get("from_metric_pair", True):
            out["scale_factor_error"] = abs(float(scale["factor"]) - 1.0)
        out["surface_offset_mm"] = max(abs(float(o)) for o in scale["surface_offset_mm"].values())
    consistent = ~(np.nan_to_num(err, nan=0.0) > CONSISTENT_PX).any(axis=1)
    T, P, _, J = obs.weights.shape
    skel = np.where(consistent[:, None], X, np.nan).reshape(T, P, J, 3)
    stature = implied_stature(skel, joint_names(obs.joints), MIN_POINTS // 3)
    if np.isfinite(stature):
        out["stature_low_m"] = out["stature_high_m"] = stature
    world = report.get("world", {})
    if "floor_inliers" in world:
        feet = _ankle_heights(skel, joint_names(obs.joints))
        if np.isfinite(feet):
            out["feet_low_m"] = out["feet_high_m"] = feet
    return out


def _ankle_heights(skel: np.ndarray, names: list[str]) -> float:
    """Median ankle height (m) in the world frame (z up, floor at 0); NaN without ankles."""
    idx = [names.index(n) for n in ("left_ankle", "right_ankle") if n in names]
    if not idx:
        return float("nan")
    z = skel[:, :, idx, 2]
    z = z[np.isfinite(z)]
    return float(np.median(z)) if len(z) >= MIN_POINTS // 3 else float("nan")


def failed_checks(checks: dict) -> set[str]:
    """Names of the checks (of any camera or the rig) that are not ok."""
    scopes = [c["checks"] for c in checks["cameras"].values()] + [checks["rig"]["checks"]]
    return {name for entries in scopes for name, e in entries.items() if e["verdict"] != "ok"}


def failures(checks: dict, level: str = "failed") -> list[str]:
    """One line per check at ``level`` or worse: 'camera kinect_2: depth_scale_error 0.3 (ok <= 0.03)'."""
    lines = []
    rank = VERDICTS.index(level)
    scopes = [(f"camera {n}", c["checks"]) for n, c in checks["cameras"].items()] + [("rig", checks["rig"]["checks"])]
    for scope, entries in scopes:
        for name, e in entries.items():
            if VERDICTS.index(e["verdict"]) >= rank:
                cmp = ">=" if e["ok"] > e["failed"] else "<="
                lines.append(f"{scope}: {name} {e['value']:.3g} ({e['verdict']}; ok {cmp} {e['ok']:g})")
    return lines


ADVICE = {
    "keypoints_in_image": "the 2D keypoints do not fit the image size in cameras.toml: check that each camera's "
    "keypoints2d.json was detected on its own images",
    "epipolar_px": "this camera's detections disagree with the others: check its cross-view labels and that its "
    "keypoints belong to it, or record longer with people walking where the views overlap",
    "depth_coverage": "almost no keypoint of this camera has a depth reading: check that its depth images "
    "hold millimetres (uint16, 0 = no reading) and that depth_matrix in cameras.toml is right",
    "depth_residual": "depth disagrees with the image geometry: check that the depth images hold millimetres "
    "(uint16) and the camera's depth_matrix and depth-to-colour extrinsic in cameras.toml",
    "depth_scale_error": "this camera's depth reads at another scale than the others': check that its depth "
    "images hold millimetres (uint16) and its depth_matrix in cameras.toml",
    "depth_agreement": "almost no depth reading of this camera agrees with the triangulated people (all read "
    "short): check its depth units (millimetres, uint16) and depth_matrix in cameras.toml",
    "depth_behind": "this camera's depth reads behind the people it sees: check that its depth images hold "
    "millimetres (uint16), its depth_matrix and depth-to-colour extrinsic in cameras.toml",
    "pose_from_others_deg": "this camera's pose disagrees with where the other cameras place the people: check "
    "its cross-view labels and intrinsics, or record longer with people walking where the views overlap",
    "pose_from_others_range": "this camera's position disagrees with where the other cameras place the people: "
    "check its cross-view labels and intrinsics, or record longer with people walking where the views overlap",
    "bone_length_gap": "the people's limbs come out longer or shorter from this camera's views than from the "
    "others': check its intrinsics (focal length, distortion) and its cross-view labels",
    "rotation_gap": "the image geometry and the depth disagree on this camera's rotation: check its "
    "intrinsics and depth-to-colour extrinsic in cameras.toml",
    "in_front": "people triangulate behind this camera: check its intrinsics and its cross-view labels",
    "keypoint_lag": "this camera's keypoints are not of the same moments as the others' (they lag or lead "
    "as people move): if the cameras have no sync cable, set synchronised = false under [metadata] in "
    "cameras.toml so that mvdhpe measures their time offsets, or give them as time_offsets there",
    "scale_factor_error": "the metric scale from depth is implausible: check the depth units (millimetres) "
    "of every camera",
    "surface_offset_mm": "depth points lie far from the triangulated joints: check the depth units and the "
    "depth-to-colour extrinsics",
    "stature_low_m": "the people come out implausibly small: check the depth units or give the scale",
    "stature_high_m": "the people come out implausibly tall: check the depth units or give the scale",
    "feet_low_m": "people stand below the fitted floor: check the depth images (floor plane) or use --no-floor",
    "feet_high_m": "people float above the fitted floor: check the depth images (floor plane) or use --no-floor",
}


#: Added to a rejection of a session said to be synchronised: cameras started by hand, a few frames
#: apart, give the same symptoms (keypoints of different moments) as the faults the checks name.
SYNC_HINT = ("if the cameras were started without a sync cable, set synchronised = false under [metadata] "
             "in cameras.toml: mvdhpe then measures their time offsets")  # fmt: skip


def sync_hint(session) -> str:
    """:data:`SYNC_HINT` for a session said to be synchronised whose offsets were not given, else ''."""
    return SYNC_HINT if session.synchronised and not session.frame_shifts else ""


def enforce(checks: dict, accept_doubtful: bool = False, hint: str = "") -> None:
    """Raise :class:`CalibrationRejected` when a check failed (or was doubtful, unless accepted).

    The message names each camera, check and figure, what to do about the first one, and ``hint``.
    """
    verdict = checks["verdict"]
    if verdict == "ok" or (verdict == "doubtful" and accept_doubtful):
        return
    level = "doubtful" if verdict == "doubtful" else "failed"
    lag = [line for line in failures(checks, "doubtful") if " keypoint_lag " in line]  # a lag explains the rest
    lines = lag + [line for line in failures(checks, level) if line not in lag]
    first = lines[0].split(": ", 1)[1].split(" ", 1)[0]
    hint = "" if first == "keypoint_lag" else hint  # its advice says the same
    extra = "; --accept-doubtful goes on with it" if verdict == "doubtful" else ""
    raise CalibrationRejected(
        f"calibration rejected by its self-checks ({'; '.join(lines)}). {ADVICE.get(first, '')}"
        f"{extra}{'; ' + hint if hint else ''}; details in calibration_report.json"
    )


REJECTED_FILE = "calibration_rejected.toml"


def save_if_accepted(out_dir: Path, cameras: Sequence[Camera], checks: dict, accept_doubtful: bool,
                     metadata: dict, hint: str = "") -> Path:  # fmt: skip
    """``out_dir/calibration.toml`` when :func:`enforce` accepts the checks; otherwise the cameras go
    to ``calibration_rejected.toml`` (for inspection), an older ``calibration.toml`` is removed (nothing
    may use it with this report) and :class:`CalibrationRejected` is raised (its message ending in ``hint``)."""
    try:
        enforce(checks, accept_doubtful, hint)
    except CalibrationRejected:
        (out_dir / "calibration.toml").unlink(missing_ok=True)
        save_calibration(out_dir / REJECTED_FILE, cameras, {**metadata, "rejected": "by its self-checks"})
        raise
    (out_dir / REJECTED_FILE).unlink(missing_ok=True)
    return save_calibration(out_dir / "calibration.toml", cameras, metadata)
