"""Simulated Azure Kinect recordings: a session camera's frames written as ``k4arecorder`` writes them.

For tests and benchmarks of ``mvdhpe import``. The file has k4arecorder's layout: ``COLOR``
(``V_MS/VFW/FOURCC`` MJPG, NV12, YUY2 or BGRA), ``DEPTH`` and ``IR`` (``b16g``, big-endian) tracks,
a 1 µs TimestampScale, the ``calibration.json`` attachment in the SDK's schema and the K4A tags.
PyAV (FFmpeg's Matroska muxer) writes the file; two things that muxer will not write are patched
in place afterwards, each in a field of unchanged size: the FOURCC of raw tracks (FFmpeg only
writes FOURCCs it knows for raw video) and the TimestampScale (FFmpeg always uses 1 ms; the
packets are given to it in µs, so the patched scale makes them right). The IMU track is left out.

Session frames are enlarged by whole factors to the modes' sizes (depth by pixel repetition, so
depth values stay exact); the camera returned is the one the recording describes.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from ..camera import Camera, Intrinsics, Pose
from ..errors import InputError
from ..io import ebml
from ..io.azure_kinect import COLOR_RESOLUTIONS, DEPTH_MODES, Mode, import_av
from ..io.session import Session

_TRACKS, _TRACK_ENTRY, _CODEC_PRIVATE = 0x1654AE6B, 0xAE, 0x63A2
_INFO, _TIMESTAMP_SCALE, _TAGS = 0x1549A966, 0x2AD7B1, 0x1254C367
#: FOURCC -> bits per pixel; FFmpeg is given a raw RGB format (it writes those as V_MS/VFW/FOURCC)
BITS = {"MJPG": 24, "NV12": 12, "YUY2": 16, "BGRA": 32, "b16g": 16}


@dataclass(frozen=True)
class K4ASettings:
    """How the simulated device records: modes, serial number and clock (all times in ns)."""

    serial: str
    color_mode: str = "MJPG_720P"
    depth_mode: str = "NFOV_2X2BINNED"
    sync_mode: str = "STANDALONE"
    subordinate_delay_ns: int = 0
    depth_delay_ns: int = 0
    start_ns: int = 1_000_000_000  #: device time of the session's frame 0 (on the master's clock)
    fps: int = 30


def scaled_intrinsics(intr: Intrinsics, factor: int) -> Intrinsics:
    """Intrinsics of an image enlarged ``factor`` times (pixel centres at integers)."""
    K = intr.K.copy()
    K[:2, :2] *= factor
    K[:2, 2] = factor * (K[:2, 2] + 0.5) - 0.5
    return Intrinsics(K, intr.width * factor, intr.height * factor, intr.dist)


def _factor(intr: Intrinsics, size: tuple[int, int], what: str) -> int:
    f = size[0] // intr.width
    if (intr.width * f, intr.height * f) != size:
        raise InputError(f"{what} {intr.width}x{intr.height} does not enlarge to {size[0]}x{size[1]} by a whole factor")
    return f


def _unitised(intr: Intrinsics, mode: Mode) -> list[float]:
    """The SDK's 14 parameters ``cx cy fx fy k1..k6 codx cody p2 p1`` of a mode's intrinsics."""
    (bw, bh), (ox, oy), _ = mode
    d = np.zeros(8)
    d[: min(8, intr.dist.size)] = intr.dist[:8]
    k1, k2, p1, p2, k3, k4, k5, k6 = d.tolist()
    K = intr.K
    cx, cy = (K[0, 2] + 0.5 + ox) / bw, (K[1, 2] + 0.5 + oy) / bh
    return [cx, cy, K[0, 0] / bw, K[1, 1] / bh, k1, k2, k3, k4, k5, k6, 0.0, 0.0, p2, p1]


def calibration_json(cam: Camera, color_mode: Mode, depth_mode: Mode) -> str:
    """An SDK ``calibration.json`` (CalibrationInformation) for an RGBD camera in the given modes."""

    def sensor(location, purpose, intr, mode, rt, size):
        return {
            "Intrinsics": {"ModelParameterCount": 14, "ModelParameters": _unitised(intr, mode),
                           "ModelType": "CALIBRATION_LensDistortionModelBrownConrady"},
            "Location": location, "Purpose": purpose, "MetricRadius": 1.7,
            "Rt": {"Rotation": rt.R.reshape(-1).tolist(), "Translation": rt.t.tolist()},
            "SensorHeight": size[1], "SensorWidth": size[0],
            "Shutter": "CALIBRATION_ShutterTypeUndefined", "ThermalAdjustmentParams": {"Params": [0.0] * 12},
        }  # fmt: skip

    cams = [
        sensor("CALIBRATION_CameraLocationD0", "CALIBRATION_CameraPurposeDepth", cam.depth, depth_mode, Pose(),
               (1024, 1024)),
        sensor("CALIBRATION_CameraLocationPV0", "CALIBRATION_CameraPurposePhotoVideo", cam.color, color_mode,
               cam.depth_to_color, (4096, 3072)),
    ]  # fmt: skip
    info = {"Cameras": cams, "InertialSensors": [], "Metadata": {"SerialId": cam.name, "Version": {"Major": 1}}}
    return json.dumps({"CalibrationInformation": info})


def encode_color(rgb: np.ndarray, fmt: str) -> bytes:
    """(H, W, 3) uint8 RGB -> one COLOR packet in a K4A colour format."""
    if fmt == "MJPG":
        return cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
    if fmt == "BGRA":
        return cv2.cvtColor(rgb, cv2.COLOR_RGB2BGRA).tobytes()
    if fmt == "YUY2":
        return cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_YUY2).tobytes()
    h, w = rgb.shape[:2]
    i420 = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420).reshape(-1)
    u, v = i420[h * w : h * w * 5 // 4], i420[h * w * 5 // 4 :]
    return i420[: h * w].tobytes() + np.stack([u, v], axis=1).tobytes()


def _duration_us_to_ms(match: re.Match) -> bytes:
    h, m, sec = match.group().decode().split(":")
    ns = round((int(h) * 3600 + int(m) * 60 + float(sec)) * 1e6)  # the value, read as µs, in ns
    return f"{ns // 3_600_000_000_000:02d}:{ns // 60_000_000_000 % 60:02d}:{ns % 60_000_000_000 / 1e9:012.9f}".encode()


def _bitmap_info(intr: Intrinsics, fourcc: str) -> list[tuple[int, bytes]]:
    """(offset, bytes) to set in a track's BITMAPINFOHEADER: height, bit count, FOURCC, image size."""
    bits = BITS[fourcc]
    return [(8, intr.height.to_bytes(4, "little")), (14, bits.to_bytes(2, "little")), (16, fourcc.encode()),
            (20, (intr.width * intr.height * bits // 8).to_bytes(4, "little"))]  # fmt: skip


def _patch(path: Path, tracks: list[tuple[Intrinsics, str]]) -> None:
    """Set the TimestampScale to 1 µs and each video track's BITMAPINFOHEADER (see :func:`_bitmap_info`)."""
    with path.open("r+b") as f:
        head = ebml.read_element(f)
        f.seek(head.end)
        seg = ebml.read_element(f)
        for top in ebml.children(f, seg.data_offset, seg.end):
            if top.id == _INFO:
                scale = next(e for e in ebml.children(f, top.data_offset, top.end) if e.id == _TIMESTAMP_SCALE)
                f.seek(scale.data_offset)
                f.write((1000).to_bytes(scale.size, "big"))
            if top.id == _TAGS:  # FFmpeg's per-track DURATION tags: its "ms" were µs
                f.seek(top.data_offset)
                data = f.read(top.size)
                f.seek(top.data_offset)
                f.write(re.sub(rb"\d\d:\d\d:\d\d\.\d{9}", _duration_us_to_ms, data))
            if top.id == _TRACKS:
                entries = [e for e in ebml.children(f, top.data_offset, top.end) if e.id == _TRACK_ENTRY]
                for entry, (intr, fourcc) in zip(entries, tracks, strict=True):
                    cp = next(e for e in ebml.children(f, entry.data_offset, entry.end) if e.id == _CODEC_PRIVATE)
                    for offset, value in _bitmap_info(intr, fourcc):
                        f.seek(cp.data_offset + offset)
                        f.write(value)


def _device_ns(s: K4ASettings, frame: int) -> int:
    """Device time of a frame's colour exposure."""
    return s.start_ns + round(frame * 1e9 / s.fps) + s.subordinate_delay_ns


def _tags(s: K4ASettings, tracks: tuple[str, ...], start_offset_ns: int) -> dict[str, str]:
    """k4arecorder's tags; ``K4A_<track>_TRACK`` is the TrackUID (FFmpeg's bit-exact UIDs: 1, 2, ...)."""
    tags = {f"K4A_{name}_TRACK": str(i + 1) for i, name in enumerate(tracks)}
    tags.update(K4A_COLOR_MODE=s.color_mode, K4A_DEPTH_MODE=s.depth_mode, K4A_IR_MODE="ACTIVE",
                K4A_DEPTH_DELAY_NS=str(s.depth_delay_ns), K4A_WIRED_SYNC_MODE=s.sync_mode,
                K4A_SUBORDINATE_DELAY_NS=str(s.subordinate_delay_ns), K4A_START_OFFSET_NS=str(start_offset_ns),
                K4A_DEVICE_SERIAL_NUMBER=s.serial, K4A_CALIBRATION_FILE="calibration.json",
                K4A_COLOR_FIRMWARE_VERSION="1.6.110", K4A_DEPTH_FIRMWARE_VERSION="1.6.79")  # fmt: skip
    return tags


def write_k4a_recording(
    path: str | Path,
    session: Session,
    view: str,
    settings: K4ASettings,
    frames: Iterable[int] | None = None,
    drop_color: Iterable[int] = (),
    drop_depth: Iterable[int] = (),
    tracks: tuple[str, ...] = ("COLOR", "DEPTH", "IR"),
    calibration: bool = True,
    tags: dict[str, str] | None = None,
) -> Camera:
    """Write camera ``view`` of ``session`` as an Azure Kinect recording; returns the recorded camera.

    Frame *i* is exposed at device time ``start_ns + i / fps + subordinate_delay_ns`` (depth
    ``depth_delay_ns`` later); the file's time zero (``K4A_START_OFFSET_NS``) is its first frame.
    Frames in ``drop_color`` / ``drop_depth`` lack that image. ``tracks``, ``calibration`` and ``tags``
    (replacing the K4A tags written) make recordings that lack something, for tests.
    """
    av = import_av()
    path = Path(path)
    fmt, _, res = settings.color_mode.partition("_")
    cmode, dmode = COLOR_RESOLUTIONS[res], DEPTH_MODES[settings.depth_mode]
    src = session.camera(view)
    fc, fd = _factor(src.color, cmode[2], "colour"), _factor(src.depth, dmode[2], "depth")
    cam = Camera(settings.serial, scaled_intrinsics(src.color, fc), Pose(), scaled_intrinsics(src.depth, fd),
                 src.depth_to_color)  # fmt: skip
    container = av.open(str(path), "w", format="matroska",
                        options={"allow_raw_vfw": "1", "write_crc32": "0", "fflags": "+bitexact"})  # fmt: skip
    layout = {"COLOR": (cam.color, fmt), "DEPTH": (cam.depth, "b16g"), "IR": (cam.depth, "b16g")}
    streams = {}
    for name in tracks:
        intr, _ = layout[name]
        s = streams[name] = container.add_stream("rawvideo", rate=settings.fps)
        s.width, s.height, s.pix_fmt = intr.width, intr.height, "bgr24"
        s.metadata["title"] = name
    frames = list(session.frames if frames is None else frames)
    offset = _device_ns(settings, frames[0]) + min(0, settings.depth_delay_ns)
    container.metadata.update({"title": "Azure Kinect", **_tags(settings, tracks, offset), **(tags or {})})
    if calibration:
        container.add_attachment("calibration.json", "application/octet-stream",
                                 calibration_json(cam, cmode, dmode).encode())  # fmt: skip
    drop_color, drop_depth = set(drop_color), set(drop_depth)
    with container:
        for i in frames:
            t_us = (_device_ns(settings, i) - offset) // 1000
            packets = []
            if i not in drop_color and "COLOR" in streams:
                packets.append(("COLOR", t_us, encode_color(_enlarge(session.color_image(view, i), fc), fmt)))
            if i not in drop_depth:
                mm = np.rint(_enlarge(session.depth_image(view, i), fd) * 1000).astype(">u2").tobytes()
                td = t_us + settings.depth_delay_ns // 1000
                packets += [(name, td, mm) for name in ("DEPTH", "IR") if name in streams]
            for name, t, data in packets:
                p = av.Packet(data)
                p.stream, p.pts, p.dts, p.time_base, p.is_keyframe = streams[name], t, t, Fraction(1, 1000), True
                container.mux(p)
    _patch(path, [layout[n] for n in tracks])
    return cam


def _enlarge(img: np.ndarray, factor: int) -> np.ndarray:
    return img if factor == 1 else np.repeat(np.repeat(img, factor, axis=0), factor, axis=1)
