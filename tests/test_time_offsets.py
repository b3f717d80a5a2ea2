"""Time offsets of unsynchronised cameras: the estimator on projected gait, the session on one clock,
the simulator's offsets, and ``mvdhpe run`` on a session recorded without a sync cable."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from mvdhpe.cli import main
from mvdhpe.errors import DataError, InputError
from mvdhpe.io.keypoints2d import Detections2D
from mvdhpe.io.session import load_session
from mvdhpe.synth.generate import _at_times
from mvdhpe.synth.motion import load_clips, place_people
from mvdhpe.synth.procedural import ring_rig
from mvdhpe.time_offsets import PairLag, estimate_time_offsets, second_window, solve_offsets, with_drift

FPS = 30.0


def _walkers(n_frames: int, people: int = 4, seed: int = 3) -> np.ndarray:
    """(T, K, 17, 3) procedural gait of ``people`` walkers in a 4 x 4 m area."""
    rng = np.random.default_rng(seed)
    return place_people(load_clips(None), np.full(people, 1.75), n_frames, FPS, (-2.0, 2.0, -2.0, 2.0), rng)


def _observed(tracks: np.ndarray, cams, offsets, n_frames: int, first: int, noise_px: float, seed: int = 0,
              drift=None):  # fmt: skip
    """Detections and true labels of ``cams`` whose frame k is taken at time k + offset + drift * k (tracks
    start at ``first``)."""
    rng = np.random.default_rng(seed)
    kps, labels = {}, {}
    for cam, off, rate in zip(cams, offsets, drift or [0.0] * len(cams), strict=True):
        poses = _at_times(tracks, np.arange(n_frames) * (1 + rate) + off - first)
        for k, joints in enumerate(poses):
            px = cam.project(joints.reshape(-1, 3)).reshape(len(joints), 17, 2) + rng.normal(0, noise_px, (1, 17, 2))
            kps[(cam.name, k)] = np.concatenate([px, np.ones((len(joints), 17, 1))], axis=-1)
            labels[(cam.name, k)] = np.arange(len(joints))
    return Detections2D("coco17", kps), labels


def test_offsets_of_walking_people_are_found_within_a_fifth_of_a_frame():
    cams = ring_rig(4, rng=np.random.default_rng(7))
    true = [0.0, -7.0, 3.0, 12.4]
    det, labels = _observed(_walkers(140), cams, true, 110, -10, noise_px=1.0)
    res = estimate_time_offsets(det, labels, cams, range(110), FPS, max_lag=20)
    est = [res.offsets[c.name] for c in cams]
    assert np.abs(np.subtract(est, true)).max() < 0.2, est
    assert max(res.disagreement.values()) < 0.5
    doc = res.to_json()
    assert doc["applied_frames"] == {"kinect_0": 0, "kinect_1": -7, "kinect_2": 3, "kinect_3": 12}
    assert doc["offsets_s"]["kinect_3"] == pytest.approx(est[3] / FPS)


def test_camera_pairs_measured_in_worker_processes_give_the_offsets_of_one_process():
    cams = ring_rig(3, rng=np.random.default_rng(7))
    det, labels = _observed(_walkers(90), cams, [0.0, -3.0, 2.5], 70, -10, noise_px=1.0)
    one, two = (estimate_time_offsets(det, labels, cams, range(70), FPS, max_lag=6, workers=n) for n in (1, 2))
    assert one.to_json() == two.to_json() and len(one.pairs) == 3
    assert one.offsets["kinect_2"] == pytest.approx(2.5, abs=0.2)


def test_clocks_that_drift_apart_are_measured_in_a_second_window(caplog):
    """Camera kinect_2's clock gains 4 frames per 1000 (exaggerated, so that 400 frames show it): the
    offsets of two windows on either side give the drift and the offsets of the recording's middle."""
    cams = ring_rig(3, rng=np.random.default_rng(7))
    names, n = [c.name for c in cams], 400
    det, labels = _observed(_walkers(n + 40), cams, [0.0, -4.0, 6.0], n, -20, noise_px=1.0, drift=[0, 0, 0.004])
    first = list(range(120))
    later = second_window(det, names, range(n), 120, first)
    assert later[0] >= 260 and len(later) == 120  # in the outer half of the frames after the first window
    assert second_window(det, names, range(300), 120, first) is None  # shorter than three windows
    a, b = (estimate_time_offsets(det, labels, cams, w, FPS, max_lag=12) for w in (first, later))
    with caplog.at_level(logging.WARNING, logger="mvdhpe.time_offsets"):
        res = with_drift(a, b, range(n))
    assert res.offsets["kinect_2"] == pytest.approx(6.0 + 0.004 * 199.5, abs=0.2)
    assert res.offsets["kinect_1"] == pytest.approx(-4.0, abs=0.2)
    assert res.drift["kinect_2"] == pytest.approx(0.004, abs=0.001) and abs(res.drift["kinect_1"]) < 0.001
    assert "kinect_2 drifts" in caplog.text and "kinect_1 drifts" not in caplog.text  # 0.8 frames off at the ends
    doc = res.to_json()
    assert doc["second_window"] == [later[0], later[-1]] and doc["drift_frames_per_1000"]["kinect_2"] > 3.0


