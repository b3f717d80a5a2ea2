"""Live mode: 3D people from calibrated cameras, one frame-set at a time, with stable ids.

:class:`LiveReconstructor` takes each frame-set's 2D detections (and the RGBD cameras' depth
images) as they arrive and returns the people at once: the geometric association of that
frame-set linked to the live tracks (:class:`~mvdhpe.association.geometric.GeometricTracker`,
the same as ``mvdhpe run``'s ``reassociate``), then the depth-constrained triangulation with
the body priors. The priors cannot wait for the whole recording, so each person's bone lengths
are the medians over its last ``history`` frame-sets (bones measured by two views or more).
Offline, the medians run over the whole recording; that is the only difference. With the
causal track (``ReconstructionConfig(track_gap=N, track_causal=True)``, ``mvdhpe replay
--track-gap N``), a joint that one view sees takes the depth of its last position that two
views placed in the last N frame-sets, as ``mvdhpe reconstruct --track-gap N --track-causal``
does; the offline track (which looks ahead) cannot run live. With ``skeleton_fit=True`` as well
(``mvdhpe replay --track-gap N --skeleton-fit``), each frame-set is then solved as the skeleton
fit's causal form does (:func:`~mvdhpe.reconstruction.skeleton_filter.filter_skeletons`), from the
people of the last two frame-sets.

:func:`replay` feeds a recorded session through it, as fast as it goes or at the recording's
frame rate (``realtime``: a frame-set that arrives while the previous one is still being
processed waits; one that a newer one overtakes in the wait is dropped, as a live system
would), and measures sustained frame-sets/s and the latency of each.

With ``workers`` above 1, the depth lifting (the depth images read at the keypoints) runs in
worker processes while this one associates the frame-set, so a frame-set can take the longer of
the two instead of their sum; the people are the same.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .association.geometric import GeometricConfig, GeometricTracker, TrackConfig
from .camera import Camera
from .errors import InputError
from .io.keypoints2d import Detections2D
from .io.session import Session
from .observations import lift_keypoints
from .parallel import Worker, worker_count
from .poses import Poses3D
from .reconstruction.depth_constrained import ReconstructionConfig
from .reconstruction.lone_people import Floor, ankle_floor
from .reconstruction.session import ALL_JOINTS, reconstruct_detections, with_calibration
from .skeleton import COCO17_BONE_ENDS, bone_lengths
from .stats import nanmedian

log = logging.getLogger(__name__)

HISTORY = 90  # frame-sets of bone lengths a person's priors remember (3 s at 30 fps)
FLOOR_PEOPLE = 3000  # person-frames whose ankles the floor is fitted to
FLOOR_EVERY = 30  # frame-sets between two fits of the floor


@dataclass(frozen=True)
class LivePeople:
    """The people of one frame-set: ``ids`` (K,), ``joints`` (K, 17, 3) COCO-17 metres (NaN where
    missing), ``views`` (K, 17) views behind each joint."""

    frame: int
    ids: np.ndarray
    joints: np.ndarray
    views: np.ndarray


class LiveReconstructor:
    """Online association, tracking and reconstruction for calibrated ``cameras`` (world frame of the
    calibration; RGBD cameras need ``depth`` and ``depth_to_color`` for their depth to count).

    With ``predict`` (the default) each frame-set's detections first join the tracks whose last
    skeleton they fit, and only the rest go through the full geometric association; without it
    every frame-set is associated from scratch, as ``mvdhpe run`` does.

    ``workers``: processes in all (0: every core); above 1, the RGBD cameras' depth is lifted in
    ``workers - 1`` worker processes (at most one per RGBD camera) while this one associates.
    Close it (:meth:`close`, or use it in a ``with`` block) to end them.
    """

    def __init__(self, cameras: Sequence[Camera], config: ReconstructionConfig | None = None,
                 geometric: GeometricConfig | None = None, track: TrackConfig | None = None,
                 history: int = HISTORY, predict: bool = True, workers: int = 1):  # fmt: skip
        if len(cameras) < 2:
            raise InputError(f"live reconstruction needs two or more calibrated cameras, got {len(cameras)}")
        self.config = config or ReconstructionConfig()
        if self.config.track_gap < 0:
            raise InputError(f"the track gap must be 0 (off) or a number of frames, got {self.config.track_gap}")
        if self.config.track_gap and not self.config.track_causal:
            raise InputError("live reconstruction cannot look ahead: a track gap needs track_causal=True (the depth "
                             "of the last frame-sets before)")  # fmt: skip
        if self.config.skeleton_fit and not (self.config.track_causal and self.config.track_gap):
            raise InputError("live reconstruction cannot look ahead: the skeleton fit needs track_causal=True (its "
                             "causal form, from the frame-sets before) and a track gap")  # fmt: skip
        if self.config.skeleton_fit and self.config.limb_tolerance is None:
            raise InputError("the skeleton fit starts from the body priors: it needs a limb tolerance (0.2)")
        self.cameras = list(cameras)
        self._recent: deque = deque(maxlen=max(self.config.track_gap, 2))  # LivePeople of the last frame-sets
        self._tracker = GeometricTracker(self.cameras, geometric, track)
        self._bones: dict[int, deque] = {}
        self._seen: deque = deque(maxlen=FLOOR_PEOPLE)  # (joints (17, 3), placed by two views (17,)) of people
        self._floor: Floor | None = None
        self._steps = 0  # frame-sets with people reconstructed
        self._history = history
        self._predict = predict
        self._frame = 0
        self.uses_depth = self.config.mode != "naive" or self.config.single_view_depth
        rgbd = [i for i, c in enumerate(self.cameras) if c.is_rgbd]
        n = min(worker_count(workers) - 1, len(rgbd)) if self.uses_depth else 0
        self._shares = [rgbd[k::n] for k in range(n)]  # camera indices lifted by each worker
        self._workers = [Worker(_cameras_context, (self.cameras,)) for _ in range(n)]
        for w in self._workers:  # ready now, not in the first frame-set
            w.send(_lift_share, (0, []))
        for w in self._workers:
            w.receive()
        if n:
            log.info("depth lifted in %d worker process(es)", n)

    def close(self) -> None:
        """End the worker processes (if any); later frame-sets are lifted in this process."""
        for w in self._workers:
            w.close()
        self._workers, self._shares = [], []

    def __enter__(self) -> LiveReconstructor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def step(
        self, keypoints: Mapping[str, np.ndarray], depth: Mapping[str, np.ndarray] | None = None,
        frame: int | None = None,
    ) -> LivePeople:  # fmt: skip
        """The people of one frame-set.

        Args:
            keypoints: camera name -> COCO-17 detections (N, 17, 3) (x, y, score); a camera left
                out saw nobody.
            depth: camera name -> depth image (H, W) of RGBD cameras in the depth sensor's grid: integers
                in millimetres (as Azure Kinect and RealSense deliver them) or floats in metres (as
                :meth:`~mvdhpe.io.session.Session.depth_image` gives); 0 = no reading.
            frame: the frame number (default: one more than the last).
        """
        frame = self._frame if frame is None else int(frame)
        self._frame = frame + 1
        unknown = set(keypoints) - {c.name for c in self.cameras}
        if unknown:
            raise InputError(f"keypoints of unknown camera(s) {', '.join(sorted(unknown))}; the calibration has "
                             f"{', '.join(c.name for c in self.cameras)}")  # fmt: skip
        kps = [np.asarray(keypoints.get(c.name, np.zeros((0, 17, 3))), float).reshape(-1, 17, 3)
               for c in self.cameras]  # fmt: skip
        lifting = self._lift_in_workers(kps, depth or {}, frame)
        labels = self._tracker.step(kps, predict=self._predict)
        det = Detections2D("coco17", {(c.name, frame): k for c, k in zip(self.cameras, kps, strict=True)})
        lab = {(c.name, frame): g for c, g in zip(self.cameras, labels, strict=True)}
        lifted = _gathered(lifting)  # wait for them in any case
        if not any((g >= 0).any() for g in labels):
            return LivePeople(frame, np.zeros(0, np.int64), np.zeros((0, 17, 3)), np.zeros((0, 17), np.int64))
        if not self._workers:
            lifted = self._lift(kps, depth or {}, frame)
        recent = to_poses(self._recent) if self.config.track_gap and self._recent else None
        poses = reconstruct_detections(self.cameras, np.array([frame]), det, lab, self.config, lifted or None,
                                       self._reference(), self._floor, recent)  # fmt: skip
        people = self._people(poses, frame)
        self._recent.append(people)
        self._remember(people)
        self._learn_floor(people)
        return people

    def _learn_floor(self, people: LivePeople) -> None:
        """Keep the joints of people two views placed; refit the floor of their ankles every
        :data:`FLOOR_EVERY` frame-sets (:func:`~.reconstruction.lone_people.ankle_floor`)."""
        for X, v in zip(people.joints, people.views, strict=True):
            self._seen.append((X, v >= 2))
        self._steps += 1
        if self._seen and self._steps % FLOOR_EVERY == 0:
            joints, good = (np.array(a)[:, None] for a in zip(*self._seen, strict=True))
            self._floor = ankle_floor(joints, good) or self._floor

    def _lift(self, kps: list[np.ndarray], depth: Mapping[str, np.ndarray], frame: int) -> dict | None:
        if not self.uses_depth:
            return None
        items = [(v, k, depth[c.name]) for v, (c, k) in enumerate(zip(self.cameras, kps, strict=True))
                 if c.is_rgbd and c.name in depth and len(k)]  # fmt: skip
        return _lift_share(self.cameras, (frame, items)) or None

    def _lift_in_workers(self, kps: list[np.ndarray], depth: Mapping[str, np.ndarray], frame: int) -> list[Worker]:
        """The workers that were sent their cameras' keypoints and depth to lift (none without workers or depth)."""
        sent = []
        for w, share in zip(self._workers, self._shares, strict=True):
            items = [(v, kps[v], depth[self.cameras[v].name]) for v in share
                     if self.cameras[v].name in depth and len(kps[v])]  # fmt: skip
            if items:
                w.send(_lift_share, (frame, items))
                sent.append(w)
        return sent

    def _reference(self) -> dict[int, np.ndarray]:
        """Median bone lengths (B,) of each tracked person over its remembered frame-sets (NaN: never measured)."""
        return {pid: nanmedian(np.array(rows), axis=0) for pid, rows in self._bones.items()}

    def _remember(self, people: LivePeople) -> None:
        """Bone lengths of this frame-set whose two ends two views or more placed."""
        ends = COCO17_BONE_ENDS
        for pid, X, v in zip(people.ids, people.joints, people.views, strict=True):
            lengths = bone_lengths(X)
            lengths[~((v[ends[:, 0]] >= 2) & (v[ends[:, 1]] >= 2))] = np.nan
            self._bones.setdefault(int(pid), deque(maxlen=self._history)).append(lengths)

    @staticmethod
    def _people(poses: Poses3D, frame: int) -> LivePeople:
        keep = poses.ids[0] >= 0
        return LivePeople(frame, poses.ids[0][keep], poses.joints[0][keep], poses.views[0][keep])


