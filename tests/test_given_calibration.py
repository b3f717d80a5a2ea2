"""A calibration the user already has, and sessions of 2D keypoints without any image."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from mvdhpe.calibration.given import given_cameras
from mvdhpe.cli import main
from mvdhpe.errors import DataError
from mvdhpe.io.calibration import dumps_calibration, load_calibration, load_metadata, save_calibration
from mvdhpe.io.session import load_session
from mvdhpe.pipeline import run
from mvdhpe.rigid import rotation_angle_deg


def keypoints_only(src, dest):
    """A copy of a session with its 2D keypoints and nothing else: no colour, no depth."""
    shutil.copytree(src, dest, ignore=shutil.ignore_patterns("color", "depth"))
    cams = [replace(c, depth=None, depth_to_color=None) for c in load_calibration(src / "cameras.toml", False)]
    (dest / "cameras.toml").write_text(dumps_calibration(cams, load_metadata(src / "cameras.toml"), with_pose=False))
    return dest


def test_a_given_calibration_replaces_calibrating_is_checked_and_a_changed_file_reruns(office_small, tmp_path):
    given = office_small / "gt" / "calibration.toml"
    res = run(office_small, tmp_path / "out", calibration=given, workers=1)
    assert "associate" not in res.stages and not res.stages["calibrate"]["skipped"]
    truth = {c.name: c for c in load_calibration(given)}
    for cam in load_calibration(tmp_path / "out" / "calibration.toml"):
        assert rotation_angle_deg(cam.pose.R, truth[cam.name].pose.R) < 1e-9
    assert res.metrics["pcp.average"] > 98.0  # measured 99.4
    moved = [c.with_pose(replace(c.pose, t=c.pose.t + [0.0, 0.0, 0.5])) if c.name == "kinect_1" else c
             for c in load_calibration(given)]  # fmt: skip
    mine = save_calibration(tmp_path / "mine.toml", moved)  # one camera moved 50 cm since it was calibrated
    args = ["-q", "run", str(office_small), "--out", str(tmp_path / "out2"), "--calibration", str(mine)]
    assert main(args) == 3  # rejected by the self-checks, as a calibration of ours would be
    assert not (tmp_path / "out2" / "calibration.toml").exists()
    report = json.loads((tmp_path / "out2" / "calibration_report.json").read_text())
    assert report["checks"]["cameras"]["kinect_1"]["verdict"] != "ok"  # measured: position 12 % off
    assert {c["verdict"] for n, c in report["checks"]["cameras"].items() if n != "kinect_1"} == {"ok"}
    save_calibration(mine, load_calibration(given))  # the same file, now right: calibrate and later rerun
    assert main(args) == 0
    res = run(office_small, tmp_path / "out2", calibration=mine, workers=1)
    assert res.stages["calibrate"]["skipped"] and res.metrics["camera.position_mm_mean"] < 1e-6


def test_keypoints_without_images_run_with_a_calibration_and_say_what_is_missing(office_small, tmp_path):
    session = keypoints_only(office_small, tmp_path / "kp")
    assert load_session(session).keypoints_only == ["kinect_0", "kinect_1", "kinect_2", "kinect_3"]
    with pytest.raises(DataError, match="keypoints only.*--calibration FILE"):
        run(session, tmp_path / "none")
    assert not (tmp_path / "none").exists()  # refused before anything was written
    res = run(session, tmp_path / "out", calibration=office_small / "gt" / "calibration.toml", workers=1)
    assert res.metrics["pcp.average"] > 98.0  # measured 99.5 (RGB-only triangulation)
    assert (tmp_path / "out" / "report.html").stat().st_size > 10_000  # overlays on a blank canvas


def test_cameras_match_by_name_else_by_order_and_intrinsics_must_agree(office_small, tmp_path):
    session = load_session(office_small)
    truth = load_calibration(office_small / "gt" / "calibration.toml")
    renamed = save_calibration(tmp_path / "calib.toml", [replace(c, name=f"cam{i + 1:02d}") for i, c in
                                                         enumerate(truth)])  # fmt: skip
    cams, report = given_cameras(renamed, session.cameras)
    assert report["matched"] == "by order" and report["cameras"]["kinect_2"] == "cam03"
    np.testing.assert_array_equal(cams[2].pose.t, truth[2].pose.t)
    three = save_calibration(tmp_path / "three.toml", truth[:3])
    with pytest.raises(DataError, match="has cameras .* but the session has"):
        given_cameras(three, session.cameras)
    K = truth[0].color.K.copy()
    K[0, 0] *= 1.05
    other = [replace(truth[0], color=replace(truth[0].color, K=K)), *truth[1:]]
    with pytest.raises(DataError, match="kinect_0.*intrinsics"):
        given_cameras(save_calibration(tmp_path / "k.toml", other), session.cameras)
    lens = [replace(truth[1], color=replace(truth[1].color, dist=np.array([-0.3, 0.1, 0.0, 0.0]))), truth[0],
            *truth[2:]]  # fmt: skip
    with pytest.raises(DataError, match="kinect_1.*distortions"):
        given_cameras(save_calibration(tmp_path / "d.toml", lens), session.cameras)
    with pytest.raises(DataError, match="is a folder; give one of its files.*calib.toml"):
        given_cameras(tmp_path, session.cameras)
    with pytest.raises(DataError, match="has intrinsics only .* like a session's cameras.toml"):
        given_cameras(office_small / "cameras.toml", session.cameras)