def test_people_standing_still_give_a_clear_error_naming_the_camera():
    cams = ring_rig(3, rng=np.random.default_rng(7))
    still = np.broadcast_to(_walkers(1)[:1], (80, 4, 17, 3))
    det, labels = _observed(still, cams, [0.0, 2.0, -3.0], 60, -5, noise_px=1.0)
    with pytest.raises(DataError, match="kinect_1.*people moving|kinect_2.*people moving"):
        estimate_time_offsets(det, labels, cams, range(60), FPS, max_lag=10)


def test_a_camera_without_enough_matches_is_told_from_one_where_nobody_moves():
    flat = PairLag("a", "b", 1.0, 2000, 0.01, {})  # measured, but its cost does not change with the lag
    with pytest.raises(DataError, match=r"with b shows people moving.*c matched too few keypoints"):
        solve_offsets(["a", "b", "c"], [flat])


def test_a_pair_that_disagrees_with_the_others_counts_little():
    names = ["a", "b", "c"]
    pairs = [PairLag("a", "b", 4.0, 2000, 1.0, {}), PairLag("b", "c", -2.0, 2000, 1.0, {}),
             PairLag("a", "c", 2.0, 2000, 1.0, {}), PairLag("a", "c", 9.0, 300, 0.3, {})]  # fmt: skip
    offsets, gap = solve_offsets(names, pairs)
    assert offsets == pytest.approx({"a": 0.0, "b": -4.0, "c": -2.0}, abs=0.1)
    assert gap["a"] < 0.5 and gap["c"] < 0.5  # the median pair agrees


def _unsynchronised(root, offsets=(0, 2, -1)):
    """A tiny 3-camera session whose cameras started ``offsets`` frames after the first (clean detector)."""
    args = ["-q", "synth", "--preset", "garage", "--cameras", "3", "--people", "2", "--frames", "12", "--size", "small",
            "--detector", "clean", "--time-offsets", ",".join(map(str, offsets)), "--out", str(root)]  # fmt: skip
    assert main(args) == 0
    return root


def test_a_simulated_unsynchronised_session_reads_right_on_one_clock(tmp_path):
    session = load_session(_unsynchronised(tmp_path / "s"))
    assert not session.synchronised
    true = session.load_gt_time_offsets()
    assert true == {"kinect_0": 0.0, "kinect_1": 2.0, "kinect_2": -1.0}
    one_clock = session.shifted(true)
    assert one_clock.frames == tuple(range(2, 11))  # t with 0 <= t - offset < 12 for every camera
    assert one_clock.color_files["kinect_1"][5] == session.color_files["kinect_1"][3]
    assert one_clock.depth_files["kinect_2"][5] == session.depth_files["kinect_2"][6]
    gt, cams = session.load_gt_poses(), {c.name: c for c in session.load_gt_cameras()}

    def pixel_error(s, name: str) -> float:
        """Median distance (px) of the camera's detections to the nearest true person projected at that frame."""
        errs = []
        for t in one_clock.frames:
            px = cams[name].project(gt.joints[list(gt.frames).index(t)].reshape(-1, 3)).reshape(-1, 17, 2)
            errs += [
                np.nanmin(np.nanmean(np.linalg.norm(px - k[None, :, :2], axis=-1), axis=1))
                for k in s.load_keypoints_cached().get(name, t)
            ]
        return float(np.nanmedian(errs))

    for name in cams:  # on one clock every camera sees the true pose of that moment; unshifted it does not
        assert pixel_error(one_clock, name) < 1.0
    assert pixel_error(session, "kinect_1") > 2.0


