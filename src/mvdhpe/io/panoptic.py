"""Readers of CMU Panoptic Studio calibration, coco19 3D poses and HD images.

Panoptic stores lengths in centimetres; everything returned here is in metres.
Calibration JSON: ``{"cameras": [{"name", "type" ("hd" | "vga" | "kinect-color"),
"resolution", "K", "distCoef" (OpenCV k1 k2 p1 p2 k3), "R", "t" (cm)}]}``, world to camera.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import Camera, Intrinsics, Pose
from ..errors import DataError
from ..poses import Poses3D

CM = 0.01


@dataclass(frozen=True)
class PanopticCamera:
    """A Panoptic camera and its sensor type ("hd", "vga" or "kinect-color")."""

    camera: Camera
    type: str


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(f"file not found: {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path} is not valid JSON: {exc}") from None


def load_panoptic_cameras(path: str | Path, types: Iterable[str] | None = None) -> list[PanopticCamera]:
    """Cameras of a Panoptic calibration file, optionally only those of the given types."""
    path = Path(path)
    wanted = set(types) if types is not None else None
    out = []
    try:
        for entry in _read_json(path)["cameras"]:
            if wanted is not None and entry["type"] not in wanted:
                continue
            w, h = (int(v) for v in entry["resolution"])
            intr = Intrinsics(np.asarray(entry["K"], float), w, h, np.asarray(entry["distCoef"], float))
            pose = Pose(np.asarray(entry["R"], float), np.asarray(entry["t"], float).reshape(3) * CM)
            out.append(PanopticCamera(Camera(entry["name"], intr, pose), entry["type"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{path} is not a Panoptic calibration file: {exc}") from None
    return out


def find_calibration(root: Path) -> Path | None:
    """The calibration file of a Panoptic folder (``calibration_*.json`` or ``camera_parameters.json``)."""
    hits = sorted(root.glob("calibration_*.json")) + sorted(root.glob("camera_parameters.json"))
    return hits[0] if hits else None


def load_panoptic_poses(folder: str | Path) -> Poses3D:
    """coco19 poses (``body3DScene_<frame>.json``) -> Poses3D in metres.

    Joints with a negative confidence (Panoptic's "not reconstructed") are NaN.
    """
    folder = Path(folder)
    files = sorted(folder.glob("body3DScene_*.json"))
    if not files:
        raise DataError(f"no body3DScene_*.json files in {folder}")
    per_frame: dict[int, dict[int, np.ndarray]] = {}
    conf: dict[int, dict[int, np.ndarray]] = {}
    for f in files:
        frame = int(re.search(r"(\d+)$", f.stem).group(1))
        per_frame[frame], conf[frame] = {}, {}
        try:
            for body in _read_json(f)["bodies"]:
                j = np.asarray(body["joints19"], dtype=np.float64).reshape(19, 4)
                xyz = j[:, :3] * CM
                xyz[j[:, 3] < 0] = np.nan
                per_frame[frame][int(body["id"])] = xyz
                conf[frame][int(body["id"])] = np.clip(j[:, 3], 0, None)
        except (KeyError, ValueError, TypeError) as exc:
            raise DataError(f"{f} is not a Panoptic coco19 file: {exc}") from None
    poses = Poses3D.from_dict(per_frame, "panoptic19")
    c = np.zeros(poses.joints.shape[:3])
    for t, frame in enumerate(poses.frames):
        for k, pid in enumerate(poses.ids[t]):
            if pid >= 0:
                c[t, k] = conf[frame][pid]
    return Poses3D(poses.frames, poses.ids, poses.joints, "panoptic19", confidence=c)


def find_panoptic_images(root: str | Path) -> dict[str, dict[int, Path]]:
    """HD images laid out as ``<camera>/<camera>_<frame>.jpg`` -> ``{camera: {frame: path}}``."""
    root = Path(root)
    out: dict[str, dict[int, Path]] = {}
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        frames = {}
        for img in sorted(folder.glob(f"{folder.name}_*.jpg")):
            frames[int(img.stem.rsplit("_", 1)[1])] = img
        if frames:
            out[folder.name] = frames
    return out


def panoptic_images_session(root: str | Path, out: str | Path, overwrite: bool = False) -> Path:
    """Turn Panoptic HD images (``<camera>/<camera>_<frame>.jpg``) into a colour-only session.

    The session's ``cameras.toml`` holds the calibration file's intrinsics and distortion; its
    extrinsics go to ``gt/calibration.toml`` (evaluation only). Images are copied unchanged;
    frame numbers are Panoptic's. Only frames every camera has are kept.

    Raises:
        DataError: no images, no calibration file, or a camera the calibration lacks.
    """
    from .session import SessionWriter

    root = Path(root)
    images = find_panoptic_images(root)
    calib = find_calibration(root)
    if not images:
        raise DataError(f"{root}: no Panoptic images (<camera>/<camera>_<frame>.jpg)")
    if calib is None:
        raise DataError(f"{root}: no calibration_*.json or camera_parameters.json")
    by_name = {c.camera.name: c.camera for c in load_panoptic_cameras(calib)}
    missing = sorted(set(images) - set(by_name))
    if missing:
        raise DataError(f"{calib} has no camera named {', '.join(missing)}")
    cams = [by_name[name] for name in sorted(images)]
    frames = sorted(set.intersection(*(set(f) for f in images.values())))
    with SessionWriter(out, [c.with_pose(Pose()) for c in cams], overwrite=overwrite) as writer:
        for cam in cams:
            for frame in frames:
                writer.copy_frame(cam.name, frame, images[cam.name][frame])
        writer.write_ground_truth(cameras=cams)
    return Path(out)
