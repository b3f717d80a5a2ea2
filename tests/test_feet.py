"""Skeletons with feet: HALPE_26 detections give HALPE_26 poses whose COCO-17 core is unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from mvdhpe.io.keypoints2d import Detections2D
from mvdhpe.poses import Poses3D
from mvdhpe.reconstruction.depth_constrained import ReconstructionConfig
from mvdhpe.reconstruction.session import reconstruct_detections
from mvdhpe.skeleton import HALPE26, convert, mirror_indices
from mvdhpe.synth.procedural import walking_people

FEET = {"left_big_toe": [0.2, 0, -0.05], "right_big_toe": [0.2, 0, -0.05], "left_small_toe": [0.18, 0.05, -0.05],
        "right_small_toe": [0.18, -0.05, -0.05], "left_heel": [-0.06, 0, -0.07],
        "right_heel": [-0.06, 0, -0.07]}  # fmt: skip
MIRROR = np.array(mirror_indices("halpe26"))


@pytest.fixture
def truth() -> Poses3D:
    """Two walking people as HALPE_26, with feet around their ankles."""
    people = walking_people(n_people=2, n_frames=12, rng=np.random.default_rng(3))
    joints = convert(people.joints, "coco17", "halpe26")
    for name, offset in FEET.items():
        ankle = HALPE26.index(name.split("_")[0] + "_ankle")
        joints[..., HALPE26.index(name), :] = joints[..., ankle, :] + offset
    return Poses3D(people.frames, people.ids, joints, "halpe26")


def keypoints(cams, truth: Poses3D, rng, noise_px: float = 1.0) -> tuple[dict, dict]:
    """HALPE_26 keypoints ``{(view, frame): (N, 26, 3)}`` of every person in every camera (score 0.9) and
    their labels."""
    kps, labels = {}, {}
    for cam in cams:
        for t, frame in enumerate(truth.frames):
            uv = cam.project(truth.joints[t].reshape(-1, 3)).reshape(len(truth.ids[t]), 26, 2)
            uv = uv + rng.normal(0, noise_px, uv.shape)
            kps[(cam.name, int(frame))] = np.concatenate([uv, np.full(uv.shape[:2] + (1,), 0.9)], axis=-1)
            labels[(cam.name, int(frame))] = truth.ids[t].copy()
    return kps, labels


def detections(cams, truth: Poses3D, rng, noise_px: float = 1.0) -> tuple[Detections2D, dict]:
    """:func:`keypoints` as detections, and their labels."""
    kps, labels = keypoints(cams, truth, rng, noise_px)
    return Detections2D("halpe26", kps), labels


def foot_errors(poses: Poses3D, truth: Poses3D) -> np.ndarray:
    """Distances (T, persons, 6) of the reconstructed feet from the true ones (persons in id order)."""
    assert np.array_equal(poses.ids, truth.ids)
    return np.linalg.norm(poses.joints[..., 20:, :] - truth.joints[..., 20:, :], axis=-1)


def test_feet_are_triangulated_and_the_core_stays_as_without_them(rig, truth, rng):
    det, labels = detections(rig, truth, rng)
    cfg = ReconstructionConfig(mode="naive")
    poses = reconstruct_detections(rig, truth.frames, det, labels, cfg)
    core = reconstruct_detections(rig, truth.frames, det.to_skeleton("coco17"), labels, cfg)
    assert poses.skeleton == "halpe26" and core.skeleton == "coco17"
    np.testing.assert_array_equal(poses.joints[..., :17, :], core.joints)
    err = foot_errors(poses, truth)
    assert np.isfinite(err).all() and np.median(err) < 0.01 and err.max() < 0.03  # 1 px noise at 3.5 m
    assert (poses.views[..., 20:] == len(rig)).all()


def test_a_wrong_foot_keypoint_is_outvoted_and_a_swapped_view_mirrored_back(rig, truth, rng):
    kps, labels = keypoints(rig, truth, rng)
    key = (rig[1].name, int(truth.frames[5]))
    kps[key][0, HALPE26.index("left_heel"), :2] += 120.0  # a heel keypoint on the floor's clutter
    swapped = (rig[2].name, int(truth.frames[7]))
    kps[swapped][1] = kps[swapped][1][MIRROR]  # a detector's left-right flip
    for cam in rig[:2]:  # the feet of that moment seen by the flipped view and one other only
        kps[(cam.name, int(truth.frames[7]))][1, 20:, 2] = 0.0
    det = Detections2D("halpe26", kps)
    poses = reconstruct_detections(rig, truth.frames, det, labels, ReconstructionConfig(mode="naive"))
    err = foot_errors(poses, truth)
    assert err[5, 0, 4] < 0.03 and err[7, 1].max() < 0.03, (err[5, 0], err[7, 1])


def test_a_foot_far_from_its_ankle_is_dropped(rig, truth, rng):
    kps, labels = keypoints(rig, truth, rng)
    for cam in rig:  # every view agrees on a big toe 40 cm off: consistent, but not a foot
        kp = kps[(cam.name, int(truth.frames[3]))]
        far = truth.joints[3, 0, HALPE26.index("left_big_toe")] + [0.0, 0.4, 0.0]
        kp[0, HALPE26.index("left_big_toe"), :2] = cam.project(far[None])[0]
    det = Detections2D("halpe26", kps)
    poses = reconstruct_detections(rig, truth.frames, det, labels, ReconstructionConfig(mode="naive"))
    assert np.isnan(poses.joints[3, 0, HALPE26.index("left_big_toe")]).all()
    assert np.isfinite(poses.joints[[2, 4], 0, HALPE26.index("left_big_toe")]).all()


def test_a_simulated_halpe26_session_runs_end_to_end_with_the_core_of_coco17(office_small, tmp_path):
    """The same simulated office with feet: its COCO-17 core scores exactly as without them, and the feet
    come out near the true ones."""
    import json

    from mvdhpe.cli import main

    feet = tmp_path / "feet"
    assert main(["-q", "synth", "--preset", "office", "--frames", "24", "--size", "small", "--skeleton", "halpe26",
                 "--out", str(feet)]) == 0  # fmt: skip
    (tmp_path / "feet.toml").write_text("[calibrate]\nfeet = true\n")
    for session, out, extra in ((feet, "r_feet", []), (office_small, "r_coco", []),
                                (feet, "r_feet_cal", ["--config", str(tmp_path / "feet.toml")])):  # fmt: skip
        assert main(["-q", "run", str(session), "--out", str(tmp_path / out), "--workers", "1", *extra]) == 0
    with_feet, coco, feet_cal = (json.loads((tmp_path / d / "metrics.json").read_text())
                                 for d in ("r_feet", "r_coco", "r_feet_cal"))  # fmt: skip
    assert with_feet["pcp.average"] == coco["pcp.average"] and with_feet["mpjpe_mm"] == coco["mpjpe_mm"]
    calibrated = [json.loads((tmp_path / d / "calibration_report.json").read_text())["joints"]
                  for d in ("r_feet", "r_feet_cal")]  # fmt: skip
    assert "left_heel" not in calibrated[0] and {"left_heel", "right_big_toe"} <= set(calibrated[1])
    assert feet_cal["pcp.average"] > coco["pcp.average"] - 1.0 and feet_cal["mpjpe_mm"] < coco["mpjpe_mm"] + 2.0
    assert with_feet["feet.mpjpe_mm"] < 70.0 and with_feet["feet.found"] > 0.5  # measured 43 mm, 0.64
    assert with_feet["markers.mpjpe_mm"]["pelvis"] < 50.0
    markers = (tmp_path / "r_feet" / "trc" / "person_0.trc").read_text().splitlines()[3].split("\t")
    assert {"LBigToe", "RHeel", "Head", "Hip"} <= set(markers)
    assert _most_segments(tmp_path / "r_feet" / "report.html") > _most_segments(tmp_path / "r_coco" / "report.html")


def _most_segments(report) -> int:
    """The most skeleton segments any person has in any frame of a report page's 3D view."""
    import json
    import re

    frames = json.loads(re.search(r"const frames = (\[.*?\]), shown = ", report.read_text()).group(1))
    return max(len(xs) // 3 for frame in frames for xs in frame["x"])
