"""What several benchmarks share: their sessions, Shelf's true identities, similarity alignment."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..calibration.calibrate import CalibrationConfig, real_detector_tolerance
from ..io.session import Session, load_session
from ..poses import Poses3D
from ..rigid import similarity_transform
from ..synth.generate import synthesize
from ..synth.presets import get_preset


def open_session(
    preset: str, frames: int, size: str, seed: int, mocap: str | None, session: str | None, tmp: str
) -> Session:
    """An existing session, or ``preset`` simulated into ``tmp``."""
    if session:
        return load_session(session)
    root = Path(tmp) / preset
    synthesize(get_preset(preset), root, frames, seed, size=size, mocap=mocap)
    return load_session(root)


SHELF_MATCH_PX = 40.0  # mean joint distance within which a detection is the true person it fits


def shelf_labels(cameras, truth, det) -> dict:
    """True person of every Shelf detection: Hungarian matching of detections to projected true
    persons by mean keypoint distance (COCO-13 joints), gated at ``SHELF_MATCH_PX``."""
    from scipy.optimize import linear_sum_assignment

    from ..skeleton import COCO13_INDICES, convert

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


def similarity_aligned(poses: Poses3D, cams: list, gt_cams: list) -> Poses3D:
    """Poses mapped into the true world by the Umeyama similarity from the cameras' centres to the
    true ones: the fair comparison for calibrations without metric scale."""
    by_name = {c.name: c for c in gt_cams}
    src = np.stack([c.center for c in cams])
    dst = np.stack([by_name[c.name].center for c in cams])
    s, pose = similarity_transform(src, dst)
    return Poses3D(poses.frames, poses.ids, pose.apply(s * poses.joints), poses.skeleton, poses.confidence,
                   poses.views)  # fmt: skip


def shelf_calibration_config(cameras, seed: int) -> CalibrationConfig:
    """RGB-only calibration (Shelf has no depth) with real-detector pixel tolerances."""
    return CalibrationConfig(method="rgb", icp=False, floor=False, seed=seed,
                             tolerance_scale=real_detector_tolerance(cameras))  # fmt: skip
