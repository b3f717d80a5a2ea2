"""Offline: each person's joints refined together over the frames, as one skeleton that moves smoothly.

Per frame, a joint that one view sees gets its depth along that view's ray from one depth
pixel, a bone length or its track (:mod:`.body_priors`, :mod:`.track_depth`), each on its own.
Here every person's joints over all frames of a chunk are solved at once, by robust nonlinear
least squares (SciPy ``least_squares``, soft-L1 loss, sparse Jacobian), from:

- each view's 2D detection of each joint (reprojection error over :data:`PIXEL_SIGMA`);
- the person's bone lengths, fixed over the chunk of frames solved (medians,
  :func:`~.body_priors.reference_lengths`), within :data:`BONE_SIGMA_M`;
- smooth motion: each joint's acceleration over three consecutive frame numbers, within
  :data:`ACCELERATION_SIGMA_M` (not across a jump of the whole person, :data:`JUMP_M`: a label
  passed to someone else); both are per frame, set for 30 frames/s;
- the estimate the frame gave on its own, within :data:`PLACED_SIGMA_M` where two views or a
  depth pixel placed the joint, or :data:`GUESSED_SIGMA_M` where a bone length, the track or the
  person's size and the floor did.

A joint hidden from all but one view is thus placed along its ray where its bones and its own
motion before and after agree. Every view with a detection counts, also one the triangulation
left out as too far off: with the robust loss a wrong detection or a fast turn costs its
distance, not its square. This uses later frames: offline only (``ReconstructionConfig.skeleton_fit``);
:mod:`.skeleton_filter` is its causal form.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
from scipy import sparse
from scipy.optimize import least_squares

from ..camera import Camera
from ..skeleton import COCO17_BONE_ENDS
from ..stats import nanmedian

log = logging.getLogger(__name__)

PIXEL_SIGMA = 5.0  # px: a detector's 2D error on a visible joint
MIN_DEPTH_M = 0.1  # a view that the frame's estimate puts behind (or this near) the camera is left out
BONE_SIGMA_M = 0.02  # a bone's length from frame to frame
ACCELERATION_SIGMA_M = 0.02  # second difference of a joint's position, frame to frame (30 frames/s: 18 m/s^2)
PLACED_SIGMA_M = 0.05  # a joint two views or a depth pixel placed
GUESSED_SIGMA_M = 0.15  # a joint one view sees, placed from a bone length, its track or the person's size
#: the median joint moving this far from one frame to the next is no motion but two people under one
#: label (an identity switch of the tracking): the motion term is not applied across it
JUMP_M = 0.4
MAX_EVALUATIONS = 30  # the solver's steps (each with at most LSMR_ITERATIONS of its inner linear solver)
LSMR_ITERATIONS = 100


def fit_skeletons(
    joints: np.ndarray, frames: np.ndarray, cameras: Sequence[Camera], normalized: np.ndarray, weights: np.ndarray,
    lengths: np.ndarray, guessed: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Joints (T, K, 17, 3) of frame numbers ``frames`` (T,), refined per person; NaN ones stay NaN,
    and a person with fewer than two placed joints stays as it is.

    ``normalized`` (T, K, 17, V, 2) undistorted detections and ``weights`` (T, K, 17, V) (0:
    unseen) in the ``cameras``; ``lengths`` (K, B) each person's bone lengths
    (:data:`~mvdhpe.skeleton.COCO17_BONES`, NaN: unknown); ``guessed`` (T, K, 17): joints
    held loosely (:data:`GUESSED_SIGMA_M`).
    """
    out = joints.copy()
    for k in range(joints.shape[1]):
        if np.isfinite(joints[:, k]).all(-1).sum() >= 2:
            problem = _Problem(joints[:, k], frames, cameras, normalized[:, k], weights[:, k], lengths[k],
                               guessed[:, k])  # fmt: skip
            out[:, k] = problem.solve(joints[:, k])
    return out


