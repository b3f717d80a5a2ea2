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


def test_demo_images_become_a_colour_only_session(tmp_path):
    import pytest

    from mvdhpe.errors import DataError
    from mvdhpe.io.panoptic import panoptic_images_session
    from mvdhpe.io.session import load_session

    root = shared("panoptic", "demo")
    session = load_session(panoptic_images_session(root, tmp_path / "s"))
    assert [c.name for c in session.cameras] == ["00_03", "00_06", "00_12", "00_13", "00_23"]
    assert session.frames == (4500, 5514, 6859, 9348, 13007)
    assert not any(c.is_rgbd for c in session.cameras)
    src = root / "00_12" / "00_12_00006859.jpg"
    assert session.color_files["00_12"][6859].read_bytes() == src.read_bytes()  # copied, not re-encoded
    truth = {c.camera.name: c.camera for c in load_panoptic_cameras(find_calibration(root))}
    for cam in session.load_gt_cameras():
        np.testing.assert_allclose(cam.pose.matrix, truth[cam.name].pose.matrix, atol=1e-9)
        np.testing.assert_allclose(session.camera(cam.name).color.K, truth[cam.name].color.K, atol=1e-9)
    with pytest.raises(DataError, match="already holds a session"):
        panoptic_images_session(root, tmp_path / "s")


def test_whole_rgb_chain_on_the_demo_photographs(tmp_path):
    """MoveNet -> RGB association -> RGB-only calibration: the five HD cameras within 1 degree
    (measured 0.46 degrees, 17 mm after similarity alignment) and 60+ of the ~70 visible people found."""
    import pytest

    pytest.importorskip("ai_edge_litert", reason="ai-edge-litert (extra 'detect') is not installed")
    from mvdhpe.bench.detection import bench_panoptic_demo
    from mvdhpe.errors import DataError

    try:
        out = bench_panoptic_demo(shared("panoptic", "demo"), tmp_path)
    except DataError as exc:
        if "MoveNet" in str(exc):
            pytest.skip(str(exc))
        raise
    assert out["camera.rotation_deg_mean"] < 1.0 and out["camera.position_mm_mean"] < 40
    assert 0.85 < out["camera.scale_ratio"] < 1.15  # metric scale from the assumed 1.70 m stature
    assert out["detection.people"] >= 60 and out["poses.person_frames"] >= 15
    assert out["poses.reprojection_px_median"] < 12
    assert len(list((tmp_path / "overlays").glob("*.jpg"))) == 25

    from mvdhpe.pipeline import run

    assert not list((tmp_path / "session").glob("*/keypoints2d.json"))  # detections went to the run folder
    assert len(list((tmp_path / "run" / "trc").glob("person_*.trc"))) >= 3
    again = run(tmp_path / "session", tmp_path / "run")
    assert list(again.stages)[0] == "detect" and all(info["skipped"] for info in again.stages.values())
    assert again.metrics["camera.similarity.rotation_deg_mean"] < 1.0 and "pcp.average" not in again.metrics
