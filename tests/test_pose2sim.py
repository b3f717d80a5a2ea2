"""Pose2Sim trials in and out: videos, OpenPose-format HALPE_26 JSON and Calib.toml in; Calib and pose-3d TRC out."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
import tomli_w

from mvdhpe.cli import main
from mvdhpe.errors import DataError, InputError
from mvdhpe.io.calibration import load_calibration
from mvdhpe.io.pose2sim import EXPORTED_CALIBRATION, export_trial, import_trial
from mvdhpe.io.session import load_session
from mvdhpe.io.trc import read_trc
from mvdhpe.poses import load_poses
from mvdhpe.rigid import rotation_angle_deg

#: The markers of Pose2Sim's HALPE_26 OpenSim setup (its Markers_Halpe26.xml).
POSE2SIM_HALPE26 = {"Nose", "Head", "Neck", "LShoulder", "RShoulder", "LElbow", "RElbow", "LWrist", "RWrist", "Hip",
                    "LHip", "RHip", "LKnee", "RKnee", "LAnkle", "RAnkle", "LBigToe", "LSmallToe", "LHeel", "RBigToe",
                    "RSmallToe", "RHeel"}  # fmt: skip


def write_video(path, frames_bgr, fps=30.0):
    h, w = frames_bgr[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert writer.isOpened(), "OpenCV cannot write MJPG here"
    for img in frames_bgr:
        writer.write(img)
    writer.release()


def pose2sim_calib(cameras) -> str:
    """A Calib.toml as Pose2Sim writes it: [cam_01] ..., float sizes, four distortions, no extra keys."""
    doc = {}
    for i, c in enumerate(cameras):
        doc[f"cam_{i + 1:02d}"] = {"name": f"cam_{i + 1:02d}", "size": [float(c.color.width), float(c.color.height)],
                                   "matrix": c.color.K.tolist(), "distortions": c.color.dist[:4].tolist(),
                                   "rotation": c.pose.rvec.tolist(), "translation": c.pose.t.tolist(),
                                   "fisheye": False}  # fmt: skip
    doc["metadata"] = {"adjusted": False, "error": 0.0}
    return tomli_w.dumps(doc)


def make_trial(session_dir, trial, videos=True):
    """A Pose2Sim trial from a colour-only session: videos/camNN.avi, pose/camNN_json/camNN_<frame>.json
    (HALPE_26, 78 values per person), calibration/Calib.toml (true cameras) and Config.toml."""
    session = load_session(session_dir)
    det = session.load_keypoints().to_skeleton("halpe26")
    truth = load_calibration(session_dir / "gt" / "calibration.toml")
    for i, cam in enumerate(session.cameras):
        name = f"cam{i + 1:02d}"
        if videos:
            (trial / "videos").mkdir(parents=True, exist_ok=True)
            frames = [cv2.cvtColor(session.color_image(cam.name, f), cv2.COLOR_RGB2BGR) for f in session.frames]
            write_video(trial / "videos" / f"{name}.avi", frames)
        folder = trial / "pose" / f"{name}_json"
        folder.mkdir(parents=True)
        for f in session.frames:
            kp = np.nan_to_num(det.get(cam.name, f), nan=0.0)
            people = [{"person_id": [-1], "pose_keypoints_2d": p.reshape(-1).tolist()} for p in kp]
            (folder / f"{name}_{f:06d}.json").write_text(json.dumps({"version": 1.3, "people": people}))
    (trial / "calibration").mkdir()
    (trial / "calibration" / "Calib.toml").write_text(pose2sim_calib(truth))
    config = {"project": {"multi_person": True, "participant_height": [1.75, 1.6], "frame_rate": 30},
              "pose": {"pose_model": "Body_with_feet"}}  # fmt: skip
    (trial / "Config.toml").write_text(tomli_w.dumps(config))
    return trial


@pytest.fixture(scope="module")
def trial(office_rgb, tmp_path_factory):
    return make_trial(office_rgb, tmp_path_factory.mktemp("p2s") / "Trial_1")


def test_a_trial_becomes_a_session_with_its_videos_keypoints_and_intrinsics(office_rgb, trial, tmp_path):
    lines = import_trial(trial, tmp_path / "s")
    session = load_session(tmp_path / "s")
    assert [c.name for c in session.cameras] == ["cam01", "cam02", "cam03", "cam04"]
    assert session.frames == load_session(office_rgb).frames and session.stature_m == pytest.approx(1.675)
    assert (tmp_path / "s" / "cam02" / "color.avi").stat().st_nlink == 2  # a hard link, not a copy
    det = session.load_keypoints()
    assert det.skeleton == "halpe26" and "halpe26" in lines[1]
    ref = load_session(office_rgb).load_keypoints()
    np.testing.assert_allclose(det.get("cam03", 5)[..., :17, :2], ref.get("kinect_2", 5)[..., :2], atol=1e-9)


def test_round_trip_with_the_trials_calibration_writes_pose2sims_layout(trial, tmp_path):
    osim = pytest.importorskip("opensim", reason="OpenSim's Python package is not installed")
    calib = trial / "calibration" / "Calib.toml"
    assert main(["-q", "import", str(tmp_path / "s"), str(trial)]) == 0
    assert main(["-q", "run", str(tmp_path / "s"), "--out", str(tmp_path / "r"), "--calibration", str(calib)]) == 0
    report = json.loads((tmp_path / "r" / "calibration_report.json").read_text())
    assert report["given"]["matched"] == "by order" and report["checks"]["verdict"] == "ok"
    assert main(["-q", "export", str(tmp_path / "r"), "--pose2sim", str(trial)]) == 0
    ours = {c.name: c for c in load_calibration(trial / "calibration" / EXPORTED_CALIBRATION)}
    for name, theirs in zip(ours, load_calibration(calib), strict=True):
        assert rotation_angle_deg(ours[name].pose.R, theirs.pose.R) < 1e-6
    poses = load_poses(tmp_path / "r" / "poses3d.npz")
    files = sorted((trial / "pose-3d").glob("*.trc"))
    assert [f.name.split("_")[2] for f in files] == [f"P{n}" for n in range(len(poses.person_ids()))]
    assert files[0].name.startswith("Trial_1_P0_") and files[0].name.endswith(f"{int(poses.frames[0])}-23.trc")
    markers, times, xyz = read_trc(files[0])
    assert POSE2SIM_HALPE26 <= set(markers) and times[0] == pytest.approx(poses.frames[0] / 30)
    assert files[0].read_text().splitlines()[3].endswith("RHeel\t\t\t")  # what Pose2Sim's augmenter looks for
    placed = np.isfinite(xyz).all(axis=-1).any(axis=0)  # gaps filled as Pose2Sim fills its own
    assert np.isfinite(xyz[:, placed]).all() and placed[markers.index("RAnkle")] and not placed[markers.index("LHeel")]
    table = osim.TimeSeriesTableVec3(str(files[0]))
    assert POSE2SIM_HALPE26 <= set(table.getColumnLabels())


def test_a_trial_without_intrinsics_or_with_a_camera_lacking_keypoints_is_refused(office_rgb, tmp_path):
    bare = make_trial(office_rgb, tmp_path / "T")
    (bare / "calibration" / "Calib.toml").unlink()
    with pytest.raises(DataError, match="intrinsics"):
        import_trial(bare, tmp_path / "s")
    (bare / "calibration" / "Calib.toml").write_text(pose2sim_calib(load_calibration(
        office_rgb / "gt" / "calibration.toml")))  # fmt: skip
    for f in (bare / "pose" / "cam04_json").iterdir():
        f.unlink()
    (bare / "pose" / "cam04_json").rmdir()
    with pytest.raises(DataError, match=r"\['cam04'\] have a video but no pose"):
        import_trial(bare, tmp_path / "s")
    assert not (tmp_path / "s").exists()


def test_export_refuses_what_would_mislead_pose2sim_and_writes_nothing_then(trial, tmp_path):
    assert main(["-q", "import", str(tmp_path / "s"), str(trial)]) == 0
    calib = trial / "calibration" / "Calib.toml"
    assert main(["-q", "run", str(tmp_path / "s"), "--out", str(tmp_path / "r"), "--calibration", str(calib)]) == 0
    with pytest.raises(DataError, match="not a Pose2Sim trial"):
        export_trial(tmp_path / "r", tmp_path / "s")  # the session, not the trial
    with pytest.raises(DataError, match="give the --out folder of mvdhpe run"):
        export_trial(tmp_path / "s", trial)
    copy = tmp_path / "T"
    shutil.copytree(trial, copy, ignore=shutil.ignore_patterns("pose-3d", EXPORTED_CALIBRATION))
    (copy / "pose-3d").mkdir()
    (copy / "pose-3d" / "T_0-23.trc").write_text("Pose2Sim's own triangulation")
    with pytest.raises(DataError, match="already holds T_0-23.trc.*--overwrite"):
        export_trial(tmp_path / "r", copy)
    with pytest.raises(InputError, match="fps must be positive"):
        export_trial(tmp_path / "r", copy, fps=0, overwrite=True)
    assert not (copy / "calibration" / EXPORTED_CALIBRATION).exists()  # nothing written by the refusals
    written = export_trial(tmp_path / "r", copy, overwrite=True)
    assert sorted(p.name for p in (copy / "pose-3d").iterdir()) == sorted(p.name for p in written[:-1])
    assert main(["-q", "import", str(trial), str(tmp_path / "s2")]) == 2  # the arguments swapped: named
