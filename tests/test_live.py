"""Live mode: one frame-set at a time, stable ids, as accurate as the offline chain; ``mvdhpe replay``."""

import numpy as np
import pytest

from mvdhpe.cli import main
from mvdhpe.errors import InputError
from mvdhpe.evaluation.pose_metrics import evaluate_poses
from mvdhpe.io.session import load_session
from mvdhpe.live import LiveReconstructor, replay, to_poses
from mvdhpe.poses import load_poses


@pytest.fixture(scope="module")
def live_run(office_small):
    session = load_session(office_small)
    return session, replay(session, session.load_gt_cameras())


def test_live_people_keep_their_ids_and_score_like_the_offline_chain(office_small, live_run, tmp_path):
    session, stats = live_run
    assert stats.processed == len(session.frames) and stats.dropped == 0
    gt = session.load_gt_poses()
    live = evaluate_poses(to_poses(stats.people), gt).summary()
    out = tmp_path / "offline"
    assert main(["-q", "reconstruct", str(office_small), "--calibration", str(office_small / "gt" / "calibration.toml"),
                 "--labels", str(office_small / "gt" / "detection_ids.json"), "--out", str(out)]) == 0  # fmt: skip
    offline = evaluate_poses(load_poses(out / "poses3d.npz"), gt).summary()
    assert live["pcp.average"] >= offline["pcp.average"] - 1.0, (live, offline)  # measured 99.3 / 99.4 %
    assert live["mpjpe_mm"] <= offline["mpjpe_mm"] + 4.0, (live, offline)  # 31.0 / 29.5 mm
    ids = set(np.concatenate([p.ids for p in stats.people]).tolist())
    assert len(ids) <= len(gt.person_ids()) + 1  # one track per person (at most one broken)


def test_tracks_predict_who_is_who_and_only_the_rest_is_associated_from_scratch(office_small, monkeypatch):
    from mvdhpe.association import geometric

    session = load_session(office_small)
    cams, gt = session.load_gt_cameras(), session.load_gt_poses()
    real, passed = geometric.associate_geometric, []
    monkeypatch.setattr(geometric, "associate_geometric",
                        lambda c, kps, *a, **k: passed.append(sum(map(len, kps))) or real(c, kps, *a, **k))  # fmt: skip
    runs = {}
    for predict in (False, True):
        passed.clear()
        stats = replay(session, cams, predict=predict)
        ids = set(np.concatenate([p.ids for p in stats.people]).tolist())
        runs[predict] = sum(passed), evaluate_poses(to_poses(stats.people), gt).summary(), ids
    (scratch, a, ids_a), (rest, b, ids_b) = runs[False], runs[True]
    assert rest < 0.2 * scratch, (rest, scratch)  # the first frame-set, new and lost people only
    assert b["pcp.average"] >= a["pcp.average"] - 0.5 and b["mpjpe_mm"] <= a["mpjpe_mm"] + 1.0, (a, b)
    assert len(ids_b) <= len(ids_a)


def test_with_two_cameras_a_wrong_pair_is_not_carried_forward_by_the_tracks(tmp_path):
    """Two cameras cannot check a predicted pair with a third view: a pair of two people that the
    association once made fits its own triangulated skeleton in both views ever after. Measured on
    this 60-frame garage: 6 wrong pairs when two-view predictions were kept, 1 from scratch."""
    from mvdhpe.association.geometric import GeometricTracker

    root = tmp_path / "garage2"
    assert main(["-q", "synth", "--preset", "garage", "--cameras", "2", "--frames", "60", "--size", "small",
                 "--out", str(root)]) == 0  # fmt: skip
    session = load_session(root)
    cams, truth = session.load_gt_cameras(), session.load_gt_detection_ids()
    det = session.load_keypoints_cached()
    wrong = {}
    for predict in (False, True):
        tracker, wrong[predict] = GeometricTracker(cams), 0
        for f in session.frames:
            la, lb = tracker.step([det.get(c.name, f, "coco17") for c in cams], predict=predict)
            a, b = (np.asarray(truth[(c.name, f)]) for c in cams)
            wrong[predict] += sum(int(a[i] != b[lb == g][0]) for i, g in enumerate(la) if g >= 0 and (lb == g).any())
    assert wrong[True] <= wrong[False] <= 2, wrong


