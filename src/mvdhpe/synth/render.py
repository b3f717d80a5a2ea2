"""Ray casting of the room and the bodies into one sensor (colour or depth).

Every pixel's ray (through the sensor's intrinsics, lens distortion included) is
intersected analytically: the room box and furniture once per sensor (they are static);
the body primitives of a frame all at once, each only at the pixels of its conservatively
drawn silhouette, with a z-buffer. Distances are z-depth in the sensor frame (the ray
direction has z = 1 in that frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import Intrinsics, Pose
from .scene import HEAD, PART_NAMES, Appearance, Primitives, Room

LIGHT = np.array([0.3, -0.2, 0.93]) / np.linalg.norm([0.3, -0.2, 0.93])
AMBIENT = 0.35
BACKGROUND = -1  # label of pixels showing the room; furniture boxes are -2, -3, ...


@dataclass
class Layer:
    """A rendered view. All arrays are (H, W) or (H, W, 3).

    Attributes:
        z: z-depth in metres (inf where a ray leaves through nothing).
        normal: unit surface normals in world coordinates.
        cos_view: |cos| of the angle between ray and surface.
        label: person index for body pixels, BACKGROUND for walls / floor, -2 - i for box i.
        part: body part label (-1 off bodies).
        albedo: base colour in [0, 1] before shading.
    """

    z: np.ndarray
    normal: np.ndarray
    cos_view: np.ndarray
    label: np.ndarray
    part: np.ndarray
    albedo: np.ndarray

    def copy(self) -> Layer:
        return Layer(*(getattr(self, f).copy() for f in ("z", "normal", "cos_view", "label", "part", "albedo")))


class SensorRays:
    """Per-pixel rays of one sensor placed in the world: origin (3,), directions (H, W, 3)."""

    def __init__(self, intr: Intrinsics, world_to_sensor: Pose):
        v, u = np.mgrid[: intr.height, : intr.width].astype(np.float64)
        self.intr = intr
        self.pose = world_to_sensor
        self.origin = world_to_sensor.center
        self.dirs = intr.rays(np.stack([u, v], axis=-1)) @ world_to_sensor.R  # R^T d per pixel


def room_layer(rays: SensorRays, room: Room) -> Layer:
    o, d = rays.origin, rays.dirs
    half = np.array([room.width / 2, room.depth / 2, room.height])
    low = np.array([-room.width / 2, -room.depth / 2, 0.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axes = np.where(d > 0, (half - o) / d, np.where(d < 0, (low - o) / d, np.inf))
    axis = np.argmin(t_axes, axis=-1)
    z = np.take_along_axis(t_axes, axis[..., None], -1)[..., 0]
    normal = np.zeros(d.shape)
    sign = -np.sign(np.take_along_axis(d, axis[..., None], -1)[..., 0])
    np.put_along_axis(normal, axis[..., None], sign[..., None], -1)
    point = o + z[..., None] * d
    albedo = _room_texture(point, axis, sign)
    label = np.full(z.shape, BACKGROUND)
    for i, box in enumerate(room.furniture):
        lo, hi = np.array(box.lo), np.array(box.hi)
        corners = np.array([[x, y, zz] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for zz in (lo[2], hi[2])])
        (x0, x1, y0, y1), = _screen_boxes(rays, corners.mean(0, keepdims=True), corners.mean(0, keepdims=True),
                                          np.array([np.linalg.norm(hi - lo) / 2]))  # fmt: skip
        if x1 <= x0:
            continue
        t, n = _box_hit(o, d[y0:y1, x0:x1], lo, hi)
        zs = z[y0:y1, x0:x1]
        closer = t < zs
        zs[closer] = t[closer]
        normal[y0:y1, x0:x1][closer] = n[closer]
        label[y0:y1, x0:x1][closer] = -2 - i
        p = o + t[closer][:, None] * d[y0:y1, x0:x1][closer]
        shade = 0.85 + 0.15 * np.sign(np.sin(p[:, 0] * 9.0) * np.sin(p[:, 1] * 9.0 + p[:, 2] * 7.0))
        albedo[y0:y1, x0:x1][closer] = np.array(box.color) * shade[:, None]
    return _finish(d, z, normal, label, np.full(z.shape, -1), albedo)


def _room_texture(point: np.ndarray, axis: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """Checkered floor, banded walls with panels, plain ceiling."""
    x, y, zz = point[..., 0], point[..., 1], point[..., 2]
    floor = (np.floor(x / 0.5) + np.floor(y / 0.5)) % 2
    albedo = np.empty(point.shape)
    albedo[:] = [0.85, 0.85, 0.82]  # ceiling
    is_floor = (axis == 2) & (sign > 0)
    albedo[is_floor] = np.where(floor[is_floor, None] > 0, [0.55, 0.45, 0.35], [0.42, 0.33, 0.25])
    wall = axis < 2
    along = np.where(axis == 0, y, x)
    panel = ((np.floor(along / 0.9) % 3) == 0) & (zz > 1.0) & (zz < 1.8)
    band = zz < 0.1
    base = np.where(axis[..., None] == 0, [0.70, 0.72, 0.62], [0.62, 0.68, 0.75])
    base = np.where(panel[..., None], [0.25, 0.40, 0.55], base)
    base = np.where(band[..., None], [0.3, 0.3, 0.3], base)
    albedo[wall] = base[wall]
    return albedo


def _box_hit(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Entry distance (H, W) (inf for a miss) and entry normals (H, W, 3) of rays on a box."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    tmin, tmax = np.minimum(t1, t2), np.maximum(t1, t2)
    tmin = np.where(np.isnan(tmin), -np.inf, tmin)
    tmax = np.where(np.isnan(tmax), np.inf, tmax)
    t_in, t_out = tmin.max(axis=-1), tmax.min(axis=-1)
    hit = (t_in <= t_out) & (t_in > 0)
    axis = np.argmax(tmin, axis=-1)
    normal = np.zeros(d.shape)
    np.put_along_axis(normal, axis[..., None], -np.sign(np.take_along_axis(d, axis[..., None], -1)), -1)
    return np.where(hit, t_in, np.inf), normal


def _finish(d, z, normal, label, part, albedo) -> Layer:
    cos_view = np.abs(np.einsum("...i,...i->...", normal, d)) / np.linalg.norm(d, axis=-1)
    f32 = np.float32
    return Layer(z.astype(f32), normal.astype(f32), cos_view.astype(f32), label.astype(np.int16),
                 part.astype(np.int8), albedo.astype(f32))  # fmt: skip


def _screen_boxes(rays: SensorRays, a: np.ndarray, b: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Pixel bounds (P, 4) as x0, x1, y0, y1 of capsules a-b (P, 3) with radii (P,); empty
    (x0 == x1) for those behind the sensor or outside the image."""
    H, W = rays.dirs.shape[:2]
    ca, cb = rays.pose.apply(a), rays.pose.apply(b)
    zmin = np.minimum(ca[:, 2], cb[:, 2]) - radius
    behind = np.maximum(ca[:, 2], cb[:, 2]) + radius <= 0.05
    near = ~behind & (zmin <= 0.05)
    uv = np.stack([rays.intr.project(ca), rays.intr.project(cb)])  # (2, P, 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        r_px = 1.15 * rays.intr.K[0, 0] * radius / zmin + 2
    lo = np.nan_to_num(uv.min(axis=0) - r_px[:, None], nan=0.0)
    hi = np.nan_to_num(uv.max(axis=0) + r_px[:, None] + 1, nan=0.0)
    box = np.stack(
        [np.clip(lo[:, 0], 0, W), np.clip(hi[:, 0], 0, W), np.clip(lo[:, 1], 0, H), np.clip(hi[:, 1], 0, H)], 1
    )
    box = box.astype(np.int64)
    box[near] = [0, W, 0, H]
    box[behind] = 0
    box[(box[:, 1] <= box[:, 0]) | (box[:, 3] <= box[:, 2])] = 0
    return box


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", u, v)