def test_offsets_for_unknown_cameras_or_leaving_no_frame_are_refused(tmp_path):
    session = load_session(_unsynchronised(tmp_path / "s"))
    with pytest.raises(InputError, match="cameras \\['nope'\\]"):
        session.shifted({"nope": 1.0})
    with pytest.raises(InputError, match="no moment"):
        session.shifted({"kinect_1": 40.0})


def test_synth_refuses_offsets_that_do_not_fit_the_rig(tmp_path, capsys):
    assert main(["synth", "--preset", "garage", "--frames", "5", "--size", "small", "--time-offsets", "0,1",
                 "--out", str(tmp_path / "s")]) == 2  # fmt: skip
    assert "one finite number per camera (4)" in capsys.readouterr().err
    assert not (tmp_path / "s" / "cameras.toml").exists()


@pytest.fixture(scope="module")
def unsynchronised_run(tmp_path_factory):
    """``mvdhpe run`` on garage cameras started 4 frames early, 2.5 and 6 frames late."""
    root = tmp_path_factory.mktemp("unsync")
    session = root / "s"
    args = ["-q", "synth", "--preset", "garage", "--cameras", "4", "--frames", "90", "--size", "small",
            "--time-offsets", "0,-4,2.5,6", "--out", str(session)]  # fmt: skip
    assert main(args) == 0
    (root / "mvdhpe.toml").write_text("[synchronise]\nmax_offset_s = 0.5\n")
    out = root / "r"
    assert main(["-q", "run", str(session), "--out", str(out), "--config", str(root / "mvdhpe.toml")]) == 0
    return session, out


def test_run_finds_the_offsets_and_reconstructs_on_the_first_cameras_clock(unsynchronised_run):
    session, out = unsynchronised_run
    offsets = json.loads((out / "time_offsets.json").read_text())
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["time_offsets"]["max"] < 0.5, offsets["offsets_frames"]
    assert {k: v for k, v in offsets["applied_frames"].items() if k != "kinect_2"} == {
        "kinect_0": 0, "kinect_1": -4, "kinect_3": 6}  # fmt: skip
    assert json.loads((out / "calibration_report.json").read_text())["time_offsets"] == offsets
    assert metrics["camera.rotation_deg_mean"] < 1.0 and metrics["pcp.average"] > 95  # on the frames every camera saw
    poses = np.load(out / "poses3d.npz")
    assert poses["frames"].min() >= 6 and poses["frames"].max() <= 89 - 4  # frames every camera saw


def test_info_says_which_clock_and_that_results_are_estimates(unsynchronised_run, capsys):
    session, out = unsynchronised_run
    assert main(["info", str(session)]) == 0 and main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "clock: unsynchronised" in text and "estimated: cameras yes, 3D poses yes" in text


def test_a_synchronised_session_has_no_synchronise_stage(office_small, office_run):
    assert load_session(office_small).synchronised
    assert not (office_run / "time_offsets.json").exists()
    assert "synchronise" not in json.loads((office_run / "stages.json").read_text())


