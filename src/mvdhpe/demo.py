"""``mvdhpe demo``: the chain that exists so far, on a built-in procedural scene.

A ring of Kinect-like cameras watches people walking; their true joints are projected
into every camera with pixel noise and drop-outs (standing in for a 2D detector), the
per-person 2D poses are triangulated with the cameras, and the result is scored.
Everything is written to the output folder in the project's file formats.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .camera import Camera
from .evaluation import evaluate_poses
from .io.calibration import load_calibration, save_calibration
from .io.keypoints2d import Detections2D, save_coco_keypoints
from .poses import Poses3D, save_poses
from .synth.procedural import ring_rig, walking_people
from .triangulation import triangulate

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


def observe(cameras: list[Camera], poses: Poses3D, noise_px: float, dropout: float, rng: np.random.Generator):
    """Noisy 2D views of true poses -> pixels (T, K, V, J, 2) and confidences (T, K, V, J)."""
    px = np.stack([cam.project(poses.joints) for cam in cameras], axis=2)
    inside = np.stack([cam.color.contains(px[:, :, v]) for v, cam in enumerate(cameras)], axis=2)
    px = px + rng.normal(0.0, noise_px, px.shape)
    keep = inside & (rng.random(inside.shape) >= dropout)
    conf = np.where(keep, rng.uniform(0.6, 1.0, keep.shape), 0.0)
    return np.where(keep[..., None], px, np.nan), conf


def _detections(cameras: list[Camera], poses: Poses3D, px: np.ndarray, conf: np.ndarray) -> Detections2D:
    kps = {}
    for v, cam in enumerate(cameras):
        for t, frame in enumerate(poses.frames):
            kps[(cam.name, int(frame))] = np.concatenate([px[t, :, v], conf[t, :, v, :, None]], axis=-1)
    return Detections2D("coco17", kps)


def run_demo(
    out_dir: str | Path = "mvdhpe-demo",
    n_cameras: int = 4,
    n_people: int = 3,
    n_frames: int = 90,
    noise_px: float = 2.0,
    dropout: float = 0.05,
    seed: int = 0,
) -> DemoResult:
    """Simulate, triangulate, evaluate and write the results; see the module docstring."""
    out = Path(out_dir)
    rng = np.random.default_rng(seed)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    cameras = ring_rig(n_cameras, rng=rng)
    truth = walking_people(n_people, n_frames, rng=rng)
    px, conf = observe(cameras, truth, noise_px, dropout, rng)
    timings["simulate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    save_calibration(out / "calibration.toml", cameras, {"source": "procedural demo rig"})
    cameras = load_calibration(out / "calibration.toml")
    joints = triangulate(cameras, np.moveaxis(px, 2, -2), np.moveaxis(conf, 2, -1))
    estimate = Poses3D(truth.frames, truth.ids, joints, "coco17", views=(conf > 0).sum(axis=2))
    timings["triangulate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    scores = evaluate_poses(estimate, truth)
    timings["evaluate"] = time.perf_counter() - t0

    save_poses(out / "poses3d.jsonl", estimate)
    save_poses(out / "poses3d.npz", estimate)
    save_poses(out / "gt_poses3d.npz", truth)
    save_coco_keypoints(out / "keypoints2d.json", _detections(cameras, truth, px, conf))
    log.info("demo results written to %s", out)
    return DemoResult(out, n_cameras, n_frames, n_people, scores.summary(), timings)