def _sphere_t(o: np.ndarray, d: np.ndarray, c: np.ndarray, r: np.ndarray) -> np.ndarray:
    """First positive hit (M,) of rays o + t d (d: (M, 3)) on spheres c (M, 3), r (M,); inf on a miss."""
    oc = o - c
    dd, b = _dot(d, d), _dot(d, oc)
    h = b * b - dd * (_dot(oc, oc) - r * r)
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(h)) / dd
    return np.where((h >= 0) & (t > 0), t, np.inf)


def _capsule_t(o, d, a, b, r) -> np.ndarray:
    """First positive hit (M,) of rays d (M, 3) on capsules a-b (M, 3) with radii (M,)."""
    ba, oa = b - a, o - a
    baba, bard, baoa = _dot(ba, ba), _dot(d, ba), _dot(ba, oa)
    k2 = baba * _dot(d, d) - bard**2
    k1 = baba * _dot(d, oa) - baoa * bard
    k0 = baba * _dot(oa, oa) - baoa**2 - r * r * baba
    h = k1**2 - k2 * k0
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-k1 - np.sqrt(h)) / k2
    y = baoa + t * bard
    body = (h >= 0) & (y > 0) & (y < baba) & (t > 0) & (baba > 1e-12)
    t = np.where(body, t, np.inf)
    # the capsule is convex: a valid hit on its cylinder is the entry point; else try the caps
    caps = np.nonzero(~body)[0]
    if len(caps):
        dc, ac, bc, rc = d[caps], a[caps], b[caps], r[caps]
        t[caps] = np.minimum(_sphere_t(o, dc, ac, rc), _sphere_t(o, dc, bc, rc))
    return t


