"""mvdhpe import: Azure Kinect recordings written in k4arecorder's layout from a simulated session, read back."""

from __future__ import annotations

import logging
import shutil
from fractions import Fraction

import cv2
import numpy as np
import pytest

pytest.importorskip("av")

from mvdhpe.camera import Camera, Intrinsics, Pose  # noqa: E402
from mvdhpe.cli import main  # noqa: E402
from mvdhpe.errors import DataError  # noqa: E402
from mvdhpe.io import ebml  # noqa: E402
from mvdhpe.io.azure_kinect import COLOR_RESOLUTIONS, DEPTH_MODES, camera_from_calibration  # noqa: E402
from mvdhpe.io.recordings import import_recordings, pair_captures  # noqa: E402
from mvdhpe.io.session import load_session  # noqa: E402
from mvdhpe.synth.k4a_recording import K4ASettings, calibration_json, write_k4a_recording  # noqa: E402

PERIOD = 1e9 / 30


def _enlarged(img: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    f = shape[0] // img.shape[0]
    return np.repeat(np.repeat(img, f, axis=0), f, axis=1)


def _mm(path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


@pytest.fixture(scope="module")
def rig(office_small, tmp_path_factory):
    """Four wired-sync recordings: camera 3 starts 2 frames late, camera 0 stops 2 early, camera 2 drops
    frame 5 whole, camera 1 lost the depth of frame 9 and records depth 200 µs after colour."""
    src = load_session(office_small)
    folder = tmp_path_factory.mktemp("k4a")
    frames = {0: range(0, 22), 3: range(2, 24)}
    paths, cams = [], []
    for i, cam in enumerate(src.cameras):
        settings = K4ASettings(
            f"00{i}1234", sync_mode="MASTER" if i == 0 else "SUBORDINATE", subordinate_delay_ns=160_000 * i,
            depth_delay_ns=200_000 if i == 1 else 0, start_ns=3_000_000_000 + 17_000,
        )  # fmt: skip
        path = folder / f"{cam.name}.mkv"
        cams.append(write_k4a_recording(path, src, cam.name, settings, frames.get(i), drop_color=[5] * (i == 2),
                                        drop_depth=[5] * (i == 2) + [9] * (i == 1)))  # fmt: skip
        paths.append(path)
    return src, paths, cams


@pytest.fixture(scope="module")
def imported(rig, tmp_path_factory):
    src, paths, cams = rig
    out = tmp_path_factory.mktemp("imported") / "session"
    return import_recordings(out, paths), load_session(out)


def test_recording_has_k4arecorders_layout(rig):
    import av

    _, paths, _ = rig
    with av.open(str(paths[1])) as c:
        tags = c.metadata
        assert [s.metadata["title"] for s in c.streams.video] == ["COLOR", "DEPTH", "IR"]
        assert [s.codec_context.codec_tag for s in c.streams.video] == ["MJPG", "b16g", "b16g"]
        assert c.streams.video[0].time_base == Fraction(1, 1_000_000)  # TimestampScale 1 µs
        assert c.streams.attachments[0].name == "calibration.json"
    assert tags["K4A_COLOR_MODE"] == "MJPG_720P" and tags["K4A_DEPTH_MODE"] == "NFOV_2X2BINNED"
    assert tags["K4A_WIRED_SYNC_MODE"] == "SUBORDINATE" and tags["K4A_SUBORDINATE_DELAY_NS"] == "160000"
    assert tags["K4A_DEVICE_SERIAL_NUMBER"] == "0011234" and tags["K4A_COLOR_TRACK"] == "1"
    assert b"V_MS/VFW/FOURCC" in paths[1].read_bytes()[:4096]


def test_import_gives_the_session_back(rig, imported):
    src, _, cams = rig
    report, session = imported
    # shared span: frames 2..21 of the source = slots 0..19; source frames 5 and 9 (slots 3, 7) lack a camera
    assert session.frames == tuple(k for k in range(20) if k not in (3, 7))
    assert [c.name for c in session.cameras] == [f"00{i}1234" for i in range(4)]
    assert session.fps == pytest.approx(30.0)
    for src_cam, want, got in zip(src.cameras, cams, session.cameras, strict=True):
        np.testing.assert_allclose(got.color.K, want.color.K, atol=1e-6)
        np.testing.assert_allclose(got.depth.K, want.depth.K, atol=1e-6)
        np.testing.assert_allclose(got.color.dist, np.zeros(8), atol=1e-6)
        np.testing.assert_allclose(got.depth_to_color.R, src_cam.depth_to_color.R, atol=1e-6)
        np.testing.assert_allclose(got.depth_to_color.t, src_cam.depth_to_color.t, atol=1e-6)
        for k in session.frames:
            depth = _mm(session.depth_files[got.name][k])
            assert np.array_equal(depth, _enlarged(_mm(src.depth_files[src_cam.name][k + 2]), depth.shape))
        k = session.frames[-1]
        color = session.color_image(got.name, k).astype(float)
        assert np.abs(color - _enlarged(src.color_image(src_cam.name, k + 2), color.shape)).mean() < 4
    assert any("dropped (frames 3)" in line for line in report.lines)
    assert any("without colour or depth (frames 7)" in line for line in report.lines)
    assert "18 of 20 frames have every camera; left out: 3, 7" in report.lines


@pytest.mark.parametrize("mode", ["NV12_720P", "YUY2_720P", "BGRA_720P"])
def test_raw_colour_modes(office_small, tmp_path, mode):
    src = load_session(office_small)
    view = src.cameras[0].name
    path = tmp_path / "cam.mkv"
    write_k4a_recording(path, src, view, K4ASettings("A1", color_mode=mode), frames=range(2), tracks=("COLOR", "DEPTH"))
    session = load_session(import_recordings(tmp_path / "s", [path], color_format=".png").root)
    color = session.color_image("A1", 1).astype(float)
    tolerance = 0.5 if mode.startswith("BGRA") else 4
    assert np.abs(color - _enlarged(src.color_image(view, 1), color.shape)).mean() < tolerance


def test_truncated_last_cluster_imports_the_frames_before(rig, tmp_path, caplog):
    path = tmp_path / "cut.mkv"
    shutil.copy(rig[1][0], path)
    with path.open("rb") as f:
        head = ebml.read_element(f)
        f.seek(head.end)
        seg = ebml.read_element(f)
        clusters = [e for e in ebml.children(f, seg.data_offset, seg.end) if e.id == ebml.CLUSTER]
        blocks = [b for c in clusters[-3:] for b in ebml.children(f, c.data_offset, c.end) if b.id == 0xA3]
        colour = []  # SimpleBlocks of track 1 (COLOR)
        for b in blocks:
            f.seek(b.data_offset)
            colour += [b] if f.read(1) == b"\x81" else []
    with path.open("r+b") as f:
        f.truncate(colour[-1].data_offset + 100)  # into the last frame's colour packet
    with caplog.at_level(logging.WARNING):
        report = import_recordings(tmp_path / "s", [path])
    assert load_session(report.root).frames == tuple(range(21))  # frame 21's capture was cut
    assert any("truncated" in line and "Cluster" in line for line in report.lines)
    assert "truncated" in caplog.text


def _broken(src, folder, name, **kw):
    path = folder / f"{name}.mkv"
    write_k4a_recording(path, src, src.cameras[0].name, K4ASettings("B1"), frames=range(2), **kw)
    return path


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"tracks": ("COLOR", "IR")}, "has no DEPTH track"),
        ({"calibration": False}, "has no calibration.json attachment"),
        ({"tags": {"K4A_COLOR_MODE": "RGB_720P"}}, "unknown colour mode 'RGB_720P'"),
        ({"tags": {"K4A_DEPTH_MODE": "PASSIVE_IR"}}, "depth mode 'PASSIVE_IR' (K4A_DEPTH_MODE) records no depth"),
    ],
)
def test_recording_without_what_is_needed_is_one_line_error(office_small, tmp_path, capsys, kw, message):
    path = _broken(load_session(office_small), tmp_path, "bad", **kw)
    assert main(["-q", "import", str(tmp_path / "s"), str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and str(path) in err and "\n" not in err
    assert not (tmp_path / "s" / "cameras.toml").exists()


def test_file_cut_in_its_header_is_one_line_error(rig, tmp_path, capsys):
    path = tmp_path / "head.mkv"
    path.write_bytes(rig[1][0].read_bytes()[:300])
    assert main(["-q", "import", str(tmp_path / "s"), str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert str(path) in err and "\n" not in err


def test_not_a_matroska_file(tmp_path):
    path = tmp_path / "x.mkv"
    path.write_bytes(b"hello world")
    with pytest.raises(DataError, match="not a Matroska"):
        import_recordings(tmp_path / "s", [path])


def test_pairing_keeps_frame_times_and_reports_gaps():
    grid = [round(k * PERIOD) for k in range(10)]
    a = [(t, True) for t in grid]
    b = [(t + 900_000, k != 4) for k, t in enumerate(grid) if k != 6]  # 0.9 ms late, frame 6 dropped
    b.insert(2, (grid[2] + 1_000, True))  # a second capture in slot 2
    pairing = pair_captures([a, b], 30.0)
    assert pairing.kept == [0, 1, 2, 3, 5, 7, 8, 9]
    assert pairing.missing == [[], [6]] and pairing.incomplete == [[], [4]] and pairing.extra == [0, 1]
    assert pairing.frames[1] == {0: 0, 1: 1, 2: 2, 4: 3, 6: 5, 7: 7, 8: 8, 9: 9}  # the doubled capture 3 is left out
    assert max(pairing.off_grid_ns) == pytest.approx(900_000, abs=2_000)


def test_calibration_json_round_trips_the_rational_model(rng):
    dist = rng.normal(0, 0.1, 8)
    color = Intrinsics([[612.3, 0, 641.2], [0, 611.9, 362.7], [0, 0, 1]], 1280, 720, dist)
    depth = Intrinsics([[252.1, 0, 160.3], [0, 252.4, 150.1], [0, 0, 1]], 320, 288, rng.normal(0, 0.1, 8))
    d2c = Pose.from_rvec([0.1, -0.02, 0.01], [-0.032, -0.002, 0.004])
    cam = Camera("X", color, Pose(), depth, d2c)
    modes = COLOR_RESOLUTIONS["720P"], DEPTH_MODES["NFOV_2X2BINNED"]
    back = camera_from_calibration(calibration_json(cam, *modes), "X", *modes, "test")
    np.testing.assert_allclose(back.color.K, color.K, atol=1e-9)
    np.testing.assert_allclose(back.color.dist, dist, atol=1e-12)
    np.testing.assert_allclose(back.depth.dist, depth.dist, atol=1e-12)
    np.testing.assert_allclose(back.depth_to_color.matrix, d2c.matrix, atol=1e-12)
