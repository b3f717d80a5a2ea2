"""Videos as a camera's colour frames: sessions with ``<camera>/color.<video>``, ``mvdhpe detect`` on
video files, and the errors for videos that do not fit."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from mvdhpe.cli import main
from mvdhpe.errors import DataError
from mvdhpe.io.session import load_session
from mvdhpe.io.video import VideoFrame, read_video_frame, video_info


def write_video(path, frames_bgr, fps=30.0, codec="FFV1"):
    """Frames (H, W, 3) BGR into a video file."""
    h, w = frames_bgr[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), fps, (w, h))
    assert writer.isOpened(), f"OpenCV cannot write {codec} here"
    for img in frames_bgr:
        writer.write(img)
    writer.release()
    return path


def as_videos(src, dest, suffix=".mkv", codec="FFV1"):
    """A copy of session ``src`` whose colour frames are one video per camera (``color/`` removed)."""
    shutil.copytree(src, dest)
    for cam_dir in (p for p in dest.iterdir() if (p / "color").is_dir()):
        files = sorted((cam_dir / "color").iterdir())
        write_video(cam_dir / f"color{suffix}", [cv2.imread(str(f)) for f in files], codec=codec)
        shutil.rmtree(cam_dir / "color")
    return dest


@pytest.fixture(scope="module")
def video_session(office_rgb, tmp_path_factory):
    return as_videos(office_rgb, tmp_path_factory.mktemp("video") / "office")


def test_a_session_reads_its_colour_frames_from_videos(office_rgb, video_session):
    images, video = load_session(office_rgb), load_session(video_session)
    assert video.frames == images.frames and len(video.frames) == 24
    for frame in (0, 7, 23, 3):  # in order, then back: a seek
        a, b = images.color_image("kinect_2", frame), video.color_image("kinect_2", frame)
        assert a.shape == b.shape and np.abs(a.astype(int) - b.astype(int)).mean() < 2.0  # FFV1 (chroma subsampled)
        assert np.abs(a.astype(int) - video.color_image("kinect_2", (frame + 5) % 24).astype(int)).mean() > 2.0


def test_video_frames_read_out_of_order_equal_those_read_in_order(tmp_path):
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(12)]
    path = write_video(tmp_path / "v.avi", frames, codec="MJPG")
    assert video_info(path)[0] == 12
    in_order = [read_video_frame(VideoFrame(path, i)) for i in range(12)]
    for i in (9, 2, 11, 0, 5):
        np.testing.assert_array_equal(read_video_frame(VideoFrame(path, i)), in_order[i])
    with pytest.raises(DataError, match="has no frame 12"):
        read_video_frame(VideoFrame(path, 12))


def test_run_takes_a_colour_only_session_of_videos(video_session, rgb_run, tmp_path):
    assert main(["-q", "run", str(video_session), "--out", str(tmp_path / "v")]) == 0
    by_video, by_image = (json.loads((d / "metrics.json").read_text()) for d in (tmp_path / "v", rgb_run))
    assert by_video["similarity.pcp.average"] == pytest.approx(by_image["similarity.pcp.average"], abs=3.0)
    assert by_video["camera.similarity.rotation_deg_mean"] < 2 * by_image["camera.similarity.rotation_deg_mean"] + 0.5
    assert (tmp_path / "v" / "report.html").stat().st_size > 0


def test_a_video_that_does_not_fit_the_session_is_named(office_rgb, tmp_path):
    session = as_videos(office_rgb, tmp_path / "s", ".avi", "MJPG")
    video = session / "kinect_1" / "color.avi"
    small = [cv2.resize(read_video_frame(VideoFrame(video, i)), (100, 60)) for i in range(3)]
    write_video(video, small, codec="MJPG")
    with pytest.raises(DataError, match="color.avi is 100x60 but cameras.toml says 320x180"):
        load_session(session)
    (session / "kinect_1" / "color").mkdir()
    shutil.copy(office_rgb / "kinect_1" / "color" / "000000.jpg", session / "kinect_1" / "color")
    with pytest.raises(DataError, match="both as color.avi and a color/ folder"):
        load_session(session)
    shutil.rmtree(session / "kinect_1" / "color")
    video.write_bytes(b"not a video at all")
    with pytest.raises(DataError, match="color.avi is not a video OpenCV can read|holds no decodable frame"):
        load_session(session)


def test_detect_runs_on_a_video_file(tmp_path, capsys):
    pytest.importorskip("ai_edge_litert", reason="ai-edge-litert (extra 'detect') is not installed")
    from mvdhpe.detection.images import find_images

    frames = [np.full((96, 128, 3), 40 * i, np.uint8) for i in range(3)]
    video = write_video(tmp_path / "cam_a.mp4", frames, codec="mp4v")
    assert sorted(find_images(video)) == [("cam_a", 0), ("cam_a", 1), ("cam_a", 2)]
    try:
        code = main(["-q", "detect", str(video), "--out", str(tmp_path / "d"), "--no-overlays"])
    except DataError as exc:
        pytest.skip(f"MoveNet weights not installed: {exc}")
    assert code == 0
    doc = json.loads((tmp_path / "d" / "keypoints2d.json").read_text())
    assert len(doc["images"]) == 3 and all("cam_a.mp4[frame" in img["file_name"] for img in doc["images"])
