"""Reconstruction of a whole session: every labelled person in every frame."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import DataError, InputError
from ..io.keypoints2d import Detections2D
from ..io.labels import Labels
from ..io.partial import PartialResults, chunk_spans
from ..io.session import Session
from ..observations import Lifted, lift_detections, observations_from_detections
from ..parallel import ordered_map
from ..poses import Poses3D, load_poses, save_poses
from ..skeleton import COCO17_BONES, joint_set, richest_skeleton
from .body_priors import place_on_rays, reference_lengths, repair_limbs
from .depth_constrained import ReconstructionConfig, triangulate_with_depth
from .gaps import hold_missing
from .lone_people import Floor, ankle_floor, stand_lone_people
from .markers import triangulate_markers
from .pictorial import select_pictorial
from .skeleton_filter import filter_skeletons
from .skeleton_fit import fit_skeletons
from .swaps import unswap_views
from .track_depth import place_from_track
from .visibility import MissedJoints

log = logging.getLogger(__name__)

ALL_JOINTS = tuple(range(17))


def with_calibration(session: Session, calibrated: Sequence[Camera]) -> list[Camera]:
    """The session's cameras (intrinsics, depth sensors) with the extrinsics of ``calibrated`` (by name)."""
    by_name = {c.name: c for c in calibrated}
    missing = [c.name for c in session.cameras if c.name not in by_name]
    if missing:
        raise DataError(f"the calibration has no camera named {', '.join(missing)} of {session.root}")
    return [c.with_pose(by_name[c.name].pose) for c in session.cameras]


CHUNK_FRAMES = 250  # frame-sets reconstructed together (each chunk saved, in a worker of its own)
CHUNK_MARGIN = 10  # frame-sets either side a chunk also sees: twice the body priors' window over time
# (or the track gap, when longer: see ReconstructionConfig.track_gap)


def reconstruct(
    session: Session, labels: Labels, cameras: Sequence[Camera], config: ReconstructionConfig | None = None,
    lifted: Lifted | None = None, workers: int = 1, partial: PartialResults | None = None,
) -> Poses3D:  # fmt: skip
    """Poses (metres, in the cameras' world) of every labelled person of every frame: COCO-17, or
    HALPE_26 when the detections have feet (the markers past COCO-17 from :mod:`.markers`).

    ``views`` of the result counts the views behind each joint (1: from one view's depth).

    The recording is reconstructed in chunks of :data:`CHUNK_FRAMES` frame-sets, each seeing
    :data:`CHUNK_MARGIN` more either side, so that the depth read and the working arrays follow
    the chunk, not the recording.
    Chunks run in ``workers`` processes (0: every core; the poses do not depend on the number);
    with ``partial``, each finished chunk is saved and an interrupted run's are read back.
    """
    cfg = config or ReconstructionConfig()
    if cfg.track_gap < 0:
        raise InputError(f"the track gap must be 0 (off) or a number of frames, got {cfg.track_gap}")
    if cfg.track_causal and not cfg.track_gap:
        raise InputError("the causal track needs a track gap: how many frames back it may look (track_gap = 5)")
    if cfg.skeleton_fit and cfg.limb_tolerance is None:
        raise InputError("the skeleton fit starts from the body priors: it needs a limb tolerance (0.2)")
    if session.load_keypoints_cached() is None:
        raise DataError(f"{session.root} has no 2D detections (keypoints2d.json per camera)")
    cams = with_calibration(session, cameras)
    frames = np.asarray(session.frames)
    spans = chunk_spans(len(frames), CHUNK_FRAMES) or [slice(0, 0)]
    todo = [i for i in range(len(spans)) if partial is None or not partial.done(i, ".npz")]
    work = _Chunks(session, labels, cams, cfg, lifted, spans, max(CHUNK_MARGIN, cfg.track_gap))
    parts = {i: load_poses(partial.path(i, ".npz")) for i in range(len(spans)) if i not in todo}
    for i, poses in zip(todo, ordered_map(_reconstruct_chunk, todo, workers, _identity, (work,), 1), strict=True):
        parts[i] = poses
        if partial is not None:
            save_poses(partial.path(i, ".npz"), poses)
    return parts[0] if len(parts) == 1 else merge_poses([parts[i] for i in sorted(parts)], frames)


