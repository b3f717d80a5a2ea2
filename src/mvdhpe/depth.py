"""Depth images: back-projection, depth-to-colour registration and robust depth lookup.

Depth images are float arrays in metres with 0 meaning "no reading" (session files store
uint16 millimetres; see :func:`depth_from_mm`). Registration follows the appendix of the
MVD-HPE paper: every depth pixel is back-projected with the depth intrinsics, moved into
the colour camera by the depth-to-colour [R|t], and projected with the colour intrinsics.
"""

from __future__ import annotations

import numpy as np

from .camera import Intrinsics, Pose
from .errors import InputError

MAX_SPLAT = 5  # largest footprint (colour pixels per side) one depth pixel may cover
SPLAT_MARGIN = 0.35  # pixels added to each footprint's half-width so neighbours overlap


def depth_from_mm(depth_mm: np.ndarray) -> np.ndarray:
    """uint16 millimetres (H, W) -> float32 metres (H, W); 0 stays 0."""
    arr = np.asarray(depth_mm)
    if arr.dtype != np.uint16:
        raise InputError(f"depth in millimetres must be uint16, got {arr.dtype}")
    return arr.astype(np.float32) / 1000.0


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """float metres (H, W) -> uint16 millimetres (H, W); invalid, negative or > 65.535 m -> 0."""
    d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0)
    mm = np.rint(d * 1000.0)
    return np.where((mm > 0) & (mm <= 65535), mm, 0).astype(np.uint16)


def _check_image(depth: np.ndarray, intr: Intrinsics, what: str) -> np.ndarray:
    d = np.asarray(depth, dtype=np.float64)
    if d.shape != (intr.height, intr.width):
        raise InputError(f"{what} is {d.shape[::-1]} (w, h) but its intrinsics say {intr.size}")
    return d


