import cv2
import numpy as np
import pytest

from mvdhpe.camera import Camera, Intrinsics, Pose
from mvdhpe.errors import DataError, InputError
from mvdhpe.io.keypoints2d import Detections2D
from mvdhpe.io.session import SessionWriter, load_session
from mvdhpe.synth.procedural import walking_people

COLOR = Intrinsics(np.array([[80.0, 0, 31.5], [0, 80, 23.5], [0, 0, 1]]), 64, 48)
DEPTH = Intrinsics(np.array([[60.0, 0, 19.5], [0, 60, 15.5], [0, 0, 1]]), 40, 32)


def small_rig(n=2):
    return [Camera(f"cam{i}", COLOR, Pose(), DEPTH, Pose(np.eye(3), [-0.03, 0, 0])) for i in range(n)]


def write(root, rng, frames=(0, 1, 2), cams=None, gt=True):
    cams = cams or small_rig()
    images = {}
    with SessionWriter(root, cams, fps=15, color_format=".png") as w:
        for cam in cams:
            for f in frames:
                color = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
                depth = np.round(rng.uniform(0.5, 3.0, (32, 40)), 3)
                w.write_frame(cam.name, f, color, depth)
                images[(cam.name, f)] = (color, depth)
        if gt:
            w.write_ground_truth([c.with_pose(Pose(np.eye(3), [i, 0, 0])) for i, c in enumerate(cams)],
                                 walking_people(2, len(frames)))  # fmt: skip
        kp = rng.random((1, 17, 3)) * 40
        w.write_keypoints(Detections2D("coco17", {(c.name, f): kp for c in cams for f in frames}))
    return images


def test_write_then_read_round_trip(tmp_path, rng):
    images = write(tmp_path / "s", rng)
    s = load_session(tmp_path / "s")
    assert [c.name for c in s.cameras] == ["cam0", "cam1"] and s.frames == (0, 1, 2) and s.fps == 15
    color, depth = images[("cam1", 2)]
    np.testing.assert_array_equal(s.color_image("cam1", 2), color)
    np.testing.assert_allclose(s.depth_image("cam1", 2), depth, atol=1e-6)
    assert s.camera("cam0").depth == DEPTH
    assert [c.pose.t[0] for c in s.load_gt_cameras()] == [0, 1]
    assert s.load_gt_poses().num_frames == 3
    assert s.load_keypoints().get("cam1", 1).shape == (1, 17, 3)
    assert s.check_frames() == 12
    reg = s.registered_depth("cam0", 0)
    assert reg.shape == (48, 64) and 0.4 < np.median(reg[reg > 0]) < 3.1


def test_a_subset_or_shifted_session_gives_the_detections_it_was_made_with(tmp_path, rng):
    write(tmp_path / "s", rng)
    s = load_session(tmp_path / "s")
    part = s.subset([1, 2])
    assert part.load_keypoints() is part.load_keypoints_cached()  # not the files, which hold frame 0 too
    np.testing.assert_array_equal(part.load_keypoints().get("cam0", 2), s.load_keypoints().get("cam0", 2))
    moved = s.shifted({"cam1": 1})  # cam1 started a frame later: its own frame 0 is frame 1
    assert moved.frames == (1, 2)
    np.testing.assert_array_equal(moved.load_keypoints().get("cam1", 1), s.load_keypoints().get("cam1", 0))


def test_missing_frame_is_reported_and_common_sync_drops_it(tmp_path, rng):
    write(tmp_path / "s", rng)
    (tmp_path / "s" / "cam1" / "color" / "000001.png").unlink()
    with pytest.raises(DataError, match=r"cam1/color lacks \[1\]"):
        load_session(tmp_path / "s")
    assert load_session(tmp_path / "s", sync="common").frames == (0, 2)
    with pytest.raises(DataError, match='frames = "common" under \\[metadata\\]'):
        load_session(tmp_path / "s")
    toml = tmp_path / "s" / "cameras.toml"
    text = toml.read_text()
    toml.write_text(text.replace("[metadata]\n", '[metadata]\nframes = "common"\n'))
    assert load_session(tmp_path / "s").frames == (0, 2)  # every command reads the session so
    toml.write_text(text.replace("[metadata]\n", '[metadata]\nframes = "shared"\n'))
    with pytest.raises(DataError, match=r'frames must be "all" .* or "common" .*, got \'shared\''):
        load_session(tmp_path / "s")


def test_depth_of_wrong_type_or_size(tmp_path, rng):
    write(tmp_path / "s", rng, frames=(0, 1, 2, 3))  # frame 3 good: opening samples frames 0, 2 and 3
    d = tmp_path / "s" / "cam0" / "depth"
    cv2.imwrite(str(d / "000000.png"), np.zeros((32, 40), np.uint8))
    cv2.imwrite(str(d / "000001.png"), np.zeros((30, 40), np.uint16))
    (d / "000002.png").write_bytes(b"not a png")
    s = load_session(tmp_path / "s")
    with pytest.raises(DataError, match="uint16 millimetres"):
        s.depth_image("cam0", 0)
    with pytest.raises(DataError, match="40x30 but cameras.toml says depth 40x32"):
        s.depth_image("cam0", 1)
    with pytest.raises(DataError, match="is not a readable image"):
        s.depth_image("cam0", 2)
    with pytest.raises(DataError, match="no depth frame 7"):
        s.depth_image("cam0", 7)
    with pytest.raises(DataError, match="uint16"):
        s.check_frames()


