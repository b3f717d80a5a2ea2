"""``mvdhpe demo``: the chain that exists so far, on the built-in simulated office.

The simulator renders a small ``office`` session (four Kinect-like RGBD cameras, four
people, simulated 2D detections). The demo then lifts every detection to 3D with the
registered depth of its own camera, triangulates each person from all views, scores both
against the ground truth and writes the results in the project's file formats.

Stages that are still to come stand in with ground truth, and the printout says so:
cross-view association uses the simulator's detection identities and the cameras are the
true ones.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .depth import depth_at
from .evaluation import evaluate_poses
from .io.calibration import save_calibration
from .io.session import Session, load_session
from .poses import Poses3D, save_poses
from .synth.generate import synthesize
from .synth.presets import get_preset
from .triangulation import triangulate

log = logging.getLogger(__name__)

MIN_SCORE = 0.3  # keypoints below this confidence are not used


@dataclass
class DemoResult:
    """What the demo measured and wrote."""

    out_dir: Path
    cameras: int
    frames: int
    persons: int
    metrics: dict
    depth_offset_mm: float
    timings: dict[str, float] = field(default_factory=dict)


def gather_views(session: Session, n_people: int) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, person and camera the 2D keypoints of that person (true identities).

    Returns pixels (T, K, J, V, 2) (NaN where unseen) and weights (T, K, J, V).
    """
    det, ids = session.load_keypoints(), session.load_gt_detection_ids()
    T, V = len(session.frames), len(session.cameras)
    px = np.full((T, n_people, 17, V, 2), np.nan)
    w = np.zeros((T, n_people, 17, V))
    for t, frame in enumerate(session.frames):
        for v, cam in enumerate(session.cameras):
            for kp, person in zip(det.get(cam.name, frame), ids[(cam.name, frame)], strict=True):
                if 0 <= person < n_people:  # not a false detection nor a mannequin
                    px[t, person, :, v] = kp[:, :2]
                    w[t, person, :, v] = np.where(kp[:, 2] >= MIN_SCORE, kp[:, 2], 0.0)
    return px, w


def depth_offsets(session: Session, cameras, truth: Poses3D, px: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Distances (N,) from true joints to the depth points measured at their detections."""
    out = []
    for v, cam in enumerate(cameras):
        for t, frame in enumerate(session.frames):
            seen = w[t, :, :, v] > 0
            if not seen.any():
                continue
            z = depth_at(session.registered_depth(cam.name, frame), px[t, :, :, v])
            points = cam.backproject(px[t, :, :, v], z)
            d = np.linalg.norm(points - truth.joints[t], axis=-1)
            out.append(d[seen & np.isfinite(d)])
    return np.concatenate(out) if out else np.zeros(0)


def run_demo(out_dir: str | Path = "mvdhpe-demo", n_frames: int = 60, seed: int = 0, size: str = "small") -> DemoResult:
    """Simulate, lift, triangulate, evaluate and write the results; see the module docstring."""
    out = Path(out_dir)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    preset = get_preset("office")
    synthesize(preset, out / "session", n_frames, seed, size=size, overwrite=True)
    session = load_session(out / "session")
    truth, cameras = session.load_gt_poses(), session.load_gt_cameras()
    timings["simulate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    px, w = gather_views(session, preset.n_people)
    offsets = depth_offsets(session, cameras, truth, px, w)
    timings["depth lookup"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    joints = triangulate(cameras, px, w)
    estimate = Poses3D(truth.frames, truth.ids, joints, "coco17", views=(w > 0).sum(axis=-1))
    timings["triangulate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    scores = evaluate_poses(estimate, truth)
    timings["evaluate"] = time.perf_counter() - t0

    save_calibration(out / "calibration.toml", cameras, {"source": "simulated ground truth"})
    save_poses(out / "poses3d.jsonl", estimate)
    save_poses(out / "poses3d.npz", estimate)
    log.info("demo results written to %s", out)
    offset = 1000.0 * float(np.median(offsets)) if len(offsets) else float("nan")
    return DemoResult(out, len(cameras), n_frames, preset.n_people, scores.summary(), offset, timings)
