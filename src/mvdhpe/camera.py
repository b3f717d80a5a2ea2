"""Pinhole cameras with OpenCV distortion, world-to-camera poses and RGBD camera pairs.

Conventions (OpenCV): x right, y down, z forward; extrinsics map world to camera,
``X_cam = R @ X_world + t``; metres. Distortion coefficients follow OpenCV's order
``k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [tx ty]]]]`` (or ``k1..k4`` for fisheye).
Distortion itself is applied and removed by OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .errors import InputError

#: Largest |R R^T - I| accepted for a rotation read from a file (values rounded to ~4 digits).
ROTATION_TOLERANCE = 1e-3
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


def _undistort_points(src: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """OpenCV's iterative undistortion run to convergence (OpenCV 4 and 5 spell it differently)."""
    if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4
        return cv2.undistortPointsIter(src, K, dist, None, None, _UNDISTORT_CRITERIA)
    return cv2.undistortPoints(src, K, dist, None, None, None, _UNDISTORT_CRITERIA)


def _as_points(points: np.ndarray, dim: int, what: str) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != dim:
        raise InputError(f"{what} must have shape (..., {dim}), got {arr.shape}")
    return arr


@dataclass(frozen=True, eq=False)
class Intrinsics:
    """One sensor's pinhole model.

    Attributes:
        K: (3, 3) camera matrix in pixels.
        width, height: image size in pixels.
        dist: (D,) OpenCV distortion coefficients; all zero (or empty, stored as zeros) for none.
        fisheye: use OpenCV's fisheye model (dist is k1..k4).
    """

    K: np.ndarray
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fisheye: bool = False

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        dist = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[2, 2] != 1.0 or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise InputError(
                f"camera matrix must be 3x3 and finite with positive focal lengths and K[2,2]=1, got {K.tolist()}"
            )
        if not np.all(np.isfinite(dist)):
            raise InputError(f"distortion coefficients must be finite, got {dist.tolist()}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise InputError(f"image size must be positive, got {self.width}x{self.height}")
        if dist.size == 0:
            dist = np.zeros(4 if self.fisheye else 5)
        allowed = (4,) if self.fisheye else (4, 5, 8, 12, 14)
        if dist.size not in allowed:
            raise InputError(f"{dist.size} distortion coefficients given; OpenCV takes {allowed}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "_distorted", bool(np.any(dist != 0)))

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.width, self.height

    @property
    def has_distortion(self) -> bool:
        return self._distorted

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Intrinsics):
            return NotImplemented
        return (
            self.size == other.size
            and self.fisheye == other.fisheye
            and np.array_equal(self.K, other.K)
            and np.array_equal(self.dist, other.dist)
        )

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points (..., 3) -> pixels (..., 2), with distortion.

        Points at or behind the camera (z <= 0) give NaN.
        """
        pts = _as_points(points_cam, 3, "points")
        flat = pts.reshape(-1, 3)
        ok = flat[:, 2] > 0
        if not self._distorted and ok.all():  # the common case, without copies
            return ((flat / flat[:, 2:3]) @ self.K.T)[:, :2].reshape(pts.shape[:-1] + (2,))
        out = np.full((flat.shape[0], 2), np.nan)
        if np.any(ok):
            if self.has_distortion:
                zero = np.zeros(3)
                obj = flat[ok].reshape(-1, 1, 3)
                if self.fisheye:
                    img, _ = cv2.fisheye.projectPoints(obj, zero, zero, self.K, self.dist)
                else:
                    img, _ = cv2.projectPoints(obj, zero, zero, self.K, self.dist)
                out[ok] = img.reshape(-1, 2)
            else:
                out[ok] = ((flat[ok] / flat[ok, 2:3]) @ self.K.T)[:, :2]
        return out.reshape(pts.shape[:-1] + (2,))

    def normalize(self, pixels: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) -> undistorted normalised image coordinates (..., 2) (z = 1 plane)."""
        px = _as_points(pixels, 2, "pixels")
        flat = px.reshape(-1, 2)
        if not self.has_distortion:
            y = (flat[:, 1] - self.K[1, 2]) / self.K[1, 1]
            x = (flat[:, 0] - self.K[0, 2] - self.K[0, 1] * y) / self.K[0, 0]
            return np.stack([x, y], axis=-1).reshape(px.shape)
        out = np.full_like(flat, np.nan)
        ok = np.all(np.isfinite(flat), axis=1)
        if np.any(ok):
            src = flat[ok].reshape(-1, 1, 2)
            if self.fisheye:
                und = cv2.fisheye.undistortPoints(src, self.K, self.dist, criteria=_UNDISTORT_CRITERIA)
            else:
                und = _undistort_points(src, self.K, self.dist)
            out[ok] = und.reshape(-1, 2)
        return out.reshape(px.shape)

    def rays(self, pixels: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) -> camera-frame ray directions (..., 3) with z = 1."""
        xy = self.normalize(pixels)
        return np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)

    def backproject(self, pixels: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) and z-depth (...) in metres -> camera-frame points (..., 3).

        Depth is the distance along the optical axis (what RGBD sensors report), not
        along the ray. A depth of 0 or NaN gives NaN.
        """
        z = np.asarray(depth, dtype=np.float64)
        z = np.where(z > 0, z, np.nan)
        return self.rays(pixels) * z[..., None]

    def contains(self, pixels: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(..., 2) pixels -> (...) bool, True inside the image (shrunk by margin)."""
        px = _as_points(pixels, 2, "pixels")
        x, y = px[..., 0], px[..., 1]
        return (
            (x >= -0.5 + margin)
            & (y >= -0.5 + margin)
            & (x < self.width - 0.5 - margin)
            & (y < self.height - 0.5 - margin)
        )


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid transform from a source frame into a target frame: ``x_target = R @ x_source + t``.

    Used for world-to-camera extrinsics and for the depth-to-colour extrinsic. A matrix
    that is a rotation only up to rounding is replaced by the nearest rotation.

    Attributes:
        R: (3, 3) rotation matrix.
        t: (3,) translation in metres.
    """

    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        R = np.asarray(self.R, dtype=np.float64)
        t = np.asarray(self.t, dtype=np.float64).reshape(-1)
        if R.shape != (3, 3) or t.shape != (3,):
            raise InputError(f"pose needs R (3, 3) and t (3,), got {R.shape} and {t.shape}")
        deviation = np.abs(R @ R.T - np.eye(3)).max() if np.all(np.isfinite(R)) else np.inf
        if deviation > ROTATION_TOLERANCE or np.linalg.det(R) < 0:
            raise InputError(
                f"R is not a rotation matrix (|R R^T - I| = {deviation:.2g}, det = {np.linalg.det(R):.3g})"
            )
        if deviation > 1e-12:  # rounded file values: take the nearest rotation (polar decomposition)
            u, _, vt = np.linalg.svd(R)
            R = u @ vt
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    @classmethod
    def from_rvec(cls, rvec: np.ndarray, t: np.ndarray) -> Pose:
        """From an OpenCV Rodrigues rotation vector (3,) and translation (3,)."""
        R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
        return cls(R, t)

    @classmethod
    def from_matrix(cls, T: np.ndarray) -> Pose:
        """From a (3, 4) or (4, 4) [R|t] matrix."""
        T = np.asarray(T, dtype=np.float64)
        if T.shape not in ((3, 4), (4, 4)):
            raise InputError(f"transform matrix must be 3x4 or 4x4, got {T.shape}")
        return cls(T[:3, :3], T[:3, 3])

    @property
    def rvec(self) -> np.ndarray:
        """(3,) Rodrigues rotation vector of R."""
        rvec, _ = cv2.Rodrigues(self.R)
        return rvec.reshape(3)

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous matrix."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.t
        return T

    @property
    def center(self) -> np.ndarray:
        """(3,) origin of the target frame expressed in the source frame (camera centre)."""
        return -self.R.T @ self.t

    def inverse(self) -> Pose:
        return Pose(self.R.T, -self.R.T @ self.t)

    def compose(self, first: Pose) -> Pose:
        """The transform that applies ``first`` and then ``self``."""
        return Pose(self.R @ first.R, self.R @ first.t + self.t)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Source-frame points (..., 3) -> target-frame points (..., 3)."""
        pts = _as_points(points, 3, "points")
        return pts @ self.R.T + self.t

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Pose):
            return NotImplemented
        return np.array_equal(self.R, other.R) and np.array_equal(self.t, other.t)


@dataclass(frozen=True, eq=False)
class Camera:
    """A colour camera, optionally paired with a depth sensor (an RGBD device).

    Attributes:
        name: unique camera name.
        color: intrinsics of the colour image (the image keypoints live in).
        pose: world-to-colour-camera extrinsics (identity when unknown).
        depth: intrinsics of the depth image, or None for an RGB-only camera.
        depth_to_color: transform from depth-sensor frame to colour-camera frame.
    """

    name: str
    color: Intrinsics
    pose: Pose = field(default_factory=Pose)
    depth: Intrinsics | None = None
    depth_to_color: Pose | None = None

    def __post_init__(self) -> None:
        if not self.name or not isinstance(self.name, str):
            raise InputError(f"camera name must be a non-empty string, got {self.name!r}")
        if self.depth is not None and self.depth_to_color is None:
            object.__setattr__(self, "depth_to_color", Pose())

    @property
    def is_rgbd(self) -> bool:
        return self.depth is not None

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates."""
        return self.pose.center

    @property
    def projection_matrix(self) -> np.ndarray:
        """(3, 4) ``K [R|t]`` of the colour camera (distortion not included)."""
        return self.color.K @ np.hstack([self.pose.R, self.pose.t[:, None]])

    def with_pose(self, pose: Pose) -> Camera:
        return Camera(self.name, self.color, pose, self.depth, self.depth_to_color)

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> colour pixels (..., 2); NaN behind the camera."""
        return self.color.project(self.pose.apply(points_world))

    def backproject(self, pixels: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Colour pixels (..., 2) with colour-frame z-depth (...) in metres -> world points (..., 3)."""
        return self.pose.inverse().apply(self.color.backproject(pixels, depth))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return (
            self.name == other.name
            and self.color == other.color
            and self.pose == other.pose
            and self.depth == other.depth
            and self.depth_to_color == other.depth_to_color
        )
