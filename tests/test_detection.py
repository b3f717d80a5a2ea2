"""2D detection: image reading, MoveNet letterboxing and outputs, refinement, `mvdhpe detect`.

The model tests run MoveNet on scikit-image's bundled astronaut photograph (a test extra)
and skip when the detector or that package is not installed.
"""

from __future__ import annotations

import importlib.metadata
import json

import numpy as np
import pytest

from mvdhpe.cli import main
from mvdhpe.detection import MoveNetConfig, PersonDetections, RefineConfig, detect_images, read_image
from mvdhpe.detection.images import find_images
from mvdhpe.detection.movenet import letterbox, load_model_bytes
from mvdhpe.detection.refine import square_crop
from mvdhpe.errors import DataError, InputError
from mvdhpe.io.keypoints2d import load_coco_keypoints
from mvdhpe.overlay import save_image

NOSE, LEFT_EYE, RIGHT_EYE = 0, 1, 2
ASTRONAUT_NOSE = (222, 125)  # pixel of the nose in skimage/data/astronaut.png (512 x 512), read off the image


def _astronaut_path():
    try:
        files = importlib.metadata.files("scikit-image") or []
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("scikit-image (test extra) is not installed: no bundled test photograph")
    return next(f for f in files if str(f) == "skimage/data/astronaut.png").locate()


@pytest.fixture(scope="module")
def movenet():
    pytest.importorskip("ai_edge_litert", reason="ai-edge-litert (extra 'detect') is not installed")
    from mvdhpe.detection import MoveNet

    try:
        return MoveNet()
    except DataError as exc:
        pytest.skip(f"MoveNet weights not installed: {exc}")


@pytest.fixture(scope="module")
def astronaut():
    return read_image(_astronaut_path())


def _in_frame(photo: np.ndarray, x0: int = 700, y0: int = 150) -> np.ndarray:
    """The photograph pasted into a grey 1280x720 frame at (x0, y0), like a camera image."""
    frame = np.full((720, 1280, 3), 127, np.uint8)
    frame[y0 : y0 + photo.shape[0], x0 : x0 + photo.shape[1]] = photo
    return frame


def test_read_image_errors_name_the_problem(tmp_path):
    empty = tmp_path / "empty.jpg"
    empty.write_bytes(b"")
    corrupt = tmp_path / "corrupt.png"
    corrupt.write_bytes(b"this is not an image")
    with pytest.raises(DataError, match="empty"):
        read_image(empty)
    with pytest.raises(DataError, match="not a readable image"):
        read_image(corrupt)
    with pytest.raises(DataError, match="not found"):
        read_image(tmp_path / "missing.jpg")


def test_letterbox_keeps_aspect_and_pads_to_multiples_of_32():
    canvas, scale = letterbox(np.zeros((720, 1280, 3), np.uint8), 512)
    assert canvas.shape == (288, 512, 3) and scale == pytest.approx(0.4)
    canvas, scale = letterbox(np.zeros((1080, 1920, 3), np.uint8), 256)
    assert canvas.shape == (160, 256, 3) and scale == pytest.approx(256 / 1920)
    canvas, _ = letterbox(np.full((100, 50, 3), 255, np.uint8), 256)
    assert canvas.shape == (256, 128, 3) and canvas[:, 128:].sum() == 0


def test_config_and_model_path_errors(tmp_path):
    with pytest.raises(InputError, match="multiples of 32"):
        MoveNetConfig(input_size=500)
    with pytest.raises(InputError, match="person_threshold"):
        MoveNetConfig(person_threshold=1.5)
    with pytest.raises(InputError, match="multiple of 32"):
        RefineConfig(crop_size=100)
    with pytest.raises(DataError, match="not found"):
        load_model_bytes(tmp_path / "none.tflite")
    bad = tmp_path / "model.nfd"
    bad.write_bytes(b"not a zip")
    with pytest.raises(DataError, match="not a model bundle"):
        load_model_bytes(bad)


def test_square_crop_stays_inside_the_image():
    # centre (150, 200), side 200 grown by 2 x 10 %
    assert square_crop(np.array([100, 100, 200, 300]), 0.1, (720, 1280)) == (30, 80, 270, 320)
    x0, y0, x1, y1 = square_crop(np.array([1200, 600, 1279, 719]), 0.5, (720, 1280))
    assert x1 == 1280 and y1 == 720 and x1 - x0 == y1 - y0