@dataclass(frozen=True)
class _Chunks:
    """What a chunk of :func:`reconstruct` is made from (sent to each worker once)."""

    session: Session
    labels: Labels
    cameras: list[Camera]
    config: ReconstructionConfig
    lifted: Lifted | None
    spans: list[slice]
    margin: int

    def for_workers(self, folder: Path) -> _Chunks:
        """These chunks with the session's detections memory-mapped (:meth:`Session.for_workers`)."""
        return replace(self, session=self.session.for_workers(folder))


def _identity(value):
    return value


def _reconstruct_chunk(work: _Chunks, index: int) -> Poses3D:
    """The poses of chunk ``index`` (its margins seen, not returned)."""
    frames, span, cfg = np.asarray(work.session.frames), work.spans[index], work.config
    seen = frames[max(0, span.start - work.margin) : span.stop + work.margin]
    lifted = work.lifted
    if lifted is None and (cfg.mode != "naive" or cfg.single_view_depth) and any(c.is_rgbd for c in work.cameras):
        lifted = lift_detections(work.session.subset(seen), joints=ALL_JOINTS)
    keep = set(seen.tolist())
    labels = {k: v for k, v in work.labels.items() if k[1] in keep}
    det = work.session.load_keypoints_cached()
    poses = reconstruct_detections(work.cameras, seen, det, labels, cfg, lifted)
    return poses if len(seen) == len(frames) else poses.at_frames(frames[span])


GROUP_CELLS = 5_000  # frames x persons reconstructed at once (tens of MB with 4 cameras)


def reconstruct_detections(
    cameras: Sequence[Camera], frames: np.ndarray, det: Detections2D, labels: Labels,
    config: ReconstructionConfig | None = None, lifted: Lifted | None = None,
    reference: dict[int, np.ndarray] | None = None, floor: Floor | None = None, recent: Poses3D | None = None,
) -> Poses3D:  # fmt: skip
    """:func:`reconstruct` from calibrated cameras, 2D detections and their labels (depth optional).

    ``reference``: known bone lengths of some persons (id -> (len(COCO17_BONES),) metres, NaN
    where unknown) that the body priors use instead of the medians over ``frames``; ``floor``:
    the plane of the stance ankles known from earlier frames (:func:`~.lone_people.ankle_floor`),
    used instead of one fitted to these frames; ``recent``: poses (with views) of the frame-sets
    just before ``frames``, which the causal track (``config.track_causal``) looks back to.

    Every step works per person (its own bone lengths over its own frames), so persons are
    reconstructed in groups over the frames their members span (:func:`person_groups`): memory
    follows the persons present at a time, not every id ever seen times every frame.
    """
    frames = np.asarray(frames)
    parts = []
    for ids, span in person_groups(labels, frames, GROUP_CELLS):
        group = {k: np.where(np.isin(v, ids), v, -1) for k, v in labels.items() if k[1] in set(frames[span].tolist())}
        parts.append(_reconstruct_group(list(cameras), frames[span], det, group, config, lifted, reference, floor,
                                        recent))  # fmt: skip
    return merge_poses(parts, frames)


def person_groups(labels: Labels, frames: np.ndarray, cells: int = GROUP_CELLS) -> list[tuple[np.ndarray, slice]]:
    """Person ids in groups, each with the span of frame indices (a slice of ``frames``) its members
    appear in; persons in order of first appearance, a group closed once span x persons exceeds ``cells``."""
    index = {int(f): t for t, f in enumerate(frames)}
    first: dict[int, int] = {}
    last: dict[int, int] = {}
    for (_, frame), ids in labels.items():
        t = index.get(int(frame))
        for pid in np.unique(ids[ids >= 0]) if t is not None else ():
            first[int(pid)], last[int(pid)] = min(first.get(int(pid), t), t), max(last.get(int(pid), t), t)
    groups, members, lo, hi = [], [], 0, -1
    for pid in sorted(first, key=lambda p: (first[p], p)):
        new_lo, new_hi = (min(lo, first[pid]), max(hi, last[pid])) if members else (first[pid], last[pid])
        if members and (new_hi - new_lo + 1) * (len(members) + 1) > cells:
            groups.append((np.array(members), slice(lo, hi + 1)))
            members, new_lo, new_hi = [], first[pid], last[pid]
        members.append(pid)
        lo, hi = new_lo, new_hi
    if members:
        groups.append((np.array(members), slice(lo, hi + 1)))
    return groups


