"""Are the cameras' keypoints simultaneous? Their residual time lag under the calibrated geometry.

If camera b's image of frame t was taken ``lag`` frames after camera a's, a moving keypoint
of b lies off the epipolar line of a's by about ``lag`` times its own image velocity across that
line; synchronised cameras leave only noise, uncorrelated with the motion. So the slope of the
signed epipolar distance over the velocity across the line (pixel velocity from the same
person's detections one frame before and after, in b's own image) is the lag in frames. A
calibration fitted to unsynchronised keypoints absorbs part of the lag, but not its
dependence on the direction each person moves, so the slope stays. Keypoint noise in the
velocity makes the slope read low (regression dilution: a 2-frame lag read 0.9-1.7 on simulated
detections), so it tells unsynchronised cameras from synchronised ones rather than measuring
the offset (the ``synchronise`` stage does that).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import numpy as np

from ..camera import Camera
from ..io.keypoints2d import Detections2D
from ..observations import Observations
from ..skeleton import COCO17
from ..stats import nanmedian
from .pairwise import skew

MIN_SCORE = 0.3  # keypoint confidence for a velocity
SAME_PERSON = 0.1  # a detection one frame away is the same person within this share of the person's extent
MIN_SAMPLES = 200  # keypoints with a velocity a pair needs for a lag
HUBER = 1.5  # robust fit: residuals beyond this many robust sigmas are down-weighted


def keypoint_velocities(obs: Observations, detections: Detections2D) -> np.ndarray:
    """Image velocity (T, P, V, J, 2) of every observed keypoint in normalised units per frame: half
    the step between the same person's detections one frame before and after (the nearest one
    within :data:`SAME_PERSON` of its extent; NaN without both)."""
    T, P, V, J = obs.weights.shape
    out = np.full((T, P, V, J, 2), np.nan)
    skeleton = "halpe26" if np.max(obs.joints) >= len(COCO17) else "coco17"  # feet: HALPE_26 indices
    for v, cam in enumerate(obs.cameras):
        for t, frame in enumerate(obs.frames):
            seen = np.flatnonzero((obs.weights[t, :, v] > 0).any(axis=-1))
            if not len(seen):
                continue
            near = [_nearest(obs.pixels[t, seen, v], detections.get(cam.name, int(frame) + d, skeleton)[:, obs.joints])
                    for d in (-1, 1)]  # fmt: skip
            if near[0] is None or near[1] is None:
                continue
            step = cam.color.normalize(near[1]) - cam.color.normalize(near[0])  # (S, J, 2)
            out[t, seen, v] = step / 2
    return out


def _nearest(pixels: np.ndarray, candidates: np.ndarray) -> np.ndarray | None:
    """For persons' pixels (S, J, 2): the pixels (S, J, 2) of their nearest candidate (N, J, 3) within
    :data:`SAME_PERSON` of their extent (NaN rows where none is; None without candidates)."""
    if not len(candidates):
        return None
    xy = np.where((candidates[..., 2:] >= MIN_SCORE), candidates[..., :2], np.nan)  # (N, J, 2)
    dist = nanmedian(np.linalg.norm(pixels[:, None] - xy[None], axis=-1), axis=-1)  # (S, N)
    with _quiet():
        extent = np.nanmax(pixels, axis=1) - np.nanmin(pixels, axis=1)  # (S, 2)
    dist = np.where(np.isfinite(dist), dist, np.inf)
    best = np.argmin(dist, axis=1)
    ok = dist[np.arange(len(pixels)), best] < SAME_PERSON * np.nan_to_num(extent.max(axis=1), nan=0.0)
    return np.where(ok[:, None, None], xy[best], np.nan)


def pair_lag(obs: Observations, cameras: Sequence[Camera], velocity: np.ndarray, a: int, b: int) -> tuple[float, float]:
    """(lag in frames of camera b's keypoints after camera a's, its standard error); NaN with fewer
    than :data:`MIN_SAMPLES` keypoints. Both directions (b's velocity across a's lines, and a's
    across b's) are fitted together."""
    d, u = [], []
    for p, q, sign in ((a, b, 1.0), (b, a, -1.0)):
        dist, across = _signed_epipolar(obs, cameras, velocity, p, q)
        d.append(sign * dist)
        u.append(across)
    d, u = np.concatenate(d), np.concatenate(u)
    if len(d) < MIN_SAMPLES:
        return float("nan"), float("nan")
    return _robust_slope(d, u)


def _signed_epipolar(obs: Observations, cameras: Sequence[Camera], velocity: np.ndarray, a: int, b: int):
    """Signed distance (K,) of camera b's keypoints to a's epipolar lines and b's velocity across them
    (K,), normalised units, over the keypoints both see with a velocity in b."""
    ok = (obs.weights[:, :, a] > 0) & (obs.weights[:, :, b] > 0) & np.isfinite(velocity[:, :, b]).all(axis=-1)
    xa, xb, vb = obs.normalized[:, :, a][ok], obs.normalized[:, :, b][ok], velocity[:, :, b][ok]
    R = cameras[b].pose.R @ cameras[a].pose.R.T
    t = cameras[b].pose.t - R @ cameras[a].pose.t
    lines = np.c_[xa, np.ones(len(xa))] @ (skew(t) @ R).T  # (K, 3) in b
    norm = np.linalg.norm(lines[:, :2], axis=1)
    keep = norm > 0
    dist = (np.c_[xb, np.ones(len(xb))] * lines).sum(axis=1)[keep] / norm[keep]
    across = (vb * lines[:, :2]).sum(axis=1)[keep] / norm[keep]
    return dist, across


def _robust_slope(d: np.ndarray, u: np.ndarray) -> tuple[float, float]:
    """Slope of d over u with an intercept (Huber, iteratively reweighted) and its standard error."""
    A = np.c_[np.ones_like(u), u]
    w = np.ones_like(u)
    for _ in range(10):
        sol = np.linalg.lstsq(A * w[:, None], d * w, rcond=None)[0]
        r = d - A @ sol
        sigma = 1.4826 * np.median(np.abs(r)) + 1e-15
        w = np.sqrt(np.minimum(1.0, HUBER * sigma / np.maximum(np.abs(r), 1e-15)))
    normal = (A * (w**2)[:, None]).T @ A
    if np.linalg.cond(normal) > 1e12:
        return float("nan"), float("nan")
    return float(sol[1]), float(sigma * np.sqrt(np.linalg.inv(normal)[1, 1]))


def camera_lags(obs: Observations, cameras: Sequence[Camera], detections: Detections2D) -> np.ndarray:
    """(V,) each camera's lag figure in frames: |median over its pairs of how late it is against the
    other camera|, each pair's lag first shrunk towards 0 by two standard errors. A camera late
    (or early) against the others is so in all its pairs; pairs that disagree in sign (a few
    wrong matches in a short recording) cancel out. NaN where no pair has enough moving keypoints."""
    velocity = keypoint_velocities(obs, detections)
    V = len(cameras)
    late = np.full((V, V), np.nan)  # late[c, b]: how many frames camera c is behind camera b
    for a in range(V):
        for b in range(a + 1, V):
            lag, se = pair_lag(obs, cameras, velocity, a, b)  # b behind a
            if np.isfinite(lag):
                late[b, a] = np.sign(lag) * max(0.0, abs(lag) - 2 * se)
                late[a, b] = -late[b, a]
    return np.abs(nanmedian(late, axis=1))


@contextmanager
def _quiet() -> Iterator[None]:
    """Silence numpy's all-NaN warnings."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield
