"""Time offsets of cameras that were not synchronised, found from the people's own motion.

Cameras started by hand, without a sync cable, number their frames from their own start:
camera c's frame k was taken at frame time ``k + offset[c]`` of the first camera. The offsets
come from the people before any calibration:

- **Matches.** Within a window of frames, appearance association labels every detection with
  a person; the same person's keypoints in two cameras are candidate matches.
- **A lag per camera pair.** At the right lag the matched keypoints of cameras a and b
  satisfy one epipolar geometry (their unknown relative pose); at a wrong one they do not,
  because the people have moved meanwhile. For each whole-frame lag an essential matrix is
  fitted to the matches by RANSAC; the lag with the least median Sampson distance is the
  coarse answer. As the association mixes up people who look alike, the matches are then made
  again by that geometry, frame by frame, between each camera's own 2D tracklets, and the scan
  is repeated, each lag's fit starting from its pose of the scan before. Around it the
  essential matrix is refined by robust least squares (Cauchy loss, 1 px) from one start for
  every lag, which makes the cost a smooth function of the lag; a parabola through the three
  lowest whole-frame costs gives the sub-frame lag. Camera pairs are measured in parallel.
  It needs no depth, so colour-only and RGBD rigs are synchronised alike (depth-lifted joint
  speeds, which need no matches, are as noisy as the motion they would measure; see
  docs/method.md).
- **One offset per camera.** Pair lags are combined by weighted least squares (the first
  camera's offset is 0); a pair's weight grows with its matches and with how sharply its
  cost rises away from the minimum. A pair whose cost rises less than ``MIN_SHARPNESS``
  within ``REFINE_SPAN`` frames (people standing still) is left out, one that disagrees with
  the others is down-weighted (Cauchy, half a frame), and a camera no reliable pair reaches
  gets a DataError.

- **Clocks that drift apart.** Two cameras' clocks run at slightly different rates (tens of parts per
  million), so over a long recording their offset changes. A recording at least
  ``DRIFT_FROM_WINDOWS`` windows long is measured in a second window too, far from the first
  (:func:`second_window`); :func:`with_drift` takes the offsets of the recording's middle frame on the
  line through both measurements, and warns where the recording's ends are then more than
  ``DRIFT_FRAMES`` off.

The session is then read on one clock (:meth:`mvdhpe.io.session.Session.shifted`), each
offset applied to the nearest whole frame (keypoints interpolated to the true instant).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.optimize import least_squares, linear_sum_assignment

from .camera import Camera
from .errors import DataError
from .io.keypoints2d import Detections2D
from .io.labels import Labels
from .parallel import ordered_map
from .stats import nanmedian

log = logging.getLogger(__name__)

MIN_SCORE = 0.3  # keypoints below this confidence are not matched
MAX_POINTS = 3000  # matches per lag for the sub-frame refinement (evenly thinned beyond)
COARSE_POINTS = 600  # matches per lag for the coarse scan
COARSE_STEP = 3  # frames between the coarse scan's lags (the cost's basin is many frames wide)
MIN_POINTS = 150  # fewer matches at a lag than this and the pair says nothing about it
RANSAC_PX = 3.0  # inlier distance of the coarse RANSAC fit, pixels
RANSAC_ITERATIONS = 100  # it only needs a start for the refinement
REFINE_EVALUATIONS = 60  # cost evaluations of one refinement (it converges in far fewer)
ROBUST_PX = 1.0  # Cauchy scale of the refinement, pixels (keypoint noise of a good 2D detector)
REFINE_SPAN = 3  # whole frames each side of the coarse lag that the refinement evaluates (at least COARSE_STEP)
LINK_GATE = 0.3  # a detection continues a tracklet within this fraction of the person's size (frame to frame)
REMATCH_ROUNDS = 2  # matches redone by geometry, each followed by a new scan
MATCH_PX = 10.0  # median Sampson distance (pixels) under which two cameras' detections are one person
PAIR_SCALE = 0.5  # frames: Cauchy scale of a pair lag's disagreement with the offsets
PAIR_ITERATIONS = 10
DOUBTFUL_FRAMES = 1.0  # a camera whose pairs disagree with its offset by more (median) gets a warning
DRIFT_FROM_WINDOWS = 3  # recordings this many windows long are measured in a second window too
DRIFT_FRAMES = 0.5  # a camera whose offset at the recording's ends departs more from the one applied: a warning
MIN_SHARPNESS = 0.15  # a pair counts when its cost REFINE_SPAN frames from the best lag is this much higher
REFINE_MOVES = 4  # times the refinement window may move towards a least cost at its edge


@dataclass(frozen=True)
class PairLag:
    """The lag of one camera pair: camera ``a``'s frame t shows the moment of ``b``'s frame t + lag.

    ``points``: matches at the best lag; ``sharpness``: how much higher the cost is ``REFINE_SPAN``
    frames either side of the best lag (relative); ``costs``: the refined cost per whole-frame lag
    near the best.
    """

    a: str
    b: str
    lag: float
    points: int
    sharpness: float
    costs: dict[int, float] = field(repr=False)

    @property
    def weight(self) -> float:
        return float(np.sqrt(self.points) * self.sharpness) if self.sharpness >= MIN_SHARPNESS else 0.0


@dataclass(frozen=True)
class TimeOffsets:
    """Per camera, when it started after the first camera (frames; ``fps`` frames per second).

    ``disagreement``: per camera, the median gap between its pairs' lags and the offsets (frames;
    under half a frame when its pairs agree); ``pairs``: every pair that was measured;
    ``window``: first and last frame used; ``second_window`` and ``drift`` (per camera, frames gained per
    frame) when a second window was measured (:func:`with_drift`), the offsets then being those of the
    recording's middle frame.
    """

    offsets: dict[str, float]
    fps: float
    pairs: list[PairLag]
    disagreement: dict[str, float]
    window: tuple[int, int]
    second_window: tuple[int, int] | None = None
    drift: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict:
        out = {
            "offsets_frames": self.offsets,
            "offsets_s": {k: v / self.fps for k, v in self.offsets.items()},
            "applied_frames": {k: round(v) for k, v in self.offsets.items()},
            "disagreement_frames": self.disagreement,
            "window": list(self.window),
        }
        if self.second_window is not None:
            out["second_window"] = list(self.second_window)
            out["drift_frames_per_1000"] = {k: 1000.0 * v for k, v in self.drift.items()}
        pairs = [{"a": p.a, "b": p.b, "lag": p.lag, "points": p.points, "sharpness": p.sharpness, "weight": p.weight}
                 for p in self.pairs]  # fmt: skip
        return out | {"pairs": pairs}


def person_tracks(
    det: Detections2D, labels: Labels, cameras: Sequence[Camera], frames: Sequence[int]
) -> dict[str, dict[int, np.ndarray]]:
    """Per camera and person label: (T, J, 2) undistorted normalised keypoints over ``frames`` (T,),
    NaN where the person is not seen or a keypoint is below ``MIN_SCORE``."""
    index = {int(f): i for i, f in enumerate(frames)}
    out: dict[str, dict[int, np.ndarray]] = {}
    J = None
    for cam in cameras:
        tracks: dict[int, np.ndarray] = {}
        for f in frames:
            kp, ids = det.get(cam.name, int(f)), labels.get((cam.name, int(f)))
            if ids is None or not len(kp):
                continue
            J = kp.shape[1]
            px = kp[..., :2].astype(np.float64).copy()
            px[kp[..., 2] < MIN_SCORE] = np.nan
            norm = cam.color.normalize(px.reshape(-1, 2)).reshape(px.shape)
            for person, xy in zip(ids, norm, strict=True):
                if person >= 0:
                    tracks.setdefault(int(person), np.full((len(frames), J, 2), np.nan))[index[int(f)]] = xy
        out[cam.name] = tracks
    return out


def _at(track: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(T', J, 2) of a (T, J, 2) track at fractional ``times`` (T',), linear; NaN outside."""
    lo = np.floor(times).astype(int)
    frac = times - lo
    hi = np.where(frac > 0, lo + 1, lo)
    ok = (lo >= 0) & (hi < len(track))
    out = np.full((len(times), *track.shape[1:]), np.nan)
    w = frac[ok, None, None]
    out[ok] = track[lo[ok]] * (1 - w) + track[hi[ok]] * w
    return out


