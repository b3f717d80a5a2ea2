"""How well the greedy part-affinity grouping turns Shelf's OpenPose candidates into persons.

For every camera and frame, each true person whose projection is mostly inside the image is
looked up among the grouped skeletons by the distance of the shoulder midpoints (< 40 px).
Prints, per camera: visible true persons, found exactly once, split (found more than once),
missed, skeletons that match no true person, and the median shoulder reprojection distance.

    python benchmarks/shelf_grouping.py [SHELF_FOLDER]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from mvdhpe.io.shelf import load_shelf_cameras, load_shelf_detections, load_shelf_gt
from mvdhpe.skeleton import BODY25, SHELF15

RADIUS_PX = 40.0
SHOULDERS = [(SHELF15.index("right_shoulder"), BODY25.index("right_shoulder")),
             (SHELF15.index("left_shoulder"), BODY25.index("left_shoulder"))]  # fmt: skip


def shoulder_mid(x: np.ndarray, a: int, b: int) -> np.ndarray:
    return (x[..., a, :2] + x[..., b, :2]) / 2


def main(root: Path) -> None:
    cams, gt = load_shelf_cameras(root), load_shelf_gt(root)
    t0 = time.perf_counter()
    det = load_shelf_detections(root, cams)
    seconds = time.perf_counter() - t0
    print(f"grouped {len(det.keypoints)} images in {seconds:.1f} s\n")
    print("| camera | visible | found once | split | missed | unmatched skeletons | skeletons | shoulder px (median) |")
    print("|---|---|---|---|---|---|---|---|")
    totals = np.zeros(6, dtype=int)
    all_d = []
    for cam in cams:
        row = np.zeros(6, dtype=int)
        dists = []
        for frame in gt.frames:
            _, joints = gt.frame(frame)
            uv = cam.project(joints)
            persons = [p for p in range(len(joints)) if np.mean(cam.color.contains(uv[p])) > 0.5]
            kp = det.get(cam.name, int(frame))
            d_mid = shoulder_mid(kp, BODY25.index("right_shoulder"), BODY25.index("left_shoulder"))
            used = np.zeros(len(kp), dtype=bool)
            for p in persons:
                close = np.linalg.norm(d_mid - shoulder_mid(uv[p], 8, 9), axis=1) < RADIUS_PX
                used |= close
                row[0] += 1
                row[{0: 3, 1: 1}.get(int(close.sum()), 2)] += 1  # missed / once / split
                for g, b in SHOULDERS:
                    d = np.linalg.norm(kp[:, b, :2] - uv[p, g], axis=1)
                    if np.isfinite(d).any():
                        dists.append(np.nanmin(d))
            row[4] += int((~used).sum())
            row[5] += len(kp)
        # row: visible, once, split, missed, unmatched, skeletons
        print(
            f"| {cam.name} | {row[0]} | {row[1]} | {row[2]} | {row[3]} | {row[4]} | {row[5]} | {np.median(dists):.1f} |"
        )
        totals += row
        all_d += dists
    t = totals
    once = f"{t[1]} ({100 * t[1] / t[0]:.1f} %)"
    print(f"| all | {t[0]} | {once} | {t[2]} | {t[3]} | {t[4]} | {t[5]} | {np.median(all_d):.1f} |")
    print("\nunmatched skeletons include people the Shelf ground truth does not annotate.")


if __name__ == "__main__":
    main(
        Path(sys.argv[1])
        if len(sys.argv) > 1
        else Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "shelf"
    )
