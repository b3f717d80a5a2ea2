"""Temporal smoothing of 3D joint tracks.

- ``savgol`` (offline, the default): a Savitzky-Golay filter (local quadratic fit over
  ``window_s`` seconds, SciPy) on every unbroken stretch of a track; symmetric, so it does
  not lag at all.
- ``one_euro`` (causal, for live use): the One Euro filter (Casiez, Roussel and Vogel, CHI
  2012), a low-pass filter whose cutoff rises with the joint's speed: still joints are
  smoothed hard (``min_cutoff_hz``), moving ones follow closely (``beta`` Hz per m/s). With
  the defaults a joint at walking speed (1.3 m/s, 30 frames/s) gets a 4.9 Hz cutoff, which
  lags a steady motion by under one frame. A gap in a track restarts it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..poses import Poses3D


@dataclass(frozen=True)
class OneEuroConfig:
    """Cutoff = ``min_cutoff_hz`` + ``beta`` x speed (m/s); the speed itself is low-passed at ``d_cutoff_hz``."""

    min_cutoff_hz: float = 1.0
    beta: float = 3.0
    d_cutoff_hz: float = 1.0


def _alpha(cutoff_hz: np.ndarray | float, dt: float) -> np.ndarray:
    tau = 1.0 / (2.0 * np.pi * np.asarray(cutoff_hz))
    return 1.0 / (1.0 + tau / dt)


def one_euro(points: np.ndarray, fps: float, config: OneEuroConfig | None = None) -> np.ndarray:
    """Filter 3D trajectories along time.

    Args:
        points: (T, ..., 3) positions in metres; NaN where missing.
        fps: samples per second.
    Returns:
        (T, ..., 3) filtered positions (NaN where the input is NaN).
    """
    cfg = config or OneEuroConfig()
    if fps <= 0:
        raise InputError(f"fps must be positive, got {fps}")
    dt = 1.0 / fps
    out = np.full_like(points, np.nan, dtype=np.float64)
    prev = np.full(points.shape[1:], np.nan)
    velocity = np.zeros(points.shape[1:])
    a_d = _alpha(cfg.d_cutoff_hz, dt)
    for t in range(len(points)):
        x = points[t]
        ok = np.isfinite(x).all(axis=-1)
        cont = ok & np.isfinite(prev).all(axis=-1)  # tracks that continue; the others (re)start here
        raw = np.where(cont[..., None], np.nan_to_num(x - prev) / dt, 0.0)
        velocity = np.where(cont[..., None], velocity + a_d * (raw - velocity), 0.0)  # low-passed velocity vector
        a = _alpha(cfg.min_cutoff_hz + cfg.beta * np.linalg.norm(velocity, axis=-1), dt)[..., None]
        filtered = np.where(cont[..., None], prev + a * (x - prev), x)
        out[t] = np.where(ok[..., None], filtered, np.nan)
        prev = np.where(ok[..., None], filtered, np.nan)
    return out


SMOOTHING = ("none", "savgol", "one_euro")
SAVGOL_WINDOW_S = 0.3  # about 9 frames at 30 frames/s
SAVGOL_ORDER = 2


def savgol(points: np.ndarray, fps: float, window_s: float = SAVGOL_WINDOW_S) -> np.ndarray:
    """Savitzky-Golay filter of (T, ..., 3) trajectories along time, per unbroken stretch
    (stretches shorter than the window get the longest odd window that fits, or stay as they are)."""
    from scipy.signal import savgol_filter

    if fps <= 0:
        raise InputError(f"fps must be positive, got {fps}")
    window = max(SAVGOL_ORDER + 2, int(round(window_s * fps)) | 1)
    flat = points.reshape(len(points), -1, 3)
    out = flat.copy()
    ok = np.isfinite(flat).all(axis=-1)  # (T, N)
    for n in range(flat.shape[1]):
        edges = np.flatnonzero(np.diff(np.concatenate([[0], ok[:, n].astype(int), [0]])))
        for start, stop in zip(edges[::2], edges[1::2], strict=True):
            length = stop - start
            w = min(window, length if length % 2 else length - 1)
            if w > SAVGOL_ORDER + 1:
                out[start:stop, n] = savgol_filter(flat[start:stop, n], w, SAVGOL_ORDER, axis=0, mode="interp")
    return out.reshape(points.shape)


def smooth_poses(poses: Poses3D, fps: float, method: str = "savgol", config: OneEuroConfig | None = None) -> Poses3D:
    """Every person's joints filtered along their track (person ids across frames); ``method``
    "savgol", "one_euro" or "none"."""
    if method not in SMOOTHING:
        raise InputError(f"unknown smoothing {method!r}; choose one of {', '.join(SMOOTHING)}")
    if method == "none":
        return poses
    _, tracks, slot = poses.tracks()
    smoothed = savgol(tracks, fps) if method == "savgol" else one_euro(tracks, fps, config)
    return poses.with_tracks(smoothed, slot)
