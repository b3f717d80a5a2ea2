import json
import shutil

import numpy as np
import pytest

from conftest import shared
from mvdhpe.cli import main
from mvdhpe.io.calibration import load_calibration
from mvdhpe.poses import load_poses

EVAL_KEYS = {"camera.rotation_deg_mean", "camera.position_mm_mean", "pcp.average", "pcp.per_actor", "mpjpe_mm"}


def test_demo_writes_results_and_scores_well(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--frames", "6"]) == 0
    out = capsys.readouterr().out
    assert "PCP" in out and "MPJPE" in out and "camera rotation error" in out
    poses = load_poses(tmp_path / "d" / "poses3d.npz")
    assert poses.num_frames == 6 and len(load_calibration(tmp_path / "d" / "calibration.toml")) == 4
    assert main(["eval", str(tmp_path / "d"), str(tmp_path / "d" / "session"), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["pcp.average"] > 90.0 and 5.0 < metrics["mpjpe_mm"] < 60.0
    assert metrics["camera.rotation_deg_mean"] < 1.0 and metrics["camera.position_mm_mean"] < 60  # 0.46, 24 measured


def test_demo_is_deterministic(tmp_path):
    main(["-q", "demo", "--out", str(tmp_path / "a"), "--frames", "3"])
    main(["-q", "demo", "--out", str(tmp_path / "b"), "--frames", "3"])
    a, b = (load_poses(tmp_path / d / "poses3d.npz") for d in "ab")
    np.testing.assert_array_equal(a.joints, b.joints)


def test_synth_command_writes_a_session_and_preview(tmp_path, capsys):
    out = tmp_path / "g"
    assert (
        main(["synth", "--preset", "garage", "--frames", "2", "--size", "small", "--out", str(out), "--preview"]) == 0
    )
    assert (out / "preview" / "top_view.png").is_file() and (out / "cameras.toml").is_file()
    assert main(["synth", "--preset", "garage", "--frames", "2", "--size", "small", "--out", str(out)]) == 2
    assert "already holds a session" in capsys.readouterr().err
    assert main(["synth", "--preset", "gym", "--out", str(tmp_path / "x")]) == 2
    assert "unknown preset" in capsys.readouterr().err
    assert main(["bench", "association", "--session", str(out), "--json"]) == 0
    scores = json.loads(capsys.readouterr().out)
    assert {"matching.f1", "matching.precision", "matching.recall", "tracking.id_switches"} <= set(scores)
    assert 0.0 <= scores["matching.f1"] <= 1.0 and scores["rgb.matching.f1"] <= 1.0


def test_user_errors_exit_2_with_a_message(tmp_path, capsys):
    assert main(["info", str(tmp_path / "missing")]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    (tmp_path / "cameras.toml").write_text("[cam_0]\nname='x'\n")
    assert main(["info", str(tmp_path)]) == 2
    assert "missing key 'size'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["frobnicate"])
    assert exc.value.code == 2


def test_info_on_a_session(tmp_path, capsys, rng):
    from test_session import write

    write(tmp_path / "s", rng)
    assert main(["info", str(tmp_path / "s"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["kind"] == "session" and info["frames"] == 3 and len(info["cameras"]) == 2
    assert info["cameras"][0]["depth"] and info["gt_cameras"] and info["gt_poses"] and info["persons"] == 2
    assert main(["info", str(tmp_path / "s"), "--check"]) == 0
    assert "all 12 images read" in capsys.readouterr().out
    (tmp_path / "s" / "cam1" / "color" / "000002.png").write_bytes(b"broken")
    assert main(["info", str(tmp_path / "s"), "--check"]) == 2
    assert "is not a readable image" in capsys.readouterr().err


def test_info_and_eval_on_shelf(capsys):
    root = shared("shelf")
    assert main(["info", str(root)]) == 0
    out = capsys.readouterr().out
    assert "cameras: 5" in out and "frames:  301" in out and "3D poses yes" in out
    assert main(["eval", str(root), str(root), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert EVAL_KEYS <= set(metrics)
    assert metrics["pcp.average"] == 100.0 and metrics["mpjpe_mm"] == pytest.approx(0.0, abs=1e-9)
    assert metrics["camera.rotation_deg_mean"] == pytest.approx(0.0, abs=1e-9)


def test_info_on_panoptic_lists_kinect_cameras(capsys):
    assert main(["info", str(shared("panoptic", "160906_band1"))]) == 0
    out = capsys.readouterr().out
    assert "10 kinect-color" in out and all(f"50_{i:02d}" in out for i in range(1, 11))
    assert "frames:  20" in out


def test_calibrate_command_recovers_the_simulated_cameras(office_small, tmp_path, capsys):
    out = tmp_path / "c"
    labels = office_small / "gt" / "detection_ids.json"
    assert main(["calibrate", str(office_small), "--out", str(out), "--labels", str(labels)]) == 0
    printed = capsys.readouterr().out
    assert "reproj. RMS px" in printed and "vs ground truth" in printed
    cams = load_calibration(out / "calibration.toml")
    assert [c.name for c in cams] == ["kinect_0", "kinect_1", "kinect_2", "kinect_3"]
    report = json.loads((out / "calibration_report.json").read_text())
    assert report["ground_truth"]["camera.rotation_deg_mean"] < 0.3  # measured 0.11
    assert report["ground_truth"]["camera.position_mm_mean"] < 40  # measured 13
    assert set(report["cameras"]["kinect_1"]) >= {"observations", "reprojection_rms_px", "depth_residual_mm"}
    assert report["world"]["frame"].startswith("floor")
    gt_height = load_calibration(office_small / "gt" / "calibration.toml")[0].center[2]
    assert cams[0].center[2] == pytest.approx(gt_height, abs=0.05)  # z up, floor at 0
    np.testing.assert_allclose(cams[0].center[:2], 0.0, atol=1e-9)  # origin under camera 0


def test_calibrate_command_takes_the_sessions_stature_as_run_does(office_rgb, tmp_path):
    import shutil

    session = shutil.copytree(office_rgb, tmp_path / "s")
    text = (session / "cameras.toml").read_text()
    (session / "cameras.toml").write_text(text.replace("[metadata]\n", "[metadata]\nstature_m = 1.9\n"))
    labels = office_rgb / "gt" / "detection_ids.json"
    assert main(["-q", "calibrate", str(session), "--out", str(tmp_path / "c"), "--labels", str(labels),
                 "--accept-doubtful"]) == 0  # fmt: skip
    report = json.loads((tmp_path / "c" / "calibration_report.json").read_text())
    assert report["scale"]["source"] == "given stature 1.9 m"


def test_calibrate_command_errors(office_small, tmp_path, capsys):
    out = str(tmp_path / "c")
    assert main(["calibrate", str(office_small), "--out", out, "--labels", str(tmp_path / "none.json")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text("[1, 2")
    assert main(["calibrate", str(office_small), "--out", out, "--labels", str(tmp_path / "bad.json")]) == 2
    assert "not a detection label file" in capsys.readouterr().err
    (tmp_path / "nobody.json").write_text(json.dumps({"kinect_0": {"0": [-1]}}))
    assert main(["calibrate", str(office_small), "--out", out, "--labels", str(tmp_path / "nobody.json")]) == 2
    assert "no labelled person" in capsys.readouterr().err
    assert not (tmp_path / "c" / "calibration.toml").exists()  # nothing half-written


def test_calibrate_second_round_reports_both_rounds(office_small, tmp_path):
    labels = office_small / "gt" / "detection_ids.json"
    out = tmp_path / "r"
    assert main(["-q", "calibrate", str(office_small), "--out", str(out), "--labels", str(labels), "--reassociate",
                 "--no-icp"]) == 0  # fmt: skip
    report = json.loads((out / "calibration_report.json").read_text())
    assert report["rounds"]["kept"] in (1, 2) and len(report["rounds"]["keypoint_error_px"]) == 2
    assert report["ground_truth"]["camera.rotation_deg_mean"] < 0.3


def test_associate_with_known_cameras_tracks_people(office_small, tmp_path, capsys):
    from mvdhpe.association.session import AssociationResult, score
    from mvdhpe.io.labels import load_labels
    from mvdhpe.io.session import load_session

    out = tmp_path / "a"
    calib = office_small / "gt" / "calibration.toml"
    assert main(["associate", str(office_small), "--out", str(out), "--calibration", str(calib)]) == 0
    assert "tracks" in capsys.readouterr().out
    labels = load_labels(out / "associations.json")
    scores = score(load_session(office_small), AssociationResult(labels, 1.0, 1.0))
    assert scores["matching.f1"] > 0.95 and scores["matching.precision"] > 0.97  # measured 0.989 / 0.989
    assert scores["tracking.id_switches"] <= 2


def test_reconstruct_command_writes_poses(office_small, tmp_path, capsys):
    out = tmp_path / "p"
    gt = office_small / "gt"
    assert main(["reconstruct", str(office_small), "--calibration", str(gt / "calibration.toml"), "--out", str(out),
                 "--labels", str(gt / "detection_ids.json")]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "PCP" in printed
    poses = load_poses(out / "poses3d.npz")
    assert poses.num_frames == 24 and poses.views is not None
    assert main(["eval", str(out / "poses3d.npz"), str(office_small), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["pcp.average"] > 93 and metrics["mpjpe_mm"] < 60  # measured 99.4 %, 29.5 mm (24 small frames)
    assert main(["reconstruct", str(office_small), "--calibration", str(gt / "calibration.toml"), "--out",
                 str(tmp_path / "ps"), "--labels", str(gt / "detection_ids.json"), "--pictorial"]) == 0  # fmt: skip
    capsys.readouterr()
    assert main(["eval", str(tmp_path / "ps" / "poses3d.npz"), str(office_small), "--json"]) == 0
    chosen = json.loads(capsys.readouterr().out)
    assert chosen["pcp.average"] > 93 and chosen["mpjpe_mm"] < metrics["mpjpe_mm"]  # measured 27.8 mm


def test_run_resumes_and_reruns_what_changed(office_small, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(office_small), "--out", str(out)]) == 0
    first = capsys.readouterr().out
    assert "skipped" not in first and "PCP" in first
    for name in ("associations.json", "calibration.toml", "poses3d.npz", "metrics.json", "stages.json",
                 "keypoints2d.json", "trc/person_0.trc"):  # fmt: skip
        assert (out / name).is_file()
    assert "detect" not in first  # the session brings its own detections
    calib = (out / "calibration.toml").read_bytes()
    assert main(["run", str(office_small), "--out", str(out)]) == 0
    assert capsys.readouterr().out.count("up to date, skipped") == 7
    assert main(["run", str(office_small), "--out", str(out), "--from", "reconstruct"]) == 0
    again = capsys.readouterr().out
    assert again.count("up to date, skipped") == 3 and (out / "calibration.toml").read_bytes() == calib
    (out / "associations.json").unlink()  # a lost result is recomputed; identical, so nothing after reruns
    assert main(["run", str(office_small), "--out", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert sum("up to date, skipped" in line for line in lines) == 6
    assert not any(line.strip().startswith("reassociate") and "skipped" in line for line in lines)
    assert main(["run", str(office_small), "--out", str(out), "--from", "nowhere"]) == 2
    assert "unknown stage" in capsys.readouterr().err


def test_a_changed_setting_reruns_its_stage_and_the_later_ones(office_small, office_run, tmp_path, capsys):
    out = shutil.copytree(office_run, tmp_path / "run")
    config = tmp_path / "mvdhpe.toml"
    config.write_text('[reconstruct]\nmode = "naive"\n')
    capsys.readouterr()
    assert main(["run", str(office_small), "--out", str(out), "--config", str(config)]) == 0
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()[1:] if line.startswith("  ")}
    assert all("skipped" in lines[s] for s in ("associate", "calibrate", "reassociate"))
    assert not any("skipped" in lines[s] for s in ("reconstruct", "export", "evaluate"))


def test_run_on_a_session_where_nobody_was_detected(office_small, tmp_path, capsys):
    import shutil

    empty = tmp_path / "empty"
    shutil.copytree(office_small, empty)
    for f in empty.glob("*/keypoints2d.json"):
        doc = json.loads(f.read_text())
        f.write_text(json.dumps({**doc, "annotations": []}))
    assert main(["run", str(empty), "--out", str(tmp_path / "r")]) == 2
    assert "found nobody" in capsys.readouterr().err
    assert (tmp_path / "r" / "associations_appearance.json").is_file()  # earlier results kept
    assert not (tmp_path / "r" / "calibration.toml").exists()


def test_run_names_a_missing_camera_folder_and_a_truncated_frame(office_small, tmp_path, capsys):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(office_small, broken)
    shutil.rmtree(broken / "kinect_2")
    assert main(["run", str(broken), "--out", str(tmp_path / "r1")]) == 2
    assert "no frames in kinect_2/color/" in capsys.readouterr().err
    shutil.rmtree(broken)
    shutil.copytree(office_small, broken)
    frame = broken / "kinect_1" / "color" / "000003.jpg"
    frame.write_bytes(frame.read_bytes()[:500])
    assert main(["run", str(broken), "--out", str(tmp_path / "r2")]) == 2
    assert f"{frame} is truncated" in capsys.readouterr().err


def test_calibrate_a_session_without_detections(office_small, tmp_path, capsys):
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(office_small, bare)
    for f in bare.glob("*/keypoints2d.json"):
        f.unlink()
    labels = office_small / "gt" / "detection_ids.json"
    assert main(["calibrate", str(bare), "--out", str(tmp_path / "c"), "--labels", str(labels)]) == 2
    assert "no 2D detections" in capsys.readouterr().err


def test_run_on_a_one_camera_session_says_what_is_wrong(office_small, tmp_path, capsys):
    import shutil

    one = tmp_path / "one"
    shutil.copytree(office_small, one)
    text = (one / "cameras.toml").read_text()
    (one / "cameras.toml").write_text(text[: text.index("[cam_1]")] + text[text.index("[metadata]") :])
    for name in ("kinect_1", "kinect_2", "kinect_3"):
        shutil.rmtree(one / name)
    shutil.rmtree(one / "gt")
    assert main(["run", str(one), "--out", str(tmp_path / "r")]) == 2
    assert "calibration needs two or more" in capsys.readouterr().err
    assert (tmp_path / "r" / "associations_appearance.json").is_file()  # the stage before is kept


def test_bench_reconstruction_on_a_session(office_small, capsys):
    labels = office_small / "gt" / "detection_ids.json"
    args = ["bench", "reconstruction", "--session", str(office_small), "--labels", str(labels), "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"pcp.average", "pcp.per_actor", "mpjpe_mm", "gt_cameras.pcp.average", "gt_cameras.mpjpe_mm"} <= set(out)
    assert out["gt_cameras.pcp.average"] > 90 and out["pcp.average"] > 90  # measured 94.7 and 94.5


def test_bench_association_chain_calibrates_from_appearance(office_small, capsys):
    assert main(["bench", "association", "--session", str(office_small), "--chain", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    # cameras calibrated from the appearance labels make the geometric association better (measured 0.984
    # from both, against 0.974 / 0.956 for the 3D / RGB descriptors on this small, low-resolution session)
    assert out["chain.matching.f1"] > 0.98 and out["rgb.chain.matching.f1"] > 0.98
    assert out["chain.matching.f1"] > out["matching.f1"]
    assert out["chain.calibrate_seconds"] > 0


def test_run_on_a_two_camera_session_scores_without_alignment(tmp_path, capsys):
    """Two cameras give no similarity alignment (it needs three centres): the scores are printed without.
    Rerun with the offline steps (depth from the tracks, gaps filled), it scores higher, and higher again
    with the skeleton fit."""
    session = tmp_path / "two"
    assert main(["-q", "synth", "--preset", "office", "--cameras", "2", "--frames", "20", "--size", "small",
                 "--out", str(session)]) == 0  # fmt: skip
    assert main(["run", str(session), "--out", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "no similarity alignment with fewer than 3 cameras" in out
    assert "poses (metric): PCP" in out
    rerun = tmp_path / "offline.toml"
    rerun.write_text("[reconstruct]\ntrack_gap = 15\nfill_gaps = 15\n")
    before = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert main(["run", str(session), "--out", str(tmp_path / "r"), "--config", str(rerun)]) == 0
    after = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert after["pcp.average"] >= before["pcp.average"] + 3.0, (before, after)  # measured 87.6 -> 95.1 %
    assert after["mpjpe_mm"] <= before["mpjpe_mm"] - 20.0, (before, after)  # 125 -> 69 mm
    rerun.write_text("[reconstruct]\ntrack_gap = 15\nfill_gaps = 15\nskeleton_fit = true\n")
    assert main(["run", str(session), "--out", str(tmp_path / "r"), "--config", str(rerun)]) == 0
    fitted = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert fitted["pcp.average"] >= after["pcp.average"] + 1.0, (after, fitted)  # measured 95.1 -> 97.5 %
    assert fitted["mpjpe_mm"] <= after["mpjpe_mm"] - 8.0, (after, fitted)  # 69 -> 54 mm
