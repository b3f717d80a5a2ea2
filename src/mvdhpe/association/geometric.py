"""Cross-view association from geometry alone, once the cameras are known.

Greedy triangulation, in the spirit of mvpose and Pose2Sim: every pair of detections in two
views is triangulated (13 joints, linear least squares) and scored by its median reprojection
error over joints (so that a swapped limb does not decide); pairs that see the person under a
good angle (``min_parallax_deg``) seed persons first, best-agreeing first. A person grows by
the detection of each further view that fits it best, re-triangulating after each addition; a
person of two detections passes over one that pairs more than twice as well with a free
detection of its own views (two views leave a person loose enough to take anyone's third view).
A person of two detections is not trusted alone (two views nearly along one ray, or one of
them mirrored, still agree): it is triangulated again with each candidate third view, with
its second detection as it is and mirrored. Detectors swap a person's left and right now and
then (seen from behind, mostly), so every candidate is tried mirrored as well; each person
then takes the orientation of most of its detections (on a tie, its body decides). Two persons
with no view in common whose union still fits are merged at the end (a person split by one
poor detection). A detection never joins a person that already has one from its view;
detections that fit nobody stay alone. It is the only cue where no images exist (Shelf ships
detections without video).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..io.atomic import write_text
from ..io.keypoints2d import Detections2D
from ..io.partial import PartialResults, chunk_spans
from ..parallel import ordered_map
from ..progress import progress
from ..skeleton import COCO13_INDICES, COCO17_MIRROR, body_chirality
from ..stats import masked_median, nanmedian
from ..triangulation import triangulate_linear


@dataclass(frozen=True)
class GeometricConfig:
    """Thresholds of the geometric association (colour-image pixels)."""

    max_error_px: float = 40.0  # median reprojection error for a detection to belong to a person
    min_joints: int = 2  # joints two detections must share (fragments of a person count too)
    min_score: float = 0.1  # keypoints below this confidence are not used
    min_parallax_deg: float = 15.0  # pairs of views seeing a person under a smaller angle seed persons last
    max_flip_error_px: float = 20.0  # a detection joins left-right mirrored only when it then fits this well
    reference_focal_px: float = 605.0  # focal length the pixel thresholds are meant for (Azure Kinect 720p colour)


_J = list(COCO13_INDICES)
_MIRROR13 = [_J.index(COCO17_MIRROR[j]) for j in _J]  # left-right swap inside the 13 joints


@dataclass
class _Frame:
    """One frame's detections flattened over views; orientation 0 as detected, 1 left-right mirrored.

    views (N,); norm (2, N, J, 2) normalised image points; conf (2, N, J) (0 = unusable);
    pixels (2, N, J, 2); flip (N,) the orientation a detection joined its person in.
    """

    views: np.ndarray
    norm: np.ndarray
    conf: np.ndarray
    pixels: np.ndarray
    flip: np.ndarray

    def members(self, idx) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """norm (M, J, 2), conf (M, J), pixels (M, J, 2), views (M,) of detections in their orientations."""
        idx = np.asarray(idx, int)
        f = self.flip[idx]
        return self.norm[f, idx], self.conf[f, idx], self.pixels[f, idx], self.views[idx]


def _prepare(cameras: Sequence[Camera], keypoints: Sequence[np.ndarray], cfg: GeometricConfig) -> _Frame:
    views, norm, conf, pixels = [], [], [], []
    for v, (cam, kp) in enumerate(zip(cameras, keypoints, strict=True)):
        kp = np.asarray(kp, float).reshape(-1, 17, 3)[:, _J]
        good = np.isfinite(kp[..., :2]).all(-1) & (kp[..., 2] >= cfg.min_score)
        views += [v] * len(kp)
        pixels.append(kp[..., :2])
        norm.append(cam.color.normalize(kp[..., :2]))
        conf.append(np.where(good, kp[..., 2], 0.0))
    J = len(_J)
    if not views:
        return _Frame(np.zeros(0, int), np.zeros((2, 0, J, 2)), np.zeros((2, 0, J)), np.zeros((2, 0, J, 2)),
                      np.zeros(0, int))  # fmt: skip
    both = [np.concatenate(a) for a in (norm, conf, pixels)]
    norm, conf, pixels = (np.stack([a, a[:, _MIRROR13]]) for a in both)
    return _Frame(np.array(views), norm, conf, pixels, np.zeros(len(views), int))


def _errors(cameras, X: np.ndarray, pixels: np.ndarray, conf: np.ndarray, views: np.ndarray, cfg) -> np.ndarray:
    """Median reprojection error (D,) of skeletons X (D, J, 3) against detections (D, J, 2) of their views.

    Errors are in pixels of a camera with ``reference_focal_px``: a camera of smaller focal length
    (a smaller image) has its errors scaled up, so that a threshold keeps its angle; larger ones
    keep their pixels (detector errors do not shrink with the image).
    """
    out = np.full(len(X), np.inf)
    for v, cam in enumerate(cameras):
        sel = np.flatnonzero(views == v)
        if len(sel) == 0:
            continue
        gain = max(1.0, cfg.reference_focal_px / float(cam.color.K[0, 0]))
        err = gain * np.linalg.norm(cam.project(X[sel]) - pixels[sel], axis=-1)
        med, n = masked_median(err, np.isfinite(err) & (conf[sel] > 0))  # one bad limb does not decide
        out[sel] = np.where(n >= cfg.min_joints, med, np.inf)
    return out


def _triangulate(P, fr: _Frame, members) -> np.ndarray:
    """Skeleton (J, 3) of the members (in their orientations)."""
    norm, conf, _, views = fr.members(members)
    x = np.full((norm.shape[1], len(P), 2), np.nan)
    w = np.zeros((norm.shape[1], len(P)))
    x[:, views], w[:, views] = norm.transpose(1, 0, 2), conf.T
    return triangulate_linear(P, x, w)


def _fit_free(
    cameras, P, fr: _Frame, members: list[int], free: np.ndarray, cfg
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Error (F,) of each free detection joining the person, its orientation (F,), and (F,) True
    where the person's second member must be mirrored for it.

    A person seen well from three views or more has a skeleton to fit: the error is the
    candidate's against it. A person of two detections (or seen from nearly one direction) is
    triangulated again with each candidate, and the error is the worst member's; for two, also
    with the second member mirrored (taken when that fits twice as well). The mirrored
    orientation of a candidate is taken only when it fits within ``max_flip_error_px`` and at
    least twice as well as the detection as it is: in a crowd, the mirror image of a neighbour
    standing on nearly the same ray fits loosely, a real swap fits tightly.
    """
    X = _triangulate(P, fr, members)
    toggle = np.zeros(len(free), bool)
    if len(members) == 2:
        err = _joint_errors(cameras, P, fr, members, free, cfg)
        fr.flip[members[1]] ^= 1
        alt = _joint_errors(cameras, P, fr, members, free, cfg)
        fr.flip[members[1]] ^= 1
        toggle = alt.min(axis=0) < 0.5 * err.min(axis=0)
        err = np.where(toggle, alt, err)
    elif _parallax(cameras, X, fr.views[members]) < cfg.min_parallax_deg:
        err = _joint_errors(cameras, P, fr, members, free, cfg)
    else:
        Xb = np.broadcast_to(X, (2 * len(free),) + X.shape)  # both orientations in one call
        J = X.shape[0]
        err = _errors(cameras, Xb, fr.pixels[:, free].reshape(-1, J, 2), fr.conf[:, free].reshape(-1, J),
                      np.tile(fr.views[free], 2), cfg).reshape(2, len(free))  # fmt: skip
    flip = (err[1] <= cfg.max_flip_error_px) & (err[1] < 0.5 * err[0])
    return np.where(flip, err[1], err[0]), flip.astype(int), toggle


