"""``calibrate``: cameras of a session from its labelled person detections.

Stages: gather keypoints (and depth points) -> pairwise relative poses on a view graph ->
all cameras in the reference camera's frame (PnP registration; the paper's chain of pairwise
poses for ``method="paper"``) -> joint bundle adjustment -> metric scale from depth -> optional
ICP on the scene point clouds -> optional floor-aligned world frame.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ..camera import Camera, Pose
from ..errors import CalibrationError
from ..io.labels import Labels
from ..io.session import Session
from ..observations import Observations, gather_observations, lift_detections
from ..skeleton import COCO13_FEET_INDICES, COCO13_INDICES, COCO17, joint_names, richest_skeleton
from .bundle import BundleConfig, BundleResult, bundle_adjust
from .checks import VERDICTS, check_calibration, failed_checks, failures
from .floor import cameras_up, fit_floor, floor_frame, to_frame
from .icp import ICPConfig, refine_with_icp
from .pairwise import METHODS, PairConfig
from .scale import (
    ASSUMED_STATURE_M,
    CONSISTENT_PX,
    depth_residual_mm,
    keypoint_error_px,
    scale_from_baseline,
    scale_from_depth,
    scale_from_stature,
)
from .scene_cloud import scene_cloud
from .view_graph import (
    PNP_INLIER_PX,
    build_view_graph,
    cameras_with_poses,
    chain_poses,
    first_edge_metric,
    register_incrementally,
    tree_metric,
)

log = logging.getLogger(__name__)

MIN_WINDOW_FRAMES = 50  # recovery tries halves of the frames only when each has this many
ROUND_TWO_GAIN = 0.02  # the second round must lower the keypoint error by this fraction to be kept

Relabel = Callable[[Sequence[Camera]], Labels]
"""Labels of the second round from the first round's cameras: ``relabel(cameras) -> {(camera, frame): (N,)}``."""


@dataclass(frozen=True)
class CalibrationConfig:
    """What :func:`calibrate` does; every field has the default the benchmarks use.

    ``method``: pairwise estimator, "ours" (default), "paper" (MVD-HPE equation 3) or "rgb"
    (no depth anywhere: scale-free, like RGB-only pipelines). ``depth_guidance`` False keeps
    depth out of the pairwise step and the bundle adjustment but still uses it for metric scale.
    ``tolerance_scale`` multiplies the pixel thresholds of the pairwise RANSAC, the PnP
    registration and the bundle adjustment; 1 suits the simulator's detector noise at 1280x720,
    detections of real networks want :func:`real_detector_tolerance`.
    Without depth the metric scale comes from ``baseline`` (camera, camera, metres between their
    centres) when given, else from people of ``stature_m``.
    """

    method: str = "ours"
    depth_guidance: bool = True
    surface_correction: bool = True
    bundle: bool = True
    icp: bool = True
    floor: bool = True
    reference: int = 0
    seed: int = 0
    tolerance_scale: float = 1.0  # multiplies every pixel threshold (see real_detector_tolerance)
    recover: bool = True  # when a self-check is not ok, try the alternatives of recovery_variants
    skip_pairs: frozenset[tuple[int, int]] = frozenset()  # camera pairs (a < b) the view graph leaves out
    feet: bool = False  # detections with feet (HALPE_26, BODY_25...): toes and heels are bundle-adjusted too
    stature_m: float = ASSUMED_STATURE_M  # the people's height, for the scale without depth
    baseline: tuple[str, str, float] | None = None  # known distance between two cameras, for the scale without depth
    pair: PairConfig = field(default_factory=PairConfig)
    bundle_config: BundleConfig = field(default_factory=BundleConfig)
    icp_config: ICPConfig = field(default_factory=ICPConfig)


@dataclass
class CalibrationResult:
    """Estimated cameras (poses world-to-camera, world = reference camera) and the quality report."""

    cameras: list[Camera]
    report: dict
    timings: dict[str, float]
    order: np.ndarray  # cameras in the view graph's breadth-first order from the reference


