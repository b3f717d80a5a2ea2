"""Per-detection descriptors: the 3D one (coloured point cloud of the person + metric body
shape, from RGBD) and the RGB-only baseline (colour histograms of the 2D crop).

3D descriptor (:data:`DEPTH_LAYOUT`):
- The detection's keypoints are lifted to 3D with the registered depth (window median,
  joints far from the person's median depth dropped). A lifted skeleton much smaller than
  a person's (its depth came from a desk or a person in front) is treated as no depth.
- The person's points: pixels of the box whose back-projected depth lies within
  ``PART_RADIUS`` of the lifted skeleton's segments (this removes background, the floor and
  other people); each point takes the body part of its nearest segment.
- Per part (head, torso, arms, thighs, shanks): mean and (half-weighted) spread of the
  CIE Lab colour, weighted by how many points were found; the head counts less, as it
  shows hair or face depending on the view.
- A part without depth readings (out of range, dark clothes) takes its colour from the
  pixels along its 2D bones instead, at half weight.
- The RGB baseline's two crop histograms ride along at lower weight, so that people beyond
  the depth range still have a full-weight appearance.
- Body shape in metres from the lifted skeleton: stature chain, shoulder and hip width,
  upper arm, forearm, thigh and shank (left and right averaged, so a left/right swap of the
  2D detector does not change them).
"""

from __future__ import annotations

import cv2
import numpy as np

from ..camera import Intrinsics
from ..depth import depth_at
from ..skeleton import COCO17
from .features import Block, Features, Layout

J = {n: i for i, n in enumerate(COCO17)}
MIN_SCORE = 0.3
PARTS = ("head", "torso", "arms", "thighs", "shanks")
PART_RADIUS = np.array([0.16, 0.17, 0.10, 0.12, 0.10])  # metres from a segment to its surface points
MIN_POINTS = 40  # points for a part's full weight
SPREAD_WEIGHT = 0.5  # the colour spread (texture) counts half as much as the mean colour
CROP_IMPORTANCE = 0.5  # weight of each 2D-crop histogram block in the 3D descriptor
IMAGE_TRUST = 0.5  # weight of part colours taken from 2D bones where the part has no depth
LENGTHS = ("stature", "shoulders", "hips", "upper_arm", "forearm", "thigh", "shank")
# an adult's lengths (metres, as shape_lengths measures them; the widths depend on the view and are left out)
TYPICAL_LENGTHS = {"stature": 1.6, "upper_arm": 0.30, "forearm": 0.24, "thigh": 0.44, "shank": 0.44}
# a lifted skeleton under this share of an adult's size took its depth from something in front of
# the person (a desk, another person); rejecting too large ones as well lost more than it gained
MIN_BODY_SCALE = 0.7


def _layout_3d() -> Layout:
    blocks, pos = [], 0
    for name in ("upper_hs", "lower_hs"):  # the 2D crop's histograms, for what depth does not reach
        blocks.append(Block(name, pos, pos + 32, "hellinger", scale=0.25, importance=CROP_IMPORTANCE))
        pos += 32
    for name in PARTS:
        importance = 0.3 if name == "head" else 1.0  # hair or face depending on the view
        blocks.append(Block(f"{name}_color", pos, pos + 6, "euclidean", scale=12.0, importance=importance))
        pos += 6
    for name in LENGTHS:
        importance = 0.1 if name in ("shoulders", "hips") else 0.2  # widths depend on the view most
        blocks.append(Block(name, pos, pos + 1, "absolute", scale=0.06, importance=importance))
        pos += 1
    return Layout(tuple(blocks))


def _layout_rgb() -> Layout:
    return Layout((Block("upper_hs", 0, 32, "hellinger"), Block("lower_hs", 32, 64, "hellinger")))


DEPTH_LAYOUT = _layout_3d()
RGB_LAYOUT = _layout_rgb()

# segments (joint a, joint b, part index); "mid_*" are midpoints
_SEGMENTS = (
    ("mid_shoulder", "mid_hip", 1), ("left_shoulder", "left_hip", 1), ("right_shoulder", "right_hip", 1),
    ("left_shoulder", "right_shoulder", 1),
    ("left_shoulder", "left_elbow", 2), ("left_elbow", "left_wrist", 2),
    ("right_shoulder", "right_elbow", 2), ("right_elbow", "right_wrist", 2),
    ("left_hip", "right_hip", 3), ("left_hip", "left_knee", 3), ("right_hip", "right_knee", 3),
    ("left_knee", "left_ankle", 4), ("right_knee", "right_ankle", 4),
)  # fmt: skip


