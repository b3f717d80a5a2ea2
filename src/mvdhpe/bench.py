"""``mvdhpe bench``: benchmarks that print figures (not unit tests)."""

from __future__ import annotations

import logging
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from .association.session import METHODS, AssociationResult, associate, score
from .calibration.calibrate import (
    CalibrationConfig,
    CalibrationResult,
    calibrate_observations,
    real_detector_tolerance,
    refine_with_scene,
    scene_clouds,
    second_round,
)
from .calibration.observations import gather_observations, lift_detections
from .calibration.sift_baseline import calibrate_sift
from .camera import Pose
from .errors import CalibrationError
from .evaluation import evaluate_cameras
from .io.labels import load_labels
from .io.session import Session, load_session
from .synth.generate import synthesize
from .synth.presets import get_preset

log = logging.getLogger(__name__)

TABLE1_PRESETS = ("office", "garage", "classroom")


def _open(preset: str, frames: int, size: str, seed: int, mocap: str | None, session: str | None, tmp: str) -> Session:
    """An existing session, or ``preset`` simulated into ``tmp``."""
    if session:
        return load_session(session)
    root = Path(tmp) / preset
    synthesize(get_preset(preset), root, frames, seed, size=size, mocap=mocap)
    return load_session(root)


def bench_association(
    preset: str = "office", frames: int = 200, size: str = "default", seed: int = 0, mocap: str | None = None,
    session: str | None = None, calibration: str | None = None, embedding: bool = False, chain: bool = False,
) -> dict:  # fmt: skip
    """Association scores of the 3D descriptor (top-level keys) and the RGB baseline (``rgb.*``),
    with ``embedding`` also of the MobileNetV2 embedding alone and appended to the 3D descriptor
    (``embedding.*``, ``3d+embedding.*``; needs ``mvdhpe[embedding]``), and with a ``calibration``
    file of the geometric association (``geometric.*``) and of the 3D descriptor joined with where
    each person stands (``3d+position.*``, depth sessions).

    With ``chain``, what ``mvdhpe run`` does without any calibration: cameras calibrated from the
    appearance labels, then geometric association with them (``chain.*`` from the 3D descriptor's
    labels, ``rgb.chain.*`` from the RGB baseline's; ``*.calibrate_seconds``).

    Simulates ``preset`` into a temporary folder unless an existing ``session`` is given.
    """
    from .association.embedding import MobileNetV2Embedder
    from .association.session import EMBEDDING_METHODS, associate_with_cameras
    from .io.calibration import load_calibration

    embedder = MobileNetV2Embedder() if embedding else None
    with tempfile.TemporaryDirectory() as tmp:
        s = _open(preset, frames, size, seed, mocap, session, tmp)
        out: dict = {"preset": str(s.root) if session else preset, "frames": len(s.frames), "cameras": len(s.cameras)}
        for method in METHODS + (EMBEDDING_METHODS if embedding else ()):
            result = associate(s, method, seed=seed, embedder=embedder)
            prefix = "" if method == "3d" else f"{method}."
            out.update({prefix + k: v for k, v in score(s, result).items()})
            if chain and method in METHODS:
                out.update({f"{prefix}chain.{k}": v for k, v in _chain_scores(s, result, seed).items()})
        if calibration:
            cams = load_calibration(calibration)
            scores = score(s, associate_with_cameras(s, cams))
            out.update({"geometric." + k: v for k, v in scores.items() if not k.startswith("speed.describe")})
            if all(c.is_rgbd for c in s.cameras):
                joined = score(s, associate(s, "3d", seed=seed, cameras=cams))
                out.update({"3d+position." + k: v for k, v in joined.items()})
    return out


def _chain_scores(session: Session, appearance: AssociationResult, seed: int) -> dict:
    """Scores of the geometric association with cameras calibrated from ``appearance`` labels
    (the defaults of ``mvdhpe run`` on a simulated session); ``{"error": why}`` when calibration fails."""
    from .association.session import associate_with_cameras
    from .calibration.calibrate import calibrate

    t0 = time.perf_counter()
    try:
        cams = calibrate(session, appearance.labels, CalibrationConfig(seed=seed)).cameras
    except CalibrationError as err:
        log.warning("calibration from the appearance labels failed: %s", err)
        return {"error": str(err)}
    seconds = time.perf_counter() - t0
    scores = score(session, associate_with_cameras(session, cams))
    return {**{k: v for k, v in scores.items() if not k.startswith("speed.describe")}, "calibrate_seconds": seconds}