def test_inconsistent_camera_counts(tmp_path, rng):
    write(tmp_path / "s", rng)
    (tmp_path / "s" / "cam9" / "color").mkdir(parents=True)
    with pytest.raises(DataError, match=r"camera folders \['cam9'\] are not in cameras.toml"):
        load_session(tmp_path / "s")
    write(tmp_path / "t", rng, cams=small_rig(3), gt=False)
    (tmp_path / "t" / "gt").mkdir()
    (tmp_path / "s" / "gt" / "calibration.toml").replace(tmp_path / "t" / "gt" / "calibration.toml")
    with pytest.raises(DataError, match="has cameras"):
        load_session(tmp_path / "t")


def test_existing_session_is_not_overwritten_and_failed_write_is_not_a_session(tmp_path, rng):
    write(tmp_path / "s", rng)
    before = (tmp_path / "s" / "cameras.toml").read_text()
    with pytest.raises(DataError, match="already holds a session"):
        SessionWriter(tmp_path / "s", small_rig())
    assert (tmp_path / "s" / "cameras.toml").read_text() == before
    with pytest.raises(InputError):
        with SessionWriter(tmp_path / "u", small_rig()) as w:
            w.write_frame("cam0", 0, np.zeros((48, 64, 3), np.uint8), np.ones((32, 40)))
            w.write_frame("cam0", 1, np.zeros((10, 10, 3), np.uint8), np.ones((32, 40)))
    assert not (tmp_path / "u" / "cameras.toml").exists()
    with pytest.raises(DataError, match="not a session folder"):
        load_session(tmp_path / "u")
    with SessionWriter(tmp_path / "u", small_rig()) as w:  # the unfinished folder is cleared first
        for cam in ("cam0", "cam1"):
            w.write_frame(cam, 5, np.zeros((48, 64, 3), np.uint8), np.ones((32, 40)))
    assert load_session(tmp_path / "u").frames == (5,)


def test_overwrite_replaces_every_frame(tmp_path, rng):
    write(tmp_path / "s", rng, frames=(0, 1, 2, 3))
    (tmp_path / "s" / "notes.txt").write_text("mine")
    with SessionWriter(tmp_path / "s", small_rig(), overwrite=True) as w:
        w.write_frame("cam0", 0, np.zeros((48, 64, 3), np.uint8), np.ones((32, 40)))
        w.write_frame("cam1", 0, np.zeros((48, 64, 3), np.uint8), np.ones((32, 40)))
    s = load_session(tmp_path / "s")
    assert s.frames == (0,) and s.load_gt_poses() is None and s.load_keypoints() is None
    assert (tmp_path / "s" / "notes.txt").read_text() == "mine"


def test_writer_rejects_bad_frames(tmp_path):
    w = SessionWriter(tmp_path / "s", small_rig())
    with pytest.raises(InputError, match="unknown camera"):
        w.write_frame("nope", 0, np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(InputError, match="needs depth"):
        w.write_frame("cam0", 0, np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(InputError, match="depth frame"):
        w.write_frame("cam0", 0, np.zeros((48, 64, 3), np.uint8), np.ones((3, 3)))


def test_copy_frame_keeps_bytes_and_checks_size(tmp_path):
    intr = Intrinsics(np.array([[500.0, 0, 32], [0, 500, 24], [0, 0, 1]]), 64, 48)
    img = np.zeros((48, 64, 3), np.uint8)
    img[10:20, 10:30] = 200
    ok, buf = cv2.imencode(".jpg", img)
    src = tmp_path / "src.jpg"
    src.write_bytes(buf.tobytes())
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), img[:20, :20])
    with SessionWriter(tmp_path / "s", [Camera("c0", intr, Pose())]) as w:
        w.copy_frame("c0", 12, src)
        with pytest.raises(DataError, match="expected a 64x48 image"):
            w.copy_frame("c0", 13, small)
    session = load_session(tmp_path / "s")
    assert session.frames == (12,) and session.color_files["c0"][12].read_bytes() == src.read_bytes()


@pytest.mark.parametrize("suffix", [".jpg", ".png"])
def test_truncated_images_are_named_not_half_read(tmp_path, suffix):
    from mvdhpe.io.image_files import decode_image

    img = (np.arange(64 * 48 * 3) % 251).astype(np.uint8).reshape(48, 64, 3)
    path = tmp_path / f"frame{suffix}"
    cv2.imwrite(str(path), img)
    assert decode_image(path).shape == (48, 64, 3)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match="truncated"):
        decode_image(path)
