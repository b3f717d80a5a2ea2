"""Checks of a session's inputs when it is opened: frame rate, depth units, 2D detections.

Each names the file and camera at fault and says what to edit. Values that can only be
wrong raise :class:`~mvdhpe.errors.DataError`; values that are probably wrong log a warning.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from itertools import islice
from pathlib import Path

import numpy as np

from ..errors import DataError, MvdhpeError

log = logging.getLogger(__name__)

MAX_FPS = 240.0  # above: warned (no RGBD camera records faster)
MIN_DEPTH_MM = 100  # every reading below: depth stored in metres, not millimetres
OUTSIDE_WARN, OUTSIDE_ERROR = 0.1, 0.5  # share of keypoints outside the image
OUTSIDE_MARGIN = 0.1  # of the image's larger side: keypoints this far out still count as inside


def check_fps(value, where: str, error: type[MvdhpeError] = DataError) -> float:
    """``value`` as a frame rate; raises ``error`` unless it is a positive finite number."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise error(f"{where} must be a number (frames per second), got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise error(f"{where} must be a positive finite number (frames per second), got {value!r}")
    if value > MAX_FPS:
        log.warning("%s is %g frames per second; RGBD cameras record at most %g", where, value, MAX_FPS)
    return float(value)


def span(frames: Iterable[int]) -> str:
    """Frame numbers in short: ``0..23`` or ``[3, 7]``."""
    f = sorted(frames)
    if len(f) > 2 and f[-1] - f[0] == len(f) - 1:
        return f"{f[0]}..{f[-1]}"
    return str(f[:5])[:-1] + (", ...]" if len(f) > 5 else "]")


def _sample_depth(session, view: str, frames: list[int]) -> np.ndarray:
    """The valid readings (metres) of those depth frames that can be read; raises if none can."""
    valid, errors = [], []
    for f in frames:
        try:
            d = session.depth_image(view, f)
        except DataError as exc:  # one bad frame is left to the stage that reads it (or mvdhpe info --check)
            errors.append(exc)
            continue
        valid.append(d[d > 0])
    if not valid:
        raise errors[0]
    return np.concatenate(valid)


def check_depth(session) -> None:
    """Depth of every RGBD camera, from its first, middle and last frame: all zero or in metres is an error."""
    frames = sorted({session.frames[0], session.frames[len(session.frames) // 2], session.frames[-1]})
    for cam in session.cameras:
        if cam.depth is None:
            continue
        valid = _sample_depth(session, cam.name, frames)
        folder = session.root / cam.name / "depth"
        if valid.size == 0:
            raise DataError(
                f"{folder}: depth frames {span(frames)} of camera {cam.name!r} are 0 everywhere (no reading); "
                "re-export the depth as uint16 millimetres (0 = no reading)"
            )
        largest = round(float(valid.max()) * 1000)
        if largest < MIN_DEPTH_MM:
            raise DataError(
                f"{folder}: every depth reading of camera {cam.name!r} is under {MIN_DEPTH_MM} mm (largest {largest}): "
                "the depth looks stored in metres; store it as uint16 millimetres (metres x 1000)"
            )


MIN_COLOUR_SPREAD = 1.0  # grey levels: a colour frame with less spread is blank


def check_color(session) -> None:
    """Colour of every camera, from its first, middle and last frame: all blank (one colour) is an error
    for the appearance association, which would then match people at random (placeholder images serve
    every other stage)."""
    if session.keypoints_only:
        raise DataError(f"{session.root}: cameras {', '.join(session.keypoints_only)} have keypoints only, no "
                        "colour frames, and the appearance association needs the people's colours: give a "
                        "calibration (mvdhpe run --calibration FILE), or add each camera's frames "
                        "(CAMERA/color/ or CAMERA/color.mp4)")  # fmt: skip
    frames = sorted({session.frames[0], session.frames[len(session.frames) // 2], session.frames[-1]})
    for cam in session.cameras:
        files = session.color_files.get(cam.name, {})
        readable = [f for f in frames if f in files]
        spreads = []
        for f in readable:
            try:
                spreads.append(float(session.color_image(cam.name, f).std()))
            except DataError:  # one bad frame is left to the stage that reads it
                continue
        if spreads and max(spreads) < MIN_COLOUR_SPREAD:
            raise DataError(
                f"{session.root / cam.name / 'color'}: colour frames {span(readable)} of camera {cam.name!r} are "
                "blank (one colour): the appearance association needs the people's colours; re-export the colour frames"
            )


def check_keypoint_files(paths: dict[str, Path]) -> list[str]:
    """Cameras with a keypoint file; an error when some cameras have one and others not."""
    present = [name for name, p in paths.items() if p.is_file()]
    missing = [str(p) for name, p in paths.items() if name not in present]
    if present and missing:
        raise DataError(
            f"{', '.join(missing)} missing while cameras {present} have theirs: give every camera its keypoint file "
            "(mvdhpe detect SESSION --out DIR --write-session detects all), or remove them all so that mvdhpe run "
            "detects every camera"
        )
    return present


def check_detections(session, path: Path, view: str, det) -> None:
    """The detections of ``path`` (camera ``view``) name that camera, the session's frames and lie in its image."""
    names = sorted({v for v, _ in det.keypoints} - {view})
    if names:
        raise DataError(
            f"{path} holds detections of camera(s) {names}, but lies in the folder of camera {view!r}: "
            f'set "camera" of its images to {view!r} (or rename the camera back in cameras.toml)'
        )
    _check_frames(session, path, det)
    _check_inside(session.camera(view), path, det)


def _check_frames(session, path: Path, det) -> None:
    frames = set(det.frames)
    outside = frames - set(session.frames)
    if not outside:
        return
    what = f"{len(outside)} of the {len(frames)} frames of {path} ({span(outside)})"
    where = f"the session has frames {span(session.frames)}"
    if len(outside) > len(frames) * 0.5:
        raise DataError(f'{what} are not in the session ({where}); number the "frame" of its images as the session')
    log.warning("%s are not in the session (%s); they are ignored", what, where)


CHECK_IMAGES = 1000  # images whose keypoints are checked at a time (a long recording's are never copied whole)


def _check_inside(cam, path: Path, det) -> None:
    found = inside = 0  # keypoints with finite coordinates, and those of them inside the image
    images = iter(det.keypoints.values())
    while block := list(islice(images, CHECK_IMAGES)):
        xy = np.concatenate([k.reshape(-1, 3) for k in block])[:, :2]
        ok = np.isfinite(xy).all(axis=1)
        found += int(ok.sum())
        inside += int(cam.color.contains(xy[ok], margin=-OUTSIDE_MARGIN * max(cam.color.size)).sum())
    if not found:
        return
    share = 1.0 - inside / found
    what = (
        f"{path}: {100 * share:.0f} % of the keypoints lie outside the {cam.color.width}x{cam.color.height} image "
        f"of camera {cam.name!r}"
    )
    if share > OUTSIDE_ERROR:
        raise DataError(
            f"{what}: they were detected in images of another size; detect again on the session's frames, "
            "or correct 'size' and 'matrix' of the camera in cameras.toml"
        )
    if share > OUTSIDE_WARN:
        log.warning("%s; are they of another image size?", what)
