"""Where a joint is not: inside the image of a view that detects the person but not that joint.

A 2D detector returns the joints it finds inside the image; a joint past the image's edge has
none (score 0). So when a view detects a person but not one of their joints, a 3D position of
that joint that this view would see inside its image is unlikely, and one outside it fits.
This tells apart the two places on a lone joint's ray at its bone length from a neighbour
(:func:`~.body_priors.place_on_rays`) when a person stands at the edge of one camera's image.
A joint hidden behind the body inside the image is also missed; both candidates then lie
inside and this cue tells nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..camera import Camera


@dataclass(frozen=True)
class MissedJoints:
    """Which views detect a person but not a joint.

    Attributes:
        cameras: the V views (world poses).
        weights: (T, K, V, J) detection weight of each joint of each person in each view (0: not detected).
    """

    cameras: Sequence[Camera]
    weights: np.ndarray

    def seen_inside(self, points: np.ndarray, t: np.ndarray, k: np.ndarray, joint: int) -> np.ndarray:
        """(M, C) number of views that detect person (t, k) (M,) but not ``joint`` and would see the
        candidate points (M, C, 3) inside their image (in front of the camera)."""
        M, C = points.shape[:2]
        count = np.zeros((M, C), int)
        for v, cam in enumerate(self.cameras):
            missed = (self.weights[t, k, v] > 0).any(axis=-1) & (self.weights[t, k, v, joint] <= 0)  # (M,)
            if not missed.any():
                continue
            px = cam.project(points[missed].reshape(-1, 3)).reshape(-1, C, 2)
            inside = np.isfinite(px).all(axis=-1) & cam.color.contains(np.nan_to_num(px, nan=-1.0))
            count[missed] += inside
        return count