def _joint_errors(cameras, P, fr: _Frame, members: list[int], free: np.ndarray, cfg) -> np.ndarray:
    """Worst member's error (2, F) of the person triangulated with each free detection, as it is and mirrored."""
    V, J, F = len(cameras), fr.norm.shape[2], len(free)
    norm, conf, pixels, views = fr.members(members)
    x, w = np.full((2, F, J, V, 2), np.nan), np.zeros((2, F, J, V))
    x[:, :, :, views], w[:, :, :, views] = norm.transpose(1, 0, 2), conf.T
    r = np.arange(F)
    for o in (0, 1):
        x[o, r, :, fr.views[free]], w[o, r, :, fr.views[free]] = fr.norm[o, free], fr.conf[o, free]
    X = triangulate_linear(P, x, w)  # (2, F, J, 3)
    M = len(members)  # rows: the candidate, then each member (who must still fit too), per orientation
    px, c = np.empty((2, M + 1, F, J, 2)), np.empty((2, M + 1, F, J))
    px[:, 0], c[:, 0] = fr.pixels[:, free], fr.conf[:, free]
    px[:, 1:], c[:, 1:] = pixels[None, :, None], conf[None, :, None]
    vv = np.broadcast_to(np.concatenate([[-1], views])[None, :, None], (2, M + 1, F)).copy()
    vv[:, 0] = fr.views[free]
    Xr = np.broadcast_to(X[:, None], (2, M + 1, F, J, 3)).reshape(-1, J, 3)
    err = _errors(cameras, Xr, px.reshape(-1, J, 2), c.reshape(-1, J), vv.reshape(-1), cfg)
    return err.reshape(2, M + 1, F).max(axis=1)


