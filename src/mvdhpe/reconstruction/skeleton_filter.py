"""Causal skeleton fit: each frame's people solved from that frame and the two frames before.

The causal form of :mod:`.skeleton_fit` (``ReconstructionConfig(skeleton_fit=True,
track_causal=True)``, and live streams). Frame by frame, each person's 17 joints are solved at
once by robust least squares (soft-L1 loss) from the same terms as the offline fit, without its
acceleration over later frames:

- each view's 2D detection of each joint, over :data:`~.skeleton_fit.PIXEL_SIGMA`;
- the person's bone lengths, within :data:`~.skeleton_fit.BONE_SIGMA_M`;
- the estimate the frame gave on its own (:data:`~.skeleton_fit.PLACED_SIGMA_M` or
  :data:`~.skeleton_fit.GUESSED_SIGMA_M`);
- where the two frames before, as this filter gave them, carry the joint at constant velocity
  (or the one frame before holds it), within :data:`PREDICTION_SIGMA_M`; not for a person whose
  median joint lies :data:`~.skeleton_fit.JUMP_M` off that (a label passed to someone else).

A joint one view sees thus sits on its ray where its bones to the joints the other views place
agree, instead of at one depth pixel or one bone's crossing. The problems are small (51
unknowns a person) and many (one per person and frame), so they are solved together by a
batched Levenberg-Marquardt iteration (normal equations per person, NumPy) rather than one
SciPy call each, which cost 100 ms a frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..camera import Camera
from ..skeleton import COCO17_BONE_ENDS
from ..stats import nanmedian
from .skeleton_fit import BONE_SIGMA_M, GUESSED_SIGMA_M, JUMP_M, MIN_DEPTH_M, PIXEL_SIGMA, PLACED_SIGMA_M

#: A joint's distance from where the frames before carry it. Two cameras, mocap classroom pairs 0+1 and
#: 0+3 (true cameras): 0.05 m gives 94.8 / 83.8 % PCP, 0.1 m 95.5 / 83.8 %, 0.2 m 83.5 % on 0+3, no
#: such term 83.5 % (without the filter 95.3 / 80.4 %).
PREDICTION_SIGMA_M = 0.1
ITERATIONS = 10  # Levenberg-Marquardt steps per frame, at most
CONVERGED_M = 1e-4  # ... a person's ended when none of their joints moves farther in one
DAMPING = 1e-3  # the first step's damping, relative to the normal equations' diagonal


def filter_skeletons(
    joints: np.ndarray, frames: np.ndarray, cameras: Sequence[Camera], normalized: np.ndarray, weights: np.ndarray,
    lengths: np.ndarray, guessed: np.ndarray, before: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """Joints (T, K, 17, 3) of frame numbers ``frames`` (T,), solved frame by frame (see the module); NaN
    ones stay NaN.

    Arguments as :func:`~.skeleton_fit.fit_skeletons`; ``before`` (2, K, 17, 3): the people's joints in
    frames ``frames[0] - 2`` and ``frames[0] - 1`` (NaN: unknown), as an earlier call gave them.
    """
    out = joints.copy()
    K = joints.shape[1]
    last = np.full((2, K, 17, 3), np.nan) if before is None else np.asarray(before, float).copy()
    last_frames = np.array([frames[0] - 2, frames[0] - 1]) if len(frames) else np.zeros(2, int)
    for t, f in enumerate(frames):
        k = np.isfinite(joints[t]).all(-1).any(-1)  # (K,) the people of this frame
        if k.any():
            prior = carried(last[:, k], f - last_frames, joints[t, k])
            out[t, k] = FrameTerms(joints[t, k], cameras, normalized[t, k], weights[t, k], lengths[k], guessed[t, k],
                                   prior).solve()  # fmt: skip
        last, last_frames = np.stack([last[1], out[t]]), np.array([last_frames[1], f])
    return out


def carried(last: np.ndarray, ago: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Where joints (K, 17, 3) would be from the two frames ``last`` (2, K, 17, 3) taken ``ago`` (2,) frames
    before: at constant velocity when those are the two frames just before, else held from the one frame
    before; NaN where neither tells, or for a person whose median joint lies :data:`JUMP_M` off it."""
    held = last[1] if ago[1] == 1 else np.full_like(joints, np.nan)
    moving = 2 * last[1] - last[0] if tuple(ago) == (2, 1) else held
    moving = np.where(np.isfinite(moving), moving, held)
    with np.errstate(invalid="ignore"):
        off = nanmedian(np.linalg.norm(joints - moving, axis=-1), axis=1)  # (K,)
    return np.where((off > JUMP_M)[:, None, None], np.nan, moving)


