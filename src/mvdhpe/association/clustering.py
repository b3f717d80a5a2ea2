"""Constrained clustering of detections across views (equation 1 of the MVD-HPE paper).

Every detection belongs to one cluster, a cluster holds at most one detection per view
(so at most V members), and the objective is the sum of member-to-centre distances plus
a cost ``open_cost`` per cluster (which lets the number of clusters K be estimated). EM:
the assignment step solves, view by view, the exact one-to-one matching of that view's
detections to the centres (Hungarian), opening a new cluster for a detection farther than
``open_cost`` from every free centre; the update step recomputes the centres as weighted
means (equation 2). Several seeded restarts start from different views' detections; the
lowest objective wins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from .features import Features, distance_matrix, weighted_centres

BIG = 1e6


@dataclass(frozen=True)
class ClusterConfig:
    """Settings of the constrained clustering.

    Attributes:
        open_cost: a detection farther than this from every centre starts a new cluster;
            it is also the objective's cost per cluster.
        restarts: seeded restarts (different initial views).
        iterations: most EM iterations per restart.
    """

    open_cost: float = 2.8
    restarts: int = 4
    iterations: int = 10


def _assign(
    features: Features, views: np.ndarray, centres: Features, open_cost: float, order, pair: np.ndarray
) -> tuple[np.ndarray, float]:
    """One assignment step -> labels (N,) and objective; may open clusters (labels >= len(centres)).

    ``pair`` (N, N): distances between the detections (computed once per frame).
    """
    labels = np.full(len(features), -1)
    n_centres = len(centres)
    cost = 0.0
    extra: list[int] = []
    dist = distance_matrix(features, centres) if n_centres else np.zeros((len(features), 0))
    for v in order:
        idx = np.nonzero(views == v)[0]
        if not len(idx):
            continue
        # columns: existing centres, clusters opened earlier in this step (by the detections in
        # ``extra``), then one new cluster per detection
        d_open = pair[np.ix_(idx, extra)] if extra else np.zeros((len(idx), 0))
        m = np.concatenate([dist[idx], d_open, np.full((len(idx), len(idx)), open_cost)], axis=1)
        m = np.where(np.isfinite(m), m, BIG)
        rows, cols = linear_sum_assignment(m)
        n_before = n_centres + len(extra)  # columns past this are new clusters
        for r, c in zip(rows, cols, strict=True):
            if c < n_before:
                labels[idx[r]] = c
            else:
                labels[idx[r]] = n_centres + len(extra)
                extra.append(idx[r])
            cost += min(m[r, c], open_cost)
    return labels, cost


def constrained_clusters(
    features: Features,
    views: np.ndarray,
    config: ClusterConfig | None = None,
    init: Features | None = None,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Cluster labels (N,) of N detections of views (N,); labels are 0..K-1.

    ``init`` gives starting centres (for example last frame's tracks); cluster k then keeps
    the meaning of centre k where it is still used, and new clusters come after them.
    """
    cfg = config or ClusterConfig()
    rng = rng or np.random.default_rng(0)
    if len(features) == 0:
        return np.zeros(0, int)
    unique_views, counts = np.unique(views, return_counts=True)
    best, best_cost = None, np.inf
    pair = distance_matrix(features, features)
    for r in range(cfg.restarts if init is None else 1):
        order = list(unique_views[np.argsort(-counts, kind="stable")])
        if r > 0:
            rng.shuffle(order)
        if init is not None and len(init):
            centres = init
        else:
            first = np.nonzero(views == order[0])[0]
            centres = features.take(first)
        labels = None
        for _ in range(cfg.iterations):
            new, cost = _assign(features, views, centres, cfg.open_cost, order, pair)
            n = int(new.max()) + 1
            cost += cfg.open_cost * len(np.unique(new))
            if labels is not None and np.array_equal(new, labels):
                break
            labels = new
            centres = _keep_init_slots(weighted_centres(features, labels, n), init)
        if cost < best_cost:
            best, best_cost = labels, cost
    return np.unique(best, return_inverse=True)[1]  # contiguous 0..K-1


def _keep_init_slots(centres: Features, init: Features | None) -> Features:
    """Centres of clusters that lost every member keep their initial value (so tracks survive)."""
    if init is None or not len(init):
        return centres
    k = min(len(init), len(centres))
    empty = centres.weights[:k].sum(axis=1) == 0
    centres.values[:k][empty] = init.values[:k][empty]
    centres.weights[:k][empty] = init.weights[:k][empty]
    return centres
