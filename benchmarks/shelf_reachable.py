"""Which of mvdhpe's Shelf misses the OpenPose candidates could have avoided.

Reconstructs Shelf as ``mvdhpe bench reconstruction --dataset`` does (geometric association,
naive triangulation, true cameras), then for every actor and arm/leg joint takes the frames
where the estimate is more than ``MISS_M`` from the true joint and counts, per frame, the
views holding a candidate of that joint type (left or right, as the detector may swap them)
within ``NEAR_PX`` of the true joint's projection. A joint that fewer than two views saw near
its true place cannot be triangulated there from these candidates.

    python benchmarks/shelf_reachable.py [SHELF_FOLDER]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from mvdhpe.association.geometric import label_frames
from mvdhpe.evaluation.pose_metrics import shelf_from_coco
from mvdhpe.io.shelf import load_shelf_cameras, load_shelf_candidates, load_shelf_detections, load_shelf_gt
from mvdhpe.reconstruction.session import mode_config, reconstruct_detections
from mvdhpe.skeleton import BODY25, SHELF15

MISS_M = 0.12
NEAR_PX = 25.0
JOINTS = ("elbow", "wrist", "knee", "ankle")


def near_views(cams, candidates, frame: int, point: np.ndarray, joint: str) -> int:
    """Views with a left or right ``joint`` candidate within NEAR_PX of ``point``'s (3,) projection."""
    types = [BODY25.index(f"{side}_{joint}") for side in ("left", "right")]
    n = 0
    for cam in cams:
        uv = cam.project(point[None])[0]
        found = np.concatenate([candidates[cam.name][frame].candidates[t][:, :2] for t in types])
        n += bool(len(found)) and bool(np.isfinite(uv).all()) and np.linalg.norm(found - uv, axis=1).min() < NEAR_PX
    return n


def main(root: Path) -> None:
    cams, truth = load_shelf_cameras(root), load_shelf_gt(root)
    det = load_shelf_detections(root, cams)
    est = shelf_from_coco(reconstruct_detections(cams, truth.frames, det, label_frames(det, cams, truth.frames),
                                                 mode_config("naive")))  # fmt: skip
    candidates = {c.name: load_shelf_candidates(root, c) for c in cams}
    print(f"| actor | joint | frames | misses (> {MISS_M * 100:.0f} cm) | misses seen near by 0 / 1 / 2+ views |")
    print("|---|---|---|---|---|")
    for actor in (0, 1, 2):
        for side in ("left", "right"):
            for joint in JOINTS:
                j = SHELF15.index(f"{side}_{joint}")
                frames = misses = 0
                near = np.zeros(3, int)
                for frame in truth.frames:
                    ids, gt = truth.frame(frame)
                    if actor not in ids:
                        continue
                    frames += 1
                    g = gt[list(ids).index(actor), j]
                    _, p = est.frame(frame)
                    err = np.nanmin(np.linalg.norm(p[:, j] - g, axis=1)) if len(p) else np.inf
                    if not err <= MISS_M:
                        misses += 1
                        near[min(near_views(cams, candidates, frame, g, joint), 2)] += 1
                if misses:
                    print(f"| {actor + 1} | {side} {joint} | {frames} | {misses} | {' / '.join(map(str, near))} |")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[2] / "shared/data/shelf")
