"""The RGBD simulator: motion, rendering, sensor models, session output."""

import hashlib
from pathlib import Path

import numpy as np
import pytest

from conftest import shared
from mvdhpe.camera import Camera, Pose
from mvdhpe.depth import register_depth_to_color
from mvdhpe.errors import InputError
from mvdhpe.io.session import load_session
from mvdhpe.skeleton import COCO17, COCO17_MIRROR, HALPE26
from mvdhpe.synth.bvh import coco_from_bvh, forward_kinematics, load_bvh, to_z_up
from mvdhpe.synth.feet import gait_extras
from mvdhpe.synth.generate import synthesize
from mvdhpe.synth.motion import clip_from_bvh, place_people, procedural_clip, standing_clip
from mvdhpe.synth.presets import get_preset, scaled
from mvdhpe.synth.procedural import KINECT_COLOR, KINECT_DEPTH, KINECT_DEPTH_TO_COLOR, gait_cycle, look_at
from mvdhpe.synth.render import SensorRays, render, room_layer
from mvdhpe.synth.scene import Room, body_primitives, joint_radii, random_appearance
from mvdhpe.synth.sensors import DETECTOR_LEVELS, HALPE26_MIRROR, DepthNoise, detect

TINY_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
1 2 3 0 0 0 0 0 0
0 0 0 90 0 0 0 0 0
"""


def test_bvh_forward_kinematics(tmp_path):
    (tmp_path / "t.bvh").write_text(TINY_BVH)
    m = load_bvh(tmp_path / "t.bvh")
    assert m.names == ("Hips", "Spine", "Spine_end") and m.fps == 2.0
    pos = forward_kinematics(m)
    np.testing.assert_allclose(pos[0], [[1, 2, 3], [1, 12, 3], [1, 17, 3]], atol=1e-12)
    np.testing.assert_allclose(pos[1], [[0, 0, 0], [-10, 0, 0], [-15, 0, 0]], atol=1e-12)  # 90 deg about z
    np.testing.assert_allclose(to_z_up(pos[0, 1]), [1, -3, 12], atol=1e-9)


def test_bvh_errors(tmp_path):
    (tmp_path / "bad.bvh").write_text("HIERARCHY\nROOT Hips\n{\n}\n")
    with pytest.raises(Exception, match="MOTION"):
        load_bvh(tmp_path / "bad.bvh")
    (tmp_path / "short.bvh").write_text(TINY_BVH.replace("Frames: 2", "Frames: 3"))
    with pytest.raises(Exception, match="frames"):
        load_bvh(tmp_path / "short.bvh")


def test_cmu_clip_gives_plausible_coco_joints():
    clip = clip_from_bvh(shared("mocap", "cmu", "131_01.bvh"))
    j = clip.joints
    idx = {n: i for i, n in enumerate(COCO17)}
    assert clip.fps == pytest.approx(120.0, rel=1e-3)
    assert np.all(j[:, idx["left_knee"], 2] < j[:, idx["left_hip"], 2])
    assert np.mean(j[:, idx["nose"], 2] > j[:, idx["left_shoulder"], 2]) > 0.95  # the actor bends down once
    assert 0.0 <= j[..., 2].min() and np.median(j[:, idx["nose"], 2]) == pytest.approx(0.92, abs=0.05)
    motion = load_bvh(shared("mocap", "other", "AV_8Walk_Meredith_HVHA_Rep1.bvh"))
    coco, _ = coco_from_bvh(motion, to_z_up(forward_kinematics(motion)))
    assert np.isfinite(coco).all()


def test_people_are_placed_inside_the_area_without_collisions(rng):
    tracks = place_people([procedural_clip()], np.array([1.6, 1.7, 1.8]), 200, 30.0, (-2, 2, -1.5, 1.5), rng)
    hips = tracks[:, :, 11:13, :2].mean(axis=2)
    assert tracks.shape == (200, 3, 17, 3)
    assert hips[..., 0].min() >= -2 and hips[..., 0].max() <= 2 and np.abs(hips[..., 1]).max() <= 1.5
    gaps = [np.linalg.norm(hips[:, a] - hips[:, b], axis=1).min() for a, b in ((0, 1), (0, 2), (1, 2))]
    assert min(gaps) >= 0.7
    with pytest.raises(InputError, match="could not place"):
        place_people([procedural_clip()], np.full(30, 1.7), 60, 30.0, (-0.5, 0.5, -0.5, 0.5), rng)


def facing_person(rng, distance=3.0):
    """A person standing still and facing a camera that looks at them from ``distance``."""
    look = random_appearance(rng, height=1.75)
    pose = gait_cycle(np.zeros(1), look.height, amplitude=0.0)[0]
    cam_pose = look_at(np.array([distance, 0, 1.0]), np.array([0, 0, 1.0]))  # the body faces +x
    return look, pose, cam_pose


def test_depth_surface_lies_in_front_of_joints_by_at_most_the_body_radius(rng):
    look, pose, cam_pose = facing_person(rng)
    d_pose = KINECT_DEPTH_TO_COLOR.inverse().compose(cam_pose)
    rays = SensorRays(KINECT_DEPTH, d_pose)
    layer = render(rays, room_layer(rays, Room(10, 10, 3)), body_primitives(pose[None], [look]), [look])
    uv = np.rint(KINECT_DEPTH.project(d_pose.apply(pose))).astype(int)
    z_joint = d_pose.apply(pose)[:, 2]
    z_surface = layer.z[uv[:, 1], uv[:, 0]]
    assert np.all(layer.label[uv[:, 1], uv[:, 0]] == 0)
    gap = z_joint - z_surface
    assert np.all(gap > -0.02) and np.all(gap <= joint_radii(look) + 0.03)  # face points lie on the surface
    measured = DepthNoise().apply(layer, (0.0, 1.0), rng)
    valid = measured > 0
    sigma = 0.0015 + 0.001 * layer.z**2
    err = np.abs(measured - layer.z)[valid & (layer.label == -1)]  # flat walls: no edge pixels mixed in
    assert np.mean(err < 4 * sigma[valid & (layer.label == -1)] + 0.0005) > 0.99
    assert np.all(measured[valid] >= 0.5) and np.all(measured[valid] <= 3.86)
    np.testing.assert_array_equal(measured, np.round(measured, 3))  # millimetre steps


def test_registered_depth_matches_the_colour_render(rng):
    look, pose, cam_pose = facing_person(rng, 2.5)
    room = Room(10, 10, 3)
    prims = body_primitives(pose[None], [look])
    c_rays = SensorRays(KINECT_COLOR, cam_pose)
    d_rays = SensorRays(KINECT_DEPTH, KINECT_DEPTH_TO_COLOR.inverse().compose(cam_pose))
    color = render(c_rays, room_layer(c_rays, room), prims, [look])
    depth = render(d_rays, room_layer(d_rays, room), prims, [look])
    reg = register_depth_to_color(
        np.where(depth.z < 3.86, depth.z, 0), KINECT_DEPTH, KINECT_DEPTH_TO_COLOR, KINECT_COLOR
    )
    body = (color.label == 0) & (reg > 0)
    assert body.sum() > 5000
    assert np.median(np.abs(reg[body] - color.z[body])) < 0.003


def test_detector_model(rng):
    look, pose, cam_pose = facing_person(rng)
    cam = Camera("c", KINECT_COLOR, cam_pose)
    rays = SensorRays(KINECT_COLOR, cam_pose)
    layer = render(rays, room_layer(rays, Room(10, 10, 3)), body_primitives(pose[None], [look]), [look])
    radii = joint_radii(look)[None]
    kp, ids = detect(cam, pose[None], layer, radii, DETECTOR_LEVELS["clean"], rng)
    assert ids.tolist() == [0]
    np.testing.assert_allclose(kp[0, :, :2], cam.project(pose), atol=3.0)
    # realistic: the error grows, some joints or people go missing, but the person is mostly found
    found = [detect(cam, pose[None], layer, radii, DETECTOR_LEVELS["realistic"], rng) for _ in range(200)]
    assert 0.9 < np.mean([0 in ids for _, ids in found]) < 1.0


@pytest.fixture(scope="module")
def small_session(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth") / "office"
    res = synthesize(get_preset("office"), root, n_frames=4, seed=3, size="small", workers=1)
    return res, load_session(root)


def test_session_output(small_session):
    res, s = small_session
    assert len(s.cameras) == 4 and s.frames == (0, 1, 2, 3)
    assert s.camera("kinect_0").depth.size == (160, 144) and s.camera("kinect_0").color.size == (320, 180)
    gt_cams, gt = s.load_gt_cameras(), s.load_gt_poses()
    assert [c.name for c in gt_cams] == [c.name for c in s.cameras] and gt.joints.shape == (4, 4, 17, 3)
    assert gt.ids.tolist() == [[0, 1, 2, 3]] * 4
    heights = gt.joints[..., 2].max(axis=-1)
    assert np.all((heights > 1.2) & (heights < 2.1))
    assert s.depth_image("kinect_1", 2).max() <= 3.86 and s.color_image("kinect_1", 2).std() > 10


def test_detections_lie_on_projected_ground_truth(small_session):
    _, s = small_session
    det, ids, gt, cams = s.load_keypoints(), s.load_gt_detection_ids(), s.load_gt_poses(), s.load_gt_cameras()
    n = 0
    for cam in cams:
        for f in s.frames:
            kp, who = det.get(cam.name, f), ids[(cam.name, f)]
            assert len(kp) == len(who)
            for person, box in zip(who, det.boxes[(cam.name, f)], strict=True):
                if person < 0:
                    continue
                uv = cam.project(gt.frame(f)[1][person])
                shown = np.isfinite(kp[list(who).index(person), :, 0])
                inside = uv[shown]
                margin = 0.15 * (box[3] - box[1]) + 3
                assert np.all(inside[:, 0] > box[0] - margin) and np.all(inside[:, 0] < box[2] + margin)
                n += 1
    assert n > 20


def digest(root: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(root.rglob("*")):
        if f.is_file():
            h.update(str(f.relative_to(root)).encode() + f.read_bytes())
    return h.hexdigest()


def test_same_seed_gives_identical_files_whatever_the_worker_count(tmp_path):
    args = dict(n_frames=2, size="small")
    synthesize(get_preset("garage"), tmp_path / "a", seed=5, workers=1, **args)
    synthesize(get_preset("garage"), tmp_path / "b", seed=5, workers=2, **args)
    synthesize(get_preset("garage"), tmp_path / "c", seed=6, workers=1, **args)
    assert digest(tmp_path / "a") == digest(tmp_path / "b") != digest(tmp_path / "c")


def test_presets_and_bad_requests():
    assert get_preset("classroom").n_cameras == 6 and get_preset("classroom-v2").n_cameras == 8
    assert get_preset("garage").mannequin and get_preset("garage").twins
    assert get_preset("office", n_cameras=2).n_cameras == 2
    with pytest.raises(InputError, match="unknown preset"):
        get_preset("kitchen")
    with pytest.raises(InputError, match="2 to 8 cameras"):
        get_preset("office", n_cameras=1)
    with pytest.raises(InputError, match="needs 7 people"):
        get_preset("classroom-v2", n_people=3)
    with pytest.raises(InputError, match="at least one frame"):
        synthesize(get_preset("office"), "/nonexistent/x", n_frames=0)
    with pytest.raises(InputError, match="unknown joint set"):
        synthesize(get_preset("office"), "/nonexistent/x", skeleton="body25")
    small = scaled(KINECT_COLOR, 0.25)
    assert small.size == (320, 180) and small.K[0, 2] == pytest.approx((639.5 + 0.5) * 0.25 - 0.5)


def test_groups_preset_renders(tmp_path):
    res = synthesize(get_preset("classroom-v2", n_cameras=2), tmp_path / "v2", n_frames=2, size="small", workers=1)
    hips = res.poses.joints[0, :, 11:13, :2].mean(axis=1)
    assert len(hips) == 7
    nearest = np.sort(np.linalg.norm(hips[:, None] - hips[None], axis=-1), axis=1)[:, 1]
    assert np.all(nearest < 1.5)  # everyone stands close to someone of their group
    assert np.isclose(Pose().R, np.eye(3)).all()


def _children(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (Linux /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _running(pid: int) -> bool:
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc (Linux)")
def test_killed_synth_leaves_no_worker_and_a_rerun_starts_clean(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "s"
    cmd = [sys.executable, "-m", "mvdhpe", "-q", "synth", "--size", "small", "--out", str(out)]
    proc = subprocess.Popen(cmd + ["--frames", "300"])
    deadline = time.monotonic() + 60
    while len(list(out.glob("*/color/*.jpg"))) < 4 and time.monotonic() < deadline:
        time.sleep(0.05)
    workers = _children(proc.pid)
    assert workers, "the renderers are running"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 10
    while any(_running(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_running(w) for w in workers)
    assert not (out / "cameras.toml").exists() and len(list(out.glob("*/color/*.jpg"))) >= 4
    subprocess.run(cmd + ["--frames", "2"], check=True)  # no --overwrite needed: it was no session
    session = load_session(out)
    assert session.frames == (0, 1) and len(list(out.glob("*/color/*.jpg"))) == 2 * len(session.cameras)
    assert not list(out.glob(".mvdhpe-partial"))


# HALPE_26: the simulator with feet

H = {n: i for i, n in enumerate(HALPE26)}
SIDES = ("left", "right")


def foot_measures(J: np.ndarray) -> dict[str, np.ndarray]:
    """Per foot (..., 2): heel to big toe, ankle height over the heel, ankle to heel, big to small toe."""

    def dist(a, b):
        return np.stack(
            [np.linalg.norm(J[..., H[f"{s}_{a}"], :] - J[..., H[f"{s}_{b}"], :], axis=-1) for s in SIDES], -1
        )

    drop = np.stack([J[..., H[f"{s}_ankle"], 2] - J[..., H[f"{s}_heel"], 2] for s in SIDES], -1)
    return {"length": dist("heel", "big_toe"), "drop": drop, "heel": dist("ankle", "heel"),
            "toes": dist("big_toe", "small_toe")}  # fmt: skip


def test_halpe26_mirror_swaps_the_feet():
    names = [HALPE26[i] for i in HALPE26_MIRROR]
    assert HALPE26_MIRROR[:17] == COCO17_MIRROR and sorted(HALPE26_MIRROR) == list(range(26))
    assert names[H["left_big_toe"]] == "right_big_toe" and names[H["right_heel"]] == "left_heel"
    assert names[H["left_small_toe"]] == "right_small_toe" and names[H["neck"]] == "neck"


def test_procedural_feet_are_anatomical():
    h = 1.75
    walk = gait_cycle(np.linspace(0, 2 * np.pi, 40), h)
    J = np.concatenate([walk, gait_extras(walk, h)], axis=1)
    m = foot_measures(J)
    assert np.allclose(m["length"], 0.14 * h, rtol=0.01)  # 24.5 cm
    assert np.all(m["drop"] > 0.02) and np.all((m["heel"] > 0.05) & (m["heel"] < 0.07))
    assert np.all((m["toes"] > 0.04) & (m["toes"] < 0.07)) and J[:, 20:, 2].min() >= 0.0
    np.testing.assert_allclose(J[:, H["head_top"], 2], h, atol=0.03)
    np.testing.assert_allclose(J[:, H["pelvis"]], (walk[:, 11] + walk[:, 12]) / 2)
    toe_up = J[:, H["left_big_toe"], 2] - J[:, H["left_heel"], 2]
    assert toe_up.max() > 0.05 and toe_up.min() < -0.02  # heel strike and push-off
    stand = standing_clip(np.random.default_rng(0), 3.0, skeleton="halpe26").joints  # unit stature
    flat = stand[:, [H["left_big_toe"], H["right_big_toe"]], 2] - stand[:, [H["left_heel"], H["right_heel"]], 2]
    assert np.abs(flat).max() < 0.005 and stand[:, 20:, 2].min() >= 0.0
    np.testing.assert_array_equal(stand[:, :17], standing_clip(np.random.default_rng(0), 3.0).joints)


def test_bvh_feet_follow_the_toe_joints():
    path = shared("mocap", "cmu", "131_01.bvh")
    coco, halpe = clip_from_bvh(path), clip_from_bvh(path, "halpe26")
    assert halpe.joints.shape == (len(coco.joints), 26, 3) and np.isfinite(halpe.joints).all()
    np.testing.assert_array_equal(halpe.joints[:, :17], coco.joints)
    m = foot_measures(halpe.joints)  # unit stature
    assert np.all((m["length"] > 0.12) & (m["length"] < 0.15)) and np.mean(m["drop"] > 0) > 0.85  # the toes bend
    motion = load_bvh(path)
    raw = to_z_up(forward_kinematics(motion))
    at = {n: raw[:, i] for i, n in enumerate(motion.names)}
    mocap = [at[f"{s}Toe_end"] - at[f"{s}Ankle"] for s in ("Left", "Right")]
    ours = [halpe.joints[:, H[f"{s}_big_toe"]] - halpe.joints[:, H[f"{s}_ankle"]] for s in SIDES]
    cos = np.sum(_unit(np.stack(mocap)) * _unit(np.stack(ours)), axis=-1)
    assert cos.min() > 0.9999  # the big toe is the mocap's toe tip, the foot scaled to 0.14 statures


def test_bvh_without_toes_gets_procedural_feet(tmp_path):
    text = shared("mocap", "other", "AV_8Walk_Meredith_HVHA_Rep1.bvh").read_text()
    (tmp_path / "no_toes.bvh").write_text(text.replace("ToeBase", "Digits"))
    clip = clip_from_bvh(tmp_path / "no_toes.bvh", "halpe26")
    m = foot_measures(clip.joints)
    assert np.isfinite(clip.joints).all() and np.allclose(m["length"], 0.14, rtol=0.01) and np.mean(m["drop"] > 0) > 0.8


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_detector_reports_feet_near_their_projections(rng):
    look, pose, cam_pose = facing_person(rng)
    pose = np.concatenate([pose, gait_extras(pose[None], look.height, flat=True)[0]])
    cam = Camera("c", KINECT_COLOR, cam_pose)
    rays = SensorRays(KINECT_COLOR, cam_pose)
    layer = render(rays, room_layer(rays, Room(10, 10, 3)), body_primitives(pose[None, :17], [look]), [look])
    radii = joint_radii(look, "halpe26")[None]
    kp, ids = detect(cam, pose[None], layer, radii, DETECTOR_LEVELS["clean"], rng, np.random.default_rng(1))
    assert kp.shape == (1, 26, 3) and ids.tolist() == [0]
    np.testing.assert_allclose(kp[0, :, :2], cam.project(pose), atol=3.0)
    assert np.all(layer.label[tuple(np.rint(cam.project(pose[20:])[:, ::-1]).astype(int).T)] == 0)  # on the shoe


@pytest.fixture(scope="module")
def halpe_session(tmp_path_factory, small_session):
    """The small office session of ``small_session`` (same seed and size) written as HALPE_26 by the CLI."""
    from mvdhpe.cli import main

    root = tmp_path_factory.mktemp("synth") / "office26"
    assert main(["-q", "synth", "--size", "small", "--frames", "4", "--seed", "3", "--skeleton", "halpe26",
                 "--out", str(root)]) == 0  # fmt: skip
    return load_session(root)


def test_halpe26_session_adds_feet_and_changes_nothing_else(small_session, halpe_session):
    coco, s = small_session[1], halpe_session
    gt, gt17 = s.load_gt_poses(), coco.load_gt_poses()
    assert gt.skeleton == "halpe26" and gt.joints.shape == (4, 4, 26, 3) and np.isfinite(gt.joints).all()
    np.testing.assert_array_equal(gt.joints[..., :17, :], gt17.joints)
    m = foot_measures(gt.joints)
    assert np.all((m["length"] > 0.18) & (m["length"] < 0.30)) and np.all(m["drop"] > 0)
    assert np.all((m["heel"] > 0.04) & (m["heel"] < 0.09)) and np.all(gt.joints[..., 20:, 2] > -0.01)
    det, det17 = s.load_keypoints(), coco.load_keypoints()
    ids, ids17 = s.load_gt_detection_ids(), coco.load_gt_detection_ids()
    assert det.skeleton == "halpe26" and ids.keys() == ids17.keys()
    assert all(np.array_equal(ids[k], ids17[k]) for k in ids)
    for cam in s.cameras:
        for f in s.frames:
            kp = det.get(cam.name, f)
            assert kp.shape[1:] == (26, 3)
            np.testing.assert_array_equal(kp[:, :17], det17.get(cam.name, f))
            np.testing.assert_array_equal(s.color_image(cam.name, f), coco.color_image(cam.name, f))


def test_halpe26_detections_lie_on_the_true_feet(halpe_session):
    s = halpe_session
    det, ids, gt = s.load_keypoints(), s.load_gt_detection_ids(), s.load_gt_poses()
    errors, n_feet = [], 0
    for cam in s.load_gt_cameras():
        for f in s.frames:
            for kp, person in zip(det.get(cam.name, f), ids[(cam.name, f)], strict=True):
                if not 0 <= person < gt.joints.shape[1]:
                    continue
                uv = cam.project(gt.frame(f)[1][person])
                body = np.ptp(uv[:17, 1]) + 1.0  # the detector's noise scales with this
                errors.append(np.linalg.norm(kp[20:, :2] - uv[20:], axis=-1) / body)
                n_feet += np.isfinite(errors[-1]).sum()
    errors = np.concatenate(errors)
    errors = errors[np.isfinite(errors)]
    assert n_feet > 50 and np.median(errors) < 0.05  # 1.5 x 1.2 % of the body per axis, some occluded (3x)
    assert np.mean(errors < 0.15) > 0.9  # the rest: left/right swaps and occlusions
