"""Simulated RealSense recordings: a session camera's frames written as librealsense's recorder writes them.

For tests and benchmarks of ``mvdhpe import``. The file is a rosbag v1 (rosbags' writer) in
librealsense's layout (:mod:`mvdhpe.io.realsense`): ``/file_version``, the device and sensor info,
per stream ``info`` (fps, encoding), ``info/camera_info``, ``tf/0`` (the depth stream is the
reference: identity for depth, the depth-to-colour extrinsic for colour), ``image/data`` and
``image/metadata``, and the depth sensor's ``Depth Units`` option. Static messages are recorded at
time 0, frames at their time since the first frame plus 5 ms (the host's latency); their header
stamps are the device's frame timestamps (``start_ns + i / fps``; colour ``color_offset_ns`` later).
Images keep the session's size; depth is ``round(metres / depth_units)``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from ..camera import Camera, Intrinsics, Pose
from ..errors import InputError
from ..io.realsense import COLOR_ENCODINGS, typestore
from ..io.session import Session

FILE_VERSION = 3
LATENCY_NS = 5_000_000


@dataclass(frozen=True)
class BagSettings:
    """How the simulated device records: encodings, lens model names, depth units, clock (times in ns)."""

    serial: str
    color_encoding: str = "rgb8"
    depth_encoding: str = "mono16"
    depth_units: float = 0.001
    color_model: str = "Inverse Brown Conrady"
    depth_model: str = "Brown Conrady"
    timestamp_domain: str = "Global Time"
    start_ns: int = 1_700_000_000_000_000_000  #: header stamp of the session's frame 0 (depth)
    color_offset_ns: int = 0
    fps: int = 30


def encode_color(rgb: np.ndarray, encoding: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> the bytes (N,) uint8 of an image in a RealSense colour encoding."""
    codes = {"rgb8": None, "bgr8": cv2.COLOR_RGB2BGR, "rgba8": cv2.COLOR_RGB2RGBA, "bgra8": cv2.COLOR_RGB2BGRA,
             "yuyv": cv2.COLOR_RGB2YUV_YUY2, "YUYV": cv2.COLOR_RGB2YUV_YUY2}  # fmt: skip
    if encoding not in codes:
        raise InputError(f"cannot write colour encoding {encoding!r}; writable: {list(codes)}")
    code = codes[encoding]
    return (rgb if code is None else cv2.cvtColor(rgb, code)).reshape(-1)


