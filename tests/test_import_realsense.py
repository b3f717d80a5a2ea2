"""mvdhpe import: RealSense recordings written in librealsense's rosbag layout from a simulated session, read back."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

pytest.importorskip("rosbags")

from mvdhpe.cli import main  # noqa: E402
from mvdhpe.errors import DataError  # noqa: E402
from mvdhpe.io.realsense import _brown, lens, open_bag  # noqa: E402
from mvdhpe.io.recordings import import_recordings  # noqa: E402
from mvdhpe.io.session import load_session  # noqa: E402
from mvdhpe.synth.realsense_bag import BagSettings, write_realsense_bag  # noqa: E402

ENCODINGS = ("rgb8", "bgr8", "rgba8", "yuyv")


def _mm(path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


@pytest.fixture(scope="module")
def rig(office_small, tmp_path_factory):
    """Four bags on the host clock: camera 3 starts 2 frames late, camera 0 stops 2 early, camera 2 drops frame 5
    whole and stores depth in 0.5 mm units, camera 1 lost the depth of frame 9 and its colour comes 3 ms after depth;
    one colour encoding each."""
    src = load_session(office_small)
    folder = tmp_path_factory.mktemp("bags")
    frames = {0: range(0, 22), 3: range(2, 24)}
    paths, cams = [], []
    for i, cam in enumerate(src.cameras):
        settings = BagSettings(
            f"83{i}61200",
            color_encoding=ENCODINGS[i],
            depth_units=0.0005 if i == 2 else 0.001,
            color_offset_ns=3_000_000 if i == 1 else 0,
            start_ns=1_700_000_000_000_000_000 + 7 * i,
        )
        path = folder / f"{cam.name}.bag"
        cams.append(write_realsense_bag(path, src, cam.name, settings, frames.get(i), drop_color=[5] * (i == 2),
                                        drop_depth=[5] * (i == 2) + [9] * (i == 1)))  # fmt: skip
        paths.append(path)
    return src, paths, cams


@pytest.fixture(scope="module")
def imported(rig, tmp_path_factory):
    out = tmp_path_factory.mktemp("imported") / "session"
    return import_recordings(out, rig[1], color_format=".png"), load_session(out)


def test_bag_has_librealsenses_layout(rig):
    from rosbags.rosbag1 import Reader

    with Reader(rig[1][1]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
    assert types["/file_version"] == "std_msgs/msg/UInt32"
    assert types["/device_0/info"] == "diagnostic_msgs/msg/KeyValue"
    assert types["/device_0/sensor_0/option/Depth Units/value"] == "std_msgs/msg/Float32"
    for prefix in ("/device_0/sensor_0/Depth_0", "/device_0/sensor_1/Color_0"):
        assert types[f"{prefix}/info"] == "realsense_msgs/msg/StreamInfo"
        assert types[f"{prefix}/info/camera_info"] == "sensor_msgs/msg/CameraInfo"
        assert types[f"{prefix}/tf/0"] == "geometry_msgs/msg/Transform"
        assert types[f"{prefix}/image/data"] == "sensor_msgs/msg/Image"
        assert types[f"{prefix}/image/metadata"] == "diagnostic_msgs/msg/KeyValue"
    rec = open_bag(rig[1][1])
    assert (rec.serial, rec.fps, rec.timestamp_domain) == ("83161200", 30.0, "Global Time")
    assert (rec.depth.encoding, rec.color.encoding) == ("mono16", "bgr8")


def test_import_gives_the_session_back(rig, imported):
    src, _, cams = rig
    report, session = imported
    # shared span: frames 2..21 of the source = slots 0..19; source frames 5 and 9 (slots 3, 7) lack a camera
    assert session.frames == tuple(k for k in range(20) if k not in (3, 7))
    assert [c.name for c in session.cameras] == [f"83{i}61200" for i in range(4)]
    assert session.fps == pytest.approx(30.0)
    for i, (src_cam, got) in enumerate(zip(src.cameras, session.cameras, strict=True)):
        for want, have in ((src_cam.color, got.color), (src_cam.depth, got.depth)):
            assert have.size == want.size
            np.testing.assert_allclose(have.K, want.K, atol=1e-6)
            np.testing.assert_allclose(have.dist[:5], want.dist[:5], atol=1e-6)
        np.testing.assert_allclose(got.depth_to_color.R, src_cam.depth_to_color.R, atol=1e-6)
        np.testing.assert_allclose(got.depth_to_color.t, src_cam.depth_to_color.t, atol=1e-6)
        for k in session.frames:
            assert np.array_equal(_mm(session.depth_files[got.name][k]), _mm(src.depth_files[src_cam.name][k + 2]))
        k = session.frames[-1]
        color = session.color_image(got.name, k).astype(int)
        diff = np.abs(color - src.color_image(src_cam.name, k + 2))
        assert diff.mean() < 3 if ENCODINGS[i] == "yuyv" else diff.max() == 0
    assert any("dropped (frames 3)" in line for line in report.lines)
    assert any("without colour or depth (frames 7)" in line for line in report.lines)
    assert "18 of 20 frames have every camera; left out: 3, 7" in report.lines


def test_cli_imports_bags(rig, tmp_path, capsys):
    assert main(["-q", "import", str(tmp_path / "s"), *map(str, rig[1][:2])]) == 0
    out = capsys.readouterr().out
    assert "mvdhpe import: 2 cameras" in out and "21 of 22 frames have every camera; left out: 9" in out


def test_hardware_clocks_are_paired_at_the_first_frame_and_left_to_synchronise(office_small, tmp_path, caplog):
    src = load_session(office_small)
    paths = []
    for i, cam in enumerate(src.cameras[:2]):
        settings = BagSettings(f"H{i}", timestamp_domain="Hardware Clock", start_ns=10**9 * (1 + 40 * i))
        paths.append(tmp_path / f"{i}.bag")
        write_realsense_bag(paths[-1], src, cam.name, settings, frames=range(4))
    with caplog.at_level(logging.WARNING):
        report = import_recordings(tmp_path / "s", paths)
    assert report.frames == 4 and "timestamp domain Hardware Clock" in caplog.text
    assert not load_session(tmp_path / "s").synchronised  # mvdhpe run finds the offsets


def test_an_azure_kinect_and_a_realsense_never_share_a_clock(office_small, tmp_path, caplog):
    """A wired-sync Azure Kinect counts device time, a RealSense on Global Time its host's: mixed, the
    recordings are paired from their first frames and left to the synchronise stage."""
    pytest.importorskip("av")
    from mvdhpe.synth.k4a_recording import K4ASettings, write_k4a_recording

    src = load_session(office_small)
    kinect, bag = tmp_path / "k.mkv", tmp_path / "r.bag"
    write_k4a_recording(kinect, src, "kinect_0", K4ASettings("000111", sync_mode="MASTER"), frames=range(4))
    write_realsense_bag(bag, src, "kinect_1", BagSettings("222333", start_ns=1_700_000_000 * 10**9), frames=range(4))
    with caplog.at_level(logging.WARNING):
        report = import_recordings(tmp_path / "s", [kinect, bag])
    assert report.frames == 4 and "a clock of another device family" in caplog.text
    assert not load_session(tmp_path / "s").synchronised


def test_inverse_brown_conrady_is_fitted_and_other_models_named():
    K = np.array([[615.0, 0, 320.0], [0, 615.0, 240.0], [0, 0, 1]])
    inverse = np.array([0.05, -0.02, 0.001, -0.0005, 0.003])
    dist, fisheye = lens("Inverse Brown Conrady", inverse, K, (640, 480), "test")
    assert not fisheye
    x, y = np.meshgrid(np.linspace(-0.5, 0.5, 9), np.linspace(-0.4, 0.4, 7))
    ux, uy = _brown(x.ravel(), y.ravel(), inverse)  # distorted (x, y) -> undistorted (ux, uy)
    px, py = _brown(ux, uy, dist)  # the fitted OpenCV model distorts them back
    assert np.max(np.hypot(px - x.ravel(), py - y.ravel())) * 615 < 0.05
    assert lens("Inverse Brown Conrady", np.zeros(5), K, (640, 480), "t")[0].tolist() == [0] * 5
    assert lens("Kannala Brandt4", np.array([0.1, 0.2, 0.3, 0.4, 0]), K, (640, 480), "t")[1]
    for model, coeffs in (("Ftheta", [0.9, 0, 0, 0, 0]), ("Modified Brown Conrady", [0.1, 0, 0.01, 0, 0])):
        with pytest.raises(DataError, match=f"lens model '{model}'"):
            lens(model, np.array(coeffs), K, (640, 480), "t")


def _broken(src, folder, **kw):
    path = folder / "bad.bag"
    write_realsense_bag(path, src, src.cameras[0].name, kw.pop("settings", BagSettings("B1")), frames=range(2), **kw)
    return path


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"omit": ["Depth"]}, "has no depth stream"),
        ({"omit": ["Color"]}, "has no colour stream"),
        ({"omit": ["camera_info"]}, "has no depth camera_info (/device_0/sensor_0/Depth_0/info/camera_info)"),
        ({"settings": BagSettings("B1", depth_encoding="32FC1")}, "has encoding '32FC1'"),
        ({"settings": BagSettings("B1", color_model="Ftheta")}, "lens model 'Ftheta'"),
    ],
)
def test_bag_without_what_is_needed_is_one_line_error(office_small, tmp_path, capsys, kw, message):
    path = _broken(load_session(office_small), tmp_path, **kw)
    assert main(["-q", "import", str(tmp_path / "s"), str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and str(path) in err and "\n" not in err
    assert not (tmp_path / "s" / "cameras.toml").exists()


@pytest.mark.parametrize("cut", [0.5, 0.999, 20])
def test_truncated_or_foreign_file_is_one_line_error(rig, tmp_path, capsys, cut):
    path = tmp_path / "cut.bag"
    data = rig[1][0].read_bytes() if cut != 20 else b"hello, not a bag at all"
    path.write_bytes(data[: int(len(data) * cut)] if cut < 1 else data)
    assert main(["-q", "import", str(tmp_path / "s"), str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert str(path) in err and "\n" not in err
    assert ("truncated" in err) if cut < 1 else ("not a rosbag v1 file" in err)


def test_missing_tf_and_units_are_assumed_with_a_warning(office_small, tmp_path, caplog):
    with caplog.at_level(logging.WARNING):
        rec = open_bag(_broken(load_session(office_small), tmp_path, omit=["tf", "Depth Units", "device_info"]))
    assert rec.serial == "bad" and rec.depth_units == 0.001 and np.array_equal(rec.camera.depth_to_color.R, np.eye(3))
    assert "assuming the identity" in caplog.text and "assuming 0.001 m" in caplog.text