def _parallax(cameras, X: np.ndarray, views: np.ndarray) -> float:
    """Largest angle in degrees between two of these views' cameras, seen from skeleton X (J, 3)."""
    centre = nanmedian(X, axis=0)
    rays = np.stack([cameras[v].center for v in views]) - centre
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    cos = np.nan_to_num(rays @ rays.T, nan=1.0)
    return float(np.degrees(np.arccos(np.clip(cos.min(), -1.0, 1.0))))


def _pair_errors(cameras, P, fr: _Frame, ia: np.ndarray, ib: np.ndarray, cfg) -> tuple[np.ndarray, np.ndarray]:
    """Worse-member error (D,) of every pair of detections triangulated alone, as detected, and the
    pair's parallax (D,): the angle in degrees between the two cameras seen from the person.

    (Two views alone cannot tell a mirrored detection from a neighbour; orientation is decided
    once a person has a skeleton to fit.)
    """
    V, J = len(cameras), fr.norm.shape[2]
    va, vb, r = fr.views[ia], fr.views[ib], np.arange(len(ia))
    x, w = np.full((len(ia), J, V, 2), np.nan), np.zeros((len(ia), J, V))
    x[r, :, va], w[r, :, va] = fr.norm[0, ia], fr.conf[0, ia]
    x[r, :, vb], w[r, :, vb] = fr.norm[0, ib], fr.conf[0, ib]
    X = triangulate_linear(P, x, w)  # (D, J, 3)
    ca, cb = fr.conf[0, ia], fr.conf[0, ib]
    both = _errors(cameras, np.concatenate([X, X]), np.concatenate([fr.pixels[0, ia], fr.pixels[0, ib]]),
                   np.concatenate([ca * (cb > 0), cb * (ca > 0)]), np.concatenate([va, vb]), cfg)  # fmt: skip
    err = np.maximum(both[: len(ia)], both[len(ia) :])
    centre = nanmedian(X, axis=1)  # (D, 3); NaN for pairs sharing no joint
    C = np.stack([c.center for c in cameras])
    ra, rb = C[va] - centre, C[vb] - centre
    cos = np.einsum("di,di->d", ra, rb) / (np.linalg.norm(ra, axis=1) * np.linalg.norm(rb, axis=1))
    return err, np.degrees(np.arccos(np.clip(np.nan_to_num(cos, nan=1.0), -1.0, 1.0)))


