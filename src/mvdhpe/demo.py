"""``mvdhpe demo``: the whole chain that exists so far, on the built-in simulated office.

The simulator renders a small ``office`` session (four Kinect-like RGBD cameras, four
people, simulated 2D detections). The demo then associates the detections across views
(3D descriptor, constrained clustering, tracking), calibrates the cameras from the people
(no ground truth used), triangulates every track with the estimated cameras, scores
cameras and poses against the simulator's ground truth and writes the results in the
project's file formats.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .association.session import associate
from .calibration.calibrate import CalibrationConfig, calibrate
from .camera import Camera
from .evaluation import evaluate_cameras, evaluate_poses, gauge_transform
from .io.atomic import write_text
from .io.calibration import save_calibration
from .io.labels import Labels, save_labels
from .io.session import Session, load_session
from .poses import Poses3D, save_poses
from .synth.generate import synthesize
from .synth.presets import get_preset
from .triangulation import triangulate_consensus

log = logging.getLogger(__name__)

MIN_SCORE = 0.3  # keypoints below this confidence are not used
CONSENSUS_PX = 25.0  # views of a track farther than this from the agreed point are left out


@dataclass
class DemoResult:
    """What the demo measured and wrote."""

    out_dir: Path
    cameras: int
    frames: int
    persons: int
    metrics: dict
    timings: dict[str, float] = field(default_factory=dict)


def gather_tracks(session: Session, labels: Labels) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame, track and camera the 2D keypoints of that track.

    Returns track ids (K,), pixels (T, K, J, V, 2) (NaN where unseen) and weights (T, K, J, V).
    """
    det = session.load_keypoints()
    tracks = np.unique(np.concatenate([ids[ids >= 0] for ids in labels.values()]))
    slot = {int(k): i for i, k in enumerate(tracks)}
    T, V = len(session.frames), len(session.cameras)
    px = np.full((T, len(tracks), 17, V, 2), np.nan)
    w = np.zeros((T, len(tracks), 17, V))
    for t, frame in enumerate(session.frames):
        for v, cam in enumerate(session.cameras):
            for kp, k in zip(det.get(cam.name, frame), labels.get((cam.name, frame), []), strict=False):
                if k >= 0:
                    px[t, slot[int(k)], :, v] = kp[:, :2]
                    w[t, slot[int(k)], :, v] = np.where(kp[:, 2] >= MIN_SCORE, kp[:, 2], 0.0)
    return tracks, px, w


def triangulate_tracks(cameras: list[Camera], px: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Consensus triangulation of (T, K, J, V, 2) pixels -> joints (T, K, J, 3) and views used (T, K, J)."""
    norm = np.stack([c.color.normalize(px[..., v, :]) for v, c in enumerate(cameras)], axis=-2)
    P = np.stack([np.hstack([c.pose.R, c.pose.t[:, None]]) for c in cameras])
    f = np.median([c.color.K[0, 0] for c in cameras])
    shape = w.shape
    X, inl = triangulate_consensus(P, norm.reshape(-1, shape[-1], 2), w.reshape(-1, shape[-1]), CONSENSUS_PX / f)
    return X.reshape(shape[:-1] + (3,)), inl.sum(axis=-1).reshape(shape[:-1])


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
    save_labels(out / "associations.json", labels)
    timings["associate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    calib = calibrate(session, labels, CalibrationConfig(seed=seed))
    timings["calibrate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    tracks, px, w = gather_tracks(session, labels)
    joints, views = triangulate_tracks(calib.cameras, px, w)
    ids = np.where(np.isfinite(joints).any(axis=(-1, -2)), tracks[None, :], -1)
    estimate = Poses3D(np.asarray(session.frames), ids, joints, "coco17", views=views)
    timings["triangulate"] = time.perf_counter() - t0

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
