"""``mvdhpe bench reconstruction``: PCP and MPJPE with estimated and true cameras, simulated and Shelf."""

from __future__ import annotations

import logging
import tempfile
import time
from pathlib import Path

from ..association.session import associate
from ..calibration.calibrate import (
    CalibrationConfig,
    calibrate_observations,
)
from ..camera import Pose
from ..io.labels import load_labels
from ..observations import lift_detections
from .common import open_session, shelf_calibration_config, shelf_labels, similarity_aligned

log = logging.getLogger(__name__)


def bench_reconstruction_shelf(
    root: str | Path, mode: str = "naive", estimated: bool = False, seed: int = 0, pictorial: bool = False,
) -> dict:  # fmt: skip
    """Shelf PCP (actors 1-3, frames 300-600) of the grouped OpenPose detections, associated by
    geometry and triangulated with Shelf's true cameras (no depth: ``naive`` triangulation).

    With ``estimated`` also with cameras calibrated from those detections (``estimated_cameras.*``:
    RGB-only, from the detections matched to true identities as Shelf has no images to match
    people by appearance; scored after the similarity that maps the cameras onto the true ones).
    """
    from ..association.geometric import label_frames
    from ..evaluation import evaluate_poses
    from ..io.shelf import load_shelf_cameras, load_shelf_detections, load_shelf_gt
    from ..observations import observations_from_detections
    from ..reconstruction.session import mode_config, reconstruct_detections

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
        calibrated = calibrate_observations(obs, shelf_calibration_config(cams, seed)).cameras
        geo = label_frames(det, calibrated, truth.frames)
        poses = reconstruct_detections(calibrated, truth.frames, det, geo, mode_config(mode, pictorial=pictorial))
        scores = evaluate_poses(similarity_aligned(poses, calibrated, cams), truth, actors=[0, 1, 2]).summary()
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
    from ..association.session import associate_with_cameras
    from ..calibration.calibrate import calibrate
    from ..evaluation import evaluate_poses, gauge_transform
    from ..reconstruction.session import ALL_JOINTS, mode_config, reconstruct

    with tempfile.TemporaryDirectory() as tmp:
        s = open_session(preset, frames, size, seed, mocap, session, tmp)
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