def calibration_joints(session: Session, cfg: CalibrationConfig) -> tuple[tuple[int, ...], str]:
    """The joints a calibration matches across views and their joint set: the paper's 13, and with
    ``cfg.feet`` the feet of detections that have them (big toe, small toe, heel per side; 2D only,
    for the bundle adjustment)."""
    det = session.load_keypoints_cached()
    if cfg.feet and det is not None and richest_skeleton(det.skeleton) == "halpe26":
        return COCO13_FEET_INDICES, "halpe26"
    return COCO13_INDICES, "coco17"


def _check(session: Session, cfg: CalibrationConfig) -> None:
    if cfg.method not in METHODS:
        raise CalibrationError(f"unknown calibration method {cfg.method!r}; choose one of {', '.join(METHODS)}")
    if len(session.cameras) < 2:
        raise CalibrationError(f"{session.root} has one camera; calibration needs two or more")
    if not 0 <= cfg.reference < len(session.cameras):
        raise CalibrationError(f"reference camera {cfg.reference} does not exist ({len(session.cameras)} cameras)")


REAL_DETECTOR_TOLERANCE_PER_PX = 4.0 / 1920  # tolerance_scale per pixel of image width (docs/method.md)


def real_detector_tolerance(cameras: Sequence[Camera]) -> float:
    """``tolerance_scale`` for keypoints of real 2D detectors (MoveNet, OpenPose): pixel thresholds
    grow with the image width (4 at 1920 pixels; about 2 at Shelf's 1032)."""
    return REAL_DETECTOR_TOLERANCE_PER_PX * float(np.median([c.color.width for c in cameras]))


def auto_method(cameras: Sequence[Camera]) -> str:
    """The pairwise estimator for a rig: "ours" with depth in any camera, else "rgb"."""
    return "ours" if any(c.is_rgbd for c in cameras) else "rgb"


def real_keypoints(cameras: Sequence[Camera], detected: bool = False) -> bool:
    """Whether keypoints are taken for a real detector's: ``detected`` by the run, or a rig without
    depth (the simulator writes its keypoints with depth)."""
    return detected or not any(c.is_rgbd for c in cameras)


def auto_tolerance(cameras: Sequence[Camera], detected: bool = False) -> float:
    """``tolerance_scale`` for a rig: :func:`real_detector_tolerance` for :func:`real_keypoints`, else 1."""
    return real_detector_tolerance(cameras) if real_keypoints(cameras, detected) else 1.0


def _tolerances(cfg: CalibrationConfig) -> tuple[PairConfig, BundleConfig, float]:
    """Pair, bundle and PnP pixel thresholds scaled by ``cfg.tolerance_scale``."""
    k = cfg.tolerance_scale
    if k <= 0:
        raise CalibrationError(f"tolerance_scale must be positive, got {k}")
    b = cfg.bundle_config
    bundle = replace(b, outlier_px=b.outlier_px * k, consensus_px=b.consensus_px * k, loss_scale_px=b.loss_scale_px * k)
    return replace(cfg.pair, inlier_px=cfg.pair.inlier_px * k), bundle, PNP_INLIER_PX * k


def _scaled(cams: list[Camera], s: float) -> list[Camera]:
    return [c.with_pose(Pose(c.pose.R, c.pose.t * s)) for c in cams]