def _gathered(workers: list[Worker]) -> dict:
    """The lifted keypoints of every worker sent a frame-set; all are received before an error is
    raised, so that no answer is left behind for the next frame-set."""
    out, error = {}, None
    for w in workers:
        try:
            out.update(w.receive())
        except Exception as exc:  # raised below, after the other workers answered
            error = error or exc
    if error is not None:
        raise error
    return out


def _cameras_context(cameras: list[Camera]) -> list[Camera]:
    return cameras


def _lift_share(cameras: list[Camera], job: tuple[int, list]) -> dict:
    """Lifted keypoints {(camera, frame): (N, J, 3)} of ``job`` = (frame, [(camera index, keypoints
    (N, 17, 3), depth image (H, W): integers in millimetres or floats in metres)])."""
    frame, items = job
    out = {}
    for v, k, depth in items:
        d = np.asarray(depth)
        d = d.astype(np.float32) / 1000.0 if d.dtype.kind in "ui" else d  # millimetres
        out[(cameras[v].name, frame)] = lift_keypoints(cameras[v], d, k, ALL_JOINTS)
    return out


@dataclass(frozen=True)
class ReplayStats:
    """What a replay measured: ``latency_ms`` (processed frame-sets,) from arrival to result."""

    processed: int
    dropped: int
    seconds: float
    latency_ms: np.ndarray
    people: list[LivePeople]

    @property
    def frames_per_s(self) -> float:
        return self.processed / self.seconds if self.seconds > 0 else float("nan")

    def summary(self) -> dict:
        p = np.percentile(self.latency_ms, [50, 95, 99]) if len(self.latency_ms) else [np.nan] * 3
        out = {"processed": self.processed, "dropped": self.dropped, "frames_per_s": self.frames_per_s}
        return out | {f"latency_ms_p{q}": float(v) for q, v in zip((50, 95, 99), p, strict=True)}