class _BagWriter:
    """Messages of one device into an open rosbags writer (connections made on first use)."""

    def __init__(self, writer):
        self.writer, self.store, self.conns = writer, typestore(), {}
        self.T = self.store.types

    def write(self, topic: str, msgtype: str, t_ns: int, msg) -> None:
        if topic not in self.conns:
            self.conns[topic] = self.writer.add_connection(topic, msgtype, typestore=self.store)
        self.writer.write(self.conns[topic], t_ns, self.store.serialize_ros1(msg, msgtype))

    def key_values(self, topic: str, t_ns: int, pairs: dict[str, str]) -> None:
        for key, value in pairs.items():
            self.write(topic, "diagnostic_msgs/msg/KeyValue", t_ns, self.T["diagnostic_msgs/msg/KeyValue"](key, value))

    def header(self, seq: int, stamp_ns: int):
        stamp = self.T["builtin_interfaces/msg/Time"](stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
        return self.T["std_msgs/msg/Header"](seq, stamp, "")

    def camera_info(self, topic: str, intr: Intrinsics, model: str) -> None:
        if intr.fisheye or np.any(intr.dist[5:]):
            raise InputError(f"{topic}: only k1 k2 p1 p2 k3 distortion can be written")
        D = np.zeros(5)
        D[: min(5, intr.dist.size)] = intr.dist[:5]
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](0, 0, 0, 0, False)
        msg = self.T["sensor_msgs/msg/CameraInfo"](self.header(0, 0), intr.height, intr.width, model, D,
                                                   intr.K.reshape(-1).copy(), np.eye(3).reshape(-1), np.zeros(12),
                                                   0, 0, roi)  # fmt: skip
        self.write(topic, "sensor_msgs/msg/CameraInfo", 0, msg)

    def transform(self, topic: str, pose: Pose) -> None:
        x, y, z, w = Rotation.from_matrix(pose.R).as_quat()
        msg = self.T["geometry_msgs/msg/Transform"](self.T["geometry_msgs/msg/Vector3"](*pose.t.tolist()),
                                                    self.T["geometry_msgs/msg/Quaternion"](x, y, z, w))  # fmt: skip
        self.write(topic, "geometry_msgs/msg/Transform", 0, msg)

    def image(self, prefix: str, t_ns: int, seq: int, stamp_ns: int, size, encoding: str, data, bpp: int, domain):
        w, h = size
        msg = self.T["sensor_msgs/msg/Image"](self.header(seq, stamp_ns), h, w, encoding, 0, w * bpp, data)
        self.write(f"{prefix}/image/data", "sensor_msgs/msg/Image", t_ns, msg)
        self.key_values(f"{prefix}/image/metadata", t_ns, {
            "system_time": str(stamp_ns // 1_000_000), "timestamp_domain": domain, "Frame Counter": str(seq),
            "Frame Timestamp": str(stamp_ns // 1000),
        })  # fmt: skip


def _static(w: _BagWriter, cam: Camera, s: BagSettings, omit: set[str]) -> None:
    """File version, device and sensor info, stream info, camera_info, tf and the depth units."""
    w.write("/file_version", "std_msgs/msg/UInt32", 0, w.T["std_msgs/msg/UInt32"](FILE_VERSION))
    if "device_info" not in omit:
        w.key_values("/device_0/info", 0, {"Name": "Intel RealSense D435", "Serial Number": s.serial,
                                           "Firmware Version": "5.13.0.50", "Product Id": "0B07",
                                           "Product Line": "D400", "Usb Type Descriptor": "3.2"})  # fmt: skip
    streams = (
        ("Depth", "/device_0/sensor_0", cam.depth, s.depth_encoding, s.depth_model, Pose()),
        ("Color", "/device_0/sensor_1", cam.color, s.color_encoding, s.color_model, cam.depth_to_color),
    )
    for kind, sensor, intr, encoding, model, pose in streams:
        w.key_values(f"{sensor}/info", 0, {"Name": "Stereo Module" if kind == "Depth" else "RGB Camera"})
        if kind in omit:
            continue
        prefix = f"{sensor}/{kind}_0"
        w.write(f"{prefix}/info", "realsense_msgs/msg/StreamInfo", 0,
                w.T["realsense_msgs/msg/StreamInfo"](s.fps, encoding, True))  # fmt: skip
        if "camera_info" not in omit:
            w.camera_info(f"{prefix}/info/camera_info", intr, model)
        if "tf" not in omit:
            w.transform(f"{prefix}/tf/0", pose)
    if "Depth Units" not in omit:
        w.write("/device_0/sensor_0/option/Depth Units/value", "std_msgs/msg/Float32", 0,
                w.T["std_msgs/msg/Float32"](s.depth_units))  # fmt: skip


def write_realsense_bag(
    path: str | Path,
    session: Session,
    view: str,
    settings: BagSettings,
    frames: Iterable[int] | None = None,
    drop_color: Iterable[int] = (),
    drop_depth: Iterable[int] = (),
    omit: Iterable[str] = (),
) -> Camera:
    """Write camera ``view`` of ``session`` as a RealSense recording; returns the recorded camera.

    Frames in ``drop_color`` / ``drop_depth`` lack that image. ``omit`` leaves out, for tests, the
    ``Depth`` or ``Color`` stream, ``camera_info``, ``tf``, ``Depth Units`` or ``device_info``.
    """
    from rosbags.rosbag1 import Writer

    path, omit = Path(path), set(omit)
    src = session.camera(view)
    cam = Camera(settings.serial, src.color, Pose(), src.depth, src.depth_to_color)
    frames = list(session.frames if frames is None else frames)
    drop_color, drop_depth = set(drop_color), set(drop_depth)
    color_bpp = COLOR_ENCODINGS[settings.color_encoding.lower()][0]
    path.unlink(missing_ok=True)
    with Writer(path) as writer:
        w = _BagWriter(writer)
        _static(w, cam, settings, omit)
        stamp0 = settings.start_ns + round(frames[0] * 1e9 / settings.fps)
        for seq, i in enumerate(frames):
            stamp = settings.start_ns + round(i * 1e9 / settings.fps)
            t = stamp - stamp0 + LATENCY_NS
            if i not in drop_depth and "Depth" not in omit:
                mm = np.rint(session.depth_image(view, i) * 1000)
                units = np.clip(np.rint(mm / (settings.depth_units * 1000)), 0, 65535).astype("<u2")
                w.image("/device_0/sensor_0/Depth_0", t, seq, stamp, cam.depth.size, settings.depth_encoding,
                        units.view(np.uint8).reshape(-1), 2, settings.timestamp_domain)  # fmt: skip
            if i not in drop_color and "Color" not in omit:
                rgb = encode_color(session.color_image(view, i), settings.color_encoding)
                w.image("/device_0/sensor_1/Color_0", t + settings.color_offset_ns, seq,
                        stamp + settings.color_offset_ns, cam.color.size, settings.color_encoding, rgb, color_bpp,
                        settings.timestamp_domain)  # fmt: skip
    return cam