def test_offsets_given_in_cameras_toml_are_applied_when_the_session_is_read(tmp_path):
    root = _unsynchronised(tmp_path / "s")
    own = load_session(root).load_keypoints()  # each camera's frames as recorded
    text = (root / "cameras.toml").read_text()
    (root / "cameras.toml").write_text(
        text.replace("[metadata]\n", "[metadata]\ntime_offsets = { kinect_1 = 2, kinect_2 = -1.2 }\n")
    )
    session = load_session(root)
    assert session.synchronised and session.frame_shifts == {"kinect_0": 0, "kinect_1": -2, "kinect_2": 1}
    assert session.frames == tuple(range(2, 11))
    det = session.load_keypoints()  # the keypoints move with their images: kinect_1's frame 3 is frame 5
    np.testing.assert_array_equal(det.get("kinect_1", 5), own.get("kinect_1", 3))
    np.testing.assert_array_equal(det.get("kinect_2", 5), own.get("kinect_2", 6))
    assert session.color_files["kinect_1"][5].name == "000003.jpg"
    (root / "cameras.toml").write_text(text.replace("[metadata]\n", "[metadata]\ntime_offsets = { kinect_9 = 2 }\n"))
    with pytest.raises(DataError, match="names cameras \\['kinect_9'\\]"):
        load_session(root)


def test_a_fractional_offset_interpolates_keypoints_to_the_true_instant(office_small):
    """Camera kinect_1 started 2.5 frames late: session frame t is its own time t - 2.5, so with
    ``interpolate`` its keypoints are halfway between its own frames t - 2 and t - 3 (paired by person)."""
    from mvdhpe.io.session import load_session

    session = load_session(office_small)
    own = session.load_keypoints()
    nearest = session.shifted({"kinect_1": 2.5})
    blended = session.shifted({"kinect_1": 2.5}, interpolate=True)
    ids = session.load_gt_detection_ids()
    t, checked = 10, 0
    a, b = own.get("kinect_1", t - 2), own.get("kinect_1", t - 3)
    near, mid = nearest.load_keypoints_cached().get("kinect_1", t), blended.load_keypoints_cached().get("kinect_1", t)
    np.testing.assert_array_equal(near, a)  # round(2.5) = 2: the nearest frame is t - 2
    for n, pid in enumerate(ids[("kinect_1", t - 2)]):
        m = np.flatnonzero(ids[("kinect_1", t - 3)] == pid)
        if pid < 0 or not len(m):
            continue
        ok = (a[n, :, 2] >= 0.3) & (b[m[0], :, 2] >= 0.3)
        np.testing.assert_allclose(mid[n, ok, :2], 0.5 * (a[n, ok, :2] + b[m[0], ok, :2]))
        np.testing.assert_array_equal(mid[n, ~ok, :2], a[n, ~ok, :2])
        checked += 1
    assert checked >= 2
    np.testing.assert_array_equal(blended.load_keypoints_cached().get("kinect_0", t), own.get("kinect_0", t))


def test_depth_of_interpolated_keypoints_is_read_at_the_true_instant(tmp_path):
    """Cameras started 2.5 and 1.5 frames off: with ``interpolate`` each keypoint's depth point is read
    in both neighbouring frames at that frame's own keypoint and blended, so it lies nearer the true
    joint of that instant than the nearest frame's depth point; a subset of frames keeps this."""
    from mvdhpe.observations import lift_detections

    session = load_session(_unsynchronised(tmp_path / "s", offsets=(0, 2.5, -1.5)))
    true, ids = session.load_gt_time_offsets(), session.load_gt_detection_ids()
    gt, cams = session.load_gt_poses(), {c.name: c for c in session.load_gt_cameras()}

    def median_error_mm(one_clock) -> float:
        errs = []
        for (view, t), points in lift_detections(one_clock, joints=tuple(range(17))).items():
            for n, pid in enumerate(ids[(view, t + one_clock.frame_shifts[view])]):
                if view != "kinect_0" and 0 <= pid < gt.joints.shape[1]:
                    joints = cams[view].pose.apply(gt.joints[list(gt.frames).index(t), pid])
                    errs.append(np.linalg.norm(points[n] - joints, axis=-1))
        return 1000 * float(np.nanmedian(np.concatenate(errs)))

    interpolated = session.shifted(true, interpolate=True)
    nearest, between = median_error_mm(session.shifted(true)), median_error_mm(interpolated)
    assert between < nearest - 5.0, (nearest, between)  # 28 mm against 38 mm when written
    part = interpolated.subset(interpolated.frames[2:5])
    whole, some = lift_detections(interpolated), lift_detections(part)
    for key, points in some.items():
        np.testing.assert_array_equal(points, whole[key])