def pair_points(
    ta: dict[int, np.ndarray], tb: dict[int, np.ndarray], lag: float, limit: int = MAX_POINTS
) -> tuple[np.ndarray, np.ndarray]:
    """Matches (M, 2), (M, 2): every person's keypoints in a at t and in b at t + ``lag``, evenly
    thinned to at most ``limit``."""
    xa, xb = [], []
    for person, track in ta.items():
        if person in tb:
            xa.append(track.reshape(-1, 2))
            xb.append(_at(tb[person], np.arange(len(track)) + lag).reshape(-1, 2))
    if not xa:
        return np.zeros((0, 2)), np.zeros((0, 2))
    a, b = np.concatenate(xa), np.concatenate(xb)
    ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    step = max(1, -(-int(ok.sum()) // limit))
    return a[ok][::step], b[ok][::step]


def _sampson_px(x: np.ndarray, ah: np.ndarray, bh: np.ndarray, focal: float) -> np.ndarray:
    """(M,) signed Sampson distances in pixels of homogeneous matches (M, 3) under the essential matrix
    of pose ``x`` (rotation vector, translation angles)."""
    E = _cross(_direction(x[3:])) @ cv2.Rodrigues(x[:3])[0]
    ea, etb = ah @ E.T, bh @ E
    num = np.einsum("ij,ij->i", bh, ea)
    return num / np.sqrt(ea[:, 0] ** 2 + ea[:, 1] ** 2 + etb[:, 0] ** 2 + etb[:, 1] ** 2 + 1e-300) * focal


def _direction(angles: np.ndarray) -> np.ndarray:
    th, ph = angles
    return np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])


