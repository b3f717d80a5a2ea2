"""``mvdhpe bench calibration`` and ``paper-table1``: camera errors of every method of the paper's Table 1."""

from __future__ import annotations

import logging
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from ..association.session import associate
from ..calibration.calibrate import (
    CalibrationConfig,
    CalibrationResult,
    calibrate_observations,
    refine_with_scene,
    scene_clouds,
    second_round,
)
from ..calibration.sift_baseline import calibrate_sift
from ..camera import Pose
from ..errors import CalibrationError
from ..evaluation import evaluate_cameras
from ..io.labels import load_labels
from ..io.session import Session
from ..observations import gather_observations, lift_detections
from ..rounds import geometric_relabel
from .common import open_session, shelf_calibration_config, shelf_labels

log = logging.getLogger(__name__)


TABLE1_PRESETS = ("office", "garage", "classroom")


# Rows of the paper's Table 1: (name, labels "assoc"/"gt"/None for SIFT, config changes, compared after similarity);
# the change "reassociate" adds the geometric second round.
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
    changes = dict(changes)
    reassociate = changes.pop("reassociate", False)
    cfg = replace(CalibrationConfig(seed=seed, floor=False), **changes)
    if obs is None:
        res = calibrate_sift(session, seed=seed)
    else:
        res = calibrate_observations(obs if cfg.method != "rgb" else obs.without_depth(), cfg)
        if reassociate:
            res, obs = second_round(session, res, obs, lifted, cfg, geometric_relabel(session))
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
        s = open_session(preset, frames, size, seed, mocap, session, tmp)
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


def bench_calibration_shelf(root: str | Path, seed: int = 0) -> dict:
    """RGB-only calibration of the five Shelf cameras from its grouped OpenPose detections,
    matched to true identities, with real-detector pixel tolerances; errors after similarity
    alignment (Shelf has no depth)."""
    from ..io.shelf import load_shelf_cameras, load_shelf_detections, load_shelf_gt
    from ..observations import observations_from_detections

    gt_cams, truth = load_shelf_cameras(root), load_shelf_gt(root)
    t0 = time.perf_counter()
    det = load_shelf_detections(root, gt_cams)
    labels = shelf_labels(gt_cams, truth, det)
    unknown = [c.with_pose(Pose()) for c in gt_cams]
    obs = observations_from_detections(unknown, truth.frames, det, labels)
    t_obs = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = calibrate_observations(obs, shelf_calibration_config(gt_cams, seed))
    e = evaluate_cameras(res.cameras, gt_cams).summary()
    labelled = int(sum((v >= 0).sum() for v in labels.values()))
    return {"dataset": "shelf", "cameras": len(gt_cams), "frames": len(truth.frames), "labelled_detections": labelled,
            **e, "seconds.observations": t_obs, "seconds.calibration": time.perf_counter() - t0,
            "scale": res.report["scale"]}  # fmt: skip
