"""Static-scene point clouds of the depth cameras (people removed by a per-pixel median over time)."""

from __future__ import annotations

import numpy as np

from ..camera import Camera
from ..depth import depth_to_points
from ..io.session import Session


def static_depth(session: Session, camera: str, n_frames: int = 9) -> np.ndarray:
    """(Hd, Wd) per-pixel median depth of ``n_frames`` frames spread over the session (0 = none).

    People who walk through a pixel in fewer than half of the frames disappear from it.
    """
    frames = np.asarray(session.frames)
    pick = frames[np.unique(np.linspace(0, len(frames) - 1, min(n_frames, len(frames))).round().astype(int))]
    stack = np.stack([session.depth_image(camera, int(f)) for f in pick]).astype(np.float32)
    stack[stack <= 0] = np.nan
    seen = np.isfinite(stack).any(axis=0)
    med = np.zeros(stack.shape[1:], np.float32)
    med[seen] = np.nanmedian(stack[:, seen], axis=0)
    return med


def scene_cloud(
    session: Session, cam: Camera, n_frames: int = 9, voxel_m: float = 0.03, max_range_m: float = 6.0
) -> np.ndarray:
    """(N, 3) static scene points in the colour camera's frame, thinned to one per ``voxel_m`` cube."""
    depth = static_depth(session, cam.name, n_frames)
    depth[depth > max_range_m] = 0
    pts, _ = depth_to_points(depth, cam.depth)
    pts = cam.depth_to_color.apply(pts)
    if len(pts) == 0:
        return pts
    _, first = np.unique(np.floor(pts / voxel_m).astype(np.int64), axis=0, return_index=True)
    return pts[np.sort(first)]