class FrameTerms:
    """The residuals of one frame's people (K, 17 joints) and their batched Levenberg-Marquardt solve.

    ``joints`` (K, 17, 3) the frame's own estimate (NaN: unplaced, kept so), ``normalized`` (K, 17, V, 2)
    and ``weights`` (K, 17, V) the views' detections, ``lengths`` (K, B) bone lengths, ``guessed``
    (K, 17) joints held loosely, ``prior`` (K, 17, 3) where the frames before carry them (NaN: nowhere).
    """

    def __init__(self, joints, cameras, normalized, weights, lengths, guessed, prior):  # noqa: D107
        self.ok = np.isfinite(joints).all(-1)  # (K, 17)
        self.x0 = np.where(self.ok[..., None], joints, 0.0)
        self.R = np.stack([c.pose.R for c in cameras])
        self.tr = np.stack([c.pose.t for c in cameras])
        k, j, v = np.nonzero((weights > 0) & self.ok[..., None] & np.isfinite(normalized).all(-1))
        front = np.einsum("mi,mi->m", self.R[v, 2], self.x0[k, j]) + self.tr[v, 2] > MIN_DEPTH_M
        self.pk, self.pj, self.pv = k[front], j[front], v[front]
        self.p_obs = normalized[self.pk, self.pj, self.pv]
        f = np.array([[c.color.K[0, 0], c.color.K[1, 1]] for c in cameras])  # (V, 2)
        self.p_scale = f[self.pv] * np.sqrt(weights[self.pk, self.pj, self.pv])[:, None] / PIXEL_SIGMA
        ends = COCO17_BONE_ENDS
        k, b = np.nonzero(self.ok[:, ends[:, 0]] & self.ok[:, ends[:, 1]] & np.isfinite(lengths))
        self.bk, self.ba, self.bb, self.b_len = k, ends[b, 0], ends[b, 1], lengths[k, b]
        self.anchor = np.where(guessed, 1.0 / GUESSED_SIGMA_M, 1.0 / PLACED_SIGMA_M) * self.ok  # (K, 17)
        self.has_prior = self.ok & np.isfinite(prior).all(-1)
        self.prior = np.where(self.has_prior[..., None], prior, 0.0)

    def residuals(self, X: np.ndarray) -> tuple[np.ndarray, ...]:
        """The scaled residuals at joints X (K, 17, 3): reprojection (M, 2), bones (N,), anchor and prior
        (K, 17, 3) each (zero where they do not apply)."""
        Xc = np.einsum("mij,mj->mi", self.R[self.pv], X[self.pk, self.pj]) + self.tr[self.pv]
        proj = (Xc[:, :2] / np.maximum(Xc[:, 2:3], 1e-3) - self.p_obs) * self.p_scale
        bone = (np.linalg.norm(X[self.bk, self.ba] - X[self.bk, self.bb], axis=1) - self.b_len) / BONE_SIGMA_M
        anchor = (X - self.x0) * self.anchor[..., None]
        prior = (X - self.prior) * self.has_prior[..., None] / PREDICTION_SIGMA_M
        return proj, bone, anchor, prior

    def cost(self, X: np.ndarray) -> np.ndarray:
        """(K,) each person's soft-L1 cost at joints X (K, 17, 3): sum of 2 (sqrt(1 + r^2) - 1) / 2."""
        proj, bone, anchor, prior = self.residuals(X)
        out = np.zeros(len(X))
        np.add.at(out, self.pk, _soft_l1(proj).sum(axis=1))
        np.add.at(out, self.bk, _soft_l1(bone))
        return out + _soft_l1(anchor).sum(axis=(1, 2)) + _soft_l1(prior).sum(axis=(1, 2))

    def normal_equations(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gauss-Newton normal equations of the robust cost at X (K, 17, 3), residuals reweighted by the
        soft-L1 loss: H (K, 51, 51) and gradient g (K, 51)."""
        K = len(X)
        H, g = np.zeros((K, 17, 17, 3, 3)), np.zeros((K, 17, 3))  # blocks of joint pairs, of joints
        proj, bone, anchor, prior = self.residuals(X)
        J = self._view_jacobians(X)  # (M, 2, 3)
        w = _weight(proj)  # (M, 2)
        np.add.at(H, (self.pk, self.pj, self.pj), np.einsum("mri,mr,mrj->mij", J, w, J))
        np.add.at(g, (self.pk, self.pj), np.einsum("mri,mr->mi", J, w * proj))
        d = X[self.bk, self.ba] - X[self.bk, self.bb]
        e = d / (np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9) * BONE_SIGMA_M)  # d bone / d X_a
        wb = _weight(bone)
        ee = wb[:, None, None] * e[:, :, None] * e[:, None, :]
        for a, b, sign in ((self.ba, self.ba, 1), (self.bb, self.bb, 1), (self.ba, self.bb, -1),
                           (self.bb, self.ba, -1)):  # fmt: skip
            np.add.at(H, (self.bk, a, b), sign * ee)
        np.add.at(g, (self.bk, self.ba), (wb * bone)[:, None] * e)
        np.add.at(g, (self.bk, self.bb), -(wb * bone)[:, None] * e)
        diagonal = np.arange(17)
        for r, s in ((anchor, self.anchor), (prior, self.has_prior / PREDICTION_SIGMA_M)):
            wr = _weight(r)  # (K, 17, 3)
            H[:, diagonal, diagonal] += (wr * s[..., None] ** 2)[..., None] * np.eye(3)
            g += wr * r * s[..., None]
        H[:, diagonal, diagonal] += (~self.ok)[..., None, None] * np.eye(3)  # unplaced joints stay
        return H.transpose(0, 1, 3, 2, 4).reshape(K, 51, 51), g.reshape(K, 51)

    def _view_jacobians(self, X: np.ndarray) -> np.ndarray:
        """(M, 2, 3) derivatives of each reprojection residual by its joint."""
        R = self.R[self.pv]
        Xc = np.einsum("mij,mj->mi", R, X[self.pk, self.pj]) + self.tr[self.pv]
        z = np.maximum(Xc[:, 2], 1e-3)  # behind, the residual's depth is held at 1 mm: no derivative along it
        uv = Xc[:, :2] / z[:, None] * (Xc[:, 2:3] > 1e-3)
        return (R[:, :2] - uv[:, :, None] * R[:, 2:3]) / z[:, None, None] * self.p_scale[:, :, None]

    def solve(self) -> np.ndarray:
        """The people's joints (K, 17, 3) after at most :data:`ITERATIONS` steps towards the minimum of
        :meth:`cost` (NaN where unplaced). Each person stops on their own, once a step moves no joint
        :data:`CONVERGED_M`, so that a person's result does not depend on who else is in the frame.
        With clean detections the steps end within millimetres of the minimum; where many detections
        are far off (tens of pixels), the reweighted steps shrink slowly and may end centimetres short."""
        X = self.x0.copy()
        cost = self.cost(X)
        lam = np.full(len(X), DAMPING)
        active = np.ones(len(X), bool)
        for _ in range(ITERATIONS):
            H, g = self.normal_equations(X)
            diag = np.einsum("kii->ki", H)
            step = np.linalg.solve(H + lam[:, None, None] * diag[:, :, None] * np.eye(51), -g[..., None])[..., 0]
            trial = X + step.reshape(X.shape)
            new = self.cost(trial)
            better = active & (new < cost)
            X[better], cost[better] = trial[better], new[better]
            lam = np.where(better, lam / 3, lam * 10)
            active &= ~(better & (np.abs(step).max(axis=1) < CONVERGED_M))
            if not active.any():
                break
        return np.where(self.ok[..., None], X, np.nan)


def _soft_l1(r: np.ndarray) -> np.ndarray:
    return np.sqrt(1.0 + r**2) - 1.0


def _weight(r: np.ndarray) -> np.ndarray:
    """The soft-L1 loss's weight of each residual in the normal equations: rho'(r^2) = 1 / sqrt(1 + r^2)."""
    return 1.0 / np.sqrt(1.0 + r**2)