class _Problem:
    """The residuals of one person's n placed joints (of T x 17; 3n unknowns) and their sparse Jacobian."""

    def __init__(self, joints, frames, cameras, normalized, weights, lengths, guessed):  # noqa: D107
        ok = np.isfinite(joints).all(-1)  # (T, J)
        index = np.full(ok.shape, -1)
        index[ok] = np.arange(ok.sum())
        self.n = int(ok.sum())
        self.x0 = joints[ok].reshape(-1)
        self.R = np.stack([c.pose.R for c in cameras])
        self.tr = np.stack([c.pose.t for c in cameras])
        self._views(joints, ok, index, cameras, normalized, weights)
        # bones: (t, bone) with both ends placed and a known length
        ends = COCO17_BONE_ENDS
        t, b = np.nonzero(ok[:, ends[:, 0]] & ok[:, ends[:, 1]] & np.isfinite(lengths)[None])
        self.b_a, self.b_b, self.b_len = index[t, ends[b, 0]], index[t, ends[b, 1]], lengths[b]
        self.acc = self._acceleration_matrix(joints, frames, ok, index)
        self.anchor_scale = 1.0 / np.where(guessed, GUESSED_SIGMA_M, PLACED_SIGMA_M)[ok]

    def _views(self, joints, ok, index, cameras, normalized, weights) -> None:
        """The reprojection terms: every (t, j, v) seen, placed, and in front of view v."""
        t, j, v = np.nonzero((weights > 0) & ok[..., None] & np.isfinite(normalized).all(-1))
        front = np.einsum("mi,mi->m", self.R[v, 2], joints[t, j]) + self.tr[v, 2] > MIN_DEPTH_M
        t, j, v = t[front], j[front], v[front]
        self.p_var, self.p_view = index[t, j], v
        self.p_obs = normalized[t, j, v]
        f = np.array([[c.color.K[0, 0], c.color.K[1, 1]] for c in cameras])  # (V, 2)
        self.p_scale = f[v] * np.sqrt(weights[t, j, v])[:, None] / PIXEL_SIGMA  # (M, 2)

    def _acceleration_matrix(self, joints, frames, ok, index) -> sparse.csr_matrix:
        """(3m, 3n) second differences of every joint placed in three consecutive frames, the person
        not jumping in between, over :data:`ACCELERATION_SIGMA_M`."""
        with np.errstate(invalid="ignore"):
            step = nanmedian(np.linalg.norm(np.diff(joints, axis=0), axis=-1), axis=1)  # (T - 1,)
        steady = (~(step > JUMP_M) & (np.diff(frames) == 1))[:, None]
        t, j = np.nonzero(ok[:-2] & ok[1:-1] & ok[2:] & steady[:-1] & steady[1:])
        cols = np.stack([index[t, j], index[t + 1, j], index[t + 2, j]], axis=1).reshape(-1)
        m = len(t)
        A = sparse.csr_matrix((np.tile([1.0, -2.0, 1.0], m), (np.repeat(np.arange(m), 3), cols)), shape=(m, self.n))
        return sparse.kron(A, sparse.eye(3), format="csr") / ACCELERATION_SIGMA_M

    def _camera_points(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each observation's rotation (M, 3, 3) and its joint in that camera's frame (M, 3)."""
        R = self.R[self.p_view]
        return R, np.einsum("mij,mj->mi", R, X[self.p_var]) + self.tr[self.p_view]

    def residuals(self, x: np.ndarray) -> np.ndarray:
        X = x.reshape(-1, 3)
        _, Xc = self._camera_points(X)
        z = np.maximum(Xc[:, 2:3], 1e-3)
        proj = (Xc[:, :2] / z - self.p_obs) * self.p_scale
        bone = (np.linalg.norm(X[self.b_a] - X[self.b_b], axis=1) - self.b_len) / BONE_SIGMA_M
        anchor = (x - self.x0) * np.repeat(self.anchor_scale, 3)
        return np.concatenate([proj.reshape(-1), bone, self.acc @ x, anchor])

    def jacobian(self, x: np.ndarray) -> sparse.csr_matrix:
        X = x.reshape(-1, 3)
        R, Xc = self._camera_points(X)
        front = Xc[:, 2] > 1e-3  # behind, the residual's depth is held at 1 mm: no derivative along it
        z = np.maximum(Xc[:, 2], 1e-3)
        uv = Xc[:, :2] / z[:, None]
        d = (R[:, :2] - (uv * front[:, None])[:, :, None] * R[:, 2:3]) / z[:, None, None] * self.p_scale[:, :, None]
        m = len(self.p_var)
        rows = np.repeat(np.arange(2 * m), 3)
        cols = (3 * self.p_var[:, None, None] + np.arange(3)[None, None, :]).repeat(2, axis=1).reshape(-1)
        proj = sparse.csr_matrix((d.reshape(-1), (rows, cols)), shape=(2 * m, 3 * self.n))
        e = X[self.b_a] - X[self.b_b]
        e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-9) * BONE_SIGMA_M
        nb = len(self.b_a)
        cols = np.concatenate([3 * self.b_a[:, None] + np.arange(3), 3 * self.b_b[:, None] + np.arange(3)], axis=1)
        bone = sparse.csr_matrix((np.concatenate([e, -e], axis=1).reshape(-1), (np.repeat(np.arange(nb), 6),
                                  cols.reshape(-1))), shape=(nb, 3 * self.n))  # fmt: skip
        anchor = sparse.diags(np.repeat(self.anchor_scale, 3))
        return sparse.vstack([proj, bone, self.acc, anchor], format="csr")

    def solve(self, joints: np.ndarray) -> np.ndarray:
        """The person's joints (T, 17, 3) with the placed ones solved together (see the module)."""
        inner = {"maxiter": LSMR_ITERATIONS}
        res = least_squares(self.residuals, self.x0, jac=self.jacobian, method="trf", loss="soft_l1",
                            tr_solver="lsmr", tr_options=inner, max_nfev=MAX_EVALUATIONS)  # fmt: skip
        out = joints.copy()
        out[np.isfinite(joints).all(-1)] = res.x.reshape(-1, 3)
        if log.isEnabledFor(logging.DEBUG):
            start = np.sum(np.sqrt(1.0 + self.residuals(self.x0) ** 2) - 1.0)  # the soft-L1 cost, as res.cost
            log.debug("skeleton fit: cost %.1f -> %.1f in %d evaluations", start, res.cost, res.nfev)
        return out