def _ellipsoid_t(o, d, c, axes, radii) -> np.ndarray:
    """First positive hit (M,) of rays d (M, 3) on ellipsoids: centres (M, 3), axis rows (M, 3, 3),
    semi-axes (M, 3)."""
    oc = np.einsum("mij,mj->mi", axes, o - c) / radii
    dl = np.einsum("mij,mj->mi", axes, d) / radii
    return _sphere_t(oc, dl, np.zeros_like(oc), np.ones(len(oc)))


@dataclass
class _Bodies:
    """All primitives of a frame in one index space: capsules first, then ellipsoids."""

    a: np.ndarray  # (P, 3) capsule ends (an ellipsoid's centre twice)
    b: np.ndarray
    r: np.ndarray  # (P,) capsule radius or largest semi-axis
    axes: np.ndarray  # (P, 3, 3) ellipsoid axis rows (identity for capsules)
    radii: np.ndarray  # (P, 3)
    person: np.ndarray
    part: np.ndarray
    n_caps: int

    @classmethod
    def of(cls, prims: Primitives) -> _Bodies:
        C, E = len(prims.radius), len(prims.radii)
        return cls(
            np.concatenate([prims.a, prims.centre]),
            np.concatenate([prims.b, prims.centre]),
            np.concatenate([prims.radius, prims.radii.max(axis=1) if E else np.zeros(0)]),
            np.concatenate([np.tile(np.eye(3), (C, 1, 1)), prims.axes]),
            np.concatenate([np.ones((C, 3)), prims.radii]),
            np.concatenate([prims.cap_person, prims.ell_person]).astype(int),
            np.concatenate([prims.cap_part, prims.ell_part]).astype(int),
            C,
        )

    def hit(self, o: np.ndarray, d: np.ndarray, i: np.ndarray) -> np.ndarray:
        """Hit distances (M,) of rays d (M, 3) on primitives i (M,)."""
        t = np.full(len(i), np.inf)
        cap = i < self.n_caps
        t[cap] = _capsule_t(o, d[cap], self.a[i[cap]], self.b[i[cap]], self.r[i[cap]])
        ell = ~cap
        t[ell] = _ellipsoid_t(o, d[ell], self.a[i[ell]], self.axes[i[ell]], self.radii[i[ell]])
        return t

    def normals(self, p: np.ndarray, i: np.ndarray) -> np.ndarray:
        """Unit normals (M, 3) at surface points p (M, 3) of primitives i (M,)."""
        n = np.zeros_like(p)
        cap = i < self.n_caps
        a, ba = self.a[i[cap]], self.b[i[cap]] - self.a[i[cap]]
        s = np.clip(_dot(p[cap] - a, ba) / np.maximum(_dot(ba, ba), 1e-12), 0, 1)
        n[cap] = p[cap] - a - s[:, None] * ba
        ell = ~cap
        axes = self.axes[i[ell]]
        local = np.einsum("mij,mj->mi", axes, p[ell] - self.a[i[ell]]) / self.radii[i[ell]] ** 2
        n[ell] = np.einsum("mij,mi->mj", axes, local)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def _box_pixels(rays: SensorRays, bodies: _Bodies) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate (primitive, row, col) triples -> three (M,) arrays.

    Each primitive's silhouette is drawn conservatively (a thick line for a capsule, a disc
    for an ellipsoid, both widened by two pixels) into a mask of its bounding box; only
    those pixels are ray-cast.
    """
    box = _screen_boxes(rays, bodies.a, bodies.b, bodies.r)
    ca, cb = rays.pose.apply(bodies.a), rays.pose.apply(bodies.b)
    ua, ub = rays.intr.project(ca), rays.intr.project(cb)
    with np.errstate(invalid="ignore", divide="ignore"):
        r_px = 1.1 * rays.intr.K[0, 0] * bodies.r / (np.minimum(ca[:, 2], cb[:, 2]) - bodies.r) + 2
    H, W = rays.dirs.shape[:2]
    prims, rows, cols = [], [], []
    for i, (x0, x1, y0, y1) in enumerate(box):
        if x1 <= x0:
            continue
        if (x1 - x0) * (y1 - y0) == H * W and not np.isfinite(r_px[i]):  # primitive at the lens: every pixel
            r, c = np.divmod(np.arange(H * W), W)
        else:
            mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
            pa = tuple(int(v) for v in np.rint(ua[i] - [x0, y0]))
            pb = tuple(int(v) for v in np.rint(ub[i] - [x0, y0]))
            cv2.line(mask, pa, pb, 1, thickness=max(int(2 * r_px[i]) + 1, 1))
            r, c = np.nonzero(mask)
            r, c = r + y0, c + x0
        prims.append(np.full(len(r), i))
        rows.append(r)
        cols.append(c)
    if not prims:
        empty = np.zeros(0, np.int64)
        return empty, empty, empty
    return np.concatenate(prims), np.concatenate(rows), np.concatenate(cols)


def render(rays: SensorRays, room_layer: Layer, prims: Primitives, looks: list[Appearance]) -> Layer:
    """Bodies drawn over a pre-rendered room layer -> a new Layer.

    All (primitive, pixel-in-its-box) pairs are intersected at once; the nearest hit per
    pixel that is in front of the room wins.
    """
    layer = room_layer.copy()
    if len(prims.radius) + len(prims.radii) == 0:
        return layer
    bodies = _Bodies.of(prims)
    prim, rows, cols = _box_pixels(rays, bodies)
    d = rays.dirs[rows, cols]
    t = bodies.hit(rays.origin, d, prim)
    front = np.nonzero(t < layer.z[rows, cols])[0]
    pixel = rows[front] * layer.z.shape[1] + cols[front]
    nearest = np.full(layer.z.size, np.inf)
    np.minimum.at(nearest, pixel, t[front])
    best = np.nonzero(t[front] == nearest[pixel])[0]
    _, first = np.unique(pixel[best], return_index=True)  # one winner per pixel on exact ties
    win = front[best[first]]
    _draw(layer, rows[win], cols[win], rays.origin, d[win], t[win], prim[win], bodies, looks)
    return layer


def _draw(layer: Layer, rows, cols, o, d, t, i, bodies: _Bodies, looks: list[Appearance]) -> None:
    """Write the winning hits into the layer."""
    p = o + t[:, None] * d
    n = bodies.normals(p, i)
    layer.z[rows, cols] = t
    layer.normal[rows, cols] = n
    layer.cos_view[rows, cols] = np.abs(_dot(n, d)) / np.linalg.norm(d, axis=1)
    layer.label[rows, cols] = bodies.person[i]
    layer.part[rows, cols] = bodies.part[i]
    layer.albedo[rows, cols] = _clothing(looks, bodies, i, p, n)


def _clothing(looks: list[Appearance], bodies: _Bodies, i: np.ndarray, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Per-hit albedo (M, 3): part colours, stripes on shirts, hair on the top and back of the head."""
    person, part = bodies.person[i], bodies.part[i]
    table = np.array([[look.part_color(k) for k in range(len(PART_NAMES))] for look in looks])
    base = table[person, part]
    head = part == HEAD
    axes = bodies.axes[i[head]]
    hair = (_dot(n[head], axes[:, 2]) > 0.25) | (_dot(n[head], axes[:, 0]) < -0.3)
    hair_color = np.array([look.hair for look in looks])[person[head]]
    base[head] = np.where(hair[:, None], hair_color, base[head])
    period = np.array([look.stripes for look in looks])[person]
    shirt = np.array([look.shirt for look in looks])[person]
    with np.errstate(divide="ignore", invalid="ignore"):
        dark = (period > 0) & np.all(base == shirt, axis=1) & ~head & (np.sin(2 * np.pi * p[:, 2] / period) > 0.3)
    base[dark] *= 0.55
    return base