def depth_to_points(
    depth: np.ndarray, intr: Intrinsics, stride: int = 1, mask: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project every valid pixel of a depth image.

    Args:
        depth: (H, W) metres, 0 or NaN = no reading.
        intr: intrinsics of that image.
        stride: keep every stride-th row and column.
        mask: optional (H, W) bool, pixels to keep.
    Returns:
        points (N, 3) in the sensor frame and their pixels (N, 2) as (x, y).
    """
    d = _check_image(depth, intr, "depth image")
    keep = np.isfinite(d) & (d > 0)
    if mask is not None:
        keep &= np.asarray(mask, dtype=bool)
    if stride > 1:
        sub = np.zeros_like(keep)
        sub[::stride, ::stride] = True
        keep &= sub
    v, u = np.nonzero(keep)
    pixels = np.stack([u, v], axis=-1).astype(np.float64)
    return intr.backproject(pixels, d[v, u]), pixels


def _footprint(centre: np.ndarray, half: np.ndarray, limit: int) -> tuple[np.ndarray, np.ndarray]:
    """Integer pixel range [lo, hi] covered by a splat of half-width ``half`` around ``centre``."""
    nearest = np.rint(centre)
    lo = np.minimum(np.ceil(centre - half), nearest)
    hi = np.maximum(np.floor(centre + half), nearest)
    hi = np.minimum(hi, lo + limit - 1)
    return lo.astype(np.int64), hi.astype(np.int64)


def register_depth_to_color(
    depth: np.ndarray,
    depth_intr: Intrinsics,
    depth_to_color: Pose,
    color_intr: Intrinsics,
    splat: bool = True,
) -> np.ndarray:
    """Map a depth image into the colour image's pixel grid (z-buffered).

    Where several depth pixels land on one colour pixel the nearest (smallest z) wins;
    colour pixels that no depth pixel reaches are 0. With ``splat`` each depth pixel fills
    the colour pixels its own footprint covers (about ``f_c / f_d`` pixels wide), so a
    colour image of higher resolution than the depth image has no pin holes; with
    ``splat=False`` every depth pixel fills only its nearest colour pixel, as in the paper.

    Args:
        depth: (Hd, Wd) metres, 0 = no reading.
        depth_intr, color_intr: intrinsics of the two sensors.
        depth_to_color: transform from depth-sensor frame to colour-camera frame.
    Returns:
        (Hc, Wc) float32 z-depth in metres in the colour camera's frame.
    """
    pts_d, _ = depth_to_points(depth, depth_intr)
    pts_c = depth_to_color.apply(pts_d)
    uv = color_intr.project(pts_c)
    out = np.full(color_intr.height * color_intr.width, np.inf)
    ok = np.all(np.isfinite(uv), axis=1)
    uv, z, zd = uv[ok], pts_c[ok, 2], pts_d[ok, 2]
    if splat:
        ratio = color_intr.K[[0, 1], [0, 1]] / depth_intr.K[[0, 1], [0, 1]]
        half = 0.5 * ratio[None, :] * (zd / z)[:, None] + SPLAT_MARGIN
    else:
        half = np.zeros_like(uv)
    lo, hi = _footprint(uv, half, MAX_SPLAT)
    span = (hi - lo).max(axis=0) + 1 if len(lo) else np.zeros(2, dtype=np.int64)
    for dy in range(int(span[1])):
        for dx in range(int(span[0])):
            x, y = lo[:, 0] + dx, lo[:, 1] + dy
            sel = (x <= hi[:, 0]) & (y <= hi[:, 1])
            sel &= (x >= 0) & (y >= 0) & (x < color_intr.width) & (y < color_intr.height)
            if np.any(sel):
                np.minimum.at(out, y[sel] * color_intr.width + x[sel], z[sel])
    out[~np.isfinite(out)] = 0.0
    return out.reshape(color_intr.height, color_intr.width).astype(np.float32)


def depth_at(depth: np.ndarray, pixels: np.ndarray, radius: int = 2) -> np.ndarray:
    """Robust depth at (..., 2) pixel positions -> (...) metres.

    The median of the valid (non-zero, finite) readings in the (2r+1) x (2r+1) window
    around the nearest pixel; NaN where the window holds none or lies outside the image.
    """
    d = np.asarray(depth, dtype=np.float64)
    px = np.asarray(pixels, dtype=np.float64)
    if d.ndim != 2 or px.shape[-1:] != (2,):
        raise InputError(f"need depth (H, W) and pixels (..., 2), got {d.shape} and {px.shape}")
    flat = px.reshape(-1, 2)
    finite = np.all(np.isfinite(flat), axis=1)
    centre = np.where(finite[:, None], np.rint(flat), -(10**6)).astype(np.int64)
    offs = np.arange(-radius, radius + 1)
    xs = centre[:, 0, None, None] + offs[None, None, :]
    ys = centre[:, 1, None, None] + offs[None, :, None]
    inside = (xs >= 0) & (ys >= 0) & (xs < d.shape[1]) & (ys < d.shape[0])
    vals = d[np.clip(ys, 0, d.shape[0] - 1), np.clip(xs, 0, d.shape[1] - 1)]
    vals = np.where(inside & np.isfinite(vals) & (vals > 0), vals, np.nan).reshape(len(flat), -1)
    out = np.full(len(flat), np.nan)
    has = np.any(np.isfinite(vals), axis=1)
    if np.any(has):
        out[has] = np.nanmedian(vals[has], axis=1)
    return out.reshape(px.shape[:-1])


SEARCH_DEPTHS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)  # metres; the range a colour pixel's depth is searched over


def _search_depths(depth: np.ndarray, depth_intr: Intrinsics, depth_to_color: Pose) -> np.ndarray:
    """Colour-frame depths (S,) that bound where this image's readings can lie along a colour ray:
    :data:`SEARCH_DEPTHS` within the readings' range, widened by what the extrinsic can change of a
    point's z (its rotation's tilt of the z axis times the farthest point, and its translation);
    empty without readings in :data:`SEARCH_DEPTHS`' range."""
    valid = depth[np.isfinite(depth) & (depth > 0)]
    if not len(valid):
        return np.zeros(0)
    corners = np.array([[0, 0], [depth_intr.width, 0], [0, depth_intr.height], [depth_intr.width, depth_intr.height]])
    reach = float(np.linalg.norm(depth_intr.rays(corners.astype(np.float64)), axis=-1).max())  # |point| / its z
    tilt = float(np.linalg.norm(depth_to_color.R[2] - np.array([0.0, 0.0, 1.0])))
    margin = float(valid.max()) * reach * tilt + float(np.linalg.norm(depth_to_color.t))
    z = np.asarray(SEARCH_DEPTHS)
    lo, hi = max(float(valid.min()) - margin, z[0]), min(float(valid.max()) + margin, z[-1])
    if lo > hi:
        return np.zeros(0)
    return np.unique(np.r_[lo, z[(z > lo) & (z < hi)], hi])