def _cross(t: np.ndarray) -> np.ndarray:
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def _ransac_pose(a: np.ndarray, b: np.ndarray, focal: float) -> np.ndarray | None:
    """Relative pose (rotation vector, translation angles) (5,) of matches by RANSAC."""
    E, _ = cv2.findEssentialMat(a, b, np.eye(3), cv2.RANSAC, 0.99, RANSAC_PX / focal, maxIters=RANSAC_ITERATIONS)
    if E is None or E.shape[0] < 3:
        return None
    _, R, t, _ = cv2.recoverPose(E[:3], a, b, np.eye(3))
    t = t.ravel()
    return np.r_[cv2.Rodrigues(R)[0].ravel(), np.arccos(np.clip(t[2], -1, 1)), np.arctan2(t[1], t[0])]


def _refined(x0: np.ndarray, a: np.ndarray, b: np.ndarray, focal: float) -> tuple[np.ndarray, float]:
    """The pose refined from ``x0`` by robust least squares, and the matches' mean Cauchy cost under it."""
    ah, bh = np.c_[a, np.ones(len(a))], np.c_[b, np.ones(len(b))]
    sol = least_squares(_sampson_px, x0, args=(ah, bh, focal), loss="cauchy", f_scale=ROBUST_PX, x_scale=0.01,
                        max_nfev=REFINE_EVALUATIONS)  # fmt: skip
    r = _sampson_px(sol.x, ah, bh, focal) / ROBUST_PX
    return sol.x, float(np.mean(np.log1p(r**2)))


def _lag_costs(ta, tb, lags, focal: float, limit: int, start: np.ndarray | dict | None = None) -> dict[int, tuple]:
    """Per lag with enough matches: (pose, refined cost); each fit starts from ``start`` (a pose (5,), or
    per lag the pose of an earlier scan) or else from its own RANSAC."""
    out = {}
    for lag in lags:
        pa, pb = pair_points(ta, tb, lag, limit)
        x0 = start.get(lag, (None,))[0] if isinstance(start, dict) else start
        if x0 is None and len(pa) >= MIN_POINTS:
            x0 = _ransac_pose(pa, pb, focal)
        if len(pa) >= MIN_POINTS and x0 is not None:
            out[lag] = _refined(x0, pa, pb, focal)
    return out