# Rows of the paper's Table 1: (name, labels "assoc"/"gt"/None for SIFT, config changes, compared after similarity).
CALIBRATION_ROWS: tuple[tuple[str, str | None, dict, bool], ...] = (
    ("SIFT + BFM", None, {"icp": False}, False),
    ("SIFT + BFM + ICP", None, {"icp": True}, False),
    ("RGB keypoints (UncaliPose-style), similarity-aligned", "assoc", {"method": "rgb", "icp": False}, True),
    ("paper estimator (eq. 3)", "assoc", {"method": "paper", "bundle": False, "icp": False}, False),
    ("paper estimator (eq. 3) + ICP", "assoc", {"method": "paper", "bundle": False, "icp": True}, False),
    ("ours w/o depth guidance", "assoc", {"depth_guidance": False, "icp": False}, False),
    ("ours w/o depth guidance + ICP", "assoc", {"depth_guidance": False, "icp": True}, False),
    ("ours", "assoc", {"icp": False}, False),
    ("ours + ICP", "assoc", {"icp": True}, False),
    ("ours + ICP, ideal matches", "gt", {"icp": True}, False),
    ("ours, re-associated with geometry + ICP", "assoc", {"icp": True, "reassociate": True}, False),
)


def _row_metrics(res: CalibrationResult, session: Session, similarity: bool, seconds: float) -> dict:
    e = evaluate_cameras(res.cameras, session.load_gt_cameras()).summary()
    key = "camera.similarity." if similarity else "camera."
    return {
        "camera.rotation_deg_mean": e[f"{key}rotation_deg_mean"],
        "camera.position_mm_mean": e[f"{key}position_mm_mean"],
        "camera.similarity.rotation_deg_mean": e["camera.similarity.rotation_deg_mean"],
        "camera.similarity.position_mm_mean": e["camera.similarity.position_mm_mean"],
        "aligned": "similarity" if similarity else "camera 0", "seconds": seconds,
    }  # fmt: skip


def _run_row(session, obs, clouds, lifted, changes: dict, seed: int) -> CalibrationResult:
    cfg = replace(CalibrationConfig(seed=seed, floor=False), **changes)
    if obs is None:
        res = calibrate_sift(session, seed=seed)
    else:
        res = calibrate_observations(obs if cfg.method != "rgb" else obs.without_depth(), cfg)
        if cfg.reassociate:
            res, obs = second_round(session, res, obs, lifted, cfg)
    refine_with_scene(res, clouds, cfg, obs)
    return res


def bench_calibration(
    preset: str = "office", frames: int = 200, size: str = "default", seed: int = 0, mocap: str | None = None,
    session: str | None = None, labels: str | None = None,
) -> dict:  # fmt: skip
    """Camera errors of every Table-1 row on one simulated session (camera-0 gauge, mm and degrees).

    Association labels come from ``labels`` (a file written by ``mvdhpe associate``) or are
    computed with the 3D descriptor; "ideal matches" use the simulator's true identities.
    """
    with tempfile.TemporaryDirectory() as tmp:
        s = _open(preset, frames, size, seed, mocap, session, tmp)
        t0 = time.perf_counter()
        assoc = load_labels(labels) if labels else associate(s, "3d", seed=seed).labels
        t_assoc = time.perf_counter() - t0
        t0 = time.perf_counter()
        lifted = lift_detections(s)
        obs = {"assoc": gather_observations(s, assoc, lifted=lifted),
               "gt": gather_observations(s, s.load_gt_detection_ids(), lifted=lifted)}  # fmt: skip
        t_obs = time.perf_counter() - t0
        clouds = scene_clouds(s)
        rows = {}
        for name, source, changes, similarity in CALIBRATION_ROWS:
            t0 = time.perf_counter()
            try:
                res = _run_row(s, obs[source] if source else None, clouds, lifted, changes, seed)
            except CalibrationError as exc:
                rows[name] = {"failed": str(exc)}
                continue
            rows[name] = _row_metrics(res, s, similarity, time.perf_counter() - t0)
            log.info("%s: %s", name, rows[name])
    out = {"preset": str(s.root) if session else preset, "frames": len(s.frames), "cameras": len(s.cameras),
           "seconds.association": t_assoc, "seconds.observations": t_obs, "rows": rows}  # fmt: skip
    out.update({k: v for k, v in rows["ours + ICP"].items() if k.startswith("camera.")})
    return out


def table1_markdown(results: dict[str, dict]) -> str:
    """Markdown table: rows as in the paper's Table 1, one column per preset plus the mean."""
    presets = list(results)
    names = [r[0] for r in CALIBRATION_ROWS]
    lines = ["| method | " + " | ".join(presets) + " | mean |", "|---" * (len(presets) + 2) + "|"]
    for name in names:
        cells, rot, pos = [], [], []
        for p in presets:
            row = results[p]["rows"].get(name, {})
            if "camera.rotation_deg_mean" in row:
                rot.append(row["camera.rotation_deg_mean"])
                pos.append(row["camera.position_mm_mean"])
                cells.append(f"{pos[-1]:.0f} mm, {rot[-1]:.2f}°")
            else:
                cells.append("failed")
        mean = f"{sum(pos) / len(pos):.0f} mm, {sum(rot) / len(rot):.2f}°" if len(pos) == len(presets) else "-"
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {mean} |")
    return "\n".join(lines) + "\n"