def _frame_inputs(session: Session, cameras: Sequence[Camera], det: Detections2D, frame: int, use_depth: bool):
    kps = {c.name: det.get(c.name, frame, "coco17") for c in cameras}  # live reconstruction is COCO-17
    depth = {c.name: session.depth_image(c.name, frame) for c in cameras if use_depth and c.is_rgbd}
    return kps, depth


def replay(
    session: Session, calibrated: Sequence[Camera], realtime: bool = False, fps: float | None = None,
    config: ReconstructionConfig | None = None, predict: bool = True, workers: int = 1,
) -> ReplayStats:  # fmt: skip
    """Feed a session's frame-sets (its 2D detections and depth) through a :class:`LiveReconstructor`
    (``predict`` and ``workers``: as it takes).

    With ``realtime``, frame-set i arrives at i / fps seconds (``fps``: the session's by default);
    while the replay keeps up, its inputs are read from disk before it arrives, as a camera driver
    would deliver them in memory.
    """
    det = session.load_keypoints_cached()
    if det is None:
        raise InputError(f"{session.root} has no 2D detections (keypoints2d.json per camera): run mvdhpe detect "
                         "first")  # fmt: skip
    det = det.to_skeleton("coco17")
    cams = with_calibration(session, calibrated)
    with LiveReconstructor(cams, config, predict=predict, workers=workers) as live:
        return _replay(session, live, det, realtime, float(fps or session.fps))