def pair_lag(
    a: str, ta: dict[int, np.ndarray], b: str, tb: dict[int, np.ndarray], max_lag: int, focal: float,
    tracklets: tuple[dict[int, np.ndarray], dict[int, np.ndarray]] | None = None,
) -> PairLag | None:  # fmt: skip
    """The lag of cameras a and b within +-``max_lag`` frames (see the module docstring) from person
    tracks ``ta``, ``tb`` (labelled by association); with ``tracklets`` (each camera's own, see
    :func:`view_tracklets`) the matches are then redone by geometry and the scan repeated. None when
    too few matches exist at any lag."""
    lags = range(-max_lag, max_lag + 1, COARSE_STEP)
    coarse = _lag_costs(ta, tb, lags, focal, COARSE_POINTS)
    if not coarse:
        return None
    for _ in range(REMATCH_ROUNDS if tracklets is not None else 0):
        best = min(coarse, key=lambda lag: coarse[lag][1])
        ta, tb = _matched_by_geometry(*tracklets, best, coarse[best][0], focal)
        coarse = _lag_costs(ta, tb, lags, focal, COARSE_POINTS, coarse)  # each lag from its last pose
        if not coarse:
            return None
    if not coarse:
        return None
    best = min(coarse, key=lambda lag: coarse[lag][1])
    costs: dict[int, float] = {}
    centre = best
    for _ in range(REFINE_MOVES):  # whole-frame lags around the least cost, until it is their centre
        todo = [lag for lag in range(centre - REFINE_SPAN, centre + REFINE_SPAN + 1) if lag not in costs]
        costs |= {lag: c for lag, (_, c) in _lag_costs(ta, tb, todo, focal, MAX_POINTS, coarse[best][0]).items()}
        if not costs:
            return None
        low = min(costs, key=costs.get)
        if low == centre:
            break
        centre = low
    lag = float(low) + _vertex(costs.get(low - 1), costs[low], costs.get(low + 1))
    far = [costs[k] for k in (low - REFINE_SPAN, low + REFINE_SPAN) if k in costs]
    sharpness = (float(np.mean(far)) - costs[low]) / max(costs[low], 1e-9) if far else 0.0
    return PairLag(a, b, lag, len(pair_points(ta, tb, low)[0]), sharpness, costs)


def view_tracklets(det: Detections2D, camera: Camera, frames: Sequence[int]) -> dict[int, np.ndarray]:
    """One camera's detections linked frame to frame (Hungarian on the median keypoint distance, gated
    at ``LINK_GATE`` of the person's size): tracklet id -> (T, J, 2) undistorted normalised keypoints."""
    tracks: dict[int, np.ndarray] = {}
    prev: list[tuple[int, np.ndarray]] = []  # (tracklet, (J, 2) pixels) in the previous frame
    for i, f in enumerate(frames):
        kp = det.get(camera.name, int(f))
        px = kp[..., :2].astype(np.float64).copy() if len(kp) else np.zeros((0, 0, 2))
        if len(kp):
            px[kp[..., 2] < MIN_SCORE] = np.nan
        ids = [-1] * len(px)
        if prev and len(px):
            old = np.stack([p for _, p in prev])
            cost = nanmedian(np.linalg.norm(old[:, None] - px[None], axis=-1), axis=-1)  # (P, N)
            size = np.array([np.ptp(p[np.isfinite(p).all(axis=1)], axis=0).max() for _, p in prev])
            cost = np.where(np.isfinite(cost), cost, 1e9)
            for r, c in zip(*linear_sum_assignment(cost), strict=True):
                if cost[r, c] < LINK_GATE * size[r]:
                    ids[c] = prev[r][0]
        current = []
        for j, xy in enumerate(px):
            if ids[j] < 0:
                ids[j] = len(tracks)
                tracks[ids[j]] = np.full((len(frames), px.shape[1], 2), np.nan)
            tracks[ids[j]][i] = camera.color.normalize(xy)
            if np.isfinite(xy).all(axis=1).sum() >= 3:
                current.append((ids[j], xy))
        prev = current
    return tracks


def _matched_by_geometry(
    ta: dict[int, np.ndarray], tb: dict[int, np.ndarray], lag: int, pose: np.ndarray, focal: float
) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    """Camera a's tracklets relabelled, frame by frame, with the camera-b tracklet they match at ``lag`` under
    ``pose`` (Hungarian on the median Sampson distance, gated at ``MATCH_PX``); returns (a, b) tracks keyed
    by b's tracklets, as :func:`pair_points` takes them."""
    T = len(next(iter(ta.values()))) if ta else 0
    J = next(iter(ta.values())).shape[1] if ta else 0
    out: dict[int, np.ndarray] = {}
    for t in range(T):
        if not 0 <= t + lag < T:
            continue
        a_ids = [k for k, tr in ta.items() if np.isfinite(tr[t]).all(axis=1).any()]
        b_ids = [k for k, tr in tb.items() if np.isfinite(tr[t + lag]).all(axis=1).any()]
        if not a_ids or not b_ids:
            continue
        xa = np.stack([ta[k][t] for k in a_ids])  # (A, J, 2)
        xb = np.stack([tb[k][t + lag] for k in b_ids])  # (B, J, 2)
        pa = np.repeat(xa[:, None], len(b_ids), axis=1).reshape(-1, 2)
        pb = np.repeat(xb[None], len(a_ids), axis=0).reshape(-1, 2)
        r = np.abs(_sampson_px(pose, np.c_[pa, np.ones(len(pa))], np.c_[pb, np.ones(len(pb))], focal))
        cost = nanmedian(r.reshape(len(a_ids), len(b_ids), J), axis=-1)
        cost = np.where(np.isfinite(cost), cost, 1e9)
        for i, j in zip(*linear_sum_assignment(cost), strict=True):
            if cost[i, j] < MATCH_PX:
                out.setdefault(b_ids[j], np.full((T, J, 2), np.nan))[t] = xa[i]
    return out, {k: tb[k] for k in out}


