"""Association over a whole session: describe every detection, then track frame by frame."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..errors import DataError, InputError
from ..io.partial import PartialResults
from ..io.session import Session
from ..io.session_checks import check_color
from ..parallel import ordered_map
from ..progress import progress
from .descriptors import describe_3d, describe_rgb
from .embedding import EMBEDDING_IMPORTANCE, Embedder, MobileNetV2Embedder, append_blocks, describe_embedding
from .features import Features
from .metrics import id_switches, matching_scores
from .position import describe_position
from .tracking import Tracker, TrackerConfig

METHODS = ("3d", "rgb")
#: Methods with a learned embedding (see :mod:`.embedding`): alone, or appended to the 3D descriptor.
EMBEDDING_METHODS = ("embedding", "3d+embedding")


@dataclass
class FrameDetections:
    """One frame's detections across views, flattened: keypoints (N, 17, 3), views (N,) and descriptors."""

    keypoints: np.ndarray
    views: np.ndarray
    features: Features
    boxes: np.ndarray
    keys: list[tuple[str, int]] = field(default_factory=list)  # (camera, index in that camera's list)


def auto_method(session: Session) -> str:
    """The appearance descriptor for a session: "3d" with depth in any camera, else "rgb"."""
    return "3d" if any(c.is_rgbd for c in session.cameras) else "rgb"


def describe_frame(
    session: Session, frame: int, method: str, embedder: Embedder | None = None,
    cameras: Sequence[Camera] | None = None,
) -> FrameDetections:  # fmt: skip
    """Descriptors of every detection of one frame (``method``: one of METHODS or EMBEDDING_METHODS).

    With ``cameras`` (calibrated, in the session's order), each descriptor of an RGBD camera also
    holds where the person stands (:mod:`.position`). A camera without depth gets the 2D part of
    the 3D descriptor (see :func:`.descriptors.describe_3d`).
    """
    det = session.load_keypoints_cached()
    parts, views, kps, keys, boxes = [], [], [], [], []
    for v, cam in enumerate(session.cameras):
        kp = det.get(cam.name, frame, "coco17")  # descriptors know COCO-17's body parts
        color = session.color_image(cam.name, frame)
        depth = session.registered_depth(cam.name, frame) if cam.is_rgbd and method.startswith("3d") else None
        if method.startswith("3d"):
            parts.append(describe_3d(kp, color, depth, cam.color))
        elif method == "rgb":
            parts.append(describe_rgb(kp, color))
        if method == "embedding":
            parts.append(describe_embedding(kp, color, embedder))
        elif method == "3d+embedding":
            parts[-1] = append_blocks(parts[-1], describe_embedding(kp, color, embedder, EMBEDDING_IMPORTANCE))
        if cameras is not None:
            depth = session.registered_depth(cam.name, frame) if cam.is_rgbd else None
            where = describe_position(kp, depth, cameras[v])
            parts[-1] = append_blocks(parts[-1], where)
        views += [v] * len(kp)
        kps.append(kp)
        boxes.append(
            det.boxes[(cam.name, frame)].reshape(-1, 5) if (cam.name, frame) in det.boxes else np.zeros((0, 5))
        )
        keys += [(cam.name, i) for i in range(len(kp))]
    layout = parts[0].layout
    kp_all = np.concatenate(kps).reshape(-1, 17, 3)
    return FrameDetections(kp_all, np.array(views, int), Features.concat(parts, layout), np.concatenate(boxes), keys)


@dataclass
class AssociationResult:
    """Track id of every detection: ``labels[(camera, frame)]`` (N,) in the session's detection order."""

    labels: dict[tuple[str, int], np.ndarray]
    describe_seconds: float
    associate_seconds: float