def merge_poses(parts: list[Poses3D], frames: np.ndarray) -> Poses3D:
    """One :class:`Poses3D` over ``frames`` from groups of distinct persons (slots: ids in increasing order)."""
    per_frame: dict[int, list[tuple]] = {}
    for p in parts:
        for t, f in enumerate(p.frames):
            for k in np.flatnonzero(p.ids[t] >= 0):
                per_frame.setdefault(int(f), []).append(
                    (p.ids[t, k], p.joints[t, k], p.confidence[t, k], p.views[t, k])
                )
    kept = [int(f) for f in frames]
    K = max((len(v) for v in per_frame.values()), default=0)
    skeleton = parts[0].skeleton if parts else "coco17"
    J = len(joint_set(skeleton))
    ids = np.full((len(kept), K), -1, dtype=np.int64)
    joints = np.full((len(kept), K, J, 3), np.nan)
    conf, views = np.zeros((len(kept), K, J)), np.zeros((len(kept), K, J), dtype=np.int64)
    for t, f in enumerate(kept):
        for k, (pid, j, c, v) in enumerate(sorted(per_frame.get(f, []), key=lambda e: e[0])):
            ids[t, k], joints[t, k], conf[t, k], views[t, k] = pid, j, c, v
    return Poses3D(np.array(kept, dtype=np.int64), ids, joints, skeleton, confidence=conf, views=views)


