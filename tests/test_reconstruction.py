"""Depth-constrained triangulation."""

import numpy as np
import pytest

from mvdhpe.errors import InputError
from mvdhpe.reconstruction.depth_constrained import ReconstructionConfig, triangulate_with_depth


def views_of(cams, X):
    """Exact normalised observations (Q, V, 2), weights (Q, V) and world depth points (Q, V, 3) of X (Q, 3)."""
    x = np.stack([c.color.normalize(c.project(X)) for c in cams], axis=1)
    return x, np.ones(x.shape[:2]), np.repeat(X[:, None], len(cams), axis=1).copy()


@pytest.fixture
def joints(rng):
    return rng.normal(scale=0.4, size=(50, 3)) + [0.0, 0.0, 1.0]


@pytest.mark.parametrize("mode", ["selected", "all_depth", "naive"])
def test_exact_inputs_reproduce_the_joints(rig, joints, mode):
    x, w, d = views_of(rig, joints)
    X, views, single = triangulate_with_depth(rig, x, w, d, ReconstructionConfig(mode=mode))
    np.testing.assert_allclose(X, joints, atol=1e-9)
    assert (views == len(rig)).all() and not single.any()


def test_a_depth_outlier_is_rejected_by_the_selection_not_by_using_every_depth_point(rig, joints):
    x, w, d = views_of(rig, joints)
    ray = joints - rig[1].center
    d[:, 1] += 0.30 * ray / np.linalg.norm(ray, axis=1, keepdims=True)  # camera 1's depth 30 cm too far
    selected, _, _ = triangulate_with_depth(rig, x, w, d, ReconstructionConfig(mode="selected"))
    every, _, _ = triangulate_with_depth(rig, x, w, d, ReconstructionConfig(mode="all_depth"))
    assert np.linalg.norm(selected - joints, axis=1).max() < 1e-6
    assert np.linalg.norm(every - joints, axis=1).min() > 0.02  # every joint pulled (measured >= 3 cm)


def test_depth_within_the_threshold_pulls_the_joint(rig, joints, rng):
    x, w, d = views_of(rig, joints)
    x_noisy = x + rng.normal(0, 3.0 / 600, x.shape)  # 3 px of keypoint noise
    naive, _, _ = triangulate_with_depth(rig, x_noisy, w, d, ReconstructionConfig(mode="naive"))
    guided, _, _ = triangulate_with_depth(rig, x_noisy, w, d, ReconstructionConfig(mode="selected"))
    err = [np.linalg.norm(e - joints, axis=1).mean() for e in (naive, guided)]
    assert err[1] < 0.8 * err[0]  # exact depth within 10 cm helps


def test_a_joint_seen_by_one_view_gets_its_depth_point(rig, joints):
    x, w, d = views_of(rig, joints)
    w[:10, 1:] = 0.0  # only camera 0 sees the first ten joints
    d[10:20] = np.nan  # and these have no depth anywhere
    w[10:20, 1:] = 0.0
    X, views, single = triangulate_with_depth(rig, x, w, d)
    np.testing.assert_allclose(X[:10], joints[:10], atol=1e-12)
    assert single[:10].all() and (views[:10] == 1).all()
    assert np.isnan(X[10:20]).all() and not single[10:].any()
    with pytest.raises(InputError, match="mode"):
        triangulate_with_depth(rig, x, w, d, ReconstructionConfig(mode="magic"))


def test_shelf_pcp_with_true_cameras():
    from conftest import shared
    from mvdhpe.bench.reconstruction import bench_reconstruction_shelf

    out = bench_reconstruction_shelf(shared("shelf"))
    assert out["pcp.protocol"] == "shelf10"
    assert out["pcp.average"] > 95.5  # measured 96.3 (actors 1-3; published mvpose 96.9)


def test_body_prior_repairs_a_misplaced_wrist(rng):
    from mvdhpe.reconstruction.body_priors import repair_limbs
    from mvdhpe.skeleton import COCO17
    from mvdhpe.synth.procedural import walking_people

    truth = walking_people(2, 30, rng=np.random.default_rng(4)).joints  # (T, K, 17, 3)
    wrist = COCO17.index("left_wrist")
    joints = truth.copy()
    elbow = COCO17.index("left_elbow")
    joints[7, 1, wrist] += 0.6 * (joints[7, 1, wrist] - joints[7, 1, elbow])  # forearm 60 % too long
    candidates = np.stack([joints, truth + rng.normal(0, 0.005, truth.shape)])
    fixed, n = repair_limbs(joints, candidates)
    assert n >= 1
    assert np.linalg.norm(fixed[7, 1, wrist] - truth[7, 1, wrist]) < 0.02
    untouched = np.ones(truth.shape[:3], bool)
    untouched[7, 1, wrist] = False
    assert n == 1 and np.array_equal(fixed[untouched], joints[untouched])  # nothing else moved


def test_a_lone_joint_off_its_body_is_put_back_on_its_viewing_ray(rng):
    from mvdhpe.reconstruction.body_priors import place_on_rays
    from mvdhpe.skeleton import COCO17
    from mvdhpe.synth.procedural import walking_people

    truth = walking_people(2, 30, rng=np.random.default_rng(4)).joints  # (T, K, 17, 3)
    centre = truth.reshape(-1, 3).mean(axis=0) + [0.0, -4.0, 0.0]  # one camera 4 m away
    ray = truth - centre
    direction = ray / np.linalg.norm(ray, axis=-1, keepdims=True)
    origin = np.broadcast_to(centre, truth.shape).copy()
    knee, ankle, wrist = (COCO17.index(n) for n in ("left_knee", "right_ankle", "left_wrist"))
    joints = truth.copy()
    lone = np.zeros(truth.shape[:3], bool)
    lone[10, 0, knee] = lone[11, 1, ankle] = lone[12, 0, wrist] = True
    joints[10, 0, knee] += 1.0 * direction[10, 0, knee]  # its depth pixel saw the wall 1 m behind
    joints[11, 1, ankle] = np.nan  # seen, but no depth
    fixed, moved = place_on_rays(joints, lone, origin, direction)
    assert np.linalg.norm(fixed[10, 0, knee] - truth[10, 0, knee]) < 0.01
    assert np.linalg.norm(fixed[11, 1, ankle] - truth[11, 1, ankle]) < 0.01
    assert moved.sum() == 2 and not moved[12, 0, wrist]  # a lone joint that fits its bone stays
    assert np.array_equal(fixed[~moved], joints[~moved], equal_nan=True)