def test_find_images_layouts(tmp_path):
    img = np.zeros((16, 16, 3), np.uint8)
    for cam in ("cam0", "cam1"):
        for f in (3, 7):
            save_image(tmp_path / "rig" / cam / f"{cam}_{f:08d}.png", img)
    save_image(tmp_path / "single" / "shot.jpg", img)
    rig = find_images(tmp_path / "rig")
    assert sorted(rig) == [("cam0", 3), ("cam0", 7), ("cam1", 3), ("cam1", 7)]
    assert find_images(tmp_path / "rig" / "cam1") == {("cam1", 3): rig[("cam1", 3)], ("cam1", 7): rig[("cam1", 7)]}
    assert list(find_images(tmp_path / "single" / "shot.jpg")) == [("single", 0)]
    (tmp_path / "deep" / "a" / "b").mkdir(parents=True)
    save_image(tmp_path / "deep" / "a" / "b" / "x.png", img)
    with pytest.raises(DataError, match="holds no image"):
        find_images(tmp_path / "deep")  # only folders one level down are searched
    with pytest.raises(DataError, match="does not exist"):
        find_images(tmp_path / "nowhere")


def test_detect_images_runs_every_view_and_frame_in_order():
    class Fake:
        name = "fake"

        def detect(self, image):
            n = int(image[0, 0, 0])
            return PersonDetections(np.full((n, 17, 3), float(n)), np.ones((n, 5)))

    images = {("b", 1): np.full((8, 8, 3), 2, np.uint8), ("a", 5): np.full((8, 8, 3), 1, np.uint8)}
    seen = []
    det, seconds = detect_images(Fake(), images, on_image=lambda key, img, found: seen.append((key, len(found))))
    assert seen == [(("a", 5), 1), (("b", 1), 2)]
    assert det.get("b", 1).shape == (2, 17, 3) and set(seconds) == {"read", "detect", "refine"}


def test_progress_bar_only_when_asked(capsys):
    from mvdhpe.progress import enable_progress

    class Empty:
        name = "empty"

        def detect(self, image):
            return PersonDetections.empty()

    images = {("v", i): np.zeros((8, 8, 3), np.uint8) for i in range(3)}
    detect_images(Empty(), images)
    assert capsys.readouterr().err == ""
    enable_progress(True)
    try:
        detect_images(Empty(), images)
    finally:
        enable_progress(False)
    assert "detect images" in capsys.readouterr().err


def test_movenet_finds_the_astronaut_face(movenet, astronaut):
    found = movenet.detect(_in_frame(astronaut))
    assert len(found) == 1
    kp = found.keypoints[0]
    nose = np.array(ASTRONAUT_NOSE) + [700, 150]
    assert np.linalg.norm(kp[NOSE, :2] - nose) < 15
    assert kp[LEFT_EYE, 0] > kp[NOSE, 0] > kp[RIGHT_EYE, 0]  # facing the camera: her left eye is on image right
    assert kp[LEFT_EYE, 1] < kp[NOSE, 1] and kp[RIGHT_EYE, 1] < kp[NOSE, 1]
    x0, y0, x1, y1, score = found.boxes[0]
    assert x0 <= kp[NOSE, 0] <= x1 and y0 <= kp[NOSE, 1] <= y1 and score >= 0.2


def test_outputs_follow_the_person_across_the_frame(movenet, astronaut):
    """Letterboxing is undone exactly: moving the person by (dx, dy) moves its face joints by (dx, dy)."""
    a = movenet.detect(_in_frame(astronaut, 100, 50)).keypoints[0]
    b = movenet.detect(_in_frame(astronaut, 700, 200)).keypoints[0]
    face = [NOSE, LEFT_EYE, RIGHT_EYE]
    np.testing.assert_allclose(b[face, :2] - a[face, :2], np.tile([600, 150], (3, 1)), atol=6)


def test_a_close_up_needs_a_smaller_input_size(movenet, astronaut):
    from mvdhpe.detection import MoveNet

    assert len(movenet.detect(astronaut)) == 0  # she fills the 512 input: too large for the network
    both = MoveNet(MoveNetConfig(input_size=512, extra_sizes=(256,)))
    found = both.detect(astronaut)
    assert len(found) == 1
    assert np.linalg.norm(found.keypoints[0, NOSE, :2] - ASTRONAUT_NOSE) < 15