def _reconstruct_group(
    cams: list[Camera], frames: np.ndarray, det: Detections2D, labels: Labels, config: ReconstructionConfig | None,
    lifted: Lifted | None, reference: dict[int, np.ndarray] | None = None, floor: Floor | None = None,
    recent: Poses3D | None = None,
) -> Poses3D:  # fmt: skip
    """Every labelled person of ``labels`` over ``frames``, as (T, persons) arrays."""
    cfg = config or ReconstructionConfig()
    obs = observations_from_detections(cams, frames, det, labels, lifted, ALL_JOINTS)
    flips = None
    if cfg.fix_swaps:
        obs, flips = unswap_views(obs, cfg.swap_error_px)
        log.info("%d views of a person had left and right swapped: mirrored back", int(flips.sum()))
    T, K, V, J = obs.weights.shape
    world = np.full_like(obs.points, np.nan)
    for v, c in enumerate(cams):
        world[:, :, v] = c.pose.inverse().apply(obs.points[:, :, v])
    tr = (0, 1, 3, 2)
    x = obs.normalized.transpose(tr + (4,)).reshape(-1, V, 2)
    w = obs.weights.transpose(tr).reshape(-1, V)
    d = world.transpose(tr + (4,)).reshape(-1, V, 3)
    joints, views, single, cand = triangulate_with_depth(cams, x, w, d, cfg, return_candidates=True)
    joints = joints.reshape(T, K, J, 3)
    if cfg.pictorial and J == 17:
        joints, n = select_pictorial(joints, cand.reshape(len(cand), T, K, J, 3), cams, x.reshape(T, K, J, V, 2),
                                     w.reshape(T, K, J, V))  # fmt: skip
        log.info("pictorial structure: %d joints changed", n)
    known = None
    if reference:
        nan = np.full(len(COCO17_BONES), np.nan)
        known = np.stack([np.asarray(reference.get(int(p), nan), float) for p in obs.persons])
    if cfg.limb_tolerance is not None:
        joints, n = repair_limbs(joints, cand.reshape(len(cand), T, K, J, 3), cfg.limb_tolerance, known)
        log.info("body prior: %d limbs repaired", n)
        if J == 17:
            lone, origin, direction = _lone_rays(cams, x, w, d, single, np.isfinite(joints).all(-1).reshape(-1))
            sh = (T, K, J)
            lone, origin, direction = lone.reshape(sh), origin.reshape(sh + (3,)), direction.reshape(sh + (3,))
            stood = np.zeros(lone.shape, bool)
            if cfg.lone_upright:
                joints, stood = _stand_upright(joints, lone, origin, direction, known, floor)
                views = np.where(stood.reshape(-1), 1, views)
            good = np.isfinite(joints).all(-1) & ~lone
            joints, moved = place_on_rays(joints, lone, origin, direction, cfg.limb_tolerance, reference=known,
                                          missed=MissedJoints(cams, obs.weights))  # fmt: skip
            log.info("body prior: %d joints seen by one view placed on their rays", int(moved.sum()))
            if cfg.track_gap:
                joints, tracked = _place_from_track(joints, lone, origin, direction, good, cfg, frames, obs.persons,
                                                    recent)  # fmt: skip
                moved |= tracked
                log.info("%d joints seen by one view set at the depth of their track (%s)", int(tracked.sum()),
                         "causal" if cfg.track_causal else "offline")  # fmt: skip
            views = np.where(moved.reshape(-1), 1, views)
            if cfg.skeleton_fit:
                lengths = reference_lengths(joints, good, known, fallback=np.isfinite(joints).all(-1))
                fit = (joints, frames, cams, x.reshape(T, K, J, V, 2), w.reshape(T, K, J, V), lengths, moved | stood)
                if cfg.track_causal:
                    joints = filter_skeletons(*fit, _earlier(recent, obs.persons, frames, 2, J))
                    log.info("skeleton fit (causal): %d frames solved one by one", T)
                else:
                    joints = fit_skeletons(*fit)
                    log.info("skeleton fit: each person solved over %d frames", T)
            if cfg.track_causal:
                joints, held = hold_missing(joints, cfg.track_gap, _earlier(recent, obs.persons, frames,
                                                                            cfg.track_gap, J, min_views=1))  # fmt: skip
                views = np.where(held.reshape(-1), 0, views)
                log.info("%d joints that no view placed held at their last offset from the trunk (causal)",
                         int(held.sum()))  # fmt: skip
    seen = np.isfinite(joints).all(axis=-1).any(axis=-1)
    ids = np.where(seen, obs.persons[None, :], -1)
    log.info("reconstructed %d person-frames over %d frames", int(seen.sum()), T)
    conf = np.where(np.isfinite(joints).all(-1), obs.weights.max(axis=2), 0.0)
    views = views.reshape(T, K, J)
    if richest_skeleton(det.skeleton) == "coco17":
        return Poses3D(obs.frames, ids, joints, "coco17", confidence=conf, views=views)
    markers, m_conf, m_views = triangulate_markers(cams, frames, det, labels, obs.persons, joints, flips, cfg)
    ids = np.where(seen | np.isfinite(markers).all(axis=-1).any(axis=-1), obs.persons[None, :], -1)
    conf, views = np.concatenate([conf, m_conf], axis=2), np.concatenate([views, m_views], axis=2)
    return Poses3D(obs.frames, ids, np.concatenate([joints, markers], axis=2), "halpe26", confidence=conf, views=views)