def test_a_lone_joint_beyond_its_bodys_reach_is_brought_back_on_its_ray():
    """A knee that one view sees, its hip undetected: no bone checks it. Its depth pixel hit an
    occluder 2.5 m in front, farther from the other hip than hip width and thigh reach together."""
    from mvdhpe.reconstruction.body_priors import place_on_rays
    from mvdhpe.skeleton import COCO17
    from mvdhpe.synth.procedural import walking_people

    truth = walking_people(1, 30, rng=np.random.default_rng(4)).joints  # (T, 1, 17, 3)
    centre = truth.reshape(-1, 3).mean(axis=0) + [0.0, -6.0, 0.0]  # one camera 6 m away
    ray = truth - centre
    direction = ray / np.linalg.norm(ray, axis=-1, keepdims=True)
    origin = np.broadcast_to(centre, truth.shape).copy()
    hip, knee, ankle, wrist = (COCO17.index(n) for n in ("left_hip", "left_knee", "left_ankle", "left_wrist"))
    lone = np.zeros(truth.shape[:3], bool)
    lone[10, 0, [knee, ankle]] = lone[12, 0, wrist] = True
    joints = truth.copy()
    joints[10, 0, [hip, ankle]] = np.nan  # undetected
    joints[10, 0, knee] -= 2.5 * direction[10, 0, knee]
    joints[12, 0, COCO17.index("left_elbow")] = np.nan
    joints[12, 0, wrist] -= 0.3 * direction[12, 0, wrist]  # within its reach: kept
    fixed, moved = place_on_rays(joints, lone, origin, direction)
    assert moved[10, 0, knee] and moved.sum() == 1
    on_ray = np.cross(fixed[10, 0, knee] - centre, direction[10, 0, knee])
    assert np.linalg.norm(on_ray) < 1e-9  # stays on its ray
    assert np.linalg.norm(fixed[10, 0, knee] - truth[10, 0, knee]) < 0.3  # was 2.5 m off
    assert np.array_equal(fixed[~moved], joints[~moved], equal_nan=True)


def test_a_side_only_one_view_ever_sees_is_placed_from_the_other_side():
    """The left side's depth reads an occluder 1.5 m in front in every frame: the shoulders' width is
    never measured, so it comes from the flank (typical build) and the left arm hangs from there."""
    from mvdhpe.reconstruction.body_priors import place_on_rays, reference_lengths
    from mvdhpe.skeleton import COCO17, COCO17_BONES
    from mvdhpe.synth.procedural import walking_people

    truth = walking_people(1, 30, rng=np.random.default_rng(4)).joints  # (T, 1, 17, 3)
    centre = truth.reshape(-1, 3).mean(axis=0) + [0.0, -4.0, 0.0]
    ray = truth - centre
    direction = ray / np.linalg.norm(ray, axis=-1, keepdims=True)
    origin = np.broadcast_to(centre, truth.shape).copy()
    left = [COCO17.index(n) for n in ("left_shoulder", "left_elbow", "left_wrist")]
    lone = np.zeros(truth.shape[:3], bool)
    lone[:, :, left] = True
    joints = truth.copy()
    joints[:, :, left] -= 1.5 * direction[:, :, left]
    ref = reference_lengths(joints, np.isfinite(joints).all(-1) & ~lone)
    names = [n for n, _, _ in COCO17_BONES]
    assert ref[0, names.index("shoulders")] == pytest.approx(0.75 * ref[0, names.index("left_flank")])
    fixed, moved = place_on_rays(joints, lone, origin, direction)
    assert moved[:, :, left].all()
    err = np.linalg.norm(fixed[:, 0, left] - truth[:, 0, left], axis=-1)  # (T, 3)
    assert np.median(err) < 0.15 and err.max() < 0.3  # measured 73 / 134 mm; as read, 1.5 m in front


def test_a_person_one_view_sees_gets_limbs_without_depth_from_its_trunk():
    """Only one camera sees the person: its trunk has depth, its arms and legs none in every other
    frame (out of the depth image). Bone lengths come from the frames with depth; the limbs
    without it hang from the trunk on their rays."""
    from mvdhpe.reconstruction.body_priors import place_on_rays
    from mvdhpe.skeleton import COCO17
    from mvdhpe.synth.procedural import walking_people

    truth = walking_people(1, 30, rng=np.random.default_rng(5)).joints  # (T, 1, 17, 3)
    centre = truth.reshape(-1, 3).mean(axis=0) + [0.0, -4.0, 0.0]
    ray = truth - centre
    direction = ray / np.linalg.norm(ray, axis=-1, keepdims=True)
    origin = np.broadcast_to(centre, truth.shape).copy()
    limbs = [COCO17.index(n) for n in ("left_elbow", "right_wrist", "left_knee", "right_ankle")]
    lone = np.ones(truth.shape[:3], bool)
    joints = truth.copy()
    joints[1::2, :, limbs] = np.nan
    fixed, moved = place_on_rays(joints, lone, origin, direction)
    assert moved[1::2, :, limbs].all() and not moved[::2].any()
    err = np.linalg.norm(fixed[1::2, 0][:, limbs] - truth[1::2, 0][:, limbs], axis=-1)
    assert np.isfinite(err).all() and np.median(err) < 0.1, err  # measured 65 mm (the crossing's midpoint)


