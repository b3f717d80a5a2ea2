"""Azure Kinect recordings (``k4arecorder`` .mkv files) read without the Azure Kinect SDK.

A recording is a Matroska file (demuxed with PyAV) with

- a ``COLOR`` track: MJPEG frames, or raw NV12 / YUY2 / BGRA (``V_MS/VFW/FOURCC``), as the
  ``K4A_COLOR_MODE`` tag says (``MJPG_1080P``, ``NV12_720P``, ...);
- a ``DEPTH`` track: uncompressed 16-bit grey (FOURCC ``b16g``, big-endian) in millimetres, in the
  ``K4A_DEPTH_MODE`` tag's mode (``NFOV_UNBINNED``, ...);
- the factory calibration as the ``calibration.json`` attachment (the SDK's JSON schema);
- tags for the device (``K4A_DEVICE_SERIAL_NUMBER``) and its clock: ``K4A_START_OFFSET_NS`` (device
  time of the file's time zero), ``K4A_DEPTH_DELAY_NS`` (depth after colour), ``K4A_WIRED_SYNC_MODE``
  and ``K4A_SUBORDINATE_DELAY_NS`` (a subordinate's exposures after the master's).

The calibration is stored for the full sensors (unitised, pixel-corner origin); the image a mode
delivers is a binned and cropped part of it. :func:`mode_intrinsics` converts as the SDK does
(``fx * binned_w``, ``cx * binned_w - crop_x - 0.5``). The SDK's Brown-Conrady model with a zero
centre of distortion is OpenCV's 8-coefficient rational model ``k1 k2 p1 p2 k3 k4 k5 k6``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..camera import Camera, Intrinsics, Pose
from ..errors import DataError, InputError, MvdhpeError
from .ebml import truncation

log = logging.getLogger(__name__)

INSTALL_HINT = "reading recordings needs PyAV and rosbags: pip install 'mvdhpe[import]'"

#: colour resolution -> (calibration image binned to (w, h), crop offset (x, y), output (w, h))
COLOR_RESOLUTIONS = {
    "720P": ((1280, 960), (0, 120), (1280, 720)),
    "1080P": ((1920, 1440), (0, 180), (1920, 1080)),
    "1440P": ((2560, 1920), (0, 240), (2560, 1440)),
    "1536P": ((2048, 1536), (0, 0), (2048, 1536)),
    "2160P": ((3840, 2880), (0, 360), (3840, 2160)),
    "3072P": ((4096, 3072), (0, 0), (4096, 3072)),
}
#: depth mode -> the same triple for the 1024x1024 depth sensor
DEPTH_MODES = {
    "NFOV_2X2BINNED": ((512, 512), (96, 90), (320, 288)),
    "NFOV_UNBINNED": ((1024, 1024), (192, 180), (640, 576)),
    "WFOV_2X2BINNED": ((512, 512), (0, 0), (512, 512)),
    "WFOV_UNBINNED": ((1024, 1024), (0, 0), (1024, 1024)),
}
COLOR_FORMATS = ("MJPG", "NV12", "YUY2", "BGRA")
SENSORS = {"CALIBRATION_CameraLocationD0": (1024, 1024), "CALIBRATION_CameraLocationPV0": (4096, 3072)}
BROWN_CONRADY = "CALIBRATION_LensDistortionModelBrownConrady"
SYNC_MODES = ("STANDALONE", "MASTER", "SUBORDINATE")

Mode = tuple[tuple[int, int], tuple[int, int], tuple[int, int]]


def import_av():
    """The ``av`` module, or an error that says how to install it."""
    try:
        import av
    except ImportError:
        raise MvdhpeError(INSTALL_HINT) from None
    return av


def mode_intrinsics(params: list[float], mode: Mode, where: str) -> Intrinsics:
    """A mode's pixel intrinsics from the SDK's 14 unitised Brown-Conrady parameters
    ``cx cy fx fy k1..k6 codx cody p2 p1``."""
    (bw, bh), (ox, oy), (w, h) = mode
    try:
        cx, cy, fx, fy, k1, k2, k3, k4, k5, k6, codx, cody, p2, p1 = (float(v) for v in params[:14])
    except (TypeError, ValueError):
        raise DataError(f"{where}: ModelParameters must be 14 numbers, got {params!r}") from None
    if codx != 0 or cody != 0:
        raise DataError(f"{where}: a centre of distortion (codx, cody) = ({codx}, {cody}) has no OpenCV equivalent")
    K = np.array([[fx * bw, 0.0, cx * bw - ox - 0.5], [0.0, fy * bh, cy * bh - oy - 0.5], [0.0, 0.0, 1.0]])
    try:
        return Intrinsics(K, w, h, np.array([k1, k2, p1, p2, k3, k4, k5, k6]))
    except InputError as exc:
        raise DataError(f"{where}: {exc}") from None


def _sensor(cams: dict[str, Any], location: str, where: str) -> tuple[list[float], Pose]:
    """(ModelParameters, Rt) of one sensor, checked."""
    cam = cams.get(location)
    if cam is None:
        raise DataError(f"{where} has no camera with Location {location}")
    intr = cam.get("Intrinsics", {})
    if intr.get("ModelType") != BROWN_CONRADY:
        raise DataError(f"{where}: {location} uses lens model {intr.get('ModelType')!r}; only {BROWN_CONRADY} is read")
    size = (cam.get("SensorWidth"), cam.get("SensorHeight"))
    if size != SENSORS[location]:
        raise DataError(f"{where}: {location} sensor is {size[0]}x{size[1]}, expected {SENSORS[location]}")
    rt = cam.get("Rt", {})
    try:
        pose = Pose(np.reshape(np.asarray(rt["Rotation"], float), (3, 3)), np.asarray(rt["Translation"], float))
    except (KeyError, TypeError, ValueError, InputError) as exc:
        raise DataError(f"{where}: {location} Rt is not a rotation (9) and translation (3): {exc}") from None
    return intr.get("ModelParameters", []), pose


def camera_from_calibration(text: str | bytes, name: str, color_mode: Mode, depth_mode: Mode, where: str) -> Camera:
    """The RGBD camera of an SDK ``calibration.json`` for the given colour and depth modes."""
    try:
        cams = {c["Location"]: c for c in json.loads(text)["CalibrationInformation"]["Cameras"]}
    except (ValueError, KeyError, TypeError) as exc:
        raise DataError(f"{where} is not an Azure Kinect calibration (CalibrationInformation.Cameras): {exc}") from None
    d_params, d_rt = _sensor(cams, "CALIBRATION_CameraLocationD0", where)
    c_params, c_rt = _sensor(cams, "CALIBRATION_CameraLocationPV0", where)
    depth = mode_intrinsics(d_params, depth_mode, f"{where} depth")
    color = mode_intrinsics(c_params, color_mode, f"{where} colour")
    return Camera(name, color, Pose(), depth, c_rt.compose(d_rt.inverse()))


@dataclass(frozen=True)
class Capture:
    """What one device exposed at one time: ``time_ns`` on the shared clock (device time with the
    subordinate delay taken off; depth with the depth delay taken off), colour and depth packet bytes
    (None where the recording has no valid frame)."""

    time_ns: int
    color: bytes | None
    depth: bytes | None

    @property
    def complete(self) -> bool:
        return self.color is not None and self.depth is not None


@dataclass(frozen=True, eq=False)
class K4ARecording:
    """An opened Azure Kinect recording (see the module docstring); ``truncated`` says what is cut off."""

    path: Path
    camera: Camera
    serial: str
    color_format: str
    fps: float
    sync_mode: str
    start_offset_ns: int
    depth_delay_ns: int
    subordinate_delay_ns: int
    truncated: str | None

    @property
    def shares_clock(self) -> bool:
        """Whether the device clock is shared with other devices (wired sync)."""
        return self.sync_mode != "STANDALONE"

    @property
    def clock(self) -> str:
        """The device clock, as the recording names it."""
        return f"K4A_WIRED_SYNC_MODE {self.sync_mode}"

    def captures(self, report: bool = False) -> Iterator[Capture]:
        """Every capture in file order, read packet by packet (nothing decoded); ``report`` logs bad frames."""
        return _captures(self, report)

    def decode(self, capture: Capture) -> tuple[np.ndarray | bytes, np.ndarray]:
        """(colour, depth) of a complete capture: colour (H, W, 3) uint8 RGB, or the JPEG bytes as recorded;
        depth (Hd, Wd) uint16 millimetres."""
        d = self.camera.depth
        depth = np.frombuffer(capture.depth, ">u2").reshape(d.height, d.width).astype(np.uint16)
        c = self.camera.color
        if self.color_format == "MJPG":
            return capture.color, depth
        return decode_raw_color(capture.color, self.color_format, c.width, c.height), depth


def decode_raw_color(data: bytes, fmt: str, width: int, height: int) -> np.ndarray:
    """Raw NV12 / YUY2 / BGRA bytes -> (H, W, 3) uint8 RGB."""
    buf = np.frombuffer(data, np.uint8)
    if fmt == "BGRA":
        return cv2.cvtColor(buf.reshape(height, width, 4), cv2.COLOR_BGRA2RGB)
    if fmt == "YUY2":
        return cv2.cvtColor(buf.reshape(height, width, 2), cv2.COLOR_YUV2RGB_YUY2)
    return cv2.cvtColor(buf.reshape(height * 3 // 2, width), cv2.COLOR_YUV2RGB_NV12)


def frame_bytes(fmt: str, width: int, height: int) -> int | None:
    """Size of one raw frame (None for MJPEG)."""
    return {"BGRA": 4 * width * height, "YUY2": 2 * width * height, "NV12": width * height * 3 // 2}.get(fmt)


def _mode(tags: dict[str, str], key: str, path: Path) -> tuple[str, str]:
    value = tags.get(key)
    if value is None:
        raise DataError(f"{path} has no {key} tag: not an Azure Kinect recording (k4arecorder)")
    if key == "K4A_COLOR_MODE":
        fmt, _, res = value.partition("_")
        if fmt not in COLOR_FORMATS or res not in COLOR_RESOLUTIONS:
            known = ", ".join(f"{f}_<{'|'.join(COLOR_RESOLUTIONS)}>" for f in COLOR_FORMATS)
            raise DataError(f"{path}: unknown colour mode {value!r} ({key}); known: {known}")
        return fmt, res
    if value not in DEPTH_MODES:
        why = "records no depth" if value in ("OFF", "PASSIVE_IR") else "is unknown"
        raise DataError(f"{path}: depth mode {value!r} ({key}) {why}; import needs one of {', '.join(DEPTH_MODES)}")
    return value, value


def _int_tag(tags: dict[str, str], key: str, path: Path, default: int = 0) -> int:
    try:
        return int(tags.get(key, default))
    except ValueError:
        raise DataError(f"{path}: tag {key} must be a whole number, got {tags[key]!r}") from None


def _tracks(container, path: Path) -> tuple[Any, Any]:
    by_name = {s.metadata.get("title", s.metadata.get("TITLE")): s for s in container.streams.video}
    for name in ("COLOR", "DEPTH"):
        if name not in by_name:
            raise DataError(f"{path} has no {name} track (tracks: {sorted(n for n in by_name if n)})")
    return by_name["COLOR"], by_name["DEPTH"]


def _calibration(container, tags: dict[str, str], path: Path) -> bytes:
    name = tags.get("K4A_CALIBRATION_FILE", "calibration.json")
    for att in container.streams.attachments:
        if att.name == name:
            return att.data
    raise DataError(f"{path} has no {name} attachment: the factory calibration is missing")


def _fps(stream, path: Path) -> float:
    rate = stream.guessed_rate or stream.average_rate
    if not rate:
        log.warning("%s: the COLOR track gives no frame rate; assuming 30 frames/s", path)
        return 30.0
    return float(rate)


def open_recording(path: str | Path) -> K4ARecording:
    """Open an Azure Kinect .mkv recording and read its calibration and tags (no frames).

    Raises:
        DataError: not a readable Matroska file, or no depth track, calibration or known colour mode.
    """
    av = import_av()
    path = Path(path)
    if not path.is_file():
        raise DataError(f"recording not found: {path}")
    cut = truncation(path)
    try:
        container = av.open(str(path))
    except av.FFmpegError as exc:
        raise DataError(f"{path} is not a readable recording: {exc}") from None
    with container:
        tags = dict(container.metadata)
        color_s, depth_s = _tracks(container, path)
        fmt, res = _mode(tags, "K4A_COLOR_MODE", path)
        depth_mode, _ = _mode(tags, "K4A_DEPTH_MODE", path)
        serial = tags.get("K4A_DEVICE_SERIAL_NUMBER") or path.stem
        cam = camera_from_calibration(
            _calibration(container, tags, path), serial, COLOR_RESOLUTIONS[res], DEPTH_MODES[depth_mode],
            f"{path} calibration.json",
        )  # fmt: skip
        for s, intr, what in ((color_s, cam.color, "COLOR"), (depth_s, cam.depth, "DEPTH")):
            if (s.codec_context.width, s.codec_context.height) != intr.size:
                raise DataError(f"{path}: {what} track is {s.codec_context.width}x{s.codec_context.height} "
                                f"but its mode gives {intr.width}x{intr.height}")  # fmt: skip
        fps = _fps(color_s, path)
    sync = tags.get("K4A_WIRED_SYNC_MODE", "STANDALONE")
    if sync not in SYNC_MODES:
        raise DataError(f"{path}: unknown K4A_WIRED_SYNC_MODE {sync!r}; known: {', '.join(SYNC_MODES)}")
    if cut:
        log.warning("%s is truncated (%s): importing the frames before the cut", path, cut)
    return K4ARecording(
        path, cam, serial, fmt, fps, sync,
        _int_tag(tags, "K4A_START_OFFSET_NS", path), _int_tag(tags, "K4A_DEPTH_DELAY_NS", path),
        _int_tag(tags, "K4A_SUBORDINATE_DELAY_NS", path), cut,
    )  # fmt: skip


def _valid(rec: K4ARecording, is_color: bool, data: bytes) -> str | None:
    """Why a packet is not a whole frame (None when it is)."""
    if not is_color:
        want = 2 * rec.camera.depth.width * rec.camera.depth.height
        return None if len(data) == want else f"{len(data)} bytes, not {want}"
    want = frame_bytes(rec.color_format, rec.camera.color.width, rec.camera.color.height)
    if want is not None:
        return None if len(data) == want else f"{len(data)} bytes, not {want}"
    if not data.startswith(b"\xff\xd8") or b"\xff\xd9" not in data[-64:]:
        return "not a whole JPEG"
    small = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_8)
    c = rec.camera.color
    if small is None or small.shape != (-(-c.height // 8), -(-c.width // 8)):
        return "a JPEG that does not decode to the colour mode's size"
    return None


def _packets(rec: K4ARecording) -> Iterator[tuple[bool, int, bytes]]:
    """(is colour, shared-clock time in ns, bytes) of every COLOR and DEPTH packet in file order."""
    av = import_av()
    with av.open(str(rec.path)) as container:
        color_s, depth_s = _tracks(container, rec.path)
        packets = container.demux(color_s, depth_s)
        while True:
            try:
                packet = next(packets)
            except StopIteration:
                return
            except av.FFmpegError as exc:
                if rec.truncated:
                    return
                raise DataError(f"{rec.path}: cannot read on: {exc}") from None
            if packet.pts is None or packet.size == 0:
                continue
            is_color = packet.stream.index == color_s.index
            t = int(Fraction(packet.pts) * packet.time_base * 1_000_000_000) + rec.start_offset_ns
            t -= rec.subordinate_delay_ns + (0 if is_color else rec.depth_delay_ns)
            yield is_color, t, bytes(packet)


def _captures(rec: K4ARecording, report: bool) -> Iterator[Capture]:
    packets = ((c, t, data, _valid(rec, c, data)) for c, t, data in _packets(rec))
    return group_captures(packets, rec.fps, rec.path, report)


def group_captures(
    packets: Iterator[tuple[bool, int, Any, str | None]], fps: float, path: Path, report: bool
) -> Iterator[Capture]:
    """Group (is colour, time in ns, data, why it is not a whole frame or None) colour and depth images less
    than half a frame apart into captures; ``report`` logs the bad ones."""
    tolerance = 0.5e9 / fps
    pending: dict[str, Any] | None = None
    for is_color, t, data, bad in packets:
        kind = "color" if is_color else "depth"
        if bad and report:
            log.warning("%s: %s frame at %.3f s is %s; dropped", path, kind, t / 1e9, bad)
        if pending is not None and kind not in pending and abs(t - pending["t"]) < tolerance:
            pending[kind] = None if bad else data
            pending["t"] = t if is_color else pending["t"]
            continue
        if pending is not None:
            yield Capture(pending["t"], pending.get("color"), pending.get("depth"))
        pending = {"t": t, kind: None if bad else data}
    if pending is not None:
        yield Capture(pending["t"], pending.get("color"), pending.get("depth"))
