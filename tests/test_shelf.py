"""Shelf reader on the real data (skipped when the shared data folder is absent)."""

import numpy as np
import pytest

from conftest import shared
from mvdhpe.io.shelf import load_shelf_cameras, load_shelf_detections, load_shelf_gt
from mvdhpe.skeleton import BODY25, SHELF15


@pytest.fixture(scope="module")
def shelf():
    root = shared("shelf")
    return root, load_shelf_cameras(root), load_shelf_gt(root)


@pytest.fixture(scope="module")
def detections(shelf):
    root, cams, _ = shelf
    return load_shelf_detections(root, cams)


def visible_gt(cam, joints):
    """True persons whose projection is mostly inside the image."""
    uv = cam.project(joints)
    return [p for p in range(len(joints)) if np.mean(cam.color.contains(uv[p])) > 0.5], uv


def test_cameras_and_ground_truth(shelf):
    _, cams, gt = shelf
    assert [c.name for c in cams] == ["0", "1", "2", "3", "4"]
    assert cams[0].color.size == (1032, 776)
    assert gt.num_frames == 301 and gt.frames[0] == 300 and gt.frames[-1] == 600
    assert gt.skeleton == "shelf15" and gt.person_ids().tolist() == [0, 1, 2, 3]
    # statures of the actors are plausible (head top above ankles)
    height = gt.joints[..., SHELF15.index("head_top"), 2] - gt.joints[..., SHELF15.index("right_ankle"), 2]
    assert 1.4 < np.nanmedian(height) < 2.0


def test_ground_truth_projects_onto_grouped_detections(shelf, detections):
    _, cams, gt = shelf
    dists = []
    pairs = ((SHELF15.index("right_shoulder"), BODY25.index("right_shoulder")),
             (SHELF15.index("left_shoulder"), BODY25.index("left_shoulder")))  # fmt: skip
    for cam in cams:
        for frame in gt.frames:
            _, joints = gt.frame(frame)
            persons, uv = visible_gt(cam, joints)
            det = detections.get(cam.name, int(frame))
            for p in persons:
                for g, b in pairs:
                    d = np.linalg.norm(det[:, b, :2] - uv[p, g], axis=1)
                    if np.isfinite(d).any():
                        dists.append(np.nanmin(d))
    assert len(dists) > 2000
    assert np.median(dists) < 20.0


def test_grouping_gives_one_skeleton_per_visible_person(shelf, detections):
    _, cams, gt = shelf
    one = total = 0
    for cam in cams:
        for frame in gt.frames:
            _, joints = gt.frame(frame)
            persons, uv = visible_gt(cam, joints)
            det = detections.get(cam.name, int(frame))
            neck = (det[:, BODY25.index("right_shoulder"), :2] + det[:, BODY25.index("left_shoulder"), :2]) / 2
            for p in persons:
                gt_neck = (uv[p, 8] + uv[p, 9]) / 2
                total += 1
                one += int(np.sum(np.linalg.norm(neck - gt_neck, axis=1) < 40) == 1)
    assert one / total > 0.8