def test_pictorial_structure_picks_the_candidate_that_fits_the_views_and_the_bones(rig):
    from mvdhpe.reconstruction.pictorial import select_pictorial
    from mvdhpe.skeleton import COCO17
    from mvdhpe.synth.procedural import walking_people

    truth = walking_people(2, 20, rng=np.random.default_rng(4)).joints  # (T, K, 17, 3)
    T, K = truth.shape[:2]
    x = np.stack([c.color.normalize(c.project(truth)) for c in rig], axis=-2)  # (T, K, 17, V, 2)
    w = np.ones(x.shape[:-1])
    elbow, wrist = COCO17.index("left_elbow"), COCO17.index("right_wrist")
    joints = truth.copy()
    joints[5, 0, elbow] += [0.12, 0.0, 0.0]  # the average was pulled 12 cm by a wrongly matched pair
    wrong = truth.copy()
    wrong[5, 0, elbow] += [0.12, 0.0, 0.0]
    # the wrist seen by camera 0 alone: both candidates lie on its ray, only the forearm's length tells
    w[8, 1, wrist, 1:] = 0.0
    ray = truth[8, 1, wrist] - rig[0].center
    joints[8, 1, wrist] = wrong[8, 1, wrist] = truth[8, 1, wrist] + 0.15 * ray / np.linalg.norm(ray)
    candidates = np.stack([truth, wrong])
    fixed, changed = select_pictorial(joints, candidates, rig, x, w)
    np.testing.assert_allclose(fixed[5, 0, elbow], truth[5, 0, elbow], atol=1e-12)
    np.testing.assert_allclose(fixed[8, 1, wrist], truth[8, 1, wrist], atol=1e-12)
    assert changed == 2
    kept = np.ones((T, K, 17), bool)
    kept[5, 0, elbow] = kept[8, 1, wrist] = False
    assert np.array_equal(fixed[kept], joints[kept])  # correct joints stay as they were


def test_persons_reconstructed_in_groups_match_one_pass_and_stay_compact(office_small, monkeypatch):
    import mvdhpe.reconstruction.session as rs
    from mvdhpe.io.labels import load_labels
    from mvdhpe.io.session import load_session

    session = load_session(office_small)
    cams, labels = session.load_gt_cameras(), load_labels(office_small / "gt" / "detection_ids.json")
    whole = rs.reconstruct(session, labels, cams)
    monkeypatch.setattr(rs, "GROUP_CELLS", 10)  # one person per group
    assert len(rs.person_groups(labels, np.asarray(session.frames), 10)) == len(whole.person_ids())
    grouped = rs.reconstruct(session, labels, cams)
    assert grouped == whole  # every step is per person: grouping changes nothing
    fresh = {k: np.where(v >= 0, 1000 * k[1] + v, -1) for k, v in labels.items()}  # a new id in every frame
    poses = rs.reconstruct(session, fresh, cams)
    assert len(poses.person_ids()) > 20 * len(whole.person_ids())
    assert poses.ids.shape == (len(session.frames), whole.ids.shape[1])  # slots: persons at a time, not all ids


def _one_camera_view(truth: np.ndarray, centre) -> tuple[np.ndarray, np.ndarray]:
    """Rays (origins, unit directions; T, K, 17, 3 each) of joints (T, K, 17, 3) seen from ``centre``."""
    ray = truth - np.asarray(centre)
    origin = np.broadcast_to(np.asarray(centre, float), truth.shape).copy()
    return origin, ray / np.linalg.norm(ray, axis=-1, keepdims=True)


def test_the_floor_is_the_plane_of_the_stance_ankles_and_needs_them_spread():
    from mvdhpe.reconstruction.lone_people import ankle_floor
    from mvdhpe.synth.procedural import walking_people

    truth = walking_people(3, 60, rng=np.random.default_rng(6)).joints  # z up, floor at z = 0
    good = np.ones(truth.shape[:3], bool)
    normal, height = ankle_floor(truth, good)
    assert abs(normal[2]) > 0.999 and normal[2] > 0  # up, not down
    stance = truth[..., 15:17, 2].min(axis=-1)
    assert abs(height - np.median(stance)) < 0.01  # measured 0.092 m against 0.092
    assert ankle_floor(np.broadcast_to(truth[:1, :1], (60, 1, 17, 3)), good[:, :1]) is None  # one spot: no plane
    assert ankle_floor(truth, good & False) is None


