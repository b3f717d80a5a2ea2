"""Sensor models: a Kinect-like depth camera and a 2D keypoint detector's errors.

Depth (:class:`DepthNoise`) follows the Azure Kinect DK hardware specification
(docs.microsoft.com/azure/kinect-dk/hardware-specification, "Depth camera supported
operating modes" and "Depth accuracy"): NFOV unbinned operating range 0.5-3.86 m, random
error standard deviation <= 17 mm, systematic error < 11 mm + 0.1 % of distance. Grazing
angle invalidation, dark-material drop-outs and mixed ("flying") pixels at depth edges are
the time-of-flight artefacts described by Tölgyessy et al., "Evaluation of the Azure Kinect
and its comparison to Kinect v1 and Kinect v2", Sensors 21(2), 2021.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..skeleton import COCO17_MIRROR, FOOT_JOINTS, HALPE26, mirror_indices
from .render import Layer


@dataclass(frozen=True)
class DepthNoise:
    """Time-of-flight depth errors; every field in metres unless stated.

    Attributes:
        min_range, max_range: valid distances (Azure Kinect NFOV unbinned: 0.5-3.86 m).
        sigma_base, sigma_quadratic: axial noise std ``sigma_base + sigma_quadratic * z^2``;
            1.5 mm + 1.0 mm/m^2 gives 16.4 mm at 3.86 m, inside the spec's 17 mm.
        bias_max: per-camera systematic offset drawn in +-bias_max (spec: < 11 mm).
        scale_error_max: per-camera relative scale error drawn in +-scale_error_max
            (spec: 0.1 % of distance).
        grazing_cos: pixels whose surface is seen at |cos| below this are invalid (~80 deg).
        dark_albedo, dark_dropout: pixels darker than this lose their reading with this probability.
        edge_jump: neighbouring depths differing by more than this mark a discontinuity.
        flying_fraction: share of edge pixels that get a mixed depth between both sides;
            edge_dropout: share of the others that are invalid.
    """

    min_range: float = 0.5
    max_range: float = 3.86
    sigma_base: float = 0.0015
    sigma_quadratic: float = 0.001
    bias_max: float = 0.005
    scale_error_max: float = 0.001
    grazing_cos: float = 0.17
    dark_albedo: float = 0.08
    dark_dropout: float = 0.6
    edge_jump: float = 0.08
    flying_fraction: float = 0.5
    edge_dropout: float = 0.3

    def camera_bias(self, rng: np.random.Generator) -> tuple[float, float]:
        """(offset m, scale) systematic error of one camera."""
        return float(rng.uniform(-self.bias_max, self.bias_max)), 1.0 + float(
            rng.uniform(-self.scale_error_max, self.scale_error_max)
        )

    def apply(self, layer: Layer, bias: tuple[float, float], rng: np.random.Generator) -> np.ndarray:
        """Measured depth (H, W) in metres (0 = no reading) of a rendered depth-sensor layer."""
        z = np.where(np.isfinite(layer.z), layer.z, 0.0)
        edge, far_side = _edges(z, self.edge_jump)
        noisy = z * bias[1] + bias[0] + rng.normal(0.0, 1.0, z.shape) * (self.sigma_base + self.sigma_quadratic * z**2)
        mix = edge & (rng.random(z.shape) < self.flying_fraction)
        w = rng.random(z.shape)
        noisy = np.where(mix, w * noisy + (1 - w) * far_side, noisy)
        invalid = (z < self.min_range) | (z > self.max_range) | (layer.cos_view < self.grazing_cos)
        invalid |= (noisy < self.min_range) | (noisy > self.max_range)
        invalid |= (layer.albedo.max(axis=-1) < self.dark_albedo) & (rng.random(z.shape) < self.dark_dropout)
        invalid |= edge & ~mix & (rng.random(z.shape) < self.edge_dropout)
        return np.where(invalid, 0.0, np.round(noisy, 3))


def _edges(z: np.ndarray, jump: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixels at a depth discontinuity (H, W) and the depth across it (H, W)."""
    edge = np.zeros(z.shape, dtype=bool)
    other = z.copy()
    for axis in (0, 1):
        for shift in (1, -1):
            nb = np.roll(z, shift, axis=axis)
            step = np.abs(nb - z) > jump
            edge |= step
            other = np.where(step & (other == z), nb, other)  # the first neighbour across the edge
    return edge, other


@dataclass(frozen=True)
class DetectorNoise:
    """Errors of a 2D keypoint detector applied to projected true joints.

    Attributes:
        sigma: pixel error std as a fraction of the person's box height (visible joints).
        occluded_factor: how much larger the error is for joints hidden behind others.
        swap_prob: chance per person and view that left and right are swapped.
        joint_miss: chance a visible joint is not reported.
        person_miss: chance a visible person is not detected; persons with more than
            ``occluded_miss_share`` of their joints hidden are missed with ``occluded_miss``.
        false_positive: chance per image of a spurious detection.
        min_joints: persons with fewer joints inside the image are not reported.
        foot_factor: how much larger the error is for the feet (HALPE_26's toes and heels)
            than for the body: detectors place them less surely than ankles.

    Who is found, the box size and ``min_joints`` count the COCO-17 joints only; the joints
    past them (HALPE_26's head top, neck, pelvis and feet) take the same errors, misses and
    left/right swaps.
    """

    sigma: float = 0.012
    occluded_factor: float = 3.0
    swap_prob: float = 0.02
    joint_miss: float = 0.03
    person_miss: float = 0.02
    occluded_miss_share: float = 0.7
    occluded_miss: float = 0.5
    false_positive: float = 0.03
    min_joints: int = 4
    foot_factor: float = 1.5


