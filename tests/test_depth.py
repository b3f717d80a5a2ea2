import numpy as np
import pytest

from mvdhpe.camera import Intrinsics, Pose
from mvdhpe.depth import depth_at, depth_from_mm, depth_to_mm, depth_to_points, register_depth_to_color
from mvdhpe.errors import InputError
from mvdhpe.synth.procedural import KINECT_COLOR, KINECT_DEPTH, KINECT_DEPTH_TO_COLOR


def plane_depth(intr: Intrinsics, z0: float, slope: float) -> np.ndarray:
    """Depth of the plane z = z0 + slope * x seen by ``intr`` (exact, per pixel)."""
    v, u = np.mgrid[: intr.height, : intr.width]
    xn = (u - intr.K[0, 2]) / intr.K[0, 0]
    return (z0 / (1 - slope * xn)).astype(np.float64)


def test_backproject_depth_image_lies_on_plane():
    d = plane_depth(KINECT_DEPTH, 2.0, 0.2)
    pts, px = depth_to_points(d, KINECT_DEPTH, stride=4)
    np.testing.assert_allclose(pts[:, 2], 2.0 + 0.2 * pts[:, 0], atol=1e-9)
    assert len(pts) == len(px) == (576 // 4) * (640 // 4)


def test_registration_of_a_plane_matches_the_plane_seen_from_the_colour_camera():
    d = plane_depth(KINECT_DEPTH, 2.0, 0.0)
    reg = register_depth_to_color(d, KINECT_DEPTH, KINECT_DEPTH_TO_COLOR, KINECT_COLOR)
    assert reg.shape == (720, 1280)
    # the plane z_d = 2 in the colour frame: n . X = c with n, c moved by the extrinsic
    n = KINECT_DEPTH_TO_COLOR.R @ np.array([0, 0, 1.0])
    c = 2.0 + n @ KINECT_DEPTH_TO_COLOR.t
    v, u = np.nonzero(reg > 0)
    rays = KINECT_COLOR.rays(np.column_stack([u, v]).astype(float))
    expected = c / (rays @ n)
    np.testing.assert_allclose(reg[v, u], expected, atol=2e-3)  # within a pixel's footprint


def test_splatting_leaves_no_holes_inside_the_covered_area():
    d = plane_depth(KINECT_DEPTH, 2.0, 0.0)
    holes = register_depth_to_color(d, KINECT_DEPTH, KINECT_DEPTH_TO_COLOR, KINECT_COLOR, splat=False)
    full = register_depth_to_color(d, KINECT_DEPTH, KINECT_DEPTH_TO_COLOR, KINECT_COLOR)
    centre = (slice(200, 520), slice(400, 880))
    assert (full[centre] > 0).all()
    assert (holes[centre] == 0).mean() > 0.2  # plain nearest-pixel mapping has pin holes


def test_z_buffer_keeps_the_nearest_surface():
    intr = Intrinsics(np.array([[100.0, 0, 31.5], [0, 100, 31.5], [0, 0, 1]]), 64, 64)
    d = np.full((64, 64), 3.0)
    d[20:40, 20:40] = 1.0  # a near square in front of a far wall
    shifted = Pose(np.eye(3), [0.2, 0, 0])  # colour camera 20 cm to the side
    reg = register_depth_to_color(d, intr, shifted, intr)
    assert reg.max() == pytest.approx(3.0) and reg[reg > 0].min() == pytest.approx(1.0)
    # the near square covers where it lands; the wall never shows through it
    assert reg[25:35, 45:55] == pytest.approx(1.0)


def test_identity_registration_reproduces_the_image(rng):
    intr = Intrinsics(np.array([[100.0, 0, 31.5], [0, 100, 31.5], [0, 0, 1]]), 64, 48)
    d = rng.uniform(0.5, 4, (48, 64))
    d[rng.random((48, 64)) < 0.1] = 0
    reg = register_depth_to_color(d, intr, Pose(), intr, splat=False)
    np.testing.assert_allclose(reg, d, atol=1e-6)


def test_registration_rejects_wrong_size():
    with pytest.raises(InputError, match="intrinsics"):
        register_depth_to_color(np.ones((10, 10)), KINECT_DEPTH, Pose(), KINECT_COLOR)


def test_depth_at_takes_median_of_valid_window(rng):
    d = np.zeros((20, 20))
    d[5:10, 5:10] = 2.0
    d[7, 7] = 9.0  # a flying pixel
    d[6, 6] = 0.0  # a hole
    out = depth_at(d, np.array([[7.2, 6.8], [15.0, 15.0], [-10.0, 3.0], [np.nan, 1.0]]), radius=2)
    assert out[0] == pytest.approx(2.0)
    assert np.isnan(out[1:]).all()
    assert depth_at(d, np.zeros((3, 4, 2))).shape == (3, 4)


def test_millimetre_conversion_round_trip():
    mm = np.array([[0, 1, 65535], [1234, 500, 3860]], dtype=np.uint16)
    np.testing.assert_array_equal(depth_to_mm(depth_from_mm(mm)), mm)
    assert depth_to_mm(np.array([[np.nan, -1.0, 70.0]])).tolist() == [[0, 0, 0]]
    with pytest.raises(InputError, match="uint16"):
        depth_from_mm(mm.astype(np.float32))


def test_keypoint_depth_without_registration_matches_the_registered_image(rng):
    from mvdhpe.depth import depth_at_color_pixels

    d = plane_depth(KINECT_DEPTH, 2.5, 0.3)
    d[200:260, 300:340] = 1.2  # a box in front of the plane
    d[rng.random(d.shape) < 0.05] = 0.0  # missing readings
    reg = register_depth_to_color(d, KINECT_DEPTH, KINECT_DEPTH_TO_COLOR, KINECT_COLOR)
    px = np.c_[rng.uniform(100, 1180, 300), rng.uniform(60, 660, 300)]
    expected = depth_at(reg, px)
    got = depth_at_color_pixels(d, KINECT_DEPTH, KINECT_DEPTH_TO_COLOR, KINECT_COLOR, px)
    both = np.isfinite(expected) & np.isfinite(got)
    assert np.mean(np.isfinite(expected) == np.isfinite(got)) > 0.97  # the same pixels have a reading
    assert both.sum() > 100
    assert np.median(np.abs(got[both] - expected[both])) < 0.002
    assert np.isnan(depth_at_color_pixels(d, KINECT_DEPTH, KINECT_DEPTH_TO_COLOR, KINECT_COLOR, [[-50.0, 10.0]]))[0]


def test_the_depth_search_bounded_by_the_readings_finds_what_the_whole_range_finds(rng, monkeypatch):
    """The epipolar search covers only the depths this image's readings can have (with a tilted,
    offset depth sensor), and finds the same depth at every pixel as a search over every depth."""
    import mvdhpe.depth as depth

    tilted = Pose.from_rvec(np.array([0.12, -0.08, 0.05]), np.array([-0.06, 0.01, 0.02]))
    d = plane_depth(KINECT_DEPTH, 1.4, 0.2)
    d[150:300, 250:400] = 0.9  # a person in front of a wall
    d[rng.random(d.shape) < 0.05] = 0.0
    px = np.c_[rng.uniform(0, 1280, 600), rng.uniform(0, 720, 600)]
    bounded = depth.depth_at_color_pixels(d, KINECT_DEPTH, tilted, KINECT_COLOR, px)
    assert len(depth._search_depths(d, KINECT_DEPTH, tilted)) < len(depth.SEARCH_DEPTHS)
    assert depth._search_depths(np.zeros_like(d), KINECT_DEPTH, tilted).size == 0  # no readings
    monkeypatch.setattr(depth, "_search_depths", lambda *a: np.asarray(depth.SEARCH_DEPTHS))
    whole = depth.depth_at_color_pixels(d, KINECT_DEPTH, tilted, KINECT_COLOR, px)
    assert np.isfinite(whole).sum() > 200
    np.testing.assert_array_equal(bounded, whole)