SHELF_MATCH_PX = 40.0  # mean joint distance within which a detection is the true person it fits


def shelf_labels(cameras, truth, det) -> dict:
    """True person of every Shelf detection: Hungarian matching of detections to projected true
    persons by mean keypoint distance (COCO-13 joints), gated at ``SHELF_MATCH_PX``."""
    from scipy.optimize import linear_sum_assignment

    from .skeleton import COCO13_INDICES, convert

    j = list(COCO13_INDICES)
    coco = det.to_skeleton("coco17")
    labels = {}
    for cam in cameras:
        for frame in truth.frames:
            kp = coco.get(cam.name, int(frame))[:, j, :2]
            ids, joints = truth.frame(int(frame))
            uv = cam.project(convert(joints, truth.skeleton, "coco17")[:, j])
            d = np.linalg.norm(kp[:, None] - uv[None], axis=-1)  # (N, K, J)
            seen = np.isfinite(d)
            cost = np.where(seen.any(-1), np.where(seen, d, 0).sum(-1) / np.maximum(seen.sum(-1), 1), 1e9)
            out = np.full(len(kp), -1)
            if cost.size:
                r, c = linear_sum_assignment(cost)
                keep = cost[r, c] < SHELF_MATCH_PX
                out[r[keep]] = ids[c[keep]]
            labels[(cam.name, int(frame))] = out
    return labels


def _shelf_calibration_config(cameras, seed: int) -> CalibrationConfig:
    """RGB-only calibration (Shelf has no depth) with real-detector pixel tolerances."""
    return CalibrationConfig(method="rgb", icp=False, floor=False, seed=seed,
                             tolerance_scale=real_detector_tolerance(cameras))  # fmt: skip


def bench_calibration_shelf(root: str | Path, seed: int = 0) -> dict:
    """RGB-only calibration of the five Shelf cameras from its grouped OpenPose detections,
    matched to true identities, with real-detector pixel tolerances; errors after similarity
    alignment (Shelf has no depth)."""
    from .calibration.observations import observations_from_detections
    from .io.shelf import load_shelf_cameras, load_shelf_detections, load_shelf_gt

    gt_cams, truth = load_shelf_cameras(root), load_shelf_gt(root)
    t0 = time.perf_counter()
    det = load_shelf_detections(root, gt_cams)
    labels = shelf_labels(gt_cams, truth, det)
    unknown = [c.with_pose(Pose()) for c in gt_cams]
    obs = observations_from_detections(unknown, truth.frames, det, labels)
    t_obs = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = calibrate_observations(obs, _shelf_calibration_config(gt_cams, seed))
    e = evaluate_cameras(res.cameras, gt_cams).summary()
    labelled = int(sum((v >= 0).sum() for v in labels.values()))
    return {"dataset": "shelf", "cameras": len(gt_cams), "frames": len(truth.frames), "labelled_detections": labelled,
            **e, "seconds.observations": t_obs, "seconds.calibration": time.perf_counter() - t0,
            "scale": res.report["scale"]}  # fmt: skip


def bench_association_shelf(root: str | Path) -> dict:
    """Geometric association of Shelf's grouped OpenPose detections with its true cameras.

    Reference: each detection's true person from :func:`shelf_labels`; detections that fit no
    annotated person (Shelf leaves some people unannotated) are left out of the scores.
    """
    from .association.geometric import associate_geometric
    from .association.metrics import matching_scores
    from .io.shelf import load_shelf_cameras, load_shelf_detections, load_shelf_gt

    cams, truth = load_shelf_cameras(root), load_shelf_gt(root)
    det = load_shelf_detections(root, cams)
    ref = shelf_labels(cams, truth, det)
    coco = det.to_skeleton("coco17")
    frames, seconds = [], 0.0
    for frame in truth.frames:
        kps = [coco.get(c.name, int(frame)) for c in cams]
        t0 = time.perf_counter()
        pred = associate_geometric(cams, kps)
        seconds += time.perf_counter() - t0
        t = np.concatenate([ref[(c.name, int(frame))] for c in cams])
        p = np.concatenate(pred)
        v = np.concatenate([np.full(len(k), i) for i, k in enumerate(kps)])
        keep = t >= 0
        frames.append((t[keep], p[keep], v[keep]))
    out = {"dataset": "shelf", "frames": len(truth.frames), "cameras": len(cams), **matching_scores(frames)}
    out["speed.associate_fps"] = len(truth.frames) / seconds if seconds else float("inf")
    return out