def test_a_person_one_camera_sees_without_usable_depth_is_stood_upright_at_their_distance():
    """Frames 20-39 of person 0: one camera 5.5 m away sees them, its depth has nothing (beyond its
    range) or an occluder 1.5 m in front. The person is stood upright from the floor and their own
    size; with right depth, or on people two views placed, nothing moves."""
    from mvdhpe.reconstruction.body_priors import reference_lengths
    from mvdhpe.reconstruction.lone_people import TRUNK, ankle_floor, stand_lone_people
    from mvdhpe.synth.procedural import walking_people

    truth = walking_people(3, 60, rng=np.random.default_rng(6)).joints
    origin, direction = _one_camera_view(truth, [*truth.reshape(-1, 3)[:, :2].mean(axis=0) + [0.0, -6.0], 1.4])
    lone = np.zeros(truth.shape[:3], bool)
    lone[20:40, 0] = True
    lengths = reference_lengths(truth, ~lone)
    floor = ankle_floor(truth, ~lone)
    missing = np.where(lone[..., None], np.nan, truth)
    nearer = np.where(lone[..., None], truth - 1.5 * direction, truth)
    for joints, with_floor, most in ((missing, floor, 0.15), (nearer, floor, 0.15), (missing, None, 0.12)):
        out, placed = stand_lone_people(joints, lone, origin, direction, with_floor, lengths)
        assert placed[20:40, 0].all() and placed.sum() == placed[20:40, 0].sum()
        assert np.array_equal(out[~lone], joints[~lone])
        err = np.linalg.norm(out[20:40, 0][:, TRUNK] - truth[20:40, 0][:, TRUNK], axis=-1)
        assert np.median(err) < most and err.max() < 0.4  # measured 0.13 / 0.26 m, without the floor 0.09 / 0.38
    out, placed = stand_lone_people(truth, lone, origin, direction, floor, lengths)
    assert not placed.any() and np.array_equal(out, truth)  # depth at the person's own size is kept
    above = [*truth[20:40, 0].reshape(-1, 3)[:, :2].mean(axis=0), 6.0]  # a camera looking straight down
    origin, direction = _one_camera_view(truth, above)
    out, placed = stand_lone_people(missing, lone, origin, direction, floor, lengths)
    assert placed[20:40, 0].any(axis=-1).all() and np.isfinite(out[20:40, 0][:, TRUNK]).all()


def test_a_joint_one_view_sees_takes_the_depth_of_its_track_between_frames_two_views_placed():
    from mvdhpe.reconstruction.track_depth import ACROSS_RAY_BLEND, place_from_track

    T, wrist = 15, 9
    t = np.arange(T)[:, None]
    truth = (np.zeros((T, 1, 17, 3)) + np.linspace(-0.3, 0.3, 17)[None, None, :, None]
             + np.array([4.0, 0.0, 1.0]) + (t / 30.0 * np.array([0.0, 1.0, 0.0]))[:, None, None])  # fmt: skip
    origin, direction = _one_camera_view(truth, (0.0, 0.0, 1.2))
    lone = np.zeros((T, 1, 17), bool)
    lone[5:10, 0, wrist] = True  # hidden from every view but one in frames 5-9
    joints = truth.copy()
    joints[5:10, 0, wrist] += 0.5 * direction[5:10, 0, wrist]  # its depth pixel hit the wall 0.5 m behind
    joints[7, 0, wrist] = truth[7, 0, wrist] + 0.05 * direction[7, 0, wrist]  # 5 cm behind: moved as well
    joints[8, 0, wrist] = np.nan  # no depth at all
    side = np.cross(direction[6, 0, wrist], [0.0, 0.0, 1.0])
    origin[6, 0, wrist] += 0.06 * side / np.linalg.norm(side)  # the detector's 2D error: a ray 6 cm to the side
    good = ~lone
    out, moved = place_from_track(joints, lone, origin, direction, good, max_gap=15)
    assert moved[:, 0, wrist].tolist() == [5 <= t <= 9 for t in range(T)] and moved.sum() == 5
    assert np.abs(out[[5, 7, 8, 9], 0, wrist] - truth[[5, 7, 8, 9], 0, wrist]).max() < 1e-9  # on its ray, on track
    err = np.linalg.norm(out[6, 0, wrist] - truth[6, 0, wrist])
    assert ACROSS_RAY_BLEND == 0.5 and abs(err - 0.03) < 1e-6, err  # halfway from the ray to the track
    np.testing.assert_array_equal(out[good], joints[good])  # what two views placed never moves
    same, none = place_from_track(joints, lone, origin, direction, good, max_gap=5)  # frames 4 and 10 are 6 apart
    assert not none.any()
    np.testing.assert_array_equal(same, joints)
    good[:5] = False  # nothing before the gap: nothing to interpolate from
    assert not place_from_track(joints, lone, origin, direction, good, max_gap=15)[1].any()


def test_the_causal_track_holds_the_last_position_two_views_placed_and_never_looks_ahead():
    """A person walking 1 m/s across the ray of the one camera that sees their wrist in frames 5-9:
    the causal variant takes the point of the ray nearest the wrist of frame 4 (millimetres off along
    the ray), up to ``max_gap`` frames after it, and ignores every later frame."""
    from mvdhpe.reconstruction.track_depth import place_from_track

    T, wrist = 15, 9
    t = np.arange(T)[:, None]
    truth = (np.zeros((T, 1, 17, 3)) + np.linspace(-0.3, 0.3, 17)[None, None, :, None]
             + np.array([4.0, 0.0, 1.0]) + (t / 30.0 * np.array([0.0, 1.0, 0.0]))[:, None, None])  # fmt: skip
    origin, direction = _one_camera_view(truth, (0.0, 0.0, 1.2))
    lone = np.zeros((T, 1, 17), bool)
    lone[5:10, 0, wrist] = True
    joints = truth.copy()
    joints[5:10, 0, wrist] += 0.5 * direction[5:10, 0, wrist]  # its depth pixel hit the wall 0.5 m behind
    good = ~lone
    out, moved = place_from_track(joints, lone, origin, direction, good, max_gap=3, causal=True)
    assert moved[:, 0, wrist].tolist() == [t in (5, 6, 7) for t in range(T)]  # at most 3 frames after frame 4
    err = np.linalg.norm(out[5:8, 0, wrist] - truth[5:8, 0, wrist], axis=-1)
    assert err.max() < 0.02, err  # measured 1.7-6.7 mm: the motion is mostly across the ray
    np.testing.assert_array_equal(out[good], joints[good])
    later = joints.copy()
    later[10:] += 1.0  # what comes after never changes what came before
    np.testing.assert_array_equal(place_from_track(later, lone, origin, direction, good, 3, causal=True)[0][:10],
                                  out[:10])  # fmt: skip
    good[:5] = False  # nothing placed before: nothing to hold, whatever comes after
    assert not place_from_track(joints, lone, origin, direction, good, max_gap=15, causal=True)[1].any()


