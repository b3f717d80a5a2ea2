"""The bounded calibration sample: spread over the recording, best frame-sets first, used by `mvdhpe run`."""

from __future__ import annotations

import json

import numpy as np

from mvdhpe.calibration.sample import calibration_frames
from mvdhpe.cli import main
from mvdhpe.io.keypoints2d import Detections2D


def _person(n_good: int) -> np.ndarray:
    kp = np.zeros((1, 17, 3))
    kp[0, :n_good, 2] = 0.9
    return kp


def test_sample_takes_the_best_frame_of_each_span():
    frames = list(range(100))
    kp = {}
    for f in frames:
        seen = 2 if f % 10 == 7 else 1  # every tenth frame, frame 7 of the span, is seen by both cameras
        for cam in ("a", "b")[:seen]:
            kp[(cam, f)] = _person(12)
    det = Detections2D("coco17", kp)
    picked = calibration_frames(det, ["a", "b"], frames, 10)
    assert picked == tuple(range(7, 100, 10))
    assert calibration_frames(det, ["a", "b"], frames, 0) == tuple(frames)  # 0: all of them
    assert calibration_frames(det, ["a", "b"], frames[:5], 10) == tuple(range(5))


def test_run_associates_only_the_sample(office_small, tmp_path):
    cfg = tmp_path / "mvdhpe.toml"
    cfg.write_text("[associate]\nsample_frames = 12\n")
    out = tmp_path / "out"
    assert main(["-q", "run", str(office_small), "--out", str(out), "--config", str(cfg)]) == 0
    appearance = json.loads((out / "associations_appearance.json").read_text())
    assert {len(frames) for frames in appearance.values()} == {12}  # 12 of the 24 frame-sets, every camera
    geometric = json.loads((out / "associations.json").read_text())
    assert {len(frames) for frames in geometric.values()} == {24}  # the rest of the chain sees every frame
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["camera.rotation_deg_mean"] < 0.4 and metrics["pcp.average"] > 97  # measured 0.25, 99.4
