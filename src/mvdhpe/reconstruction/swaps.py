"""Left-right swaps of 2D detections, found and undone before triangulation.

A 2D detector sometimes reports a person's left joints as the right ones (mostly when the
person is seen from behind); triangulated as they are, such a view bends every limb. For each
person-frame seen by three views or more, the pair of views that agrees best (as detected)
is the reference: every other view is compared with the pair's skeleton as it is and
mirrored, and mirrored when that fits within ``max_error_px`` (median over joints) and at
least twice as well. A second pass judges every view against all the others' skeleton, with
the first pass's corrections. Of a person seen by two views, the second is mirrored when the
pair agrees that much better so, or, where the images cannot tell (a narrow baseline or a
far person: both ways reproject within ``max_error_px``), when only the mirrored skeleton has
a human build (:func:`build_error` within ``HUMAN_BUILD``, as detected beyond ``NOT_HUMAN``: a
swapped view of two triangulates shoulders and hips metres apart, or on top of each other).
This finds which views disagree with which; a swap is rare, so the larger side is taken as
right (the reference pair itself may have been swapped). On a tie (one of two views) the
person's body decides: of the two ways, the one whose skeleton has its left shoulder and hip
on its left (:func:`mvdhpe.skeleton.body_chirality`; that needs a good nose, so it only
breaks ties).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import InputError
from ..observations import Observations
from ..skeleton import COCO17, COCO17_MIRROR, TYPICAL_WIDTHS, body_chirality
from ..stats import masked_median
from ..triangulation import triangulate_linear

MIN_JOINTS = 3  # joints a view must share with the others' skeleton to be judged
BUILD_JOINTS = ("left_shoulder", "right_shoulder", "left_hip", "right_hip")
HUMAN_BUILD, NOT_HUMAN = 1.5, 2.5  # build errors (factors) of a likely and of an impossible body
BATCH_JOINTS = 200_000  # joints triangulated and projected in one call (tens of MB)


def unswap_views(obs: Observations, max_error_px: float = 20.0, passes: int = 1) -> tuple[Observations, np.ndarray]:
    """Observations with swapped views mirrored back, and which (T, P, V) (frame, person, view) were.

    ``obs.joints`` must hold left and right joints together (e.g. all 17 COCO joints).
    """
    joints = [int(j) for j in obs.joints]
    if any(COCO17_MIRROR[j] not in joints for j in joints):
        raise InputError("undoing swaps needs the left and the right joint of every pair in obs.joints")
    mirror = np.array([joints.index(COCO17_MIRROR[j]) for j in joints])
    P = np.stack([np.hstack([c.pose.R, c.pose.t[:, None]]) for c in obs.cameras])
    seen = obs.weights.sum(axis=-1) > 0  # (T, P, V)
    build = tuple(joints.index(COCO17.index(n)) if COCO17.index(n) in joints else -1 for n in BUILD_JOINTS)
    flip = _disagreeing(obs, P, seen, mirror, max_error_px, passes, build)
    n_flip, n_seen = flip.sum(axis=-1), seen.sum(axis=-1)
    flip ^= (2 * n_flip > n_seen)[..., None] & seen  # most views are the right way round
    tie = (2 * n_flip == n_seen) & (n_flip > 0)
    if tie.any():  # the body decides
        now = _mirrored(obs, flip, mirror)
        full = np.full(seen.shape[:2] + (17, 3), np.nan)
        norm, w = now.normalized.transpose(0, 1, 3, 2, 4), now.weights.transpose(0, 1, 3, 2)
        full[:, :, joints] = triangulate_linear(P, norm, w)
        flip ^= (tie & (body_chirality(full) < 0))[..., None] & seen  # either way: take the likelier
    return _mirrored(obs, flip, mirror), flip


def build_error(X: np.ndarray, build: tuple[int, int, int, int]) -> np.ndarray:
    """(...) How far skeletons X (..., J, 3) are from a human build: the larger factor (>= 1) by which
    their shoulder or hip width over their torso length misses :data:`TYPICAL_WIDTHS`; ``build``: the
    indices of the left and right shoulder and hip in J (NaN when one is -1 or missing)."""
    if min(build) < 0:
        return np.full(X.shape[:-2], np.nan)
    ls, rs, lh, rh = (X[..., j, :] for j in build)
    torso = np.linalg.norm((ls + rs - lh - rh) / 2, axis=-1)
    worst = np.ones(X.shape[:-2])
    for width, typical in zip((ls - rs, lh - rh), TYPICAL_WIDTHS, strict=True):
        with np.errstate(invalid="ignore", divide="ignore"):
            worst = np.fmax(worst, np.exp(np.abs(np.log(np.linalg.norm(width, axis=-1) / (typical * torso)))))
    return np.where(np.isfinite(torso), worst, np.nan)


def _disagreeing(obs: Observations, P, seen: np.ndarray, mirror: np.ndarray, max_error_px: float,
                 passes: int, build: tuple[int, int, int, int]) -> np.ndarray:  # fmt: skip
    """(T, P, V) True at the views that agree with the person's others only when mirrored."""
    flip = np.zeros(seen.shape, bool)
    judged = seen.sum(axis=-1) >= 3  # a view is judged against two others at least
    if judged.any():
        sub = _Views(obs.cameras, P, obs.pixels[judged], obs.normalized[judged], obs.weights[judged])
        e_as, e_mir = sub.view_errors(mirror)
        odd = (e_mir < e_as).any(axis=1)  # a view that fits better mirrored: look closer (few do)
        f = np.zeros(e_as.shape, bool)
        if odd.any():
            sub = sub.rows(odd)
            e_as, e_mir = sub.core_errors(mirror)
            g = (e_mir <= max_error_px) & (e_mir < 0.5 * e_as)  # (R, V)
            for _ in range(passes):
                e_as, e_mir = sub.mirrored(g, mirror).view_errors(mirror)
                change = (e_mir <= max_error_px) & (e_mir < 0.5 * e_as)
                g ^= change
                if not change.any():
                    break
            f[odd] = g
        flip[judged] = f
    pairs = seen.sum(axis=-1) == 2
    if pairs.any():
        sub = _Views(obs.cameras, P, obs.pixels[pairs], obs.normalized[pairs], obs.weights[pairs])
        flip[pairs] = sub.pair_flips(seen[pairs], mirror, max_error_px, build)
    return flip