def _vertex(left: float | None, mid: float, right: float | None) -> float:
    """Sub-frame position (-0.5..0.5) of a parabola's minimum through three equally spaced costs."""
    if left is None or right is None:
        return 0.0
    curve = left - 2 * mid + right
    return float(np.clip(0.5 * (left - right) / curve, -0.5, 0.5)) if curve > 0 else 0.0


def solve_offsets(names: Sequence[str], pairs: Sequence[PairLag]) -> tuple[dict[str, float], dict[str, float]]:
    """Offsets (the first camera's 0) that best explain the pair lags (weighted least squares), and per
    camera the median disagreement of its pairs with them. Raises DataError for a camera no reliable pair reaches."""
    index = {n: i for i, n in enumerate(names)}
    used = [p for p in pairs if p.weight > 0]
    reached, grow = {names[0]}, True
    while grow:
        grow = False
        for p in used:
            if (p.a in reached) != (p.b in reached):
                reached |= {p.a, p.b}
                grow = True
    lost = [n for n in names if n not in reached]
    if lost:
        still = [n for n in lost if any(n in (p.a, p.b) for p in pairs)]  # pairs measured, their cost flat
        few = [n for n in lost if n not in still]
        why = [f"no camera pair with {', '.join(still)} shows people moving in both views"] if still else []
        why += (
            [
                f"{', '.join(few)} matched too few keypoints with any other camera (under {MIN_POINTS} at every "
                "lag: few people detected in both views in the frames used; a longer recording helps)"
            ]
            if few
            else []
        )
        raise DataError(
            f"cannot tell when camera(s) {', '.join(lost)} started: {'; '.join(why)}. Record a stretch where "
            "people walk through the shared views, or give the offsets in cameras.toml ([metadata] time_offsets "
            "= {camera = frames, ...})"
        )  # fmt: skip
    rows = np.zeros((len(used) + 1, len(names)))
    rhs, w = np.zeros(len(used) + 1), np.ones(len(used) + 1)
    for r, p in enumerate(used):  # lag = offset[a] - offset[b]
        rows[r, index[p.a]], rows[r, index[p.b]], rhs[r], w[r] = 1.0, -1.0, p.lag, p.weight
    rows[-1, 0], w[-1] = 1.0, 1e3 * w.max()  # the first camera is the clock
    robust = np.ones_like(w)
    for _ in range(PAIR_ITERATIONS):  # a pair that disagrees with the others (wrong matches) counts less
        root = np.sqrt(w * robust)
        sol = np.linalg.lstsq(rows * root[:, None], rhs * root, rcond=None)[0]
        robust = 1.0 / (1.0 + ((rows @ sol - rhs) / PAIR_SCALE) ** 2)
    offsets = {n: float(sol[i] - sol[0]) for n, i in index.items()}
    gaps: dict[str, list[float]] = {n: [] for n in names}
    for p in used:
        d = abs(offsets[p.a] - offsets[p.b] - p.lag)
        gaps[p.a].append(d)
        gaps[p.b].append(d)
    return offsets, {n: float(np.median(g)) if g else 0.0 for n, g in gaps.items()}


def best_window(det: Detections2D, cameras: Sequence[str], frames: Sequence[int], length: int) -> list[int]:
    """The ``length`` consecutive frames (of ``frames``) with the most well-detected people over all cameras."""
    frames = [int(f) for f in frames]
    if len(frames) <= length:
        return frames
    good = np.zeros(len(frames))
    for i, f in enumerate(frames):
        for cam in cameras:
            kp = det.get(cam, f)
            good[i] += int(((kp[..., 2] >= MIN_SCORE).sum(axis=-1) >= 8).sum()) if len(kp) else 0
    sums = np.convolve(good, np.ones(length), mode="valid")
    start = int(np.argmax(sums))
    return frames[start : start + length]