def test_depth_lifted_in_worker_processes_gives_the_people_of_one_process(office_small, live_run):
    session, alone = live_run
    beside = replay(session, session.load_gt_cameras(), workers=3)  # two lifting workers, two cameras each
    assert [p.frame for p in beside.people] == [p.frame for p in alone.people]
    for a, b in zip(alone.people, beside.people, strict=True):
        assert np.array_equal(a.ids, b.ids) and np.array_equal(a.joints, b.joints, equal_nan=True)
    live = LiveReconstructor(session.load_gt_cameras(), workers=2)
    live.close()  # the worker gone, frame-sets are lifted here
    det = session.load_keypoints_cached().to_skeleton("coco17")
    f = int(session.frames[0])
    people = live.step({c.name: det.get(c.name, f) for c in session.cameras},
                       {c.name: session.depth_image(c.name, f) for c in session.cameras}, frame=f)  # fmt: skip
    assert np.array_equal(people.joints, alone.people[0].joints, equal_nan=True)
    kps = {c.name: det.get(c.name, f) for c in session.cameras}
    with LiveReconstructor(session.load_gt_cameras(), workers=3) as live:
        with pytest.raises(InputError, match="depth image"):  # raised in a worker, told here
            live.step(kps, {c.name: np.zeros((5, 5), np.uint16) for c in session.cameras}, frame=f)
        again = live.step(kps, {c.name: session.depth_image(c.name, f) for c in session.cameras}, frame=f)
    assert np.array_equal(again.joints, alone.people[0].joints, equal_nan=True)  # no stale answer left behind


def test_a_person_remembers_its_bones(office_small, live_run):
    """After a few frame-sets the priors use the person's remembered bone lengths."""
    session, _ = live_run
    det = session.load_keypoints_cached().to_skeleton("coco17")
    live = LiveReconstructor(session.load_gt_cameras())
    for f in session.frames[:5]:
        live.step({c.name: det.get(c.name, int(f)) for c in session.cameras})
    reference = live._reference()
    assert reference and all(np.isfinite(r).sum() >= 8 for r in reference.values())
    lengths = np.concatenate(list(reference.values()))
    assert 0.1 < np.nanmedian(lengths) < 0.6  # metres: limbs, flanks, widths


def test_depth_in_millimetres_as_cameras_deliver_it_gives_the_people_of_depth_in_metres(office_small):
    session = load_session(office_small)
    det, frame = session.load_keypoints_cached().to_skeleton("coco17"), session.frames[3]
    kps = {c.name: det.get(c.name, frame) for c in session.cameras}
    metres = {c.name: session.depth_image(c.name, frame) for c in session.cameras}
    mm = {k: np.rint(v * 1000).astype(np.uint16) for k, v in metres.items()}
    a, b = (LiveReconstructor(session.load_gt_cameras()).step(kps, d, frame) for d in (metres, mm))
    assert len(a.ids) >= 3 and np.array_equal(a.ids, b.ids)
    np.testing.assert_allclose(a.joints, b.joints, atol=1e-3)  # millimetre rounding only


def test_live_input_errors_say_what_to_fix(office_small):
    cams = load_session(office_small).load_gt_cameras()
    with pytest.raises(InputError, match="two or more"):
        LiveReconstructor(cams[:1])
    with pytest.raises(InputError, match="unknown camera"):
        LiveReconstructor(cams).step({"nobody": np.zeros((0, 17, 3))})
    empty = LiveReconstructor(cams).step({})
    assert len(empty.ids) == 0 and empty.joints.shape == (0, 17, 3)