def _replay(session: Session, live: LiveReconstructor, det: Detections2D, realtime: bool, rate: float) -> ReplayStats:
    cams, use_depth = live.cameras, live.uses_depth
    frames = [int(f) for f in session.frames]
    latency, people, dropped = [], [], 0
    start = time.perf_counter()
    i = 0
    while i < len(frames):
        if realtime:
            now = time.perf_counter() - start
            newest = min(len(frames) - 1, int(now * rate))  # the newest frame-set that has arrived
            if newest > i:
                dropped += newest - i
                i = newest
        inputs = _frame_inputs(session, cams, det, frames[i], use_depth)
        arrival = start + i / rate if realtime else time.perf_counter()
        if realtime:
            time.sleep(max(0.0, arrival - time.perf_counter()))
        people.append(live.step(*inputs, frame=frames[i]))
        latency.append(1000.0 * (time.perf_counter() - max(arrival, start)))
        i += 1
    seconds = time.perf_counter() - start
    log.info("replayed %d frame-sets (%d dropped) in %.1f s", len(people), dropped, seconds)
    return ReplayStats(len(people), dropped, seconds, np.array(latency), people)


def to_poses(people: Sequence[LivePeople]) -> Poses3D:
    """The frame-sets of a live stream as one :class:`~mvdhpe.poses.Poses3D`."""
    K = max((len(p.ids) for p in people), default=0)
    T = len(people)
    ids = np.full((T, K), -1, np.int64)
    joints = np.full((T, K, 17, 3), np.nan)
    views = np.zeros((T, K, 17), np.int64)
    for t, p in enumerate(people):
        order = np.argsort(p.ids)
        n = len(order)
        ids[t, :n], joints[t, :n], views[t, :n] = p.ids[order], p.joints[order], p.views[order]
    frames = np.array([p.frame for p in people], np.int64)
    return Poses3D(frames, ids, joints, "coco17", views=views)