def associate_geometric(
    cameras: Sequence[Camera], keypoints: Sequence[np.ndarray], config: GeometricConfig | None = None,
    return_flips: bool = False,
) -> list[np.ndarray] | tuple[list[np.ndarray], list[np.ndarray]]:  # fmt: skip
    """Person labels of one frame's detections from known cameras.

    Every detection is tried as it is and left-right mirrored, and joins in the orientation
    that fits (see the module docstring).

    Args:
        cameras: V calibrated cameras.
        keypoints: per view an (N_v, 17, 3) COCO-17 array of pixels and scores.
        return_flips: also return per view (N_v,) booleans, True where a detection's left and
            right are swapped (mirror it with ``COCO17_MIRROR`` before triangulating).
    Returns:
        per view (N_v,) labels; detections with the same label show the same person.
    """
    cfg = config or GeometricConfig()
    fr = _prepare(cameras, keypoints, cfg)
    P = _projections(cameras)
    N = len(fr.views)
    label = np.full(N, -1)
    ia, ib = np.triu_indices(N, k=1)
    cross = fr.views[ia] != fr.views[ib]
    ia, ib = ia[cross], ib[cross]
    if len(ia):
        pair_err, parallax = _pair_errors(cameras, P, fr, ia, ib, cfg)
        pairs = np.full((N, N), np.inf)
        pairs[ia, ib] = pairs[ib, ia] = pair_err
        for k in np.lexsort((pair_err, parallax < cfg.min_parallax_deg)):  # well-conditioned seeds first
            if pair_err[k] > cfg.max_error_px:
                continue
            a, b = ia[k], ib[k]
            if label[a] >= 0 or label[b] >= 0:
                continue
            members = [int(a), int(b)]
            _grow(cameras, P, fr, label, members, cfg, pairs)
            label[members] = label.max(initial=-1) + 1
    _merge(cameras, P, fr, label, cfg)
    _settle_orientation(P, fr, label)
    alone = label < 0
    label[alone] = label.max(initial=-1) + 1 + np.arange(alone.sum())
    labels = [label[fr.views == v] for v in range(len(cameras))]
    if return_flips:
        return labels, [fr.flip[fr.views == v].astype(bool) for v in range(len(cameras))]
    return labels


def _projections(cameras: Sequence[Camera]) -> np.ndarray:
    return np.stack([np.hstack([c.pose.R, c.pose.t[:, None]]) for c in cameras])


def _settle_orientation(P, fr: _Frame, label: np.ndarray) -> None:
    """Make each person's orientation that of most of its detections; on a tie, its body decides."""
    for g in np.unique(label[label >= 0]):
        members = np.flatnonzero(label == g)
        flipped = 2 * fr.flip[members].sum()
        if flipped == len(members) and flipped:
            X = np.full((17, 3), np.nan)
            X[_J] = _triangulate(P, fr, members)
            flipped += 1 if body_chirality(X) < 0 else -1
        if flipped > len(members):
            fr.flip[members] = 1 - fr.flip[members]


def _merge(cameras, P, fr: _Frame, label, cfg) -> None:
    """Merge persons with disjoint views while some union fits within ``max_error_px`` (best first).

    The second person may join mirrored as a whole (each person's orientation is its own).
    """
    while True:
        groups = {int(g): np.flatnonzero(label == g) for g in np.unique(label[label >= 0])}
        best, pair = cfg.max_error_px, None
        keys = sorted(groups)
        for i, a in enumerate(keys):
            for b in keys[i + 1 :]:
                if set(fr.views[groups[a]].tolist()) & set(fr.views[groups[b]].tolist()):
                    continue
                for o in (0, 1):
                    fr.flip[groups[b]] ^= o
                    err = _fits(cameras, P, fr, np.concatenate([groups[a], groups[b]]), cfg)
                    fr.flip[groups[b]] ^= o
                    if err <= best:
                        best, pair = err, (a, b, o)
        if pair is None:
            return
        a, b, o = pair
        fr.flip[groups[b]] ^= o
        label[label == b] = a


def _fits(cameras, P, fr: _Frame, members, cfg) -> float:
    """Worst member's median reprojection error against the members' joint triangulation."""
    X = _triangulate(P, fr, members)
    _, conf, pixels, views = fr.members(members)
    return float(_errors(cameras, np.broadcast_to(X, (len(views),) + X.shape), pixels, conf, views, cfg).max())


def _group_errors(cameras, P, fr: _Frame, groups: list[list[int]], cfg) -> np.ndarray:
    """:func:`_fits` of several groups of detections (G,) at once."""
    if not groups:
        return np.zeros(0)
    V, J = len(cameras), fr.norm.shape[2]
    x, w = np.full((len(groups), J, V, 2), np.nan), np.zeros((len(groups), J, V))
    owner = np.concatenate([[g] * len(m) for g, m in enumerate(groups)])
    norm, conf, pixels, views = fr.members(np.concatenate(groups))
    x[owner, :, views], w[owner, :, views] = norm, conf
    X = triangulate_linear(P, x, w)  # (G, J, 3)
    err = _errors(cameras, X[owner], pixels, conf, views, cfg)
    return np.array([err[owner == g].max() for g in range(len(groups))])