def test_two_cameras_facing_each_other_take_the_depth_their_rays_cannot_give():
    """Rays meeting at about 170 degrees leave a joint loose along the line between the cameras: the
    depth test widens there by the pair's own uncertainty, and only there."""
    from mvdhpe.camera import Camera
    from mvdhpe.synth.procedural import KINECT_COLOR, KINECT_DEPTH, KINECT_DEPTH_TO_COLOR, look_at

    rng = np.random.default_rng(3)
    cams = [Camera(f"kinect_{i}", KINECT_COLOR, look_at(np.array(c), np.array([0.0, 0.0, 1.0])), KINECT_DEPTH,
                   KINECT_DEPTH_TO_COLOR) for i, c in enumerate([(-3.8, 0.0, 1.2), (3.8, 0.0, 1.2)])]  # fmt: skip
    joints = np.column_stack([rng.uniform(-1, 1, 200), rng.uniform(-0.35, 0.35, 200), rng.uniform(0.2, 1.7, 200)])
    x, w, d = views_of(cams, joints)
    x += rng.normal(0, 3.0 / 600, x.shape)  # 3 px of keypoint noise
    d[:, 1] = np.nan  # camera 1 too far for its depth: camera 0's depth point alone, exact
    err = {}
    for noise in (0.0, 0.03):
        X, _, _ = triangulate_with_depth(cams, x, w, d, ReconstructionConfig(ray_noise_m=noise))
        err[noise] = np.mean(np.linalg.norm(X - joints, axis=1) > 0.1)
    assert err[0.0] > 0.25 and err[0.03] < 0.08, err  # more than 10 cm off: measured 37 % and 4.5 %
    d[:, 0, 2] += 0.3  # 30 cm off across the line between the cameras, where the rays do fix the joint
    X, _, _ = triangulate_with_depth(cams, x, w, d, ReconstructionConfig(ray_noise_m=0.03))
    naive, _, _ = triangulate_with_depth(cams, x, w, d, ReconstructionConfig(mode="naive"))
    np.testing.assert_array_equal(X, naive)  # rejected


def test_a_depth_point_off_the_joint_does_not_spoil_the_other_views_good_one():
    """Camera 1 stands too far for its depth to reach the joint and reads a nearer person instead; each
    depth point is tested on its own, so camera 0's exact one still fixes the joint along the line
    between the cameras (the two used to be averaged: half a metre off)."""
    from mvdhpe.camera import Camera
    from mvdhpe.synth.procedural import KINECT_COLOR, KINECT_DEPTH, KINECT_DEPTH_TO_COLOR, look_at

    rng = np.random.default_rng(4)
    cams = [Camera(f"kinect_{i}", KINECT_COLOR, look_at(np.array(c), np.array([0.0, 0.0, 1.0])), KINECT_DEPTH,
                   KINECT_DEPTH_TO_COLOR) for i, c in enumerate([(-3.8, 0.0, 1.2), (3.8, 0.0, 1.2)])]  # fmt: skip
    joints = np.column_stack([rng.uniform(-1, 1, 200), rng.uniform(-0.35, 0.35, 200), rng.uniform(0.2, 1.7, 200)])
    x, w, d = views_of(cams, joints)
    x += rng.normal(0, 3.0 / 600, x.shape)  # 3 px of keypoint noise
    towards = cams[1].center - joints
    d[:, 1] = joints + towards / np.linalg.norm(towards, axis=1, keepdims=True)  # someone 1 m in front of it
    X, views, _ = triangulate_with_depth(cams, x, w, d, ReconstructionConfig())
    off = np.mean(np.linalg.norm(X - joints, axis=1) > 0.1)
    assert off < 0.1 and (views == 2).all(), off  # more than 10 cm off: measured 7 % (the mean of both: 44 %)
    d[:, 1] = np.nan
    alone, _, _ = triangulate_with_depth(cams, x, w, d, ReconstructionConfig())
    same = np.linalg.norm(X - alone, axis=1) < 1e-9
    assert same.mean() > 0.98, same.mean()  # as if camera 1 had no depth (measured: 199 of 200 joints)
    d[:, 1] = joints + 0.02  # both right, 3.5 cm apart: both used
    both, _, _ = triangulate_with_depth(cams, x, w, d, ReconstructionConfig())
    assert 0.005 < np.median(np.linalg.norm(both - alone, axis=1)) < 0.03


def test_two_cameras_gain_from_the_tracks_offline_or_causal_and_keep_what_two_views_placed(office_small):
    from mvdhpe.evaluation.pose_metrics import evaluate_poses
    from mvdhpe.io.labels import load_labels
    from mvdhpe.io.session import load_session
    from mvdhpe.reconstruction.session import reconstruct

    whole = load_session(office_small)
    session = whole.replaced(cameras=(whole.cameras[1], whole.cameras[3]))
    cams = [c for c in whole.load_gt_cameras() if c.name in {k.name for k in session.cameras}]
    labels = load_labels(office_small / "gt" / "detection_ids.json")
    configs = (
        ReconstructionConfig(),
        ReconstructionConfig(track_gap=15),
        ReconstructionConfig(track_gap=5, track_causal=True),
    )
    per_frame, offline, causal = (reconstruct(session, labels, cams, c) for c in configs)
    a, b, c = (evaluate_poses(p, whole.load_gt_poses()).summary() for p in (per_frame, offline, causal))
    assert b["pcp.average"] >= a["pcp.average"] + 1.0, (a, b)  # measured 90.4 -> 92.4 %
    assert b["mpjpe_mm"] <= a["mpjpe_mm"] - 4.0, (a, b)  # 58.0 -> 48.8 mm
    # causal: 96.7 %, 54.3 mm (the joints it holds where no view placed them count now; 92.8 % without)
    assert c["pcp.average"] >= a["pcp.average"] + 4.0 and c["mpjpe_mm"] <= a["mpjpe_mm"] - 2.0, (a, c)
    two = per_frame.views >= 2
    for poses in (offline, causal):
        np.testing.assert_array_equal(poses.joints[two], per_frame.joints[two])
        assert poses.views[two].min() >= 2
    with pytest.raises(InputError, match="track gap"):
        reconstruct(session, labels, cams, ReconstructionConfig(track_gap=-1))
    with pytest.raises(InputError, match="needs a track gap"):
        reconstruct(session, labels, cams, ReconstructionConfig(track_causal=True))


