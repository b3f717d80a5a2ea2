"""Calibration self-checks: sessions made wrong on purpose are flagged, a good one passes, and a
failed calibration stops `mvdhpe run` with exit status 3 before any later stage."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from mvdhpe.calibration.calibrate import CalibrationConfig, calibrate
from mvdhpe.calibration.checks import Bound, enforce, expected_depth_residual_mm, expected_scale_error
from mvdhpe.cli import main
from mvdhpe.errors import CalibrationError, CalibrationRejected
from mvdhpe.io.keypoints2d import Detections2D
from mvdhpe.io.labels import load_labels
from mvdhpe.io.session import Session, load_session

NO_RECOVERY = CalibrationConfig(recover=False)


def _copy(src, tmp_path):
    dst = tmp_path / "session"
    shutil.copytree(src, dst)
    return dst


def _scale_depth(root, camera: str, factor: float) -> None:
    for png in sorted((root / camera / "depth").glob("*.png")):
        mm = cv2.imread(str(png), cv2.IMREAD_UNCHANGED).astype(float)
        cv2.imwrite(str(png), np.round(mm * factor).astype(np.uint16))


def _checks(root, labels=None, config=NO_RECOVERY) -> dict:
    session = load_session(root)
    labels = labels if labels is not None else load_labels(root / "gt" / "detection_ids.json")
    return calibrate(session, labels, config).report["checks"]


def _verdict(checks, camera, name):
    return checks["cameras"][camera]["checks"][name]["verdict"]


def test_good_session_passes_every_check(office_small):
    checks = _checks(office_small)
    assert checks["verdict"] == "ok", checks
    cam = checks["cameras"]["kinect_1"]["checks"]
    assert set(cam) >= {"keypoints_in_image", "epipolar_px", "depth_residual", "depth_scale_error",
                        "rotation_gap", "in_front"}  # fmt: skip
    assert set(checks["rig"]["checks"]) >= {"scale_factor_error", "surface_offset_mm", "stature_low_m", "feet_low_m"}
    assert cam["depth_scale_error"]["value"] < 1.0  # measured 0.1
    assert 1.5 < checks["rig"]["checks"]["stature_low_m"]["value"] < 2.0


def test_depth_in_metres_is_flagged(office_small, tmp_path, monkeypatch, capsys):
    root = _copy(office_small, tmp_path)
    for cam in ("kinect_0", "kinect_1", "kinect_2", "kinect_3"):
        _scale_depth(root, cam, 0.001)
    assert main(["run", str(root), "--out", str(tmp_path / "out")]) == 2  # the session check sees it first
    assert "kinect_0" in capsys.readouterr().err
    # and the calibration's own checks, for depth that gets past the session check
    session, read = load_session(office_small), Session.depth_image
    monkeypatch.setattr(Session, "depth_image", lambda self, view, frame: np.round(read(self, view, frame)) / 1000)
    labels = load_labels(office_small / "gt" / "detection_ids.json")
    checks = calibrate(session, labels, NO_RECOVERY).report["checks"]  # the stature scale: must not look fine
    assert checks["verdict"] == "failed"
    assert all(_verdict(checks, c, "depth_coverage") == "failed" for c in checks["cameras"])


def test_one_camera_depth_scaled_is_flagged_on_that_camera(office_small, tmp_path):
    root = _copy(office_small, tmp_path)
    _scale_depth(root, "kinect_2", 1.3)
    checks = _checks(root)
    assert checks["verdict"] == "failed"
    assert _verdict(checks, "kinect_2", "depth_scale_error") == "failed"
    expected = expected_scale_error(load_session(root).camera("kinect_2").color.K[0, 0])
    assert checks["cameras"]["kinect_2"]["checks"]["depth_scale_error"]["value"] * expected == pytest.approx(
        0.3, abs=0.05
    )
    assert _verdict(checks, "kinect_0", "depth_scale_error") == "ok"


def test_keypoints_of_a_larger_image_are_flagged(office_small, tmp_path, capsys):
    root = _copy(office_small, tmp_path)
    for path in root.glob("*/keypoints2d.json"):
        doc = json.loads(path.read_text())
        for ann in doc["annotations"]:
            kp = np.array(ann["keypoints"], float).reshape(-1, 3)
            kp[:, :2] *= 4
            ann["keypoints"] = kp.ravel().tolist()
            ann["bbox"] = [4 * b for b in ann["bbox"]]
        path.write_text(json.dumps(doc))
    assert main(["run", str(root), "--out", str(tmp_path / "out")]) == 2  # the session check sees it first
    assert "outside the 320x180 image" in capsys.readouterr().err
    # and the calibration's own checks, for detections that get past the session check
    session = load_session(office_small)
    det = session.load_keypoints_cached()
    big = {k: v * np.array([4.0, 4.0, 1.0]) for k, v in det.keypoints.items()}
    session = session.with_detections(Detections2D(det.skeleton, big))
    try:
        checks = calibrate(session, load_labels(office_small / "gt" / "detection_ids.json"), NO_RECOVERY)
    except CalibrationError:
        return  # too few keypoints with depth to fix the scale: loud as well
    checks = checks.report["checks"]
    assert checks["verdict"] == "failed"
    assert all(c["checks"]["keypoints_in_image"]["verdict"] == "failed" for c in checks["cameras"].values())


def test_shuffled_labels_of_one_camera_are_flagged(office_small):
    labels = load_labels(office_small / "gt" / "detection_ids.json")
    shuffled = {k: (np.roll(v, 1) if k[0] == "kinect_3" else v) for k, v in labels.items()}
    try:
        checks = _checks(office_small, shuffled)
    except CalibrationError:
        return
    assert checks["verdict"] != "ok"
    assert checks["cameras"]["kinect_3"]["verdict"] != "ok"


def test_enforce_names_camera_check_and_figure():
    checks = {"verdict": "failed", "rig": {"verdict": "ok", "checks": {}},
              "cameras": {"cam_a": {"verdict": "failed", "checks": {
                  "depth_scale_error": {"value": 0.31, "ok": 0.03, "failed": 0.1, "verdict": "failed"}}}}}  # fmt: skip
    with pytest.raises(CalibrationRejected, match=r"camera cam_a: depth_scale_error 0.31 .*hold millimetres"):
        enforce(checks, accept_doubtful=True)  # failed is never accepted
    checks["verdict"] = checks["cameras"]["cam_a"]["verdict"] = "doubtful"
    checks["cameras"]["cam_a"]["checks"]["depth_scale_error"]["verdict"] = "doubtful"
    with pytest.raises(CalibrationRejected, match="--accept-doubtful"):
        enforce(checks)
    enforce(checks, accept_doubtful=True)


def test_every_check_has_advice():
    from mvdhpe.calibration.checks import ADVICE, CAMERA_BOUNDS, RIG_BOUNDS

    assert set(CAMERA_BOUNDS) | set(RIG_BOUNDS) <= set(ADVICE)


def test_bounds_and_expected_depth_noise():
    assert Bound(2.0, 5.0).verdict(1.0) == "ok" and Bound(2.0, 5.0).verdict(3.0) == "doubtful"
    assert Bound(2.0, 5.0).verdict(float("nan")) == "failed"
    assert Bound(0.98, 0.8, upper=False).verdict(0.5) == "failed"
    # farther and smaller images expect larger residuals; 3 m at a 605 px focal: about 44 mm
    assert expected_depth_residual_mm(3.0, 605.0) == pytest.approx(44, abs=2)
    assert expected_depth_residual_mm(6.0, 151.25) > expected_depth_residual_mm(3.0, 605.0)


def test_run_stops_on_a_failed_calibration(office_small, tmp_path, capsys):
    root = _copy(office_small, tmp_path)
    _scale_depth(root, "kinect_1", 1.3)
    out = tmp_path / "out"
    assert main(["run", str(root), "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert "kinect_1" in err and "depth_scale_error" in err and err.count("\n") == 1
    assert "without a sync cable, set synchronised = false" in err  # a synchronised session: the other cause
    assert (out / "associations_appearance.json").is_file()  # earlier results kept
    assert (out / "calibration_rejected.toml").is_file() and not (out / "calibration.toml").exists()
    assert not (out / "poses3d.npz").exists() and not (out / "report.html").exists()
    report = json.loads((out / "calibration_report.json").read_text())
    assert report["checks"]["verdict"] == "failed"
    tried = [t["variant"] for t in report["recovery"]["tried"]]
    assert tried[:3] == ["as configured", "camera kinect_1 registered by PnP", "seed + 1"]


def test_the_sync_hint_is_for_sessions_said_to_be_synchronised_without_given_offsets(office_small):
    from dataclasses import replace

    from mvdhpe.calibration.checks import SYNC_HINT, sync_hint
    from mvdhpe.io.session import load_session

    session = load_session(office_small)
    assert sync_hint(session) == SYNC_HINT
    assert sync_hint(session.shifted({"kinect_1": 2})) == ""  # offsets given or measured
    assert sync_hint(replace(session, synchronised=False)) == ""  # the synchronise stage measured them


def test_report_banner_names_what_is_not_ok():
    from mvdhpe.report import _checks_banner, _checks_table

    entry = {"value": 4.2, "ok": 3.0, "failed": 8.0, "verdict": "doubtful"}
    checks = {"verdict": "doubtful", "rig": {"verdict": "ok", "checks": {}},
              "cameras": {"cam_a": {"verdict": "doubtful", "checks": {"rotation_gap": entry}}}}  # fmt: skip
    banner = _checks_banner({"checks": checks})
    assert 'id="checks-banner"' in banner and "camera cam_a: rotation_gap 4.2 (doubtful; ok &lt;= 3)" in banner
    assert "<td>doubtful</td>" in _checks_table({"checks": checks})
    checks["verdict"] = checks["cameras"]["cam_a"]["verdict"] = entry["verdict"] = "ok"
    assert _checks_banner({"checks": checks}) == ""


def test_recovery_registers_a_camera_whose_pair_pose_is_wrong(office_small, monkeypatch):
    import mvdhpe.calibration.view_graph as vg
    from mvdhpe.camera import Pose
    from mvdhpe.evaluation import evaluate_cameras

    true_pose = vg.relative_pose

    def flipped(corr, *args, **kwargs):  # pair 0-2 (the view graph's first edge here) goes wrong by 90 degrees
        rel = true_pose(corr, *args, **kwargs)
        if (corr.a, corr.b) != (0, 2):
            return rel
        turn = Pose.from_rvec(np.array([0.0, np.pi / 2, 0.0]), np.zeros(3))
        return type(rel)(rel.a, rel.b, turn.compose(rel.pose), rel.inliers, rel.metric, rel.rotation_gap_deg,
                         rel.sampson_px)  # fmt: skip

    monkeypatch.setattr(vg, "relative_pose", flipped)
    session = load_session(office_small)
    res = calibrate(session, load_labels(office_small / "gt" / "detection_ids.json"))
    assert res.report["recovery"]["tried"][0]["verdict"] == "failed"
    assert res.report["recovery"]["kept"] == "camera kinect_2 registered by PnP"
    assert res.report["checks"]["verdict"] == "ok"
    assert evaluate_cameras(res.cameras, session.load_gt_cameras()).summary()["camera.rotation_deg_mean"] < 0.3


def _calibrated(root):
    from mvdhpe.observations import gather_observations

    session = load_session(root)
    labels = load_labels(root / "gt" / "detection_ids.json")
    res = calibrate(session, labels, NO_RECOVERY)
    return gather_observations(session, labels, True), res


def test_a_camera_turned_a_few_degrees_is_flagged_alone(office_small):
    from dataclasses import replace

    from mvdhpe.calibration.checks import check_calibration
    from mvdhpe.camera import Pose

    obs, res = _calibrated(office_small)
    cams = list(res.cameras)
    assert check_calibration(obs, cams, res.report)["verdict"] == "ok"
    c = cams[2]  # turned 8 degrees about its own centre: PnP from the other three puts it back
    turn = Pose.from_rvec(np.radians([0.0, 8.0, 0.0]), np.zeros(3))
    R = turn.R @ c.pose.R
    cams[2] = c.with_pose(replace(c.pose, R=R, t=-R @ c.pose.center))
    checks = check_calibration(obs, cams, res.report)
    entry = checks["cameras"][c.name]["checks"]["pose_from_others_deg"]
    assert entry["verdict"] == "failed" and entry["value"] == pytest.approx(8.0, abs=1.0)
    others = [n for n in checks["cameras"] if n != c.name]
    assert all(_verdict(checks, n, "pose_from_others_deg") == "ok" for n in others), checks
    bones = {n: cam["checks"]["bone_length_gap"]["value"] for n, cam in checks["cameras"].items()}
    assert bones[c.name] > 3 * max(bones[n] for n in others), bones  # its limbs disagree with the others'
    assert all(_verdict(checks, n, "bone_length_gap") == "ok" for n in others), checks


@pytest.mark.parametrize(("metres", "verdict"), [(-1.0, "ok"), (1.0, "failed")])  # 40 %: beyond the median
def test_depth_of_occluders_is_told_from_wrong_depth(office_small, metres, verdict):
    """Depth 1 m in front of 40 % of a camera's keypoints is an occluder (a desk, another person);
    1 m behind them is impossible (the body would be seen) and fails."""
    from mvdhpe.calibration.checks import check_calibration

    obs, res = _calibrated(office_small)
    p = obs.points[:, :, 1]  # (T, P, J, 3) of kinect_1
    hit = np.isfinite(p).all(-1) & (np.random.default_rng(0).random(p.shape[:-1]) < 0.4)
    r = np.linalg.norm(p[hit], axis=-1, keepdims=True)
    p[hit] *= (r + metres) / r
    cam = check_calibration(obs, res.cameras, res.report)["cameras"]["kinect_1"]["checks"]
    assert cam["depth_behind"]["verdict"] == verdict
    assert cam["depth_residual"]["verdict"] == "ok"  # the median sees the other 60 %
    if verdict == "ok":
        assert cam["depth_scale_error"]["verdict"] == "ok" and 0.4 < cam["depth_agreement"]["value"] < 0.7


def test_the_epipolar_figure_is_in_units_of_the_peoples_image_size(office_small):
    """A detector errs in proportion to the person's size in the image, so once people stand taller than
    PRECISION_HEIGHT_PX the figure no longer grows with the resolution (the same rig at 4x and 8x)."""
    from dataclasses import replace

    from mvdhpe.calibration.checks import check_calibration

    obs, res = _calibrated(office_small)

    def epipolar(k: float) -> dict[str, float]:
        cams = [replace(c, color=replace(c.color, K=c.color.K * [[k], [k], [1]], width=c.color.width * k,
                                         height=c.color.height * k)) for c in res.cameras]  # fmt: skip
        checks = check_calibration(replace(obs, cameras=cams, pixels=obs.pixels * k), cams, res.report)
        return {n: cam["checks"]["epipolar_px"]["value"] for n, cam in checks["cameras"].items()}

    small, x4, x8 = epipolar(1), epipolar(4), epipolar(8)
    for name in small:
        assert x8[name] == pytest.approx(x4[name], rel=0.02), (x4, x8)
        assert x4[name] < 3 * small[name] and x8[name] < 6.0  # in pixels it would read 4x and 8x the small figure


def test_a_camera_whose_keypoints_lag_is_told_from_synchronised_ones(rig):
    """Camera 2 sees each moment two frames late: its keypoints of moving people leave the others'
    epipolar lines in proportion to their motion, which no static geometry absorbs."""
    from mvdhpe.calibration.keypoint_lag import camera_lags
    from mvdhpe.observations import observations_from_detections
    from mvdhpe.synth.procedural import walking_people

    rng = np.random.default_rng(4)
    people = walking_people(3, 40, rng=np.random.default_rng(2)).joints  # (T, 3, 17, 3)
    lags = {}
    for late in (0, 2):
        kps, labels = {}, {}
        for t in range(len(people) - late):
            for v, cam in enumerate(rig):
                at = t + late if v == 2 else t
                uv = cam.project(people[at].reshape(-1, 3)).reshape(-1, 17, 2) + rng.normal(0, 1.0, (3, 17, 2))
                kps[(cam.name, t)] = np.concatenate([uv, np.full((3, 17, 1), 0.9)], axis=-1)
                labels[(cam.name, t)] = np.arange(3)
        det = Detections2D("coco17", kps)
        frames = np.arange(1, len(people) - late - 1)
        obs = observations_from_detections(list(rig), frames, det, labels, None, tuple(range(17)))
        lags[late] = camera_lags(obs, rig, det)
    assert (lags[0] < 0.1).all(), lags  # measured 0.002 at most
    assert lags[2][2] > 0.7 and (np.delete(lags[2], 2) < 0.1).all(), lags  # 1.73 (a bound of 0.35), others 0


def test_a_camera_three_frames_late_is_rejected_with_advice_on_synchronisation(office_small):
    session = load_session(office_small)
    late = session.shifted({"kinect_2": 3})  # kinect_2 shows each moment three frames after the others
    gt = load_labels(office_small / "gt" / "detection_ids.json")
    own = {c.name: 3 if c.name == "kinect_2" else 0 for c in session.cameras}
    labels = {(c, f + own[c]): ids for (c, f), ids in gt.items()}  # each camera's own frame f is frame f + 3
    checks = calibrate(late, labels, NO_RECOVERY).report["checks"]
    lag = {c: e["checks"]["keypoint_lag"]["value"] for c, e in checks["cameras"].items()}
    assert lag["kinect_2"] > 0.6 and max(v for c, v in lag.items() if c != "kinect_2") < 0.3, lag  # 1.09, 0.17
    with pytest.raises(CalibrationRejected, match=r"^calibration rejected .*keypoint_lag.*not of the same moments"):
        enforce(checks)
    ok = _checks(office_small)["cameras"]
    assert max(e["checks"]["keypoint_lag"]["value"] for e in ok.values()) < 0.1  # synchronised
