"""RealSense recordings (librealsense ``.bag`` files: RealSense Viewer, ``rs-record``) read with rosbags.

A recording is a rosbag v1 file of one device, in librealsense's layout:

- ``/file_version`` (std_msgs/UInt32) and ``/device_0/info`` (diagnostic_msgs/KeyValue: ``Serial Number``, ...);
- per stream ``/device_0/sensor_<s>/<Depth|Color>_<i>/``: ``info`` (realsense_msgs/StreamInfo: fps, encoding),
  ``info/camera_info`` (sensor_msgs/CameraInfo: K, D and librealsense's ``distortion_model`` name),
  ``tf/<group>`` (geometry_msgs/Transform: the extrinsic from the group's reference stream to this one),
  ``image/data`` (sensor_msgs/Image) and ``image/metadata`` (KeyValue: ``timestamp_domain``, ...);
- ``/device_0/sensor_<s>/option/Depth Units/value`` (std_msgs/Float32): metres per depth unit.

Frame times are the images' header stamps (the frame timestamps of the device, in their timestamp domain),
not the bag's record times (when the host wrote them). ``Global Time`` and ``System Time`` are the host's
clock, shared by cameras recorded on one computer; ``Hardware Clock`` is each device's own.

Lens models map onto OpenCV (:mod:`mvdhpe.camera`) as follows: ``Brown Conrady`` and ROS's ``plumb_bob``
are OpenCV's ``k1 k2 p1 p2 k3``; ``rational_polynomial`` its 8 coefficients; ``Kannala Brandt4`` and
``equidistant`` its fisheye model; ``Modified Brown Conrady`` only without tangential terms (then it is
Brown-Conrady). ``Inverse Brown Conrady`` (the coefficients undistort pixels) is exact when its
coefficients are zero, as on D400 colour sensors, and otherwise fitted by OpenCV's 5 coefficients over
the image (the worst error is logged; over 1 pixel is an error). Other models are an error.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..camera import Camera, Intrinsics, Pose
from ..errors import DataError, InputError, MvdhpeError
from .azure_kinect import INSTALL_HINT, Capture, decode_raw_color, group_captures

log = logging.getLogger(__name__)

STREAM = re.compile(r"^/device_(\d+)/sensor_(\d+)/(Depth|Color)_(\d+)/image/data$")
#: image encoding -> (bytes per pixel, colour format for :func:`decode_color`); librealsense writes
#: YUYV as ``YUYV`` and UYVY as ROS's ``yuv422``
COLOR_ENCODINGS = {
    "rgb8": (3, "RGB"), "bgr8": (3, "BGR"), "rgba8": (4, "RGBA"), "bgra8": (4, "BGRA"),
    "yuyv": (2, "YUY2"), "yuv422_yuy2": (2, "YUY2"), "uyvy": (2, "UYVY"), "yuv422": (2, "UYVY"),
}  # fmt: skip
DEPTH_ENCODINGS = ("mono16", "16uc1", "z16")
SHARED_DOMAINS = ("Global Time", "System Time")
STREAM_INFO = "uint32 fps\nstring encoding\nbool is_recommended\n"
BROWN = ("Brown Conrady", "plumb_bob")
FISHEYE = ("Kannala Brandt4", "equidistant")
MAX_FIT_ERROR_PX = 1.0
MAGIC = b"#ROSBAG V2.0\n"
NAMES = {"Depth": "depth", "Color": "colour"}


def typestore():
    """rosbags' ROS1 type store with realsense_msgs/StreamInfo, or an error that says how to install rosbags."""
    try:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ImportError:
        raise MvdhpeError(INSTALL_HINT) from None
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(STREAM_INFO, "realsense_msgs/msg/StreamInfo"))
    return store