def _edge_scene():
    """One standing person (5 equal frames) seen whole by a camera 4.5 m away at 45 degrees to their
    shoulder line, and by a camera in front whose image ends between their right and left side;
    no depth. Returns truth (T, 1, 17, 3), rays of the far camera, the MissedJoints of both, the
    left-side joints and the true bone lengths (1, B)."""
    from mvdhpe.camera import Camera, Intrinsics
    from mvdhpe.reconstruction.visibility import MissedJoints
    from mvdhpe.skeleton import COCO17, bone_lengths
    from mvdhpe.synth.procedural import look_at, walking_people

    pose = walking_people(1, 1, rng=np.random.default_rng(7)).joints[0, 0]  # (17, 3)
    truth = np.broadcast_to(pose, (5, 1, 17, 3)).copy()
    left = [i for i, n in enumerate(COCO17) if n.startswith("left_") and not n.endswith(("eye", "ear"))]
    right = [i for i, n in enumerate(COCO17) if n.startswith("right_") and not n.endswith(("eye", "ear"))]
    centre = pose[[COCO17.index("left_hip"), COCO17.index("right_hip")]].mean(axis=0)
    lateral = pose[COCO17.index("left_shoulder")] - pose[COCO17.index("right_shoulder")]
    lateral[2] = 0.0
    lateral /= np.linalg.norm(lateral)
    forward = np.cross([0.0, 0.0, 1.0], lateral)
    K = np.array([[600.0, 0.0, 640.0], [0.0, 600.0, 360.0], [0.0, 0.0, 1.0]])
    far = centre + 4.5 * (lateral + forward) / np.sqrt(2.0)
    cams = [Camera("far", Intrinsics(K, 1280, 720), look_at(far, centre))]
    for sign in (1.0, -1.0):  # in front, on the side where the person's left side is to the image's right
        near = look_at(centre + 2.0 * sign * forward, centre)
        x = Camera("near", Intrinsics(K, 10_000, 720), near).project(pose)[:, 0]
        if x[left].min() > x[right].max():
            width = int((x[left].min() + x[right].max()) / 2)
            cams.append(Camera("near", Intrinsics(K, width, 720), near))
            break
    weights = np.zeros((5, 1, 2, 17))
    weights[:, :, 0] = 1.0
    weights[:, :, 1] = cams[1].color.contains(cams[1].project(pose))
    assert weights[0, 0, 1, left].sum() == 0 and weights[0, 0, 1, right].all()
    origin, direction = _one_camera_view(truth, far)
    return truth, origin, direction, MissedJoints(cams, weights), left, bone_lengths(pose)[None]


def test_a_lone_joint_past_another_views_image_edge_takes_the_crossing_outside_that_image():
    """The person's left side is past the edge of the near camera's image, so only the far camera
    sees it, without depth: of the two places on the rays of the left shoulder and hip at the true
    bone lengths, the near camera would see one. The other is taken; the limbs hang from there."""
    from mvdhpe.reconstruction.body_priors import place_on_rays
    from mvdhpe.skeleton import COCO17

    truth, origin, direction, missed, left, lengths = _edge_scene()
    lone = np.zeros(truth.shape[:3], bool)
    lone[..., left] = True
    joints = np.where(lone[..., None], np.nan, truth)
    fixed, moved = place_on_rays(joints, lone, origin, direction, reference=lengths, missed=missed)
    blind, _ = place_on_rays(joints, lone, origin, direction, reference=lengths)
    assert moved[..., left].all() and not moved[~lone].any()
    err, blind_err = (np.linalg.norm(x - truth, axis=-1)[0, 0] for x in (fixed, blind))
    trunk = [COCO17.index("left_shoulder"), COCO17.index("left_hip")]
    assert err[trunk].max() < 0.01 and blind_err[trunk].min() > 0.05, (err, blind_err)  # midpoint of the crossings
    assert err[left].mean() < 0.5 * blind_err[left].mean()  # measured 87 against 221 mm


def test_head_joints_one_view_sees_without_depth_hang_from_the_shoulders():
    from mvdhpe.reconstruction.body_priors import place_on_rays
    from mvdhpe.skeleton import COCO17

    truth, origin, direction, missed, _, _ = _edge_scene()
    head = [COCO17.index(n) for n in ("nose", "left_eye", "right_eye", "left_ear", "right_ear")]
    lone = np.zeros(truth.shape[:3], bool)
    lone[..., head] = True
    joints = np.where(lone[..., None], np.nan, truth)
    fixed, moved = place_on_rays(joints, lone, origin, direction)
    assert moved[..., head].all() and not moved[~lone].any()
    err = np.linalg.norm(fixed - truth, axis=-1)[0, 0, head]
    assert np.isfinite(err).all() and err[0] < 0.05 and err.max() < 0.2, err  # measured 26 / 158 mm


