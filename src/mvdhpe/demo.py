"""``mvdhpe demo``: the whole chain that exists so far, on the built-in simulated office.

The simulator renders a small ``office`` session (four Kinect-like RGBD cameras, four
people, simulated 2D detections). The demo then associates the detections across views by
appearance (3D descriptor, constrained clustering, tracking), calibrates the cameras from
the people (no ground truth used), re-associates by geometry with those cameras (tracked in
3D), reconstructs every person with depth-constrained triangulation, scores cameras and
poses against the simulator's ground truth and writes the results in the project's file
formats.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

from .association.session import associate, associate_with_cameras
from .calibration.calibrate import CalibrationConfig, calibrate
from .evaluation import evaluate_cameras, evaluate_poses, gauge_transform
from .io.atomic import write_text
from .io.calibration import save_calibration
from .io.labels import save_labels
from .io.session import load_session
from .poses import save_poses
from .reconstruction.session import reconstruct
from .synth.generate import synthesize
from .synth.presets import get_preset

log = logging.getLogger(__name__)


@dataclass
class DemoResult:
    """What the demo measured and wrote."""

    out_dir: Path
    cameras: int
    frames: int
    persons: int
    metrics: dict
    timings: dict[str, float] = field(default_factory=dict)


def run_demo(out_dir: str | Path = "mvdhpe-demo", n_frames: int = 60, seed: int = 0, size: str = "small") -> DemoResult:
    """Simulate, associate, calibrate, triangulate, evaluate and write the results."""
    out = Path(out_dir)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    synthesize(get_preset("office"), out / "session", n_frames, seed, size=size, overwrite=True)
    session = load_session(out / "session")
    truth, gt_cameras = session.load_gt_poses(), session.load_gt_cameras()
    timings["simulate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    labels = associate(session, "3d", seed=seed).labels
    timings["associate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    calib = calibrate(session, labels, CalibrationConfig(seed=seed))
    timings["calibrate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    labels = associate_with_cameras(session, calib.cameras).labels  # geometry, now that cameras exist
    save_labels(out / "associations.json", labels)
    timings["re-associate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    estimate = reconstruct(session, labels, calib.cameras)
    timings["reconstruct"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    aligned = estimate.transformed(gauge_transform(calib.cameras, gt_cameras))  # camera-0 gauge
    metrics = {**evaluate_poses(aligned, truth).summary(), **evaluate_cameras(calib.cameras, gt_cameras).summary()}
    timings["evaluate"] = time.perf_counter() - t0

    save_calibration(out / "calibration.toml", calib.cameras, {"source": "mvdhpe calibrate (demo)"})
    write_text(out / "calibration_report.json", json.dumps(calib.report, indent=2))
    save_poses(out / "poses3d.jsonl", estimate)
    save_poses(out / "poses3d.npz", estimate)
    log.info("demo results written to %s", out)
    return DemoResult(out, len(calib.cameras), n_frames, len(truth.ids[0]), metrics, timings)
