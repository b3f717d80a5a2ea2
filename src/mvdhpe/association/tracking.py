"""Person ids stable over time.

Each frame is clustered across views on its own (constrained clustering, equation 1).
Then each cluster is given a track, one to one (Hungarian): the cost is the distance
between the cluster's centre and the track's centre minus ``vote_bonus`` times the share
of the cluster's detections whose box overlaps (IoU >= ``iou``) a box of that track in the
same view in the previous frame. A cluster farther than ``gate`` from every track, and not
mostly followed in 2D, starts a new track. Track centres carry each person's descriptor
from frame to frame (a running blend); a track unseen for ``max_age`` frames ends, so
people can leave and enter.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from .clustering import ClusterConfig, constrained_clusters
from .features import Features, distance_matrix, weighted_centres


@dataclass(frozen=True)
class TrackerConfig:
    """Attributes:
    max_age: frames a track survives without detections (then its id is retired).
    blend: weight of the new frame in a track's centre (the rest is its history).
    gate: a cluster continues a track only when their descriptors are closer than this
        (or when most of its detections were followed in 2D from that track).
    iou: box overlap that links a detection to one of the previous frame's in the same view.
    vote_bonus: how much a cluster's detections followed in 2D from a track pull it to that track.
    cluster: settings of the per-frame clustering.
    """

    max_age: int = 30
    blend: float = 0.3
    gate: float = 2.0
    iou: float = 0.3
    vote_bonus: float = 1.0
    cluster: ClusterConfig = field(default_factory=ClusterConfig)


class Tracker:
    """Feeds frames of detections and returns their track ids."""

    def __init__(self, config: TrackerConfig | None = None, rng: np.random.Generator | None = None):
        self.config = config or TrackerConfig()
        self.rng = rng or np.random.default_rng(0)
        self.centres: Features | None = None
        self.ids: list[int] = []
        self.age: list[int] = []
        self.next_id = 0
        self.previous: tuple | None = None  # last frame's views, boxes and track ids

    def step(self, features: Features, views: np.ndarray, boxes: np.ndarray | None = None) -> np.ndarray:
        """Track ids (N,) of one frame's detections: descriptors, views (N,) and boxes (N, 4+)."""
        if len(features) == 0:
            self._age(np.zeros(len(self.ids), bool))
            self.previous = None
            return np.zeros(0, int)
        clusters = constrained_clusters(features, views, self.config.cluster, rng=self.rng)
        n = int(clusters.max()) + 1
        centres = weighted_centres(features, clusters, n)
        match = self._match(centres, clusters, self._follow_in_2d(views, boxes))
        tracks = np.array([match[c] if c in match else self._new_track(centres.take([c])) for c in range(n)])
        labels = tracks[clusters]
        self._refresh(features, labels)
        ids = np.array([self.ids[t] for t in labels], int)
        self.previous = (views.copy(), None if boxes is None else np.asarray(boxes)[:, :4].copy(), ids)
        self._age(np.isin(np.arange(len(self.ids)), labels))
        return ids

    def _follow_in_2d(self, views: np.ndarray, boxes) -> np.ndarray:
        """Per detection the index of the track whose box it overlaps in its view last frame (-1: none)."""
        labels = np.full(len(views), -1)
        if boxes is None or self.previous is None or self.previous[1] is None:
            return labels
        p_views, p_boxes, p_ids = self.previous
        index = {tid: k for k, tid in enumerate(self.ids)}
        for v in np.unique(views):
            cur, old = np.nonzero(views == v)[0], np.nonzero(p_views == v)[0]
            if not len(old):
                continue
            iou = box_iou(np.asarray(boxes)[cur, :4], p_boxes[old])
            rows, cols = linear_sum_assignment(-iou)
            for r, c in zip(rows, cols, strict=True):
                track = index.get(int(p_ids[old[c]]))
                if iou[r, c] >= self.config.iou and track is not None:
                    labels[cur[r]] = track
        return labels

    def _match(self, centres: Features, clusters: np.ndarray, followed: np.ndarray) -> dict[int, int]:
        """Cluster -> track index, one to one (see the module docstring)."""
        if self.centres is None or not len(self.ids):
            return {}
        dist = distance_matrix(centres, self.centres)
        votes = np.zeros_like(dist)
        for c in range(len(centres)):
            members = followed[clusters == c]
            np.add.at(votes[c], members[members >= 0], 1.0 / len(members))
        cost = np.where(np.isfinite(dist), dist, 1e6) - self.config.vote_bonus * votes
        rows, cols = linear_sum_assignment(cost)
        ok = (dist[rows, cols] < self.config.gate) | (votes[rows, cols] >= 0.5)
        return {int(r): int(c) for r, c, keep in zip(rows, cols, ok, strict=True) if keep}

    def _refresh(self, features: Features, labels: np.ndarray) -> None:
        centres = weighted_centres(features, labels, len(self.ids))
        for t in np.unique(labels):
            self._update(int(t), centres.take([t]))

    def _new_track(self, centre: Features) -> int:
        """Start a track; returns its index."""
        self.centres = centre if self.centres is None else Features.concat([self.centres, centre], centre.layout)
        self.ids.append(self.next_id)
        self.age.append(0)
        self.next_id += 1
        return len(self.ids) - 1

    def _update(self, t: int, new: Features) -> None:
        a = self.config.blend
        for k, block in enumerate(new.layout.blocks):
            w_new = new.weights[0, k]
            if w_new <= 0:
                continue
            sl = slice(block.start, block.stop)
            old_w = self.centres.weights[t, k]
            old = self.centres.values[t, sl]
            self.centres.values[t, sl] = new.values[0, sl] if old_w <= 0 else (1 - a) * old + a * new.values[0, sl]
            self.centres.weights[t, k] = max(old_w, w_new)

    def _age(self, seen: np.ndarray) -> None:
        self.age = [0 if s else a + 1 for a, s in zip(self.age, seen, strict=True)]
        keep = np.array([a <= self.config.max_age for a in self.age], bool)
        if self.centres is not None and not keep.all():
            self.centres = self.centres.take(np.nonzero(keep)[0])
            self.ids = [i for i, k in zip(self.ids, keep, strict=True) if k]
            self.age = [a for a, k in zip(self.age, keep, strict=True) if k]


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection over union (Na, Nb) of boxes (Na, 4) and (Nb, 4) as x0, y0, x1, y1 (NaN boxes: 0)."""
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:4], b[None, :, 2:4])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=-1)
    area_a = np.prod(np.clip(a[:, 2:4] - a[:, :2], 0, None), axis=-1)
    area_b = np.prod(np.clip(b[:, 2:4] - b[:, :2], 0, None), axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = inter / (area_a[:, None] + area_b[None, :] - inter)
    return np.nan_to_num(iou, nan=0.0)