def _brown(x: np.ndarray, y: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's ``k1 k2 p1 p2 k3`` distortion of normalised coordinates (N,), (N,)."""
    r2 = x * x + y * y
    f = 1 + d[0] * r2 + d[1] * r2**2 + d[4] * r2**3
    return x * f + 2 * d[2] * x * y + d[3] * (r2 + 2 * x * x), y * f + 2 * d[3] * x * y + d[2] * (r2 + 2 * y * y)


def fit_inverse_brown(K: np.ndarray, size: tuple[int, int], d: np.ndarray) -> tuple[np.ndarray, float]:
    """OpenCV ``k1 k2 p1 p2 k3`` (5,) closest to an inverse Brown-Conrady model ``d`` (5,) over the image,
    and its worst error in pixels (least squares, linear in the coefficients)."""
    u, v = np.meshgrid(np.linspace(0, size[0] - 1, 41), np.linspace(0, size[1] - 1, 31))
    xd, yd = (u.ravel() - K[0, 2]) / K[0, 0], (v.ravel() - K[1, 2]) / K[1, 1]
    x, y = _brown(xd, yd, d)  # the undistorted points of the distorted pixels
    r2 = x * x + y * y
    ax = np.stack([x * r2, x * r2**2, 2 * x * y, r2 + 2 * x * x, x * r2**3], axis=1)
    ay = np.stack([y * r2, y * r2**2, r2 + 2 * y * y, 2 * x * y, y * r2**3], axis=1)
    a, b = np.concatenate([ax, ay]), np.concatenate([xd - x, yd - y])
    coef = np.linalg.lstsq(a, b, rcond=None)[0]
    px, py = _brown(x, y, coef)
    worst = float(np.max(np.hypot((px - xd) * K[0, 0], (py - yd) * K[1, 1])))
    return coef, worst


def lens(model: str, coeffs: np.ndarray, K: np.ndarray, size: tuple[int, int], where: str) -> tuple[np.ndarray, bool]:
    """(OpenCV distortion coefficients, fisheye) of a librealsense / ROS lens model (see the module docstring)."""
    d = np.zeros(max(8, coeffs.size))
    d[: coeffs.size] = coeffs
    if model in FISHEYE:
        return d[:4], True
    if model == "rational_polynomial":
        return d[:8], False
    if model == "None" or (model in BROWN + ("Modified Brown Conrady", "Inverse Brown Conrady") and not d.any()):
        return np.zeros(5), False
    if model in BROWN or (model == "Modified Brown Conrady" and d[2] == d[3] == 0):
        return d[:5], False
    if model == "Inverse Brown Conrady":
        coef, worst = fit_inverse_brown(K, size, d[:5])
        if worst > MAX_FIT_ERROR_PX:
            raise DataError(f"{where}: lens model {model!r} {d[:5].tolist()} is not near any OpenCV model "
                            f"({worst:.2f} px off)")  # fmt: skip
        log.info("%s: lens model %r approximated by OpenCV's k1 k2 p1 p2 k3 to %.4f px", where, model, worst)
        return coef, False
    known = ", ".join(BROWN + FISHEYE + ("rational_polynomial", "Modified Brown Conrady", "Inverse Brown Conrady"))
    raise DataError(f"{where}: lens model {model!r} {coeffs.tolist()} has no OpenCV equivalent; known: {known}")


def intrinsics_from_camera_info(msg: Any, where: str) -> Intrinsics:
    """A sensor_msgs/CameraInfo (K, D, distortion_model, width, height) as :class:`Intrinsics`."""
    K = np.asarray(msg.K, float).reshape(3, 3)
    size = (int(msg.width), int(msg.height))
    dist, fisheye = lens(msg.distortion_model, np.asarray(msg.D, float), K, size, where)
    try:
        return Intrinsics(K, *size, dist, fisheye)
    except InputError as exc:
        raise DataError(f"{where}: {exc}") from None


def transform_pose(msg: Any) -> Pose:
    """A geometry_msgs/Transform (translation, unit quaternion x y z w) as a :class:`Pose`."""
    q = msg.rotation
    x, y, z, w = np.array([q.x, q.y, q.z, q.w]) / np.linalg.norm([q.x, q.y, q.z, q.w])
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip
    t = msg.translation
    return Pose(R, [t.x, t.y, t.z])


@dataclass(frozen=True)
class Stream:
    """One image stream of a bag: its topic prefix (``/device_0/sensor_1/Color_0``), device, sensor, encoding."""

    prefix: str
    device: str
    sensor: str
    encoding: str


@dataclass(frozen=True, eq=False)
class BagRecording:
    """An opened RealSense recording (see the module docstring)."""

    path: Path
    camera: Camera
    serial: str
    fps: float
    timestamp_domain: str
    depth_units: float
    color: Stream
    depth: Stream
    truncated: str | None = None

    @property
    def shares_clock(self) -> bool:
        """Whether the frame timestamps are on a clock other devices share (the host's)."""
        return self.timestamp_domain in SHARED_DOMAINS

    @property
    def clock(self) -> str:
        return f"timestamp domain {self.timestamp_domain}"

    def captures(self, report: bool = False) -> Iterator[Capture]:
        """Every capture in file order, message by message (not decoded); ``report`` logs bad frames."""
        return group_captures(_images(self), self.fps, self.path, report)

    def decode(self, capture: Capture) -> tuple[np.ndarray, np.ndarray]:
        """(colour, depth) of a complete capture: colour (H, W, 3) uint8 RGB, depth (Hd, Wd) uint16 millimetres."""
        return decode_color(capture.color, self.color.encoding, self.camera.color), self.depth_mm(capture.depth)

    def depth_mm(self, data: bytes) -> np.ndarray:
        """One depth image (little-endian 16-bit depth units) -> (Hd, Wd) uint16 millimetres."""
        d = self.camera.depth
        raw = np.frombuffer(data, "<u2").reshape(d.height, d.width)
        if np.float32(self.depth_units) == np.float32(0.001):
            return raw.astype(np.uint16)
        return np.clip(np.rint(raw * (self.depth_units * 1000.0)), 0, 65535).astype(np.uint16)


def decode_color(data: bytes, encoding: str, intr: Intrinsics) -> np.ndarray:
    """One colour image in a known encoding (rows without padding) -> (H, W, 3) uint8 RGB."""
    _, fmt = COLOR_ENCODINGS[encoding.lower()]
    if fmt in ("YUY2", "BGRA"):
        return decode_raw_color(data, fmt, intr.width, intr.height)
    pixels = np.frombuffer(data, np.uint8).reshape(intr.height, intr.width, -1)
    code = {"BGR": cv2.COLOR_BGR2RGB, "RGBA": cv2.COLOR_RGBA2RGB, "UYVY": cv2.COLOR_YUV2RGB_UYVY}.get(fmt)
    return pixels if code is None else cv2.cvtColor(pixels, code)


def _why_bad(msg: Any, stream: Stream, intr: Intrinsics, bpp: int) -> str | None:
    """Why an image message is not a whole frame of its stream (None when it is)."""
    if msg.encoding != stream.encoding:
        return f"encoded {msg.encoding!r}, not {stream.encoding!r}"
    if (msg.width, msg.height) != intr.size:
        return f"{msg.width}x{msg.height}, not {intr.width}x{intr.height} as camera_info says"
    if msg.step < bpp * msg.width or len(msg.data) != msg.step * msg.height:
        return f"{len(msg.data)} bytes with step {msg.step}, not {bpp * msg.width * msg.height}"
    return None


def _pixels(msg: Any, bpp: int) -> bytes:
    """An image message's pixels without row padding, 16-bit values little-endian."""
    data = msg.data.reshape(msg.height, msg.step)[:, : bpp * msg.width]
    if bpp == 2 and msg.is_bigendian:
        return data.reshape(msg.height, msg.width, 2)[..., ::-1].tobytes()
    return data.tobytes()


def _images(rec: BagRecording) -> Iterator[tuple[bool, int, bytes | None, str | None]]:
    """(is colour, header stamp in ns, pixels, why it is bad or None) of every image, in file order."""
    from rosbags.rosbag1 import Reader, ReaderError

    store = typestore()
    bpp = {True: COLOR_ENCODINGS[rec.color.encoding.lower()][0], False: 2}
    try:
        with Reader(rec.path) as reader:
            topics = {f"{rec.color.prefix}/image/data": True, f"{rec.depth.prefix}/image/data": False}
            conns = [c for c in reader.connections if c.topic in topics]
            for conn, _, raw in reader.messages(connections=conns):
                is_color = topics[conn.topic]
                msg = store.deserialize_ros1(raw, conn.msgtype)
                t = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
                stream, intr = (rec.color, rec.camera.color) if is_color else (rec.depth, rec.camera.depth)
                bad = _why_bad(msg, stream, intr, bpp[is_color])
                yield is_color, t, (None if bad else _pixels(msg, bpp[is_color])), bad
    except (ReaderError, ValueError, IndexError) as exc:
        raise DataError(f"{rec.path}: cannot read on: {exc}") from None


class _Bag:
    """The static messages of an open bag: the latest message of a topic, deserialised."""

    def __init__(self, reader, path: Path):
        self.reader, self.path, self.store = reader, path, typestore()
        self.topics = {c.topic: c for c in reader.connections}

    def first(self, topic: str, what: str | None = None, key: str | None = None) -> Any:
        """The first message on ``topic`` (with ``key``, for KeyValue topics); None or, given ``what``, an error."""
        conn = self.topics.get(topic)
        if conn is not None:
            for _, _, raw in self.reader.messages(connections=[conn]):
                msg = self.store.deserialize_ros1(raw, conn.msgtype)
                if key is None or msg.key == key:
                    return msg
        if what is None:
            return None
        raise DataError(f"{self.path} has no {what} ({topic})")

    def stream(self, kind: str) -> Stream:
        """The first ``Depth`` or ``Color`` stream with image data, and its encoding."""
        found = sorted((m.groups(), t) for t in self.topics if (m := STREAM.match(t)) and m.group(3) == kind)
        if not found:
            seen = sorted({m.group(3) + "_" + m.group(4) for t in self.topics if (m := STREAM.match(t))})
            raise DataError(f"{self.path} has no {NAMES[kind]} stream "
                            f"(/device_*/sensor_*/{kind}_*/image/data; streams: {seen or 'none'})")  # fmt: skip
        (device, sensor, _, _), topic = found[0]
        prefix = topic.removesuffix("/image/data")
        image = self.first(topic, f"{NAMES[kind]} image")
        allowed = DEPTH_ENCODINGS if kind == "Depth" else tuple(COLOR_ENCODINGS)
        if image.encoding.lower() not in allowed:
            raise DataError(f"{self.path}: {NAMES[kind]} stream {prefix} has encoding {image.encoding!r}; "
                            f"import reads {', '.join(allowed)}")  # fmt: skip
        return Stream(prefix, f"/device_{device}", f"/device_{device}/sensor_{sensor}", image.encoding)

    def extrinsic(self, stream: Stream) -> tuple[str, Pose] | None:
        """(reference group, reference-to-stream pose) from the stream's first ``tf/<group>``, or None."""
        tfs = sorted(t for t in self.topics if t.startswith(f"{stream.prefix}/tf/"))
        return (tfs[0].rsplit("/", 1)[1], transform_pose(self.first(tfs[0]))) if tfs else None


def _depth_to_color(bag: _Bag, depth: Stream, color: Stream) -> Pose:
    """The depth-to-colour extrinsic from the two streams' tf (identity, with a warning, when they lack it)."""
    d, c = bag.extrinsic(depth), bag.extrinsic(color)
    if d is None or c is None or d[0] != c[0]:
        log.warning("%s: no depth and colour extrinsics to one reference (%s/tf/*, %s/tf/*); assuming "
                    "the identity", bag.path, depth.prefix, color.prefix)  # fmt: skip
        return Pose()
    return c[1].compose(d[1].inverse())


def _fps(bag: _Bag, depth: Stream, color: Stream) -> float:
    rates = [getattr(bag.first(f"{s.prefix}/info"), "fps", None) for s in (color, depth)]
    if rates[0] is None:
        log.warning("%s: no frame rate in %s/info; assuming 30 frames/s", bag.path, color.prefix)
        return 30.0
    if rates[1] is not None and rates[1] != rates[0]:
        raise DataError(f"{bag.path}: depth at {rates[1]} and colour at {rates[0]} frames/s; record both at one rate")
    return float(rates[0])


def _depth_units(bag: _Bag, depth: Stream) -> float:
    msg = bag.first(f"{depth.sensor}/option/Depth Units/value")
    if msg is None:
        log.warning("%s: no %s/option/Depth Units/value; assuming 0.001 m", bag.path, depth.sensor)
        return 0.001
    units = float(msg.data)
    if not units > 0:
        raise DataError(f"{bag.path}: depth units {units} m must be positive")
    if np.float32(units) != np.float32(0.001):
        log.info("%s: depth units %.6g m: depth scaled to millimetres and rounded", bag.path, units)
    return units


def _read_header(reader, path: Path) -> BagRecording:
    bag = _Bag(reader, path)
    depth, color = bag.stream("Depth"), bag.stream("Color")
    intr = {s: intrinsics_from_camera_info(bag.first(f"{s.prefix}/info/camera_info", f"{name} camera_info"),
                                           f"{path} {name} camera_info")
            for s, name in ((depth, "depth"), (color, "colour"))}  # fmt: skip
    serial_msg = bag.first(f"{depth.device}/info", key="Serial Number")
    serial = serial_msg.value if serial_msg is not None and serial_msg.value else path.stem
    domain = bag.first(f"{depth.prefix}/image/metadata", key="timestamp_domain")
    camera = Camera(serial, intr[color], Pose(), intr[depth], _depth_to_color(bag, depth, color))
    fps = _fps(bag, depth, color)
    return BagRecording(path, camera, serial, fps, domain.value if domain else "unknown", _depth_units(bag, depth),
                        color, depth)  # fmt: skip


def open_bag(path: str | Path) -> BagRecording:
    """Open a RealSense .bag recording and read its streams, calibration and device info (no frames).

    Raises:
        DataError: not a readable rosbag v1 file, or no depth or colour stream, camera_info or known encoding.
    """
    typestore()
    from rosbags.rosbag1 import Reader, ReaderError

    path = Path(path)
    if not path.is_file():
        raise DataError(f"recording not found: {path}")
    with path.open("rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise DataError(f"{path} is not a rosbag v1 file (it does not start with {MAGIC!r})")
    try:
        with Reader(path) as reader:
            return _read_header(reader, path)
    except (ReaderError, ValueError, IndexError) as exc:
        raise DataError(f"{path} is truncated or damaged ({exc}); `rosbag reindex` may repair it") from None
