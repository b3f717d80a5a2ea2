"""Rotations and rigid / similarity alignment of point sets.

The optimal rotation (Kabsch / Wahba problem) is solved by SciPy's
``Rotation.align_vectors``; Umeyama's (1991) closed-form scale is added on top.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .camera import Pose
from .errors import InputError


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Geodesic angle between rotations (..., 3, 3) and (..., 3, 3) -> (...) degrees.

    Computed as ``2 arcsin(|R_a - R_b|_F / sqrt(8))``, which equals
    ``arccos((trace(R_a^T R_b) - 1) / 2)`` but stays accurate for tiny angles.
    """
    R_a, R_b = np.asarray(R_a, dtype=np.float64), np.asarray(R_b, dtype=np.float64)
    frob = np.linalg.norm(R_a - R_b, axis=(-2, -1))
    return np.degrees(2.0 * np.arcsin(np.clip(frob / np.sqrt(8.0), 0.0, 1.0)))


def _check_pairs(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None):
    src, dst = np.asarray(src, dtype=np.float64), np.asarray(dst, dtype=np.float64)
    if src.ndim != 2 or src.shape[1] != 3 or src.shape != dst.shape:
        raise InputError(f"point sets must both be (N, 3), got {src.shape} and {dst.shape}")
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape != (len(src),) or np.any(w < 0):
        raise InputError("weights must be (N,) and non-negative")
    ok = np.all(np.isfinite(src), axis=1) & np.all(np.isfinite(dst), axis=1) & (w > 0)
    if ok.sum() < 3:
        raise InputError(f"alignment needs at least 3 finite point pairs, got {int(ok.sum())}")
    return src[ok], dst[ok], w[ok] / w[ok].sum()


def _align(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None, with_scale: bool):
    src, dst, w = _check_pairs(src, dst, weights)
    mu_s, mu_d = w @ src, w @ dst
    cs, cd = src - mu_s, dst - mu_d
    var_s = float(w @ np.sum(cs**2, axis=1))
    if var_s < 1e-18 or np.linalg.matrix_rank(cs * np.sqrt(w)[:, None], tol=1e-9) < 2:
        raise InputError("alignment is degenerate: the source points are collinear or coincide")
    rot, _ = Rotation.align_vectors(cd, cs, weights=w)
    R = rot.as_matrix()
    scale = float(w @ np.einsum("ij,ij->i", cd, cs @ R.T)) / var_s if with_scale else 1.0
    return scale, R, mu_d - scale * R @ mu_s


def rigid_transform(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> Pose:
    """Kabsch: the rigid transform minimising ``sum w |dst - (R src + t)|^2``.

    Args:
        src, dst: (N, 3) corresponding points; non-finite rows are ignored.
        weights: (N,) non-negative weights, default all 1.
    Returns:
        Pose with ``dst ≈ R @ src + t``.
    """
    _, R, t = _align(src, dst, weights, with_scale=False)
    return Pose(R, t)


def similarity_transform(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> tuple[float, Pose]:
    """Umeyama: scale s and rigid part minimising ``sum w |dst - (s R src + t)|^2``.

    Returns:
        (s, Pose(R, t)) with ``dst ≈ s * R @ src + t``.
    """
    s, R, t = _align(src, dst, weights, with_scale=True)
    return s, Pose(R, t)
