"""Panoptic readers on the real data (skipped when the shared data folder is absent)."""

import numpy as np

from conftest import shared
from mvdhpe.io.panoptic import find_calibration, find_panoptic_images, load_panoptic_cameras, load_panoptic_poses


def test_band1_calibration_and_poses():
    root = shared("panoptic", "160906_band1")
    cams = load_panoptic_cameras(find_calibration(root))
    types = [c.type for c in cams]
    assert len(cams) == 520 and types.count("kinect-color") == 10 and types.count("hd") == 31
    poses = load_panoptic_poses(root / "hdPose3d_stage1_coco19")
    assert poses.num_frames == 20 and poses.skeleton == "panoptic19" and len(poses.person_ids()) == 3
    # metres: the HD dome has a radius of a few metres
    hd = [c.camera for c in cams if c.type == "hd"]
    assert 2.0 < np.linalg.norm(hd[0].center) < 6.0
    _, joints = poses.frame(int(poses.frames[0]))
    person = joints[0][np.isfinite(joints[0]).all(axis=1)]
    inside = np.mean([cam.color.contains(cam.project(person)).mean() for cam in hd])
    assert inside > 0.8  # the true people project into the HD images


def test_demo_images_and_kinect_colour_subset():
    root = shared("panoptic", "demo")
    images = find_panoptic_images(root)
    assert sorted(images) == ["00_03", "00_06", "00_12", "00_13", "00_23"]
    assert all(len(v) == 5 for v in images.values())
    kinect = load_panoptic_cameras(find_calibration(shared("panoptic", "160906_band1")), types=["kinect-color"])
    assert [c.camera.name for c in kinect] == [f"50_{i:02d}" for i in range(1, 11)]