def _grow(cameras, P, fr: _Frame, label, members: list[int], cfg, pairs: np.ndarray | None = None) -> None:
    """Add, view by view, the free detection (in its better orientation) with which the person fits best.

    ``pairs`` (N, N): the pair errors of :func:`_pair_errors`; a detection that pairs with a free
    detection of the person's own views more than twice as well as it fits the person is left for
    that one (a person seen by two views nearly along one ray would take anyone's third view)."""
    while True:
        taken = set(fr.views[members].tolist())
        unlabelled = np.setdiff1d(np.flatnonzero(label < 0), members)
        free = unlabelled[~np.isin(fr.views[unlabelled], list(taken))]
        if len(free) == 0:
            return
        err, flip, toggle = _fit_free(cameras, P, fr, members, free, cfg)
        if pairs is not None and len(members) == 2:
            rivals = unlabelled[np.isin(fr.views[unlabelled], list(taken))]
            partner = pairs[np.ix_(free, rivals)].min(axis=1, initial=np.inf)
            err = np.where(partner < 0.5 * err, np.inf, err)
        best = int(np.argmin(err))
        if err[best] > cfg.max_error_px:
            return
        fr.flip[free[best]] = flip[best]
        fr.flip[members[1]] ^= toggle[best]
        members.append(int(free[best]))


def label_frames(
    det: Detections2D, cameras: Sequence[Camera], frames: Sequence[int], config: GeometricConfig | None = None
) -> dict[tuple[str, int], np.ndarray]:
    """:func:`associate_geometric` for every frame: ``{(camera, frame): (N,)}`` labels, unique per frame."""
    coco = det.to_skeleton("coco17")
    out = {}
    for frame in frames:
        labels = associate_geometric(cameras, [coco.get(c.name, int(frame)) for c in cameras], config)
        out.update({(c.name, int(frame)): lab for c, lab in zip(cameras, labels, strict=True)})
    return out


@dataclass(frozen=True)
class TrackConfig:
    """Linking per-frame persons into tracks by their triangulated 3D position."""

    max_step_m: float = 0.5  # largest move of a person's centre between two frames it is seen in
    max_gap: int = 15  # frames a track may go unseen before it ends
    single_view_px: float = 60.0  # a lone detection joins the track whose last skeleton projects this close


def _skeletons(cameras, P, fr: _Frame, label: np.ndarray) -> dict[int, np.ndarray]:
    """Triangulated skeleton (J, 3) of every label seen by two or more views (three joints at least)."""
    out = {}
    for g in np.unique(label):
        members = np.flatnonzero(label == g)
        if len(members) < 2:
            continue
        X = _triangulate(P, fr, members)
        if np.isfinite(X).all(axis=1).sum() >= 3:
            out[int(g)] = X
    return out


def _centre(X: np.ndarray) -> np.ndarray:
    return nanmedian(X, axis=0)


CHUNK_FRAMES = 500  # frame-sets associated between two saved chunks
MIN_FRAMES_PER_WORKER = 50  # a frame-set takes ~20 ms and starting a worker ~1 s: fewer run here


