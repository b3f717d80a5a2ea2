import numpy as np
import pytest

from mvdhpe.camera import Camera, Intrinsics, Pose
from mvdhpe.errors import DataError
from mvdhpe.io.calibration import dumps_calibration, load_calibration, load_metadata, save_calibration

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib


def rgb_camera(rng):
    K = np.array([[1000.0, 0, 960.5], [0, 1001.0, 540.25], [0, 0, 1]])
    return Camera("gopro", Intrinsics(K, 1920, 1080, np.array([-0.1, 0.02, 1e-4, -2e-4])),
                  Pose.from_rvec(rng.normal(size=3), rng.normal(size=3)))  # fmt: skip


def test_round_trip_is_exact(tmp_path, rig, rng):
    cams = [*rig, rgb_camera(rng)]
    path = save_calibration(tmp_path / "calibration.toml", cams, {"error": 0.42})
    loaded = load_calibration(path)
    assert loaded == cams
    assert dumps_calibration(loaded, {"error": 0.42}) == path.read_text()
    assert load_metadata(path)["error"] == 0.42


def test_layout_matches_aniposelib_and_pose2sim(tmp_path, rig):
    doc = tomllib.loads(dumps_calibration(rig))
    cam = doc["cam_0"]
    assert cam["name"] == "kinect_0"
    assert cam["size"] == [1280, 720]
    assert np.array(cam["matrix"]).shape == (3, 3)
    assert len(cam["distortions"]) in (4, 5)
    assert len(cam["rotation"]) == 3 and len(cam["translation"]) == 3
    assert cam["fisheye"] is False
    assert "metadata" in doc and doc["metadata"]["adjusted"] is False
    # the Rodrigues vector alone reproduces the rotation (what other tools read)
    R = Pose.from_rvec(cam["rotation"], cam["translation"]).R
    np.testing.assert_allclose(R, rig[0].pose.R, atol=1e-12)
    assert cam["depth_size"] == [640, 576] and len(cam["depth_to_color_translation"]) == 3


def test_file_from_another_tool_loads(tmp_path):
    (tmp_path / "c.toml").write_text(
        '[cam_0]\nname = "A"\nsize = [ 640, 480,]\nmatrix = [ [ 500.0, 0.0, 320.0,], [ 0.0, 500.0, 240.0,], '
        "[ 0.0, 0.0, 1.0,],]\ndistortions = [ 0.0, 0.0, 0.0, 0.0,]\nrotation = [ 0.0, 0.1, 0.0,]\n"
        "translation = [ 1.0, 0.0, 0.0,]\nfisheye = false\n\n[metadata]\nadjusted = false\nerror = 0.0\n"
    )
    (cam,) = load_calibration(tmp_path / "c.toml")
    assert cam.name == "A" and not cam.is_rgbd
    np.testing.assert_allclose(cam.pose.rvec, [0, 0.1, 0], atol=1e-9)


def test_edited_rotation_wins_over_stale_matrix(tmp_path, rig):
    text = dumps_calibration(rig[:1])
    doc = tomllib.loads(text)
    edited = text.replace(str(doc["cam_0"]["rotation"][0]), str(doc["cam_0"]["rotation"][0] + 0.1), 1)
    (tmp_path / "c.toml").write_text(edited)
    (cam,) = load_calibration(tmp_path / "c.toml")
    np.testing.assert_allclose(cam.pose.rvec[0], doc["cam_0"]["rotation"][0] + 0.1, atol=1e-9)


@pytest.mark.parametrize(
    "content,match",
    [
        ("[cam_0]\nname = 'A'\n", "missing key 'size'"),
        ("not toml = = 1", "not valid TOML"),
        ("[metadata]\nerror = 0\n", "no camera tables"),
        ("[cam_0]\nsize=[1,2]\nmatrix=[[1,0]]\ndistortions=[]\n", "shape"),
    ],
)
def test_bad_files_say_what_is_wrong(tmp_path, content, match):
    (tmp_path / "c.toml").write_text(content)
    with pytest.raises(DataError, match=match):
        load_calibration(tmp_path / "c.toml")


def test_missing_file(tmp_path):
    with pytest.raises(DataError, match="not found"):
        load_calibration(tmp_path / "nope.toml")
