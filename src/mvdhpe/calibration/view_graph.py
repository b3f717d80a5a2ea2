"""All cameras in one frame: pairwise poses on a view graph, chained along its strongest edges.

Every camera pair that shares enough matches gets a relative pose; the edge weight is its
inlier count. A maximum spanning tree (SciPy) rooted at the reference camera gives each camera
the chain of most reliable pairs to the reference. Either the pairwise poses are composed
along the chain (:func:`chain_poses`, the paper's way), or only the tree's first edge is used
and every further camera is registered with PnP (OpenCV) against the points triangulated from
the cameras placed before it (:func:`register_incrementally`): one consistent scale and
errors that do not add up along the chain.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree

from ..camera import Camera, Pose
from ..errors import CalibrationError
from ..observations import Observations
from ..triangulation import triangulate_dlt
from .pairwise import PairConfig, RelativePose, relative_pose

log = logging.getLogger(__name__)

PNP_INLIER_PX = 5.0


@dataclass(frozen=True)
class ViewGraph:
    """Pairwise results ``edges[(a, b)]`` (a < b) and the spanning tree's ``parent`` per camera (-1 at the root)."""

    edges: dict[tuple[int, int], RelativePose]
    parent: np.ndarray
    order: np.ndarray  # cameras in breadth-first order from the reference


def build_view_graph(
    obs: Observations, method: str, config: PairConfig | None, rng: np.random.Generator, reference: int = 0,
    skip: frozenset[tuple[int, int]] = frozenset(),
) -> ViewGraph:  # fmt: skip
    """Estimate every pair with enough matches (but the pairs ``skip`` (a, b), a < b) and span the
    cameras from ``reference``.

    Raises:
        CalibrationError: naming the cameras that share no person with the others.
    """
    cfg = config or PairConfig()
    V = len(obs.cameras)
    edges: dict[tuple[int, int], RelativePose] = {}
    for a in range(V):
        for b in range(a + 1, V):
            corr = obs.pair(a, b)
            if len(corr) < cfg.min_matches or (a, b) in skip:
                continue
            f = 0.5 * (obs.cameras[a].color.K[0, 0] + obs.cameras[b].color.K[0, 0])
            try:
                edges[(a, b)] = rel = relative_pose(corr, f, method, cfg, rng)
            except CalibrationError as exc:
                log.warning("%s", exc)
                continue
            log.info("pair %s-%s: %d/%d inliers, %.2f px, rotation gap %.2f deg", obs.cameras[a].name,
                     obs.cameras[b].name, rel.n_inliers, len(corr), rel.sampson_px, rel.rotation_gap_deg)  # fmt: skip
    return span_tree(edges, obs.cameras, reference)


def span_tree(
    edges: dict[tuple[int, int], RelativePose], cameras: list[Camera], reference: int = 0,
    shared: str = "view of any person",
) -> ViewGraph:  # fmt: skip
    """Maximum spanning tree of the pairwise results, rooted at ``reference``.

    Weights are inlier counts, metric pairs (depth in both cameras) before every scale-free one:
    in a mixed rig the cameras without depth hang off the metric core, so the first edge (which
    fixes the scale of :func:`register_incrementally`) is metric wherever the reference has one.

    Raises:
        CalibrationError: naming the cameras the tree cannot reach.
    """
    V = len(cameras)
    weight = np.zeros((V, V))
    bonus = 1 + max((rel.n_inliers for rel in edges.values()), default=0)
    for (a, b), rel in edges.items():
        weight[a, b] = weight[b, a] = max(rel.n_inliers, 1) + (bonus if rel.metric else 0)
    tree = minimum_spanning_tree(-weight)  # negative weights: maximum spanning tree
    sym = (tree + tree.T) != 0
    order, pred = breadth_first_order(sym, reference, directed=False, return_predecessors=True)
    missing = sorted(set(range(V)) - set(order.tolist()))
    if missing:
        names = ", ".join(cameras[v].name for v in missing)
        raise CalibrationError(
            f"camera(s) {names} share no {shared} with camera {cameras[reference].name} "
            "(directly or through other cameras); record people walking where their views overlap"
        )
    parent = np.where(pred < 0, -1, pred)
    parent[reference] = -1
    return ViewGraph(edges, parent, order)


def first_edge_metric(graph: ViewGraph) -> bool:
    """Whether the tree's first edge (the scale of :func:`register_incrementally`) is metric."""
    if len(graph.order) < 2:
        return False
    a, b = int(graph.parent[graph.order[1]]), int(graph.order[1])
    return graph.edges[(min(a, b), max(a, b))].metric


def tree_metric(graph: ViewGraph) -> bool:
    """Whether every edge of the tree is metric (so that :func:`chain_poses` gives metres)."""
    return all(graph.edges[(min(p, v), max(p, v))].metric for v, p in enumerate(graph.parent.tolist()) if p >= 0)


def _relative(graph: ViewGraph, a: int, b: int) -> Pose:
    """Pose of b relative to a (``Xb = R Xa + t``) from the stored edge in either direction."""
    return graph.edges[(a, b)].pose if (a, b) in graph.edges else graph.edges[(b, a)].pose.inverse()


def chain_poses(graph: ViewGraph, n_cameras: int) -> list[Pose]:
    """World-to-camera poses with the reference camera as world, composed along the tree."""
    poses: list[Pose | None] = [None] * n_cameras
    for v in graph.order:
        p = graph.parent[v]
        poses[v] = Pose() if p < 0 else _relative(graph, int(p), int(v)).compose(poses[p])
    return poses  # type: ignore[return-value]


def register_incrementally(graph: ViewGraph, obs: Observations, inlier_px: float = PNP_INLIER_PX) -> list[Pose]:
    """The first tree edge places one camera (its length fixes the scale), later cameras come from PnP
    (RANSAC inliers within ``inlier_px``)."""
    x, _, w, _ = obs.flat()
    V = len(obs.cameras)
    poses: list[Pose | None] = [None] * V
    for v in graph.order:
        p = int(graph.parent[v])
        if p < 0:
            poses[v] = Pose()
            continue
        placed = [c for c in range(V) if poses[c] is not None]
        if len(placed) == 1:
            poses[v] = _relative(graph, p, int(v)).compose(poses[p])
            continue
        P = np.stack([np.hstack([poses[c].R, poses[c].t[:, None]]) for c in placed])
        X = triangulate_dlt(P, x[:, placed], w[:, placed])
        ok = np.isfinite(X).all(axis=1) & (w[:, v] > 0)
        if ok.sum() < 6:
            poses[v] = _relative(graph, p, int(v)).compose(poses[p])
            continue
        tol = inlier_px / obs.cameras[v].color.K[0, 0]
        found, rvec, tvec, _ = cv2.solvePnPRansac(X[ok], x[ok, v], np.eye(3), None, reprojectionError=tol,
                                                  iterationsCount=500)  # fmt: skip
        chained = _relative(graph, p, int(v)).compose(poses[p])
        poses[v] = Pose.from_rvec(rvec.ravel(), tvec.ravel()) if found else chained
    return poses  # type: ignore[return-value]


def cameras_with_poses(cameras: list[Camera], poses: list[Pose]) -> list[Camera]:
    return [c.with_pose(p) for c, p in zip(cameras, poses, strict=True)]