def depth_at_color_pixels(
    depth: np.ndarray,
    depth_intr: Intrinsics,
    depth_to_color: Pose,
    color_intr: Intrinsics,
    pixels: np.ndarray,
    radius: int = 2,
    quantile: float = 0.5,
) -> np.ndarray:
    """Colour-frame z-depth at (..., 2) colour pixels -> (...) metres, without registering the image.

    The depth pixels that can map near a colour pixel lie on its epipolar segment in the depth
    image; only those are back-projected, moved into the colour frame and projected. The result
    is the median z (or another ``quantile``) of those that land in the (2r+1) x (2r+1) window
    around the pixel, as :func:`depth_at` gives on the registered image, at a small fraction of
    the cost when only a few hundred keypoints are needed. A low quantile prefers the nearest
    surface, which for a keypoint on a thin limb is the limb, not the wall behind it. NaN where
    none lands.
    """
    d = _check_image(depth, depth_intr, "depth image")
    px = np.asarray(pixels, dtype=np.float64)
    flat = px.reshape(-1, 2)
    out = np.full(len(flat), np.nan)
    ok = np.all(np.isfinite(flat), axis=1)
    if not np.any(ok):
        return out.reshape(px.shape[:-1])
    rays = color_intr.rays(flat[ok])  # (M, 3)
    z = _search_depths(d, depth_intr, depth_to_color)
    if not len(z):
        return out.reshape(px.shape[:-1])
    to_depth = depth_to_color.inverse()
    seg = depth_intr.project(to_depth.apply(rays[:, None, :] * z[None, :, None]))  # (M, S, 2)
    pad = radius + 1.5
    lo = np.floor(np.nanmin(seg, axis=1) - pad)
    hi = np.ceil(np.nanmax(seg, axis=1) + pad)
    lo = np.clip(np.nan_to_num(lo, nan=0), 0, [depth_intr.width - 1, depth_intr.height - 1]).astype(np.int64)
    hi = np.clip(np.nan_to_num(hi, nan=-1), -1, [depth_intr.width - 1, depth_intr.height - 1]).astype(np.int64)
    span = np.maximum(hi - lo + 1, 0)
    gx, gy = np.meshgrid(np.arange(max(int(span[:, 0].max()), 1)), np.arange(max(int(span[:, 1].max()), 1)))
    xs, ys = lo[:, 0, None] + gx.ravel(), lo[:, 1, None] + gy.ravel()  # (M, C)
    inside = (xs <= hi[:, 0, None]) & (ys <= hi[:, 1, None])
    owner, cand = np.nonzero(inside)
    u, v = xs[owner, cand], ys[owner, cand]
    zd = d[v, u]
    valid = np.isfinite(zd) & (zd > 0)
    owner, u, v, zd = owner[valid], u[valid], v[valid], zd[valid]
    pts = depth_to_color.apply(depth_intr.backproject(np.stack([u, v], axis=-1).astype(np.float64), zd))
    uv = color_intr.project(pts)
    near = np.all(np.abs(np.rint(uv) - np.rint(flat[ok][owner])) <= radius, axis=1)
    owner, zc = owner[near], pts[near, 2]
    res = np.full(len(rays), np.nan)
    if len(owner):
        order = np.lexsort((zc, owner))
        owner, zc = owner[order], zc[order]
        starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
        counts = np.diff(np.r_[starts, len(owner)])
        pos = starts + quantile * (counts - 1)
        lo_i, hi_i = np.floor(pos).astype(np.int64), np.ceil(pos).astype(np.int64)
        res[owner[starts]] = zc[lo_i] + (pos - lo_i) * (zc[hi_i] - zc[lo_i])
    out[ok] = res
    return out.reshape(px.shape[:-1])