def _mirrored(obs: Observations, flip: np.ndarray, mirror: np.ndarray) -> Observations:
    """``obs`` with the joints of the flagged (T, P, V) views swapped left for right."""
    if not flip.any():
        return obs

    def swap(a: np.ndarray) -> np.ndarray:
        f = flip.reshape(flip.shape + (1,) * (a.ndim - 3))
        return np.where(f, a[:, :, :, mirror], a)

    return replace(obs, pixels=swap(obs.pixels), normalized=swap(obs.normalized), weights=swap(obs.weights),
                   points=swap(obs.points))  # fmt: skip


@dataclass
class _Views:
    """R person-frames seen by V cameras: pixels and normalised points (R, V, J, 2), weights (R, V, J)."""

    cameras: list
    P: np.ndarray  # (V, 3, 4)
    pixels: np.ndarray
    normalized: np.ndarray
    weights: np.ndarray

    def rows(self, keep: np.ndarray) -> _Views:
        return _Views(self.cameras, self.P, self.pixels[keep], self.normalized[keep], self.weights[keep])

    def mirrored(self, flip: np.ndarray, mirror: np.ndarray) -> _Views:
        f = flip[..., None]
        pick = [np.where(f[..., None], a[:, :, mirror], a) for a in (self.pixels, self.normalized)]
        return _Views(self.cameras, self.P, pick[0], pick[1], np.where(f, self.weights[:, :, mirror], self.weights))

    def triangulate(self, views: list[int]) -> np.ndarray:
        """Joints (R, J, 3) from these views."""
        w = self.weights[:, views]
        return triangulate_linear(self.P[views], self.normalized[:, views].swapaxes(1, 2), w.swapaxes(1, 2))

    def triangulate_sets(self, sets: np.ndarray) -> np.ndarray:
        """Joints (S, R, J, 3) from each of S sets of k views (S, k), in one solve."""
        x = self.normalized[:, sets].transpose(1, 0, 3, 2, 4)  # (S, R, J, k, 2)
        w = self.weights[:, sets].transpose(1, 0, 3, 2)  # (S, R, J, k)
        return triangulate_linear(self.P[sets][:, None, None], x, w)

    def error(self, v: int, X: np.ndarray, idx=slice(None)) -> np.ndarray:
        """Median pixel error (R,) of view v's joints (reordered by ``idx``) against skeletons X (R, J, 3)."""
        return self.fits(v, X, (idx,))[0]

    def fits(self, v: int, X: np.ndarray, orders: tuple) -> list[np.ndarray]:
        """Median pixel errors (..., R) of view v's joints against skeletons X (..., R, J, 3), one per
        joint order of ``orders`` (e.g. as detected and mirrored); inf where under MIN_JOINTS joints compare."""
        proj = self.cameras[v].project(X)
        out = []
        for idx in orders:
            err = np.linalg.norm(proj - self.pixels[:, v][:, idx], axis=-1)
            med, n = masked_median(err, np.isfinite(err) & (self.weights[:, v][:, idx] > 0))
            out.append(np.where(n >= MIN_JOINTS, med, np.inf))
        return out

    def by_rows(self, sets: int) -> list[slice]:
        """Row chunks that keep ``sets`` skeletons per row within :data:`BATCH_JOINTS` joints at once."""
        R, _, J = self.weights.shape
        step = max(1, BATCH_JOINTS // max(1, sets * J))
        return [slice(i, i + step) for i in range(0, R, step)]

    def core_errors(self, mirror: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Errors (R, V) of each view as it is and mirrored against the best-agreeing pair of views
        (the first such pair on a tie).

        The pair's own views get (inf, inf): they are the reference.
        """
        V = self.weights.shape[1]
        pairs = np.array([(a, b) for a in range(V) for b in range(a + 1, V)])  # (S, 2)
        parts = [self.rows(r)._core_errors(pairs, mirror) for r in self.by_rows(len(pairs))]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def _core_errors(self, pairs: np.ndarray, mirror: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        R, V, _ = self.weights.shape
        X = self.triangulate_sets(pairs)  # (S, R, J, 3)
        e = [self.fits(v, X, (slice(None), mirror)) for v in range(V)]
        e_as, e_mir = np.stack([a for a, _ in e], axis=1), np.stack([m for _, m in e], axis=1)  # (S, V, R)
        S = np.arange(len(pairs))
        fit = np.maximum(e_as[S, pairs[:, 0]], e_as[S, pairs[:, 1]])  # (S, R)
        best, r = np.argmin(fit, axis=0), np.arange(R)
        out = []
        for err in (e_as, e_mir):
            pick = err[best, :, r]  # (R, V)
            pick[r, pairs[best, 0]] = pick[r, pairs[best, 1]] = np.inf
            pick[~np.isfinite(fit[best, r])] = np.inf
            out.append(pick)
        return out[0], out[1]

    def pair_flips(self, seen: np.ndarray, mirror: np.ndarray, max_error_px: float,
                   build: tuple[int, int, int, int]) -> np.ndarray:  # fmt: skip
        """(R, V) True at the second view of person-frames seen by two views (``seen`` (R, V)) that
        agree far better with it mirrored, or as well and only so with a human build (which of the
        two is swapped, the body decides later)."""
        out = np.zeros(seen.shape, bool)
        second = seen.shape[1] - 1 - np.argmax(seen[:, ::-1], axis=1)
        first = np.argmax(seen, axis=1)
        for a, b in {(int(x), int(y)) for x, y in zip(first, second, strict=True)}:
            rows = np.flatnonzero((first == a) & (second == b))
            sub, fits, builds = self.rows(rows), [], []
            for m in (False, True):
                one = sub.mirrored(np.isin(np.arange(seen.shape[1]), [b])[None] & m, mirror)
                X = one.triangulate([a, b])
                fits.append(np.maximum(one.error(a, X), one.error(b, X)))
                builds.append(build_error(X, build))
            by_images = fits[1] < 0.5 * fits[0]
            by_build = (fits[0] <= max_error_px) & (builds[1] < HUMAN_BUILD) & (builds[0] > NOT_HUMAN)
            out[rows, b] = (fits[1] <= max_error_px) & (by_images | by_build)
        return out

    def view_errors(self, mirror: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Errors (R, V) of each view as it is and mirrored, against the other views' skeleton."""
        V = self.weights.shape[1]
        others = np.array([[u for u in range(V) if u != v] for v in range(V)])  # (V, V - 1)
        parts = []
        for rows in self.by_rows(V):
            sub = self.rows(rows)
            X = sub.triangulate_sets(others)  # (V, R, J, 3)
            e = [sub.fits(v, X[v], (slice(None), mirror)) for v in range(V)]
            parts.append((np.stack([a for a, _ in e], axis=1), np.stack([m for _, m in e], axis=1)))
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