def estimate_time_offsets(
    det: Detections2D, labels: Labels, cameras: Sequence[Camera], frames: Sequence[int], fps: float, max_lag: int,
    workers: int = 1,
) -> TimeOffsets:  # fmt: skip
    """Offsets of every camera from labelled detections over consecutive ``frames`` (see the module docstring);
    the camera pairs are measured in ``workers`` processes (0: every core), with the same results."""
    tracks = person_tracks(det, labels, cameras, frames)
    own = {c.name: view_tracklets(det, c, frames) for c in cameras}
    focal = float(np.median([np.sqrt(abs(np.linalg.det(c.color.K[:2, :2]))) for c in cameras]))
    names = [c.name for c in cameras]
    todo = [(a, b) for i, a in enumerate(names) for b in names[i + 1 :]]
    pairs = []
    context = (tracks, own, max_lag, focal)
    for p in ordered_map(_measure_pair, todo, workers, _pair_context, context, min_items_per_worker=1):
        if p is not None:
            pairs.append(p)
            log.info("time offsets: %s-%s lag %.2f frames (%d matches, sharpness %.2f)",
                     p.a, p.b, p.lag, p.points, p.sharpness)  # fmt: skip
    offsets, gap = solve_offsets(names, pairs)
    for name in (n for n in names if gap[n] > DOUBTFUL_FRAMES):
        log.warning("time offset of camera %s: its camera pairs disagree by %.1f frames (median); check that people "
                    "walk through its view in the frames used", name, gap[name])  # fmt: skip
    return TimeOffsets(offsets, fps, pairs, gap, (int(frames[0]), int(frames[-1])))


def _pair_context(*context):
    """What every pair's measurement shares: (person tracks, own tracklets, max lag, focal length)."""
    return context


def _measure_pair(context, pair: tuple[str, str]) -> PairLag | None:
    tracks, own, max_lag, focal = context
    a, b = pair
    return pair_lag(a, tracks[a], b, tracks[b], max_lag, focal, (own[a], own[b]))


def second_window(det: Detections2D, cameras: Sequence[str], frames: Sequence[int], length: int,
                  first: Sequence[int]) -> list[int] | None:  # fmt: skip
    """The busiest ``length`` consecutive frames in the outer half of the longer side of window ``first``
    (far from it, for the clocks' drift), or None for a recording shorter than ``DRIFT_FROM_WINDOWS``
    windows."""
    frames = [int(f) for f in frames]
    if len(frames) < DRIFT_FROM_WINDOWS * length:
        return None
    before, after = frames[: frames.index(int(first[0]))], frames[frames.index(int(first[-1])) + 1 :]
    if len(after) >= len(before):
        outer = after[min(len(after) // 2, len(after) - length) :]
    else:
        outer = before[: max(len(before) - len(before) // 2, length)]
    return best_window(det, cameras, outer, length) if len(outer) >= length else None


def with_drift(first: TimeOffsets, second: TimeOffsets, frames: Sequence[int]) -> TimeOffsets:
    """Offsets measured in two windows of a recording over ``frames``, as its clocks drift at constant
    rates: those of the middle frame on the line through both (which halves the worst error at the
    ends), with the rates. A camera whose offset at the ends is still more than ``DRIFT_FRAMES`` off
    the one applied is named in a warning."""
    c1, c2 = float(np.mean(first.window)), float(np.mean(second.window))
    middle, half = (frames[0] + frames[-1]) / 2, (frames[-1] - frames[0]) / 2
    rate = {n: (second.offsets[n] - first.offsets[n]) / (c2 - c1) for n in first.offsets}
    offsets = {n: first.offsets[n] + rate[n] * (middle - c1) for n in first.offsets}
    for name in (n for n in rate if abs(rate[n]) * half > DRIFT_FRAMES):
        log.warning("time offsets: camera %s drifts %.2f frames per 1000 against the first camera, so the "
                    "recording's ends are %.1f frames off the offset applied at its middle; record with a sync "
                    "cable, or run parts of at most %d frames", name, 1000 * rate[name], abs(rate[name]) * half,
                    int(2 * DRIFT_FRAMES / abs(rate[name])))  # fmt: skip
    gap = {n: max(first.disagreement[n], second.disagreement[n]) for n in first.disagreement}
    return replace(first, offsets=offsets, pairs=first.pairs + second.pairs, disagreement=gap,
                   second_window=second.window, drift=rate)  # fmt: skip