def calibrate_observations(obs: Observations, config: CalibrationConfig | None = None) -> CalibrationResult:
    """Calibrate from gathered observations (see :func:`calibrate`)."""
    cfg = config or CalibrationConfig()
    rng = np.random.default_rng(cfg.seed)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    has_depth = cfg.method != "rgb" and bool(np.isfinite(obs.points).any())
    guided = obs if cfg.depth_guidance and has_depth else obs.without_depth()
    pair_cfg, bundle_cfg, pnp_px = _tolerances(cfg)
    # the pairwise poses from the COCO-17 joints alone: matches without depth (feet) would outvote the
    # depth points in choosing between the hypotheses; the bundle adjustment takes every joint
    core = guided if (guided.joints < len(COCO17)).all() else guided.with_joints(guided.joints < len(COCO17))
    graph = build_view_graph(core, cfg.method if guided is obs else "rgb", pair_cfg, rng, cfg.reference,
                             cfg.skip_pairs)  # fmt: skip
    paper_chain = cfg.method == "paper" and guided is obs
    poses = chain_poses(graph, len(obs.cameras)) if paper_chain else register_incrementally(graph, core, pnp_px)
    timings["pairwise"] = time.perf_counter() - t0
    report: dict = {"method": cfg.method, "depth_guidance": guided is obs, "joints": joint_names(obs.joints),
                    "pairs": _pair_report(graph, obs),
                    "reference": obs.cameras[cfg.reference].name}  # fmt: skip
    if cfg.bundle:
        t0 = time.perf_counter()
        ba_obs = guided if bundle_cfg.use_depth else obs.without_depth()
        ba: BundleResult = bundle_adjust(ba_obs, poses, bundle_cfg, cfg.reference, rng)
        poses = ba.poses
        report["bundle"] = {"points": ba.points}
        report["cameras"] = {
            c.name: {"reprojection_rms_px": float(ba.reprojection_rms_px[v]), "observations": int(ba.observations[v])}
            for v, c in enumerate(obs.cameras)
        }  # fmt: skip
        timings["bundle adjustment"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    chained = paper_chain and not cfg.bundle and tree_metric(graph)
    cams = _make_metric(obs, cameras_with_poses(obs.cameras, poses), report, has_depth, chained, cfg)
    if report["scale"]["source"] == "depth":  # the factor is near 1 only when the first pair already was metric
        report["scale"]["from_metric_pair"] = first_edge_metric(graph)
    timings["scale"] = time.perf_counter() - t0
    report["metric"] = has_depth
    return CalibrationResult(cams, report, timings, graph.order)


def _make_metric(
    obs: Observations, cams: list[Camera], report: dict, has_depth: bool, chained: bool, cfg: CalibrationConfig
) -> list[Camera]:  # fmt: skip
    """Scale the cameras to metres: from depth, or kept (a chain of metric pairs), or without depth from
    the given baseline or the people's stature."""
    if has_depth and not chained:
        s, offsets = scale_from_depth(obs, cams)
        measured = np.isfinite(obs.points[..., 0]).any(axis=(0, 1, 2))  # (J,): the feet have no depth points
        names = joint_names(obs.joints)
        offset_mm = {n: 1000 * float(o) for n, o, m in zip(names, offsets, measured, strict=True) if m}
        report["scale"] = {"source": "depth", "factor": s, "surface_offset_mm": offset_mm}
        cams = _scaled(cams, s)
        for v, dz in enumerate(depth_residual_mm(obs, cams, offsets)):
            report.setdefault("cameras", {}).setdefault(obs.cameras[v].name, {})["depth_residual_mm"] = float(dz)
        return cams
    if has_depth:
        report["scale"] = {"source": "pairwise depth", "factor": 1.0}
        return cams
    if cfg.baseline is not None:
        a, b, metres = cfg.baseline
        s = scale_from_baseline(cams, cfg.baseline)
        report["scale"] = {"source": f"given baseline {a}-{b} {metres:g} m", "factor": s}
        return _scaled(cams, s)
    s, lengths = scale_from_stature(obs, cams, cfg.stature_m, CONSISTENT_PX * cfg.tolerance_scale)
    given = "assumed" if cfg.stature_m == ASSUMED_STATURE_M else "given"
    report["scale"] = {"source": f"{given} stature {cfg.stature_m:g} m", "factor": s, "lengths": lengths}
    return _scaled(cams, s)


def _pair_report(graph, obs: Observations) -> dict:
    names = [c.name for c in obs.cameras]
    return {
        f"{names[a]}-{names[b]}": {"inliers": e.n_inliers, "sampson_px": e.sampson_px,
                                   "rotation_gap_deg": e.rotation_gap_deg}
        for (a, b), e in graph.edges.items()
    }  # fmt: skip


def calibrate(
    session: Session, labels: Labels, config: CalibrationConfig | None = None, relabel: Relabel | None = None
) -> CalibrationResult:
    """Estimate every camera's pose from people seen across views, checked by :mod:`.checks`.

    With ``relabel``, each calibration has a :func:`second_round` on the labels it gives for the
    first round's cameras (``mvdhpe.rounds`` passes the geometric association).

    When a self-check is not ok, the alternatives of :func:`recovery_variants` are tried and the
    first that passes every check is kept (else the best one); ``report["checks"]`` holds the
    verdicts, ``report["recovery"]`` what was tried. The caller decides what a failed verdict
    means (:func:`.checks.enforce`).

    Args:
        session: the recording (intrinsics, colour, depth, 2D detections).
        labels: person label of every detection, ``{(camera, frame): (N,)}`` (association output).
        relabel: the second round's labels from the first round's cameras; None: one round.
    Raises:
        CalibrationError: too few matches, or cameras that share no person with the others.
    """
    cfg = config or CalibrationConfig()
    _check(session, cfg)
    t0 = time.perf_counter()
    use_depth = cfg.method != "rgb" and any(c.is_rgbd for c in session.cameras)
    if use_depth and (cfg.baseline is not None or cfg.stature_m != ASSUMED_STATURE_M):
        log.warning("depth fixes the metric scale; the given stature or baseline is not used")
    lifted = lift_detections(session, cfg.surface_correction) if use_depth else None
    joints, skeleton = calibration_joints(session, cfg)
    obs = gather_observations(session, labels, use_depth, cfg.surface_correction, lifted, joints, skeleton=skeleton)
    t_obs = time.perf_counter() - t0
    clouds = None
    if use_depth and (cfg.icp or cfg.floor):
        t0 = time.perf_counter()
        clouds = scene_clouds(session)
        t_obs += time.perf_counter() - t0
    res = _attempt(session, obs, lifted, clouds, cfg, relabel)
    checks = res.report["checks"]
    # keypoints of different moments are no fault that a variant of the calibration mends
    if checks["verdict"] != "ok" and cfg.recover and failed_checks(checks) != {"keypoint_lag"}:
        res = _recover(session, obs, lifted, clouds, cfg, res, relabel)
    res.timings = {"observations": t_obs, **res.timings}
    return res


def _attempt(
    session: Session, obs: Observations, lifted, clouds, cfg: CalibrationConfig, relabel: Relabel | None
) -> CalibrationResult:
    """One calibration (both rounds with ``relabel``, scene refinement) with its self-checks in ``report["checks"]``."""
    res = calibrate_observations(obs, cfg)
    if relabel is not None:
        res, obs = second_round(session, res, obs, lifted, cfg, relabel)
    if clouds is not None:
        refine_with_scene(res, clouds, cfg, obs)
    t0 = time.perf_counter()
    use_depth = cfg.method != "rgb" and any(c.is_rgbd for c in obs.cameras)
    res.report["checks"] = check_calibration(obs, res.cameras, res.report, cfg.tolerance_scale, use_depth,
                                             session.load_keypoints_cached())  # fmt: skip
    res.timings["checks"] = time.perf_counter() - t0
    return res


def recovery_variants(cfg: CalibrationConfig, obs: Observations, first: CalibrationResult):
    """(name, config, observations) alternatives to try when a calibration fails its checks: the
    worst camera's pairs left out of the view graph (it is then registered by PnP against the
    others; not with two cameras; the first camera placed when only rig checks failed), other
    random samples, depth for the metric scale only (the RGB route), each half of the frames."""
    worst = _worst_camera(first)
    if worst is None and len(first.order) > 1:  # only rig checks failed: doubt the pair the rest hangs on
        worst = int(first.order[1])
    V = len(obs.cameras)
    if worst is not None and V >= 3 and worst != cfg.reference:
        pairs = frozenset((min(worst, b), max(worst, b)) for b in range(V) if b != worst)
        kept = [b for b in range(V) if b not in (worst, cfg.reference)]
        # keep one pair so that the camera stays in the graph; PnP places it all the same
        pairs -= {(min(worst, kept[0]), max(worst, kept[0]))}
        yield f"camera {obs.cameras[worst].name} registered by PnP", replace(cfg, skip_pairs=pairs), obs
    yield "seed + 1", replace(cfg, seed=cfg.seed + 1), obs
    yield "seed + 2", replace(cfg, seed=cfg.seed + 2), obs
    if cfg.depth_guidance and cfg.method != "rgb" and np.isfinite(obs.points).any():
        yield "depth for the scale only", replace(cfg, depth_guidance=False), obs
    T = len(obs.frames)
    if T >= 2 * MIN_WINDOW_FRAMES:  # a shorter half calibrates worse than the whole, even if it passes
        yield "first half of the frames", cfg, obs.window(0, T // 2)
        yield "second half of the frames", cfg, obs.window(T // 2, T)


def _worst_camera(res: CalibrationResult) -> int | None:
    """Index of the camera with the most failed (then doubtful) checks; None when none is below ok."""
    cams = list(res.report["checks"]["cameras"].values())
    score = [(sum(e["verdict"] == "failed" for e in c["checks"].values()),
              sum(e["verdict"] == "doubtful" for e in c["checks"].values())) for c in cams]  # fmt: skip
    best = max(range(len(cams)), key=lambda v: score[v], default=None)
    return best if best is not None and score[best] > (0, 0) else None


def _rank(res: CalibrationResult) -> tuple[int, int, int]:
    """Sort key: verdict, then number of failed, then doubtful checks (lower is better)."""
    checks = res.report["checks"]
    entries = [e for c in checks["cameras"].values() for e in c["checks"].values()]
    entries += list(checks["rig"]["checks"].values())
    count = {v: sum(e["verdict"] == v for e in entries) for v in VERDICTS}
    return VERDICTS.index(checks["verdict"]), count["failed"], count["doubtful"]


def _recover(
    session, obs, lifted, clouds, cfg: CalibrationConfig, first: CalibrationResult, relabel: Relabel | None
) -> CalibrationResult:
    """Try :func:`recovery_variants` until one passes every check; keep it, or the best of all."""
    tried = [{"variant": "as configured", "verdict": first.report["checks"]["verdict"],
              "failed": failures(first.report["checks"], "doubtful")}]  # fmt: skip
    best, best_name, t0 = first, "as configured", time.perf_counter()
    for name, vcfg, vobs in recovery_variants(cfg, obs, first):
        log.warning("calibration self-checks: %s; trying %s", tried[-1]["verdict"], name)
        try:
            res = _attempt(session, vobs, lifted, clouds, vcfg, relabel)
        except CalibrationError as exc:
            tried.append({"variant": name, "verdict": "failed", "failed": [str(exc)]})
            continue
        tried.append({"variant": name, "verdict": res.report["checks"]["verdict"],
                      "failed": failures(res.report["checks"], "doubtful")})  # fmt: skip
        if _rank(res) < _rank(best):
            best, best_name = res, name
        if res.report["checks"]["verdict"] == "ok":
            break
    best.report["recovery"] = {"tried": tried, "kept": best_name}
    best.timings["recovery"] = time.perf_counter() - t0
    return best


def second_round(
    session: Session, first: CalibrationResult, obs: Observations, lifted, cfg: CalibrationConfig, relabel: Relabel
) -> tuple[CalibrationResult, Observations]:
    """Relabel the detections with the first cameras (``relabel(first.cameras)``) and calibrate again.

    Both rounds are scored by the median keypoint reprojection error on the relabelled
    observations; the second round, which was fitted to them, is kept only when it lowers that
    error by ``ROUND_TWO_GAIN``. Returns the kept result and the observations it goes on with.
    A scale from the people's stature comes from the relabelled observations either way: their
    labels join each person's detections across views far more reliably than appearance does.
    """
    t0 = time.perf_counter()
    labels = relabel(first.cameras)
    joints, skeleton = calibration_joints(session, cfg)
    obs2 = gather_observations(session, labels, lifted is not None, cfg.surface_correction, lifted, joints,
                               skeleton=skeleton)  # fmt: skip
    second = calibrate_observations(obs2, cfg)
    err = [float(np.nanmean(keypoint_error_px(obs2, r.cameras))) for r in (first, second)]
    keep = second if err[1] < (1 - ROUND_TWO_GAIN) * err[0] else first
    if keep is first and " stature " in first.report["scale"]["source"]:
        _rescale_by_stature(first, obs2, cfg)
    keep.timings = {**first.timings, "second round": time.perf_counter() - t0}
    keep.report["rounds"] = {"keypoint_error_px": err, "kept": 2 if keep is second else 1}
    log.info("second round: median keypoint error %.2f -> %.2f px, round %d kept", err[0], err[1],
             keep.report["rounds"]["kept"])  # fmt: skip
    return keep, (obs2 if keep is second else obs)


def _rescale_by_stature(res: CalibrationResult, obs: Observations, cfg: CalibrationConfig) -> None:
    """Scale ``res``'s cameras again from the stature of the people in ``obs`` (in place)."""
    s, lengths = scale_from_stature(obs, res.cameras, cfg.stature_m, CONSISTENT_PX * cfg.tolerance_scale)
    res.cameras = _scaled(res.cameras, s)
    res.report["scale"] = {**res.report["scale"], "factor": res.report["scale"]["factor"] * s, "lengths": lengths}


def scene_clouds(session: Session) -> list[np.ndarray]:
    """Static-scene cloud (N, 3) of every camera in its colour frame (empty without depth)."""
    return [scene_cloud(session, c) if c.is_rgbd else np.zeros((0, 3)) for c in session.cameras]


def refine_with_scene(
    res: CalibrationResult, clouds: list[np.ndarray], cfg: CalibrationConfig, obs: Observations | None = None
) -> None:
    """ICP on the scene clouds and the floor-aligned world frame, as ``cfg.icp`` / ``cfg.floor`` ask.

    With ``obs``, an ICP pose is kept only if the person keypoints agree with it as well as before.
    """
    if cfg.icp:
        _apply_icp(res, clouds, cfg, obs)
    if cfg.floor:
        _apply_floor(res, clouds, cfg)


def _keypoint_check(obs: Observations | None, cams: list[Camera]):
    """Veto for ICP: camera v's median keypoint reprojection error may grow by at most 5 % (+0.1 px)."""
    if obs is None:
        return None
    before = keypoint_error_px(obs, cams)

    def keep(v: int, pose: Pose) -> bool:
        trial = [c.with_pose(pose) if i == v else c for i, c in enumerate(cams)]
        return bool(keypoint_error_px(obs, trial)[v] <= 1.05 * before[v] + 0.1)

    return keep


def _apply_icp(res: CalibrationResult, clouds: list[np.ndarray], cfg: CalibrationConfig, obs) -> None:
    t0 = time.perf_counter()
    poses, rep = refine_with_icp(clouds, [c.pose for c in res.cameras], res.order, cfg.reference, cfg.icp_config,
                                 _keypoint_check(obs, res.cameras))  # fmt: skip
    res.cameras = cameras_with_poses(res.cameras, poses)
    for v, c in enumerate(res.cameras):
        res.report.setdefault("cameras", {}).setdefault(c.name, {}).update(
            {"icp_overlap": float(rep.overlap_after[v]), "icp_residual_mm": float(rep.rms_after_mm[v]),
             "icp_residual_before_mm": float(rep.rms_before_mm[v]), "icp_accepted": bool(rep.accepted[v])}
        )  # fmt: skip
    res.timings["icp"] = time.perf_counter() - t0


def _apply_floor(res: CalibrationResult, clouds: list[np.ndarray], cfg: CalibrationConfig) -> None:
    world = np.concatenate([c.pose.inverse().apply(p) for c, p in zip(res.cameras, clouds, strict=True)])
    plane = fit_floor(world, cameras_up(res.cameras), np.random.default_rng(cfg.seed))
    if plane is None:
        log.warning("no floor plane found in the depth clouds; the world frame stays the reference camera's")
        res.report["world"] = {"frame": f"camera {res.cameras[cfg.reference].name}"}
        return
    n, d, inliers = plane
    res.cameras = to_frame(res.cameras, floor_frame(n, d, res.cameras[cfg.reference]))
    res.report["world"] = {"frame": "floor: z up, floor at z = 0, origin under the reference camera",
                           "floor_inliers": inliers,
                           "reference_height_m": float(res.cameras[cfg.reference].center[2])}  # fmt: skip