def associate(
    session: Session, method: str = "3d", config: TrackerConfig | None = None, seed: int = 0,
    embedder: Embedder | None = None, cameras: Sequence[Camera] | None = None, workers: int = 1,
) -> AssociationResult:  # fmt: skip
    """Describe and track the detections of every frame of a session.

    ``method`` "embedding" / "3d+embedding" use ``embedder`` (default: :class:`MobileNetV2Embedder`).
    With calibrated ``cameras`` (any order; matched by name), where each person stands (from the
    depth of the RGBD cameras) joins appearance in the descriptor distance (:mod:`.position`).
    ``workers`` processes describe the frames (0: every core; the embedding methods use one);
    the labels are the same for any number.
    """
    if method not in METHODS + EMBEDDING_METHODS:
        choices = ", ".join(METHODS + EMBEDDING_METHODS)
        raise InputError(f"unknown association method {method!r}; choose one of {choices}")
    check_color(session)  # every appearance descriptor reads the people's colours
    if method in EMBEDDING_METHODS and embedder is None:
        embedder = MobileNetV2Embedder()
    if cameras is not None:
        cameras = _in_session_order(session, cameras)
        if not any(c.is_rgbd for c in session.cameras):
            raise InputError("appearance with position needs depth; use the geometric association")
    tracker = Tracker(config, np.random.default_rng(seed))
    labels: dict[tuple[str, int], np.ndarray] = {}
    t_desc = t_assoc = 0.0
    if embedder is not None:
        described = (describe_frame(session, frame, method, embedder, cameras) for frame in session.frames)
    else:
        described = ordered_map(_describe, session.frames, workers, _Describer, (session, method, cameras))
    t0 = time.perf_counter()
    for frame, fd in zip(session.frames, progress(described, "associate", total=len(session.frames)), strict=True):
        t1 = time.perf_counter()
        ids = tracker.step(fd.features, fd.views, fd.boxes)
        t_assoc += time.perf_counter() - t1
        t_desc += t1 - t0
        for v, cam in enumerate(session.cameras):
            labels[(cam.name, frame)] = ids[fd.views == v]
        t0 = time.perf_counter()
    return AssociationResult(labels, t_desc, t_assoc)


@dataclass(frozen=True)
class _Describer:
    """What a worker describes frames with."""

    session: Session
    method: str
    cameras: Sequence[Camera] | None


def _describe(job: _Describer, frame: int) -> FrameDetections:
    return describe_frame(job.session, frame, job.method, None, job.cameras)


def _in_session_order(session: Session, cameras: Sequence[Camera]) -> list[Camera]:
    """The calibrated ``cameras`` in the order of the session's (matched by name)."""
    by_name = {c.name: c for c in cameras}
    missing = [c.name for c in session.cameras if c.name not in by_name]
    if missing:
        raise DataError(f"the calibration has no camera named {', '.join(missing)} of {session.root}")
    return [by_name[c.name] for c in session.cameras]


def associate_with_cameras(
    session: Session, cameras, workers: int = 1, partial: PartialResults | None = None
) -> AssociationResult:
    """Geometric association and 3D tracking with known cameras (see :mod:`.geometric`); ``workers``
    and ``partial`` as in :func:`.geometric.track_frames` (the labels do not depend on them)."""
    from .geometric import track_frames

    det = session.load_keypoints_cached()
    if det is None:
        raise DataError(f"{session.root} has no 2D detections (keypoints2d.json per camera)")
    ordered = _in_session_order(session, cameras)
    t0 = time.perf_counter()
    labels = track_frames(det, ordered, session.frames, workers=workers, partial=partial)
    return AssociationResult(labels, 0.0, time.perf_counter() - t0)


def score(session: Session, result: AssociationResult) -> dict:
    """Matching precision / recall / F1 and id switches against the session's true detection ids."""
    truth = session.load_gt_detection_ids()
    if truth is None:
        raise DataError(f"{session.root} has no gt/detection_ids.json to score association against")
    pairs, tracks = [], []
    for frame in session.frames:
        t = np.concatenate([truth[(c.name, frame)] for c in session.cameras])
        p = np.concatenate([result.labels[(c.name, frame)] for c in session.cameras])
        v = np.concatenate([np.full(len(truth[(c.name, frame)]), i) for i, c in enumerate(session.cameras)])
        pairs.append((t, np.where(p >= 0, p, -2 - np.arange(len(p))), v))  # unlabelled ones match nothing
        tracks.append((t, p))
    out = matching_scores(pairs)
    out["tracking.id_switches"] = id_switches(tracks)
    n = len(session.frames)
    out["speed.describe_fps"] = n / result.describe_seconds if result.describe_seconds else float("inf")
    out["speed.associate_fps"] = n / result.associate_seconds if result.associate_seconds else float("inf")
    return out