def track_frames(
    det: Detections2D, cameras: Sequence[Camera], frames: Sequence[int], config: GeometricConfig | None = None,
    track: TrackConfig | None = None, workers: int = 1, partial: PartialResults | None = None,
) -> dict[tuple[str, int], np.ndarray]:  # fmt: skip
    """Geometric association of every frame, linked over time into stable track ids
    (:class:`GeometricTracker` stepped through ``frames``): ``{(camera, frame): (N,)}`` labels.

    Each frame-set is associated in one of ``workers`` processes (0: every core), the tracks are
    linked here in frame order, so the labels are the same for any number. With ``partial``,
    every :data:`CHUNK_FRAMES` frame-sets the labels so far and the tracker's state are saved,
    and the finished chunks of an interrupted run are read back instead of being redone.
    """
    coco, frames = det.to_skeleton("coco17"), [int(f) for f in frames]
    tracker = GeometricTracker(cameras, config, track)
    spans = chunk_spans(len(frames), CHUNK_FRAMES)
    out: dict[tuple[str, int], np.ndarray] = {}
    resume = partial.finished(".json") if partial is not None else 0
    for i in range(min(resume, len(spans))):
        out.update(tracker.restore(json.loads(partial.path(i, ".json").read_text())))
    todo = frames[spans[resume].start :] if resume < len(spans) else []
    keypoints = ([coco.get(c.name, f) for c in cameras] for f in todo)
    found = ordered_map(
        _associate, list(keypoints), workers, GeometricContext, (list(cameras), tracker.cfg), MIN_FRAMES_PER_WORKER
    )
    found = iter(progress(found, "reassociate", total=len(todo)))
    for i in range(resume, len(spans)):
        chunk = {}
        for f in frames[spans[i]]:
            labels = tracker.step([coco.get(c.name, f) for c in cameras], next(found))
            chunk.update({(c.name, f): lab for c, lab in zip(cameras, labels, strict=True)})
        out.update(chunk)
        if partial is not None:
            write_text(partial.path(i, ".json"), json.dumps(tracker.state(chunk)))
    return out


@dataclass(frozen=True)
class GeometricContext:
    """What a worker associates frame-sets with."""

    cameras: list[Camera]
    config: GeometricConfig