def lambert(layer: Layer, mask: np.ndarray | None = None) -> np.ndarray:
    """Shaded colour (H, W, 3) float32 in 0-255, or (N, 3) for the pixels in ``mask``."""
    normal, albedo = (layer.normal, layer.albedo) if mask is None else (layer.normal[mask], layer.albedo[mask])
    light = AMBIENT + (1 - AMBIENT) * np.clip(normal @ LIGHT.astype(np.float32), 0.0, 1.0)
    return (255.0 * albedo * light[..., None]).astype(np.float32)


def shade(layer: Layer, room_shaded: np.ndarray, noise: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Colour image (H, W, 3) uint8 RGB: the pre-shaded room with the bodies shaded over it,
    plus sensor noise cut at a random offset from a larger noise image ``noise`` (H+m, W+m, 3)."""
    H, W = layer.z.shape
    img = room_shaded.copy()
    bodies = layer.label >= 0
    img[bodies] = lambert(layer, bodies)
    dy, dx = (int(v) for v in rng.integers(0, np.array(noise.shape[:2]) - [H, W] + 1))
    img += noise[dy : dy + H, dx : dx + W]
    return np.clip(img, 0, 255).astype(np.uint8)


def noise_image(height: int, width: int, sigma: float, rng: np.random.Generator, margin: int = 64) -> np.ndarray:
    """Gaussian pixel noise (height + margin, width + margin, 3) float32 to cut frames from."""
    return (sigma * rng.standard_normal((height + margin, width + margin, 3), dtype=np.float32)).astype(np.float32)