def test_replay_command_prints_figures_and_writes_poses(office_small, tmp_path, capsys):
    cal = str(office_small / "gt" / "calibration.toml")
    assert main(["replay", str(office_small), "--calibration", cal, "--out", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "24 frame-sets processed, 0 dropped" in out and "latency p50" in out
    assert load_poses(tmp_path / "r" / "poses3d.npz").num_frames == 24
    assert main(["replay", str(office_small), "--calibration", cal, "--realtime", "--fps", "2000"]) == 0
    assert "0 dropped" not in capsys.readouterr().out  # frame-sets come faster than any machine keeps up
    tracked = tmp_path / "t"
    assert main(["replay", str(office_small), "--calibration", cal, "--track-gap", "5", "--out", str(tracked)]) == 0
    assert load_poses(tracked / "poses3d.npz").num_frames == 24
    assert main(["replay", str(office_small), "--calibration", cal, "--track-gap", "-1"]) == 2
    assert "track gap must be 0" in capsys.readouterr().err
    fitted = tmp_path / "f"
    argv = ["replay", str(office_small), "--calibration", cal, "--track-gap", "5", "--skeleton-fit"]
    assert main([*argv, "--out", str(fitted)]) == 0
    assert not np.array_equal(load_poses(fitted / "poses3d.npz").joints, load_poses(tracked / "poses3d.npz").joints)
    assert main([*argv[:4], "--skeleton-fit", "--out", str(tmp_path / "x")]) == 2
    assert "needs --track-gap" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_live_reconstruction_learns_the_floor_from_the_people_two_views_placed():
    from mvdhpe.live import FLOOR_EVERY, LivePeople
    from mvdhpe.synth.procedural import ring_rig, walking_people

    walk = walking_people(3, 4 * FLOOR_EVERY, rng=np.random.default_rng(6)).joints  # z up, floor at z = 0
    with LiveReconstructor(ring_rig(2)) as live:
        for t, joints in enumerate(walk):
            assert t >= FLOOR_EVERY or live._floor is None  # fitted every FLOOR_EVERY frame-sets
            live._learn_floor(LivePeople(t, np.arange(3), joints, np.full((3, 17), 2)))
        normal, height = live._floor
    assert normal[2] > 0.999 and abs(height - np.median(walk[..., 15:17, 2].min(axis=-1))) < 0.01


def test_two_cameras_live_gain_from_the_causal_track_and_keep_what_two_views_placed(office_small):
    from mvdhpe.reconstruction.depth_constrained import ReconstructionConfig

    whole = load_session(office_small)
    session = whole.replaced(cameras=(whole.cameras[1], whole.cameras[3]))
    cams = [c for c in whole.load_gt_cameras() if c.name in {k.name for k in session.cameras}]
    per_frame = to_poses(replay(session, cams).people)
    causal = to_poses(replay(session, cams, config=ReconstructionConfig(track_gap=5, track_causal=True)).people)
    a, c = (evaluate_poses(p, whole.load_gt_poses()).summary() for p in (per_frame, causal))
    assert c["pcp.average"] >= a["pcp.average"] + 5.0, (a, c)  # measured 86.9 -> 94.4 %
    assert c["mpjpe_mm"] <= a["mpjpe_mm"] - 15.0, (a, c)  # 82.0 -> 54.8 mm
    assert np.array_equal(causal.ids, per_frame.ids)
    two = per_frame.views >= 2
    np.testing.assert_array_equal(causal.joints[two], per_frame.joints[two])
    fit = ReconstructionConfig(track_gap=5, track_causal=True, skeleton_fit=True)
    fitted = evaluate_poses(to_poses(replay(session, cams, config=fit).people), whole.load_gt_poses()).summary()
    assert fitted["pcp.average"] >= c["pcp.average"] - 0.5, (c, fitted)  # measured 94.4 -> 94.7 %
    assert fitted["mpjpe_mm"] <= c["mpjpe_mm"] - 3.0, (c, fitted)  # 54.8 -> 48.2 mm
    with pytest.raises(InputError, match="cannot look ahead"):
        LiveReconstructor(cams, ReconstructionConfig(track_gap=5))