def lift(kp: np.ndarray, depth: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Keypoints (J, 3) -> camera-frame 3D joints (J, 3) from a registered depth image (NaN where unknown)."""
    z = depth_at(depth, kp[:, :2], radius=3)
    z[kp[:, 2] < MIN_SCORE] = np.nan
    if np.isfinite(z).any():
        z[np.abs(z - np.nanmedian(z)) > 0.5] = np.nan
    return intr.backproject(kp[:, :2], z)


def _named(joints: np.ndarray) -> dict[str, np.ndarray]:
    out = {n: joints[i] for n, i in J.items()}
    out["mid_shoulder"] = (joints[J["left_shoulder"]] + joints[J["right_shoulder"]]) / 2
    out["mid_hip"] = (joints[J["left_hip"]] + joints[J["right_hip"]]) / 2
    face = joints[[J["nose"], J["left_eye"], J["right_eye"], J["left_ear"], J["right_ear"]]]
    face = face[np.isfinite(face).all(axis=1)]
    out["head"] = face.mean(axis=0) if len(face) else np.full(3, np.nan)
    return out


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    s = np.clip(((p - a) @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


def person_points(kp, joints, depth, lab, intr, stride: int = 2):
    """Points of one person: camera-frame xyz (N, 3), Lab colour (N, 3), part index (N,)."""
    ok = np.isfinite(kp[:, :2]).all(axis=1) & (kp[:, 2] >= MIN_SCORE)
    H, W = depth.shape
    lo = np.clip(np.floor(kp[ok, :2].min(axis=0) - 0.15 * np.ptp(kp[ok, :2], axis=0) - 4), 0, [W, H]).astype(int)
    hi = np.clip(np.ceil(kp[ok, :2].max(axis=0) + 0.15 * np.ptp(kp[ok, :2], axis=0) + 4), 0, [W, H]).astype(int)
    v, u = np.mgrid[lo[1] : hi[1] : stride, lo[0] : hi[0] : stride]
    z = depth[v, u]
    keep = z > 0
    u, v, z = u[keep], v[keep], z[keep]
    pts = intr.backproject(np.stack([u, v], -1).astype(float), z)
    named = _named(joints)
    dist = np.full((len(pts), len(PARTS)), np.inf)
    for a, b, part in _SEGMENTS:
        if np.isfinite(named[a]).all() and np.isfinite(named[b]).all():
            dist[:, part] = np.minimum(dist[:, part], _segment_distance(pts, named[a], named[b]))
    if np.isfinite(named["head"]).all():
        dist[:, 0] = np.linalg.norm(pts - named["head"], axis=1)
    rel = dist / PART_RADIUS
    part = np.argmin(rel, axis=1)
    inside = rel[np.arange(len(pts)), part] <= 1.0
    return pts[inside], lab[v[inside], u[inside]], part[inside]


def image_points(kp: np.ndarray, lab: np.ndarray, stride: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Without depth: Lab colours (N, 3) and part index (N,) of pixels close to the 2D skeleton.

    A pixel belongs to a part when it lies within a tenth of the person's box height of one
    of the part's 2D segments (a thinner band than the body, so little background leaks in).
    """
    ok = np.isfinite(kp[:, :2]).all(axis=1) & (kp[:, 2] >= MIN_SCORE)
    H, W = lab.shape[:2]
    lo = np.clip(np.floor(kp[ok, :2].min(axis=0)), 0, [W, H]).astype(int)
    hi = np.clip(np.ceil(kp[ok, :2].max(axis=0)) + 1, 0, [W, H]).astype(int)
    v, u = np.mgrid[lo[1] : hi[1] : stride, lo[0] : hi[0] : stride]
    px = np.stack([u.ravel(), v.ravel()], -1).astype(float)
    band = 0.04 * max(hi[1] - lo[1], 1)
    named = _named(np.column_stack([kp[:, :2], np.zeros(len(kp))]))
    named = {k: (x if np.isfinite(x).all() else np.full(3, np.nan)) for k, x in named.items()}
    for i in np.nonzero(~ok)[0]:
        named[COCO17[i]] = np.full(3, np.nan)
    dist = np.full((len(px), len(PARTS)), np.inf)
    p3 = np.column_stack([px, np.zeros(len(px))])
    for a, b, part in _SEGMENTS:
        if np.isfinite(named[a]).all() and np.isfinite(named[b]).all():
            dist[:, part] = np.minimum(dist[:, part], _segment_distance(p3, named[a], named[b]))
    part = np.argmin(dist, axis=1)
    inside = dist[np.arange(len(px)), part] <= band
    return lab[v.ravel()[inside], u.ravel()[inside]], part[inside]


def plausible_body(lengths: np.ndarray) -> bool:
    """Whether (len(LENGTHS),) lifted lengths fit a person: their median ratio to an adult's is at
    least MIN_BODY_SCALE (a skeleton lifted with an occluder's depth shrinks by the depth ratio).
    True when fewer than two of the lengths tell."""
    ratios = np.array([lengths[LENGTHS.index(k)] / v for k, v in TYPICAL_LENGTHS.items()])
    ratios = ratios[np.isfinite(ratios)]
    return len(ratios) < 2 or float(np.median(ratios)) >= MIN_BODY_SCALE


def shape_lengths(joints: np.ndarray) -> np.ndarray:
    """(len(LENGTHS),) metric body lengths; NaN where a joint is missing."""
    n = _named(joints)

    def d(a, b):
        return np.linalg.norm(n[a] - n[b])

    def pair(a, b):
        vals = [d(f"left_{a}", f"left_{b}"), d(f"right_{a}", f"right_{b}")]
        vals = [x for x in vals if np.isfinite(x)]
        return float(np.mean(vals)) if vals else np.nan

    thigh, shank = pair("hip", "knee"), pair("knee", "ankle")
    stature = d("head", "mid_shoulder") + d("mid_shoulder", "mid_hip") + thigh + shank
    out = np.array([stature, d("left_shoulder", "right_shoulder"), d("left_hip", "right_hip"),
                    pair("shoulder", "elbow"), pair("elbow", "wrist"), thigh, shank])  # fmt: skip
    out[(out < 0.05) | (out > 2.3)] = np.nan
    return out


def describe_3d(kps: np.ndarray, color: np.ndarray, depth: np.ndarray | None, intr: Intrinsics) -> Features:
    """3D descriptors of (N, 17, 3) detections in one view with its colour (H, W, 3) and registered depth (H, W).

    Without depth (``None``: a colour-only camera of a mixed rig) only the 2D part is filled: the
    crop histograms and the part colours along the 2D bones; the body lengths stay unknown.
    """
    lab = cv2.cvtColor(color.astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab)
    crop = describe_rgb(kps, color)  # the first blocks; the rest are filled below
    values = np.zeros((len(kps), DEPTH_LAYOUT.size - RGB_LAYOUT.size))
    weights = np.zeros((len(kps), len(DEPTH_LAYOUT.blocks) - len(RGB_LAYOUT.blocks)))
    for n, kp in enumerate(kps):
        joints = lift(kp, depth, intr) if depth is not None else np.full((len(kp), 3), np.nan)
        if not plausible_body(shape_lengths(joints)):  # colours then come from the 2D bones, as without depth
            joints = np.full_like(joints, np.nan)
        if (kp[:, 2] >= MIN_SCORE).sum() >= 2:
            no_points = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, int))
            _, colors, part = person_points(kp, joints, depth, lab, intr) if depth is not None else no_points
            flat_colors = flat_part = None
            for p in range(len(PARTS)):
                c, trust = colors[part == p], 1.0
                if len(c) < 5:  # no depth on this part: fall back to the pixels along its 2D bones
                    if flat_colors is None:
                        flat_colors, flat_part = image_points(kp, lab)
                    c, trust = flat_colors[flat_part == p], IMAGE_TRUST
                if len(c) >= 5:
                    values[n, 6 * p : 6 * p + 6] = np.concatenate([c.mean(axis=0), SPREAD_WEIGHT * c.std(axis=0)])
                    weights[n, p] = trust * min(1.0, len(c) / MIN_POINTS)
        lengths = shape_lengths(joints)
        values[n, 6 * len(PARTS) :] = np.nan_to_num(lengths)
        weights[n, len(PARTS) :] = np.isfinite(lengths)
    return Features(DEPTH_LAYOUT, np.hstack([crop.values, values]), np.hstack([crop.weights, weights]))