def test_bone_lengths_from_one_views_depth_are_used_only_when_the_build_allows_them():
    """Neither thigh is measured by two views: one view's depth reads the person's own size in one
    recording, an occluder 2 m in front (any length) in the other; the second takes the typical build."""
    from mvdhpe.reconstruction.body_priors import reference_lengths
    from mvdhpe.skeleton import COCO17, COCO17_BONES, TYPICAL_BONE_SHARES
    from mvdhpe.synth.procedural import walking_people

    truth = walking_people(1, 30, rng=np.random.default_rng(4)).joints
    origin, direction = _one_camera_view(truth, truth.reshape(-1, 3).mean(axis=0) + [0.0, -4.0, 0.0])
    knees = [COCO17.index("left_knee"), COCO17.index("right_knee")]
    good = np.ones(truth.shape[:3], bool)
    good[..., knees] = False
    names = [n for n, _, _ in COCO17_BONES]
    thighs = [names.index("left_upper_leg"), names.index("right_upper_leg")]
    true = np.median(np.linalg.norm(truth[..., knees, :] - truth[..., [11, 12], :], axis=-1), axis=0)[0]
    ref = reference_lengths(truth, good, fallback=np.ones_like(good))
    assert ref[0, thighs] == pytest.approx(true)  # one view's depth, at the person's size
    occluded = truth.copy()
    occluded[..., knees, :] -= 2.0 * direction[..., knees, :]
    ref = reference_lengths(occluded, good, fallback=np.ones_like(good))
    flank = ref[0, [names.index("left_flank"), names.index("right_flank")]].mean()
    assert ref[0, thighs] == pytest.approx(TYPICAL_BONE_SHARES["upper_leg"] * flank)
    assert np.abs(ref[0, thighs] / true - 1).max() < 0.15  # the simulated build is near the typical one


def test_the_skeleton_fit_puts_joints_one_view_sees_where_their_bones_and_motion_agree():
    """A person walks past two cameras; in frames 20-39 camera 1 does not see their left arm, whose elbow
    and wrist camera 0's depth put 25 cm off along its ray, nearer and farther in turn. Solved over the
    frames with the person's bone lengths and smooth motion, they come back onto the body. A label that
    passes to someone else is not smoothed across."""
    from mvdhpe.camera import Camera
    from mvdhpe.reconstruction.skeleton_fit import fit_skeletons
    from mvdhpe.skeleton import COCO17, bone_lengths
    from mvdhpe.synth.procedural import KINECT_COLOR, KINECT_DEPTH, KINECT_DEPTH_TO_COLOR, look_at, walking_people

    rng = np.random.default_rng(5)
    truth = walking_people(1, 60, rng=rng).joints  # (60, 1, 17, 3)
    centre = truth.reshape(-1, 3).mean(axis=0) * [1, 1, 0] + [0.0, 0.0, 1.0]
    cams = [Camera(f"kinect_{i}", KINECT_COLOR, look_at(centre + c, centre), KINECT_DEPTH, KINECT_DEPTH_TO_COLOR)
            for i, c in enumerate([(-4.0, 0.0, 0.5), (0.0, -4.0, 0.5)])]  # fmt: skip
    T, V = len(truth), len(cams)
    flat = truth.reshape(-1, 3)
    x = np.stack([c.color.normalize(c.project(flat)) for c in cams], axis=1).reshape(T, 1, 17, V, 2)
    x += rng.normal(0, 3.0 / 600, x.shape)  # 3 px of keypoint noise
    w = np.ones(x.shape[:-1])
    arm = [COCO17.index("left_elbow"), COCO17.index("left_wrist")]
    hidden = np.zeros((T, 1, 17), bool)
    hidden[20:40, 0, arm] = True
    w[..., 1][hidden] = 0.0
    joints = truth + rng.normal(0, 0.02, truth.shape)  # what two views placed: 2 cm off
    ray = truth - cams[0].center
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    sign = np.where(np.arange(T) % 2, 1.0, -1.0)[:, None, None, None]
    joints = np.where(hidden[..., None], truth + 0.25 * sign * ray, joints)
    joints[5, 0, 0] = np.nan  # a joint nobody placed stays unplaced
    lengths = np.median(bone_lengths(truth), axis=0)  # (1, B): the person's own
    frames = np.arange(T)
    out = fit_skeletons(joints, frames, cams, x, w, lengths, hidden)
    before = np.linalg.norm(joints - truth, axis=-1)
    after = np.linalg.norm(out - truth, axis=-1)
    assert np.median(after[hidden]) < 0.04 and after[hidden].max() < 0.12, after[hidden]  # measured 17 / 59 mm
    assert np.nanmean(after[~hidden]) < 0.5 * np.nanmean(before[~hidden])  # measured 32 -> 10 mm
    assert np.isnan(out[5, 0, 0]).all() and np.isfinite(out[~np.isnan(joints).any(-1)]).all()
    same = fit_skeletons(joints, frames, cams, x, w, lengths, hidden)
    np.testing.assert_array_equal(same, out)  # same input, same output
    other = truth + [1.5, 0.0, 0.0]  # from frame 30 on, the label is someone else's, 1.5 m away
    switched = np.where(np.arange(T)[:, None, None, None] >= 30, other, truth)
    xs = np.stack([c.color.normalize(c.project(switched.reshape(-1, 3))) for c in cams], axis=1).reshape(x.shape)
    out = fit_skeletons(switched, frames, cams, xs, np.ones(w.shape), lengths, np.zeros_like(hidden))
    err = np.linalg.norm(out - switched, axis=-1)
    assert err[28:32].max() < 0.03 and err.max() < 0.03  # not smoothed across the switch: 10 / 16 mm (510 across)