def bench_reconstruction_shelf(
    root: str | Path, mode: str = "naive", estimated: bool = False, seed: int = 0, pictorial: bool = False,
) -> dict:  # fmt: skip
    """Shelf PCP (actors 1-3, frames 300-600) of the grouped OpenPose detections, associated by
    geometry and triangulated with Shelf's true cameras (no depth: ``naive`` triangulation).

    With ``estimated`` also with cameras calibrated from those detections (``estimated_cameras.*``:
    RGB-only, from the detections matched to true identities as Shelf has no images to match
    people by appearance; scored after the similarity that maps the cameras onto the true ones).
    """
    from .association.geometric import label_frames
    from .bench_tables import _similarity_aligned
    from .calibration.observations import observations_from_detections
    from .evaluation import evaluate_poses
    from .io.shelf import load_shelf_cameras, load_shelf_detections, load_shelf_gt
    from .reconstruction.session import mode_config, reconstruct_detections

    cams, truth = load_shelf_cameras(root), load_shelf_gt(root)
    det = load_shelf_detections(root, cams)
    labels = label_frames(det, cams, truth.frames)
    t0 = time.perf_counter()
    est = reconstruct_detections(cams, truth.frames, det, labels, mode_config(mode, pictorial=pictorial))
    seconds = time.perf_counter() - t0
    out = {"dataset": "shelf", "frames": len(truth.frames), **evaluate_poses(est, truth, actors=[0, 1, 2]).summary()}
    out["speed.reconstruct_fps"] = len(truth.frames) / seconds if seconds else float("inf")
    if estimated:
        unknown = [c.with_pose(Pose()) for c in cams]
        obs = observations_from_detections(unknown, truth.frames, det, shelf_labels(cams, truth, det))
        calibrated = calibrate_observations(obs, _shelf_calibration_config(cams, seed)).cameras
        geo = label_frames(det, calibrated, truth.frames)
        poses = reconstruct_detections(calibrated, truth.frames, det, geo, mode_config(mode, pictorial=pictorial))
        scores = evaluate_poses(_similarity_aligned(poses, calibrated, cams), truth, actors=[0, 1, 2]).summary()
        out.update({"estimated_cameras." + k: v for k, v in scores.items()})
    return out


def bench_reconstruction(
    preset: str = "office", frames: int = 200, size: str = "default", seed: int = 0, mocap: str | None = None,
    session: str | None = None, labels: str | None = None, mode: str = "selected", pictorial: bool = False,
) -> dict:  # fmt: skip
    """PCP and MPJPE of the whole chain on a simulated session: with the cameras that calibration
    estimates (top-level keys) and with the true cameras (``gt_cameras.*``); people associated by
    geometry with those cameras in both cases (appearance labels only feed calibration).
    ``speed.reconstruct_fps``: reconstruction alone (association and reading depth excluded)."""
    from .association.session import associate_with_cameras
    from .calibration.calibrate import calibrate
    from .evaluation import evaluate_poses, gauge_transform
    from .reconstruction.session import ALL_JOINTS, mode_config, reconstruct

    with tempfile.TemporaryDirectory() as tmp:
        s = _open(preset, frames, size, seed, mocap, session, tmp)
        appearance = load_labels(labels) if labels else associate(s, "3d", seed=seed).labels
        gt_cams, truth = s.load_gt_cameras(), s.load_gt_poses()
        lifted = lift_detections(s, joints=ALL_JOINTS)  # read once for both camera sets
        out: dict = {"preset": str(s.root) if session else preset, "frames": len(s.frames), "mode": mode}
        est_cams = calibrate(s, appearance, CalibrationConfig(seed=seed)).cameras
        for prefix, cams in (("", est_cams), ("gt_cameras.", gt_cams)):
            t0 = time.perf_counter()
            geo = associate_with_cameras(s, cams).labels
            t1 = time.perf_counter()
            poses = reconstruct(s, geo, cams, mode_config(mode, pictorial=pictorial), lifted)
            t2 = time.perf_counter()
            scores = evaluate_poses(poses.transformed(gauge_transform(cams, gt_cams)), truth).summary()
            out.update({prefix + k: scores[k] for k in ("pcp.average", "pcp.per_actor", "mpjpe_mm")})
            out[prefix + "seconds"] = time.perf_counter() - t0
            out[prefix + "speed.reconstruct_fps"] = len(s.frames) / (t2 - t1)  # depth read beforehand
    return out
