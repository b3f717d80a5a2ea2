"""Essential matrix from normalised correspondences: eight-point, Sampson distance, pose recovery.

Points are undistorted normalised image coordinates (z = 1 plane), the convention is
``xb^T E xa = 0`` with ``Xb = R Xa + t`` and ``E = [t]_x R``.
Reference: Hartley, "In defense of the eight-point algorithm", PAMI 1997; Hartley &
Zisserman, Multiple View Geometry, 2nd ed., sections 9.6 and 11.2.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..errors import InputError


def _hartley_normalisation(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(3, 3) similarity moving (M, 2) points to zero mean and mean distance sqrt(2)."""
    c = w @ x / w.sum()
    d = w @ np.linalg.norm(x - c, axis=1) / w.sum()
    s = np.sqrt(2.0) / max(d, 1e-12)
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def eight_point(xa: np.ndarray, xb: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Normalised (weighted) eight-point essential matrix from (M, 2) matches, M >= 8 -> (3, 3), |E|_F = 1.

    The linear system ``A vec(E) = 0`` is solved by SVD (last right singular vector) in
    Hartley-normalised coordinates; the result is projected onto the essential manifold
    (two equal singular values, the third zero).
    """
    xa, xb = np.asarray(xa, float), np.asarray(xb, float)
    if xa.shape != xb.shape or xa.ndim != 2 or xa.shape[1] != 2 or len(xa) < 8:
        raise InputError(f"eight-point needs two (M, 2) arrays with M >= 8, got {xa.shape} and {xb.shape}")
    w = np.ones(len(xa)) if weights is None else np.asarray(weights, float)
    Ta, Tb = _hartley_normalisation(xa, w), _hartley_normalisation(xb, w)
    ha = np.c_[xa, np.ones(len(xa))] @ Ta.T
    hb = np.c_[xb, np.ones(len(xb))] @ Tb.T
    A = (hb[:, :, None] * ha[:, None, :]).reshape(-1, 9) * np.sqrt(w)[:, None]
    F = np.linalg.svd(A, full_matrices=False)[2][-1].reshape(3, 3)
    E = Tb.T @ F @ Ta
    u, s, vt = np.linalg.svd(E)
    E = u @ np.diag([1.0, 1.0, 0.0]) @ vt
    return E / np.linalg.norm(E)


def algebraic_residual(E: np.ndarray, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """|xb^T E xa| per match (M,), the quantity the eight-point algorithm minimises."""
    ha, hb = np.c_[xa, np.ones(len(xa))], np.c_[xb, np.ones(len(xb))]
    return np.abs(np.einsum("ij,jk,ik->i", hb, E, ha))


def sampson_distance(E: np.ndarray, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """First-order geometric epipolar error (M,) in normalised units (multiply by f for pixels)."""
    ha, hb = np.c_[xa, np.ones(len(xa))], np.c_[xb, np.ones(len(xb))]
    la, lb = hb @ E, ha @ E.T  # epipolar lines in a and in b
    num = np.einsum("ij,ij->i", hb, lb)
    den = la[:, 0] ** 2 + la[:, 1] ** 2 + lb[:, 0] ** 2 + lb[:, 1] ** 2
    return np.abs(num) / np.sqrt(np.maximum(den, 1e-30))


def recover_pose(E: np.ndarray, xa: np.ndarray, xb: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The one of E's four [R|t] decompositions that puts the most points in front of both cameras.

    Returns R (3, 3), unit t (3,) with ``Xb = R Xa + t``, and how many points pass the
    cheirality check (OpenCV ``recoverPose``).
    """
    n, R, t, _ = cv2.recoverPose(E, np.ascontiguousarray(xa, np.float64), np.ascontiguousarray(xb, np.float64),
                                 np.eye(3))  # fmt: skip
    return R, t.ravel() / max(np.linalg.norm(t), 1e-12), int(n)


def ransac_essential(
    xa: np.ndarray, xb: np.ndarray, threshold: float, seed: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """OpenCV's RANSAC five-point essential matrix of (M, 2) normalised matches -> (E, inlier mask (M,)).

    ``threshold`` is in normalised units; duplicate matches are ignored. None when OpenCV
    finds no solution (too few or degenerate matches).
    """
    _, first = np.unique(np.c_[xa, xb].round(9), axis=0, return_index=True)
    keep = np.zeros(len(xa), bool)
    keep[first] = True
    if keep.sum() < 5:
        return None
    cv2.setRNGSeed(seed)
    try:
        E, mask = cv2.findEssentialMat(xa[keep], xb[keep], np.eye(3), cv2.RANSAC, 0.999, threshold)
    except cv2.error:
        return None
    if E is None or E.shape != (3, 3):
        return None
    out = np.zeros(len(xa), bool)
    out[np.flatnonzero(keep)] = mask.ravel().astype(bool)
    return E, out
