"""A calibration the user already has (ours, Pose2Sim's ``Calib*.toml``, aniposelib's): used instead of
calibrating from the people.

Its cameras are matched to the session's by name; when no name matches and both have as many
cameras, by order (as Pose2Sim pairs its calibration with its camera folders). The extrinsics
are only valid with the intrinsics they were fitted with, so each camera's colour matrix and
image size must agree with the session's ``cameras.toml`` (within :data:`INTRINSICS_TOLERANCE`).
:func:`check_given` runs the self-checks on it (on people associated with it, :mod:`mvdhpe.rounds`),
so that a calibration of another rig, or of the rig before a camera was moved, is caught as one
of ours would be.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import DataError
from ..io.calibration import load_calibration, read_toml
from ..io.labels import Labels

log = logging.getLogger(__name__)

INTRINSICS_TOLERANCE = 0.01  # relative difference of focal lengths and principal points accepted
DISTORTION_TOLERANCE = 0.01  # difference of any distortion coefficient accepted


def given_cameras(path: str | Path, session_cameras: Sequence[Camera], warn: bool = True) -> tuple[list[Camera], dict]:
    """The session's cameras with the extrinsics of the calibration file ``path``, and a report
    (``warn``: log a match by order).

    Raises:
        DataError: the file is unreadable, its cameras do not match the session's, or their
            intrinsics differ.
    """
    path = Path(path)
    if path.is_dir():
        found = ", ".join(sorted(f.name for f in path.glob("*.toml"))) or "none"
        raise DataError(f"the given calibration {path} is a folder; give one of its files (.toml there: {found})")
    if not path.is_file():
        raise DataError(f"the given calibration {path} does not exist (--calibration FILE, [calibrate] file; a "
                        "relative path is read from the working folder)")  # fmt: skip
    tables = [t for k, t in read_toml(path).items() if k != "metadata" and isinstance(t, dict)]
    if tables and not any("rotation" in t or "translation" in t for t in tables):
        raise DataError(
            f"the given calibration {path} has intrinsics only (no rotation, translation), like a "
            "session's cameras.toml: give a file with the cameras' poses, e.g. a run's calibration.toml"
        )
    given = load_calibration(path)
    names = [c.name for c in session_cameras]
    by_name = {c.name: c for c in given}
    if set(names) <= set(by_name):
        matched, how = [by_name[n] for n in names], "by name"
    elif not set(names) & set(by_name) and len(given) == len(names):
        matched, how = given, "by order"
        (log.warning if warn else log.debug)("%s names cameras %s, the session %s: matched in order", path,
                                             list(by_name), names)  # fmt: skip
    else:
        raise DataError(f"{path} has cameras {list(by_name)} but the session has {names}: give the session's "
                        "names in the file (name = ...), or as many cameras as the session, in its order")  # fmt: skip
    for cam, other in zip(session_cameras, matched, strict=True):
        _check_intrinsics(path, cam, other)
    report = {"source": "given", "file": str(Path(path).resolve()), "matched": how,
              "cameras": {c.name: o.name for c, o in zip(session_cameras, matched, strict=True)}}  # fmt: skip
    return [c.with_pose(o.pose) for c, o in zip(session_cameras, matched, strict=True)], report


def _check_intrinsics(path: str | Path, cam: Camera, other: Camera) -> None:
    """The file's colour intrinsics of ``other`` must be the session's of ``cam``: size, matrix, lens."""
    a, b = cam.color, other.color
    if (a.width, a.height) != (b.width, b.height):
        raise DataError(f"{path}: camera {other.name!r} is {b.width}x{b.height}, the session's {cam.name!r} "
                        f"{a.width}x{a.height}: a calibration holds for its own image size only")  # fmt: skip
    ka, kb = a.K[[0, 1, 0, 1], [0, 1, 2, 2]], b.K[[0, 1, 0, 1], [0, 1, 2, 2]]
    if np.max(np.abs(kb - ka)) / max(abs(ka[:2]).max(), 1.0) > INTRINSICS_TOLERANCE:
        raise DataError(f"{path}: camera {other.name!r} has the matrix {b.K.tolist()}, the session's {cam.name!r} "
                        f"{a.K.tolist()} (cameras.toml): the extrinsics hold only with their own intrinsics; "
                        "put the file's intrinsics in cameras.toml")  # fmt: skip
    n = max(a.dist.size, b.dist.size)
    da, db = (np.pad(d, (0, n - d.size)) for d in (a.dist, b.dist))
    if a.fisheye != b.fisheye or np.max(np.abs(da - db), initial=0.0) > DISTORTION_TOLERANCE:
        raise DataError(f"{path}: camera {other.name!r} has the distortions {b.dist.tolist()} (fisheye "
                        f"{b.fisheye}), the session's {cam.name!r} {a.dist.tolist()} (fisheye {a.fisheye}): the "
                        "extrinsics hold only with their own lens model; put the file's in cameras.toml")  # fmt: skip


def check_given(sample, cameras: Sequence[Camera], labels: Labels, tolerance_scale: float = 1.0) -> dict:
    """The self-checks of :mod:`.checks` on a given calibration: the people of the session ``sample``
    (its ``labels``, associated by geometry with ``cameras``: the session's, with the given
    extrinsics) scored against it (image and pose checks; the depth ones need a calibration of ours)."""
    from ..observations import observations_from_detections
    from .checks import check_calibration

    obs = observations_from_detections(list(cameras), np.asarray(sample.frames), sample.load_keypoints_cached(), labels)
    return check_calibration(obs, cameras, {}, tolerance_scale, use_depth=False)