def _hs_histogram(hsv: np.ndarray) -> np.ndarray:
    if len(hsv) == 0:
        return np.zeros(32)
    hist, _, _ = np.histogram2d(hsv[:, 0], hsv[:, 1], bins=(8, 4), range=((0, 180), (0, 256)))
    return hist.reshape(-1) / hist.sum()


def describe_rgb(kps: np.ndarray, color: np.ndarray) -> Features:
    """RGB-only baseline: hue-saturation histograms of the box above and below the hips."""
    hsv = cv2.cvtColor(color, cv2.COLOR_RGB2HSV)
    H, W = hsv.shape[:2]
    values = np.zeros((len(kps), RGB_LAYOUT.size))
    weights = np.zeros((len(kps), 2))
    for n, kp in enumerate(kps):
        ok = np.isfinite(kp[:, :2]).all(axis=1) & (kp[:, 2] >= MIN_SCORE)
        if ok.sum() < 2:
            continue
        x0, y0 = np.clip(kp[ok, :2].min(axis=0).astype(int), 0, [W - 1, H - 1])
        x1, y1 = np.clip(kp[ok, :2].max(axis=0).astype(int) + 1, 1, [W, H])
        hips = kp[[J["left_hip"], J["right_hip"]], 1]
        split = int(np.clip(np.nanmean(hips) if np.isfinite(hips).any() else (y0 + y1) / 2, y0, y1))
        for k, (a, b) in enumerate(((y0, split), (split, y1))):
            region = hsv[a:b, x0:x1].reshape(-1, 3)
            if len(region) >= 20:
                values[n, 32 * k : 32 * k + 32] = _hs_histogram(region)
                weights[n, k] = 1.0
    return Features(RGB_LAYOUT, values, weights)