DETECTOR_LEVELS = {
    "realistic": DetectorNoise(),
    "clean": DetectorNoise(0.002, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 4),
}


#: ``x[..., HALPE26_MIRROR, :]`` swaps left and right joints of HALPE_26 arrays (COCO17_MIRROR, then the feet).
HALPE26_MIRROR = mirror_indices("halpe26")
_MIRROR = {17: np.array(COCO17_MIRROR), 26: np.array(HALPE26_MIRROR)}
_BODY = len(COCO17_MIRROR)  # joints that decide who is found
_FEET = HALPE26.index(FOOT_JOINTS[0])  # HALPE_26: head top, neck and pelvis, then the feet


def detect(
    cam: Camera,
    joints: np.ndarray,
    layer: Layer,
    body_radius: np.ndarray,
    noise: DetectorNoise,
    rng: np.random.Generator,
    extra_rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Simulated detections (N, J, 3) of people (K, J, 3) in one colour image; J = 17 or 26.

    ``body_radius`` (K, J): joint centre to body surface, metres. A joint is occluded when the
    colour z-buffer at its pixel shows another person or furniture more than 10 cm in front of
    the body surface there. The COCO-17 joints draw from ``rng`` exactly as without the others,
    which draw from ``extra_rng`` (default: ``rng``).
    """
    uv = cam.project(joints)  # (K, J, 2)
    z = cam.pose.apply(joints)[..., 2]
    H, W = layer.z.shape
    J = joints.shape[1]
    factor = _sigma_factors(J, noise)
    extra_rng = rng if extra_rng is None else extra_rng
    out, ids = [], []
    for k in range(len(joints)):
        inside = cam.color.contains(uv[k]) & (z[k] > 0.1)
        if inside[:_BODY].sum() < noise.min_joints:
            continue
        ix = np.clip(np.rint(uv[k, :, 0]), 0, W - 1).astype(int)
        iy = np.clip(np.rint(uv[k, :, 1]), 0, H - 1).astype(int)
        occluded = (layer.label[iy, ix] != k) & (layer.z[iy, ix] < z[k] - body_radius[k] - 0.1) & inside
        share = occluded[:_BODY].sum() / max(inside[:_BODY].sum(), 1)
        if rng.random() < (noise.occluded_miss if share > noise.occluded_miss_share else noise.person_miss):
            continue
        box_h = np.ptp(uv[k, :_BODY][inside[:_BODY], 1]) + 1.0
        sigma = noise.sigma * box_h * np.where(occluded, noise.occluded_factor, 1.0) * factor
        kp = _keypoints(uv[k, :_BODY], sigma[:_BODY], occluded[:_BODY], inside[:_BODY], noise, rng)
        if J > _BODY:
            more = _keypoints(uv[k, _BODY:], sigma[_BODY:], occluded[_BODY:], inside[_BODY:], noise, extra_rng)
            kp = np.concatenate([kp, more])
        if rng.random() < noise.swap_prob:
            kp = kp[_MIRROR[J]]
        out.append(kp)
        ids.append(k)
    if out and rng.random() < noise.false_positive:
        ghost = out[int(rng.integers(len(out)))].copy()
        ghost[:, :2] += rng.uniform(-0.3, 0.3, 2) * [W, H]
        ghost[:, 2] *= rng.uniform(0.3, 0.6)
        ghost[~cam.color.contains(ghost[:, :2])] = [np.nan, np.nan, 0.0]
        if (ghost[:_BODY, 2] > 0).sum() >= noise.min_joints:
            out.append(ghost)
            ids.append(-1)
    return np.array(out).reshape(-1, J, 3), np.array(ids, dtype=np.int64)


def _sigma_factors(n_joints: int, noise: DetectorNoise) -> np.ndarray:
    """(J,) error scale per joint: 1 for the body, ``noise.foot_factor`` for HALPE_26's feet."""
    factor = np.ones(n_joints)
    factor[_FEET:] = noise.foot_factor
    return factor


def _keypoints(
    uv: np.ndarray, sigma: np.ndarray, occluded: np.ndarray, inside: np.ndarray, noise: DetectorNoise, rng
) -> np.ndarray:
    """Noisy keypoints (n, 3) x, y, score of projected joints uv (n, 2) with error stds sigma (n,)
    and masks occluded, inside (n,); missed joints are NaN with score 0."""
    n = len(uv)
    kp = np.zeros((n, 3))
    kp[:, :2] = uv + rng.normal(0.0, 1.0, (n, 2)) * sigma[:, None]
    kp[:, 2] = np.where(occluded, rng.uniform(0.2, 0.6, n), rng.uniform(0.7, 1.0, n))
    keep = inside & (rng.random(n) >= noise.joint_miss)
    kp[~keep] = [np.nan, np.nan, 0.0]
    return kp
