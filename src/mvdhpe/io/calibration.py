"""Camera calibration files in the TOML layout of aniposelib, Pose2Sim and FreeMoCap.

One table per camera (``[cam_0]``, ``[cam_1]``, ...) with ``name``, ``size`` (w, h),
``matrix`` (3x3), ``distortions``, ``rotation`` (Rodrigues vector, world to camera),
``translation`` (metres) and ``fisheye``; plus a ``[metadata]`` table. Keys those tools
ignore carry what RGBD cameras add and what makes our own files round-trip exactly:

- ``rotation_matrix``: the 3x3 rotation itself (the Rodrigues vector alone loses bits);
- ``depth_size``, ``depth_matrix``, ``depth_distortions``: the depth sensor's intrinsics;
- ``depth_to_color_rotation`` (3x3) and ``depth_to_color_translation`` (metres).

A session's ``cameras.toml`` uses the same tables without the extrinsic keys.
"""

from __future__ import annotations

import logging

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from ..camera import Camera, Intrinsics, Pose
from ..errors import DataError, InputError
from ..rigid import rotation_angle_deg
from .atomic import write_text

log = logging.getLogger(__name__)


def _intrinsics_table(intr: Intrinsics, prefix: str = "") -> dict[str, Any]:
    return {
        f"{prefix}size": [intr.width, intr.height],
        f"{prefix}matrix": intr.K.tolist(),
        f"{prefix}distortions": intr.dist.tolist(),
    }


def camera_table(cam: Camera, with_pose: bool = True) -> dict[str, Any]:
    """One camera as a TOML table (a plain dict)."""
    table: dict[str, Any] = {"name": cam.name, **_intrinsics_table(cam.color)}
    if with_pose:
        table["rotation"] = cam.pose.rvec.tolist()
        table["translation"] = cam.pose.t.tolist()
        table["rotation_matrix"] = cam.pose.R.tolist()
    table["fisheye"] = cam.color.fisheye
    if cam.depth is not None:
        table.update(_intrinsics_table(cam.depth, "depth_"))
        table["depth_to_color_rotation"] = cam.depth_to_color.R.tolist()
        table["depth_to_color_translation"] = cam.depth_to_color.t.tolist()
    return table


def dumps_calibration(cameras: Sequence[Camera], metadata: dict[str, Any] | None = None, with_pose: bool = True) -> str:
    """Calibration TOML text for ``cameras`` (in order: ``cam_0``, ``cam_1``, ...)."""
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise InputError(f"camera names must be unique, got {names}")
    doc: dict[str, Any] = {f"cam_{i}": camera_table(c, with_pose) for i, c in enumerate(cameras)}
    doc["metadata"] = {"adjusted": False, "error": 0.0, **(metadata or {})}
    return tomli_w.dumps(doc)


def save_calibration(path: str | Path, cameras: Sequence[Camera], metadata: dict[str, Any] | None = None) -> Path:
    """Write a calibration file atomically."""
    return write_text(path, dumps_calibration(cameras, metadata))


def _array(table: dict, key: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        arr = np.asarray(table[key], dtype=np.float64)
    except KeyError:
        raise DataError(f"{where}: missing key '{key}'") from None
    except (TypeError, ValueError):
        raise DataError(f"{where}: '{key}' must be numbers") from None
    if shape and arr.shape != shape:
        raise DataError(f"{where}: '{key}' must have shape {shape}, got {arr.shape}")
    return arr


def _intrinsics(table: dict, prefix: str, where: str) -> Intrinsics:
    size = _array(table, f"{prefix}size", (2,), where)
    if not (np.all(np.isfinite(size)) and np.all(size == np.round(size)) and np.all((size > 0) & (size < 1e6))):
        raise DataError(
            f"{where}: '{prefix}size' must be two positive whole numbers (width, height), got {size.tolist()}"
        )
    K = _array(table, f"{prefix}matrix", (3, 3), where)
    dist = _array(table, f"{prefix}distortions", (), where).reshape(-1)
    try:
        return Intrinsics(K, int(size[0]), int(size[1]), dist, bool(table.get("fisheye", False)) and not prefix)
    except InputError as exc:
        raise DataError(f"{where}: {exc}") from None


def _extrinsics(table: dict, where: str) -> Pose:
    rvec = _array(table, "rotation", (3,), where)
    t = _array(table, "translation", (3,), where)
    if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(t))):
        raise DataError(f"{where}: 'rotation' and 'translation' must be finite numbers")
    pose = Pose.from_rvec(rvec, t)
    if "rotation_matrix" in table:
        R = _array(table, "rotation_matrix", (3, 3), where)
        if rotation_angle_deg(R, pose.R) < 1e-6:
            return Pose(R, t)
        log.warning("%s: 'rotation_matrix' disagrees with 'rotation'; using 'rotation'", where)
    return pose


def camera_from_table(table: dict, where: str, with_pose: bool = True) -> Camera:
    """Parse one camera table (see the module docstring)."""
    color = _intrinsics(table, "", where)
    try:
        pose = _extrinsics(table, where) if with_pose else Pose()
    except InputError as exc:
        raise DataError(f"{where}: {exc}") from None
    depth = d2c = None
    if "depth_matrix" in table:
        depth = _intrinsics(table, "depth_", where)
        R = _array(table, "depth_to_color_rotation", (3, 3), where)
        try:
            d2c = Pose(R, _array(table, "depth_to_color_translation", (3,), where))
        except InputError as exc:
            raise DataError(f"{where}: depth_to_color: {exc}") from None
    try:
        return Camera(str(table.get("name", where)), color, pose, depth, d2c)
    except InputError as exc:
        raise DataError(f"{where}: {exc}") from None


def read_toml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise DataError(f"file not found: {path}")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path} is not valid TOML: {exc}") from None


def _where(path: Path, key: str, table: dict) -> str:
    """``cameras.toml [cam_0] (camera 'front')``: where a table's errors are."""
    name = table.get("name")
    return f"{path.name} [{key}]" + (f" (camera {name!r})" if isinstance(name, str) else "")


def load_calibration(path: str | Path, with_pose: bool = True) -> list[Camera]:
    """Read cameras from a calibration TOML file, in the file's table order.

    Every table but ``metadata`` is a camera. With ``with_pose=False`` extrinsics are not
    required (a session's ``cameras.toml``) and cameras get the identity pose.
    """
    doc = read_toml(path)
    cams = [
        camera_from_table(table, _where(Path(path), key, table), with_pose)
        for key, table in doc.items()
        if key != "metadata" and isinstance(table, dict)
    ]
    if not cams:
        raise DataError(f"{path} holds no camera tables ([cam_0], [cam_1], ...)")
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        raise DataError(f"{path}: camera names are not unique: {names}")
    return cams


def load_metadata(path: str | Path) -> dict[str, Any]:
    """The ``[metadata]`` table of a calibration file (empty if absent)."""
    meta = read_toml(path).get("metadata", {})
    if not isinstance(meta, dict):
        raise DataError(f"{path}: 'metadata' must be a table ([metadata]), got {meta!r}")
    return dict(meta)
