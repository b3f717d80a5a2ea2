"""Sessions with colour-only cameras: mixed rigs (some cameras without depth) and rigs without any depth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mvdhpe.association.descriptors import DEPTH_LAYOUT, LENGTHS, PARTS, describe_3d
from mvdhpe.cli import main
from mvdhpe.io.labels import load_labels
from mvdhpe.io.session import load_session
from mvdhpe.poses import load_poses


def test_a_camera_without_depth_gets_the_2d_part_of_the_3d_descriptor(office_small):
    s = load_session(office_small)
    kp, color = s.load_keypoints().get("kinect_3", 2), s.color_image("kinect_3", 2)
    flat = describe_3d(kp, color, None, s.cameras[3].color)
    assert flat.layout == DEPTH_LAYOUT
    blocks = [b.name for b in DEPTH_LAYOUT.blocks]
    lengths = [blocks.index(n) for n in LENGTHS]
    colours = [blocks.index(f"{p}_color") for p in PARTS]
    assert (flat.weights[:, lengths] == 0).all()  # no body lengths without depth
    assert (flat.weights[:, colours] > 0).any(axis=1).all()  # part colours from the 2D bones
    assert (flat.weights[:, :2] > 0).all()  # the crop histograms


def _run(session, out) -> dict:
    assert main(["-q", "run", str(session), "--out", str(out)]) == 0
    return json.loads((out / "metrics.json").read_text())


def test_a_mixed_rig_runs_end_to_end_as_well_as_the_all_rgbd_one(office_small, office_mixed, tmp_path):
    full, mixed = _run(office_small, tmp_path / "full"), _run(office_mixed, tmp_path / "mixed")
    # measured: all RGBD 0.12 deg, 12 mm, PCP 99.4 %, MPJPE 31 mm; kinect_3 without depth 0.13 deg, 12 mm, 99.4 %, 31 mm
    assert mixed["camera.rotation_deg_mean"] < 0.3 and mixed["camera.position_mm_mean"] < 30
    assert mixed["pcp.average"] > full["pcp.average"] - 2 and mixed["mpjpe_mm"] < full["mpjpe_mm"] + 15
    report = json.loads((tmp_path / "mixed" / "calibration_report.json").read_text())
    assert report["scale"]["source"] == "depth" and report["checks"]["verdict"] == "ok"
    assert "recovery" not in report  # the first try passed: the metric pairs span the rig first


def _poses(path):
    from mvdhpe.io.calibration import load_calibration

    return {c.name: (c.pose.R, c.pose.t) for c in load_calibration(path)}


def test_colour_only_results_are_scored_metric_and_up_to_scale(office_rgb, rgb_run, capsys):
    m = json.loads((rgb_run / "metrics.json").read_text())
    # measured: PCP 67.9 % metric (scale from an assumed stature, 6 % off), 99.5 % after similarity alignment
    assert m["similarity.pcp.average"] > 95 and m["similarity.mpjpe_mm"] < 50
    assert m["pcp.average"] < m["similarity.pcp.average"]
    capsys.readouterr()
    assert main(["eval", str(rgb_run), str(office_rgb)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "not from depth" in lines[1] and lines[2].startswith("camera.similarity.")  # the aligned figures lead
    assert main(["run", str(office_rgb), "--out", str(rgb_run)]) == 0  # every stage up to date
    shown = capsys.readouterr().out.split("self-checks")[1].splitlines()[1:]
    assert "not from depth" in shown[0] and shown[1].startswith("  cameras after similarity alignment")
    assert shown[2].startswith("  poses after similarity alignment") and "poses (metric)" in shown[-1]


def test_stage_commands_on_a_colour_only_session_do_what_run_does(office_rgb, rgb_run, tmp_path, capsys, caplog):
    run_out, cal, rec = rgb_run, tmp_path / "cal", tmp_path / "rec"
    assert main(["-q", "calibrate", str(office_rgb), "--out", str(cal)]) == 0  # no labels: associates first
    report = json.loads((cal / "calibration_report.json").read_text())
    assert report["method"] == "rgb" and report["depth_guidance"] is False and "rounds" in report
    assert not json.loads((run_out / "calibration_report.json").read_text())["depth_guidance"]
    ours, theirs = _poses(cal / "calibration.toml"), _poses(run_out / "calibration.toml")
    for name, (R, t) in ours.items():  # the same method, descriptor, tolerance and second round as run
        np.testing.assert_allclose(R, theirs[name][0], atol=1e-9)
        np.testing.assert_allclose(t, theirs[name][1], atol=1e-9)
    capsys.readouterr()
    calibration = str(cal / "calibration.toml")
    assert main(["reconstruct", str(office_rgb), "--calibration", calibration, "--out", str(rec)]) == 0
    assert "by geometry" in caplog.text  # no labels: associated with the calibration
    printed = capsys.readouterr().out.splitlines()
    assert "joints from one view (no depth" in printed[0] and "depth" not in printed[0].replace("(no depth", "")
    assert "not from depth" in printed[1] and "similarity alignment" in printed[2]
    assert load_labels(rec / "associations.json").keys() == load_labels(run_out / "associations.json").keys()
    np.testing.assert_allclose(load_poses(rec / "poses3d.npz").joints, load_poses(run_out / "poses3d.npz").joints)


def test_a_known_baseline_makes_a_colour_only_calibration_metric(office_rgb, tmp_path):
    gt = {c.name: c.center for c in load_session(office_rgb).load_gt_cameras()}
    metres = f"{np.linalg.norm(gt['kinect_0'] - gt['kinect_1']):.4f}"
    out = tmp_path / "cal"
    baseline = ["--baseline", "kinect_0", "kinect_1", metres]
    assert main(["-q", "calibrate", str(office_rgb), "--out", str(out), *baseline]) == 0
    report = json.loads((out / "calibration_report.json").read_text())
    assert report["scale"]["source"] == f"given baseline kinect_0-kinect_1 {float(metres):g} m"
    assert report["ground_truth"]["camera.position_mm_mean"] < 20  # measured 4 mm; 234 mm from the assumed stature
    (tmp_path / "bad.toml").write_text('[calibrate]\nbaseline = "kinect_0 2.5"\n')
    assert main(["config", "--check", str(tmp_path / "bad.toml")]) == 2
    assert main(["calibrate", str(office_rgb), "--out", str(out), "--stature", "7"]) == 2


def test_the_peoples_stature_given_makes_a_colour_only_calibration_metric(office_rgb):
    """Persons of a camera mixed up in half the frames (as appearance does with people who look alike): the
    scale still comes from the persons of the geometric second round and matches the bodies' own."""
    from mvdhpe.calibration.calibrate import CalibrationConfig, real_detector_tolerance
    from mvdhpe.calibration.scale import NOSE_TO_ANKLE_PER_STATURE, straightened_lengths
    from mvdhpe.evaluation import evaluate_cameras
    from mvdhpe.rounds import calibrate_rounds
    from mvdhpe.skeleton import COCO17

    session = load_session(office_rgb)
    stature = np.nanmean(straightened_lengths(session.load_gt_poses().joints, list(COCO17))) / NOSE_TO_ANKLE_PER_STATURE
    labels = load_labels(office_rgb / "gt" / "detection_ids.json")
    for (cam, frame), ids in labels.items():
        if cam == "kinect_1" and frame % 2 == 0:
            labels[cam, frame] = np.select([ids == 0, ids == 1], [1, 0], ids)
    cfg = CalibrationConfig(method="rgb", stature_m=float(stature), icp=False, floor=False,
                            tolerance_scale=real_detector_tolerance(session.cameras))  # fmt: skip
    res = calibrate_rounds(session, labels, cfg, reassociate=True)
    assert res.report["scale"]["lengths"] == "nose to ankle, straightened"
    scale = evaluate_cameras(res.cameras, session.load_gt_cameras()).summary()["camera.similarity.scale"]
    assert scale == pytest.approx(1.0, abs=0.006)  # measured 1.0003; 0.981 from the nose-to-ankle distance