def test_refinement_keeps_the_person_and_raises_confidence(movenet, astronaut):
    from mvdhpe.detection import TopDownRefiner

    frame = _in_frame(astronaut)
    first = movenet.detect(frame)
    refined = TopDownRefiner(movenet).refine(frame, first)
    assert refined.boxes.tolist() == first.boxes.tolist()
    assert np.all(refined.keypoints[0, :, 2] >= first.keypoints[0, :, 2])
    face = [NOSE, LEFT_EYE, RIGHT_EYE]
    assert np.max(np.linalg.norm(refined.keypoints[0, face, :2] - first.keypoints[0, face, :2], axis=1)) < 10
    assert (refined.keypoints[0, :, 2] > 0).sum() >= (first.keypoints[0, :, 2] > 0).sum()


def test_detect_command_writes_coco_json_and_overlay(movenet, astronaut, tmp_path, capsys):
    src = tmp_path / "frames" / "frame_000042.png"
    save_image(src, _in_frame(astronaut))
    assert main(["detect", str(src), "--out", str(tmp_path / "out")]) == 0
    det = load_coco_keypoints(tmp_path / "out" / "keypoints2d.json")
    assert list(det.keypoints) == [("frames", 42)] and len(det.get("frames", 42)) == 1
    doc = json.loads((tmp_path / "out" / "keypoints2d.json").read_text())
    assert doc["images"][0]["width"] == 1280 and doc["images"][0]["file_name"] == str(src)
    assert read_image(tmp_path / "out" / "overlays" / "frames_000042.jpg").shape == (540, 960, 3)
    assert "1 people" in capsys.readouterr().out


def test_detect_command_on_a_corrupt_image_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"garbage, not a JPEG")
    pytest.importorskip("ai_edge_litert", reason="ai-edge-litert (extra 'detect') is not installed")
    try:
        load_model_bytes()
    except DataError as exc:
        pytest.skip(f"MoveNet weights not installed: {exc}")
    assert main(["detect", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert "not a readable image" in capsys.readouterr().err
    assert not (tmp_path / "out" / "keypoints2d.json").exists()


def test_yolo_backend_finds_the_astronaut(astronaut):
    pytest.importorskip("onnxruntime", reason="onnxruntime (extra 'yolo') is not installed")
    from mvdhpe.detection.yolo import YoloPose

    try:
        yolo = YoloPose()
    except DataError as exc:
        pytest.skip(f"no YOLO11-pose ONNX model available: {exc}")
    found = yolo.detect(_in_frame(astronaut))
    assert len(found) == 1 and found.boxes[0, 4] > 0.5
    kp = found.keypoints[0]
    assert np.linalg.norm(kp[NOSE, :2] - (np.array(ASTRONAUT_NOSE) + [700, 150])) < 15
    assert kp[LEFT_EYE, 0] > kp[NOSE, 0] > kp[RIGHT_EYE, 0]


def test_unknown_backend_and_yolo_without_its_model(tmp_path):
    from mvdhpe.detection.run import build_detector

    with pytest.raises(InputError, match="unknown detector back-end"):
        build_detector("hrnet")
    with pytest.raises(InputError, match="one input size"):
        build_detector("yolo", (320, 640))
    pytest.importorskip("onnxruntime", reason="onnxruntime (extra 'yolo') is not installed")
    with pytest.raises(DataError, match="not found"):
        build_detector("yolo", model_path=tmp_path / "missing.onnx")


def test_two_workers_detect_exactly_what_one_does(movenet, astronaut):
    """Each worker runs a one-thread interpreter; the people are the same, in the same order."""
    from mvdhpe.detection import TopDownRefiner

    images = {("cam", i): _in_frame(astronaut, 100 + 70 * i, 40 + 20 * i) for i in range(8)}
    shown = []
    refine = TopDownRefiner(movenet).refine
    one, _ = detect_images(movenet, images, refine, workers=1)
    two, seconds = detect_images(movenet, images, refine, lambda key, img, _: shown.append((key, img.shape)), workers=2)
    assert sorted(one.keypoints) == sorted(two.keypoints) == sorted(images)
    for key in images:
        np.testing.assert_array_equal(one.keypoints[key], two.keypoints[key])
        np.testing.assert_array_equal(one.boxes[key], two.boxes[key])
    assert [k for k, _ in shown] == sorted(images) and shown[0][1] == (720, 1280, 3)
    assert seconds["detect"] > 0