def _place_from_track(
    joints: np.ndarray, lone: np.ndarray, origin: np.ndarray, direction: np.ndarray, good: np.ndarray,
    cfg: ReconstructionConfig, frames: np.ndarray, persons: np.ndarray, recent: Poses3D | None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """:func:`~.track_depth.place_from_track` on joints (T, K, 17, 3) of ``persons`` (K,) over ``frames`` (T,);
    with the causal track, the joints that two views placed in the ``recent`` frame-sets before
    ``frames`` (at most ``cfg.track_gap`` back, persons matched by id) count as earlier frames."""
    if not (cfg.track_causal and recent is not None and recent.views is not None and len(recent.frames)):
        return place_from_track(joints, lone, origin, direction, good, cfg.track_gap, causal=cfg.track_causal)
    G, (K, J) = cfg.track_gap, lone.shape[1:]
    before = _earlier(recent, persons, frames, G, J, min_views=2)
    pad = np.zeros((G, K, J), bool)
    out, moved = place_from_track(np.concatenate([before, joints]), np.concatenate([pad, lone]),
                                  np.concatenate([before, origin]), np.concatenate([before, direction]),
                                  np.concatenate([np.isfinite(before).all(-1), good]), G, causal=True)  # fmt: skip
    return out[G:], moved[G:]


def _earlier(recent: Poses3D | None, persons: np.ndarray, frames: np.ndarray, n: int, joints: int,
             min_views: int = 0) -> np.ndarray | None:  # fmt: skip
    """The first ``joints`` joints (n, K, joints, 3) of ``persons`` (K,) in the ``n`` frames before ``frames[0]``
    (row g: frame ``frames[0] - n + g``) from the ``recent`` poses (persons matched by id; NaN where
    unknown, or placed by fewer than ``min_views`` views); None without recent poses."""
    if recent is None or recent.views is None or not len(recent.frames) or not len(frames):
        return None
    out = np.full((n, len(persons), joints, 3), np.nan)
    for t, f in enumerate(recent.frames):
        g = int(f) - int(frames[0]) + n
        for k, pid in enumerate(persons if 0 <= g < n else ()):
            hit = np.flatnonzero(recent.ids[t] == pid)
            if len(hit):
                placed = (recent.views[t, hit[0], :joints] >= min_views)[:, None]
                out[g, k] = np.where(placed, recent.joints[t, hit[0], :joints], np.nan)
    return out


def _stand_upright(
    joints: np.ndarray, lone: np.ndarray, origin: np.ndarray, direction: np.ndarray, known: np.ndarray | None,
    floor: Floor | None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """:func:`~.lone_people.stand_lone_people` on the ``floor``, or on the floor of these joints' own
    well-seen ankles (T, K, 17, 3)."""
    good = np.isfinite(joints).all(-1) & ~lone
    floor = floor or ankle_floor(joints, good)
    joints, stood = stand_lone_people(joints, lone, origin, direction, floor, reference_lengths(joints, good, known))
    log.info("%d person-frames that one view sees stood upright (%s)", int(stood.any(-1).sum()),
             "on the floor of the well-seen ankles" if floor else "no floor found")  # fmt: skip
    return joints, stood


def _lone_rays(
    cameras: Sequence[Camera], x: np.ndarray, w: np.ndarray, d: np.ndarray, single: np.ndarray, placed: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Joints at most one view places (Q,) and the viewing ray of that view: origins and unit directions (Q, 3).

    From normalised points x (Q, V, 2), weights w (Q, V), world depth points d (Q, V, 3), the
    single-view flags (Q,) and which joints have a 3D estimate (Q,): a single-view joint's ray
    is that of the view whose depth placed it, a joint without estimate takes its most
    confident view.
    """
    has_d = np.isfinite(d).all(axis=-1) & (w > 0)
    lone = single | (~placed & (w > 0).any(axis=1))
    view = np.where(single, np.argmax(has_d, axis=1), np.argmax(w, axis=1))
    R = np.stack([c.pose.R for c in cameras])  # (V, 3, 3) world -> camera
    centre = np.stack([c.pose.inverse().t for c in cameras])  # (V, 3)
    xn = np.take_along_axis(x, view[:, None, None], axis=1)[:, 0]  # (Q, 2)
    ray = np.einsum("qji,qj->qi", R[view], np.concatenate([xn, np.ones((len(xn), 1))], axis=1))
    with np.errstate(invalid="ignore"):
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    return lone & np.isfinite(ray).all(axis=1), centre[view], ray


def mode_config(
    mode: str, fix_swaps: bool = True, pictorial: bool = False, track_gap: int = 0, track_causal: bool = False,
    skeleton_fit: bool = False,
) -> ReconstructionConfig:  # fmt: skip
    """The default settings with this depth mode (left-right swaps fixed or not, pictorial structure or not,
    joints one view sees set at the depth of their track or not: ``track_gap``, ``track_causal``; the
    skeleton fit over the frames or not)."""
    return replace(ReconstructionConfig(), mode=mode, fix_swaps=fix_swaps, pictorial=pictorial, track_gap=track_gap,
                   track_causal=track_causal, skeleton_fit=skeleton_fit)  # fmt: skip