def _associate(ctx: GeometricContext, keypoints: list[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    return associate_geometric(ctx.cameras, keypoints, ctx.config, return_flips=True)


class GeometricTracker:
    """Geometric association of one frame-set at a time, linked over time into stable track ids.

    Each frame's persons seen by two or more views are matched to the live tracks by the
    distance of their triangulated centres (Hungarian, gated at ``max_step_m``); unmatched
    persons start tracks. A detection seen by one view only joins the track (not seen in this
    frame) whose last skeleton projects within ``single_view_px`` of it, so that its depth can
    still place the person; otherwise it gets -1 (no 3D position to follow).
    """

    def __init__(self, cameras: Sequence[Camera], config: GeometricConfig | None = None,
                 track: TrackConfig | None = None):  # fmt: skip
        self.cameras, self.cfg, self.tcfg = list(cameras), config or GeometricConfig(), track or TrackConfig()
        self._P = _projections(self.cameras)
        self._live: dict[int, tuple[np.ndarray, int]] = {}  # track -> (last skeleton (J, 3), last step)
        self._next_id = self._t = 0

    def step(self, keypoints: Sequence[np.ndarray], found: tuple[list, list] | None = None,
             predict: bool = False) -> list[np.ndarray]:  # fmt: skip
        """Track ids (N_v,) of each camera's COCO-17 detections (N_v, 17, 3) of one frame-set (-1: none).

        ``found``: this frame-set's :func:`associate_geometric` labels and flips, when already known.
        ``predict``: first join each track seen in the last frame-set the detections that fit its
        skeleton there (:meth:`_predicted`), and associate only the rest (an online stream: far fewer
        candidates).
        """
        cameras, cfg, tcfg, t = self.cameras, self.cfg, self.tcfg, self._t
        live = {k: v for k, v in self._live.items() if t - v[1] <= tcfg.max_gap}
        fr = _prepare(cameras, keypoints, cfg)
        if found is None and predict:  # from the tracks seen in the last frame-set (they moved little since)
            label, assign = self._predicted(fr, {k: v for k, v in live.items() if v[1] == t - 1})
            self._associate_rest(fr, keypoints, label)
        else:
            labels, flips = found or associate_geometric(cameras, keypoints, cfg, return_flips=True)
            fr.flip = np.concatenate(flips).astype(int) if flips else fr.flip
            label, assign = (np.concatenate(labels) if labels else np.zeros(0, int)), {}
        skeletons = _skeletons(cameras, self._P, fr, label)
        free = {k: v for k, v in live.items() if k not in assign.values()}
        assign.update(_match_tracks({g: X for g, X in skeletons.items() if g not in assign}, free, tcfg))
        _split_pairs(cameras, fr, label, skeletons, {k: v for k, v in free.items() if k not in assign.values()},
                     assign, tcfg, cfg)  # fmt: skip
        for k, X in skeletons.items():
            if k not in assign:
                assign[k], self._next_id = self._next_id, self._next_id + 1
            live[assign[k]] = (X, t)
        assign.update(_match_lone(cameras, fr, label, skeletons, live, set(assign.values()), tcfg, cfg))
        self._live, self._t = live, t + 1
        return [np.array([assign.get(int(g), -1) for g in label[fr.views == v]], dtype=np.int64)
                for v in range(len(cameras))]  # fmt: skip

    def _predicted(self, fr: _Frame, live: dict) -> tuple[np.ndarray, dict[int, int]]:
        """Labels (N,) joining, view by view, each live track the detection (either orientation) that fits its
        last skeleton best (Hungarian on the median reprojection error, gated at ``max_error_px``), kept where
        three views or more joined and they triangulate together within ``max_error_px`` (-1 elsewhere);
        and label -> track. Two views alone would keep a wrong pair once made: each fits the skeleton
        triangulated from both, so the whole frame-set's association decides them again."""
        from scipy.optimize import linear_sum_assignment

        cfg, N, tracks = self.cfg, len(fr.views), list(live)
        label = np.full(N, -1)
        if N == 0 or not tracks:
            return label, {}
        X = np.stack([live[k][0] for k in tracks])  # (K, J, 3)
        n, k = np.repeat(np.arange(N), len(tracks)), np.tile(np.arange(len(tracks)), N)
        err = np.stack([_errors(self.cameras, X[k], fr.pixels[o, n], fr.conf[o, n], fr.views[n], cfg)
                        for o in (0, 1)]).reshape(2, N, len(tracks))  # fmt: skip
        flip = (err[1] <= cfg.max_flip_error_px) & (err[1] < 0.5 * err[0])  # as associate_geometric mirrors
        cost = np.where(flip, err[1], err[0])
        joined: dict[int, list[int]] = {}
        for v in np.unique(fr.views):
            rows = np.flatnonzero(fr.views == v)
            gated = np.where(cost[rows] <= cfg.max_error_px, cost[rows], 1e9)
            for r, j in zip(*linear_sum_assignment(gated), strict=True):
                if gated[r, j] < 1e9:
                    joined.setdefault(int(j), []).append(int(rows[r]))
                    fr.flip[rows[r]] = int(flip[rows[r], j])
        multi = {j: m for j, m in joined.items() if len(m) >= 2}
        worst = dict(zip(multi, _group_errors(self.cameras, self._P, fr, list(multi.values()), cfg), strict=True))
        assign = {}
        for j, members in joined.items():
            if len(members) >= 3 and worst.get(j, np.inf) <= cfg.max_error_px:
                label[members] = len(assign)
                assign[len(assign)] = tracks[j]
            else:
                fr.flip[members] = 0
        return label, assign

    def _associate_rest(self, fr: _Frame, keypoints: Sequence[np.ndarray], label: np.ndarray) -> None:
        """Labels (in place, after the others') of the detections still labelled -1, from
        :func:`associate_geometric` of the whole frame-set: one that it groups with an already
        labelled detection stays -1 (a person seen once more, or no one).

        Associated alone, the leftovers would pair with each other: two people each seen by one
        of two cameras that face each other fit the same epipolar lines when they stand alike."""
        rest = label < 0
        if len(np.unique(fr.views[rest])) < 2:
            return
        labels, flips = associate_geometric(self.cameras, keypoints, self.cfg, return_flips=True)
        whole, flip = np.concatenate(labels), np.concatenate(flips).astype(int)
        claimed = np.unique(whole[~rest & (whole >= 0)])
        new = rest & (whole >= 0) & ~np.isin(whole, claimed)
        label[new], fr.flip[new] = whole[new] + int(label.max(initial=-1)) + 1, flip[new]

    def state(self, labels: dict[tuple[str, int], np.ndarray] | None = None) -> dict:
        """The tracker's state as JSON-ready data (with ``labels``, the chunk they belong to)."""
        live = {str(k): {"skeleton": X.tolist(), "step": int(step)} for k, (X, step) in self._live.items()}
        doc = {"next_id": self._next_id, "step": self._t, "live": live}
        if labels is not None:
            doc["labels"] = [[cam, frame, ids.tolist()] for (cam, frame), ids in labels.items()]
        return doc

    def restore(self, doc: dict) -> dict[tuple[str, int], np.ndarray]:
        """Continue from a :meth:`state`; returns the labels saved with it."""
        self._next_id, self._t = int(doc["next_id"]), int(doc["step"])
        self._live = {int(k): (np.array(v["skeleton"], float), int(v["step"])) for k, v in doc["live"].items()}
        return {(cam, int(frame)): np.array(ids, dtype=np.int64) for cam, frame, ids in doc.get("labels", [])}


def _match_tracks(skeletons: dict[int, np.ndarray], live: dict, tcfg: TrackConfig) -> dict[int, int]:
    """Persons of this frame -> live tracks, by the distance of their centres (Hungarian, gated)."""
    from scipy.optimize import linear_sum_assignment

    keys, tracks = list(skeletons), list(live)
    if not keys or not tracks:
        return {}
    now = np.stack([_centre(skeletons[k]) for k in keys])
    last = np.stack([_centre(live[k][0]) for k in tracks])
    cost = np.linalg.norm(now[:, None] - last[None], axis=-1)
    pairs = zip(*linear_sum_assignment(cost), strict=True)
    return {keys[r]: tracks[c] for r, c in pairs if cost[r, c] < tcfg.max_step_m}


def _split_pairs(cameras, fr: _Frame, label: np.ndarray, skeletons: dict, free: dict, assign: dict,
                 tcfg: TrackConfig, cfg: GeometricConfig) -> None:  # fmt: skip
    """Split (in place: new labels, skeleton dropped) each person of two detections that continues no
    track while each of its detections alone continues a different ``free`` track (as in
    :func:`_match_lone`): two people, each seen by one of two views, that happened to fit each other's
    epipolar lines. A new person seen twice is kept: its views rarely both fit two unseen tracks."""
    for g in [g for g in skeletons if g not in assign and (label == g).sum() == 2]:
        members = np.flatnonzero(label == g)
        cost = _lone_costs(cameras, fr, members, free, cfg)
        if cost.shape[1] < 2:
            return
        best = np.argmin(cost, axis=1)
        if best[0] != best[1] and (cost[[0, 1], best] <= tcfg.single_view_px).all():
            label[members[1]] = label.max() + 1
            fr.flip[members] = 0
            del skeletons[g]


def _lone_costs(cameras, fr: _Frame, idx: np.ndarray, tracks: dict, cfg: GeometricConfig) -> np.ndarray:
    """Median pixel distance (len(idx), len(tracks)) of detections to each track's last skeleton, in the
    better orientation."""
    cost = np.full((len(idx), len(tracks)), np.inf)
    for j, (X, _) in enumerate(tracks.values()):
        X = np.broadcast_to(X, (len(idx),) + X.shape)
        cost[:, j] = np.minimum(*(_errors(cameras, X, fr.pixels[o, idx], fr.conf[o, idx], fr.views[idx], cfg)
                                  for o in (0, 1)))  # fmt: skip
    return cost


def _match_lone(cameras, fr: _Frame, label: np.ndarray, skeletons: dict, live: dict, taken: set[int],
                tcfg: TrackConfig, cfg: GeometricConfig) -> dict[int, int]:  # fmt: skip
    """Labels of detections no other view shares -> tracks not seen in this frame (Hungarian on
    the median pixel distance to the track's last skeleton, either orientation, gated)."""
    from scipy.optimize import linear_sum_assignment

    lone = [int(g) for g in np.unique(label) if g not in skeletons and (label == g).sum() == 1]
    tracks = [k for k in live if k not in taken]
    if not lone or not tracks:
        return {}
    idx = np.array([np.flatnonzero(label == g)[0] for g in lone])
    cost = _lone_costs(cameras, fr, idx, {k: live[k] for k in tracks}, cfg)
    gated = np.where(cost <= tcfg.single_view_px, cost, 1e9)
    rows, cols = linear_sum_assignment(gated)
    return {lone[r]: tracks[c] for r, c in zip(rows, cols, strict=True) if gated[r, c] < 1e9}