def test_two_cameras_gain_from_the_skeleton_fit_offline_and_causal(office_small):
    from mvdhpe.evaluation.pose_metrics import evaluate_poses
    from mvdhpe.io.labels import load_labels
    from mvdhpe.io.session import load_session
    from mvdhpe.live import LiveReconstructor
    from mvdhpe.reconstruction.session import reconstruct

    whole = load_session(office_small)
    session = whole.replaced(cameras=(whole.cameras[1], whole.cameras[3]))
    cams = [c for c in whole.load_gt_cameras() if c.name in {k.name for k in session.cameras}]
    labels = load_labels(office_small / "gt" / "detection_ids.json")
    track, fit = (reconstruct(session, labels, cams, ReconstructionConfig(track_gap=15, skeleton_fit=f))
                  for f in (False, True))  # fmt: skip
    a, b = (evaluate_poses(p, whole.load_gt_poses()).summary() for p in (track, fit))
    assert b["pcp.average"] >= a["pcp.average"] + 0.5, (a, b)  # measured 92.4 -> 93.3 %
    assert b["mpjpe_mm"] <= a["mpjpe_mm"] - 12.0, (a, b)  # 48.8 -> 30.8 mm
    np.testing.assert_array_equal(fit.ids, track.ids)  # the same people, the same joints placed
    np.testing.assert_array_equal(np.isfinite(fit.joints), np.isfinite(track.joints))
    causal, filtered = (reconstruct(session, labels, cams, ReconstructionConfig(track_gap=5, track_causal=True,
                                                                              skeleton_fit=f))
                        for f in (False, True))  # fmt: skip
    c, d = (evaluate_poses(p, whole.load_gt_poses()).summary() for p in (causal, filtered))
    assert d["pcp.average"] >= c["pcp.average"] - 0.5, (c, d)  # measured 96.7 -> 96.6 % (24 frames)
    assert d["mpjpe_mm"] <= c["mpjpe_mm"] - 4.0, (c, d)  # 54.3 -> 47.7 mm
    np.testing.assert_array_equal(np.isfinite(filtered.joints), np.isfinite(causal.joints))
    with pytest.raises(InputError, match="needs a limb tolerance"):
        reconstruct(session, labels, cams, ReconstructionConfig(limb_tolerance=None, skeleton_fit=True))
    for live in (ReconstructionConfig(skeleton_fit=True), ReconstructionConfig(track_causal=True, skeleton_fit=True)):
        with pytest.raises(InputError, match="needs track_causal"):
            LiveReconstructor(cams, live)
    with pytest.raises(InputError, match="needs a limb tolerance"):
        LiveReconstructor(cams, ReconstructionConfig(track_gap=5, track_causal=True, skeleton_fit=True,
                                                     limb_tolerance=None))  # fmt: skip


def test_the_causal_skeleton_fit_uses_no_later_frame_and_reaches_the_least_squares_minimum():
    """Frame by frame, each person's joints solve the robust least squares of their views, bones, own
    estimate and motion so far: what frame t gets does not depend on the frames after it, and a frame's
    solve ends where SciPy's least_squares on the same residuals does."""
    from scipy.optimize import least_squares

    from mvdhpe.reconstruction.skeleton_filter import FrameTerms, filter_skeletons
    from mvdhpe.skeleton import bone_lengths
    from mvdhpe.synth.procedural import ring_rig, walking_people

    rng = np.random.default_rng(7)
    truth = walking_people(2, 30, rng=rng).joints  # (30, 2, 17, 3)
    cams = ring_rig(2)
    T, K, V = truth.shape[0], truth.shape[1], len(cams)
    flat = truth.reshape(-1, 3)
    x = np.stack([c.color.normalize(c.project(flat)) for c in cams], axis=1).reshape(T, K, 17, V, 2)
    x += rng.normal(0, 3.0 / 600, x.shape)
    w = (rng.uniform(size=x.shape[:-1]) > 0.3).astype(float)  # each view misses 30 % of the joints
    joints = truth + rng.normal(0, 0.05, truth.shape)
    joints[3, 1, 9] = np.nan
    lengths = np.median(bone_lengths(truth), axis=0)  # (K, B)
    guessed = rng.uniform(size=joints.shape[:3]) < 0.2
    frames = np.arange(T)
    out = filter_skeletons(joints, frames, cams, x, w, lengths, guessed)
    err, before = (np.linalg.norm(p - truth, axis=-1) for p in (out, joints))
    assert np.nanmedian(err) < 0.5 * np.nanmedian(before), (np.nanmedian(err), np.nanmedian(before))
    assert np.isnan(out[3, 1, 9]).all() and np.isfinite(out[~np.isnan(joints).any(-1)]).all()
    later = joints.copy()
    later[20:] += 0.3  # later frames changed: the frames before them are not
    np.testing.assert_array_equal(filter_skeletons(later, frames, cams, x, w, lengths, guessed)[:20], out[:20])
    split = filter_skeletons(joints[15:], frames[15:], cams, x[15:], w[15:], lengths, guessed[15:], out[13:15])
    np.testing.assert_allclose(split, out[15:], atol=1e-9)  # a stream goes on from the last two frames
    terms = FrameTerms(joints[10], cams, x[10], w[10], lengths, guessed[10], truth[10] + 0.02)
    solved = terms.solve()

    def residuals(v):
        return np.concatenate([r.reshape(-1) for r in terms.residuals(v.reshape(K, 17, 3))])

    ref = least_squares(residuals, terms.x0.reshape(-1), loss="soft_l1", xtol=1e-12, ftol=1e-12, gtol=1e-12)
    assert np.abs(solved - ref.x.reshape(K, 17, 3)).max() < 1e-4
    alone = FrameTerms(joints[10, :1], cams, x[10, :1], w[10, :1], lengths[:1], guessed[10, :1], truth[10, :1] + 0.02)
    np.testing.assert_array_equal(alone.solve(), solved[:1])  # whoever else is in the frame
