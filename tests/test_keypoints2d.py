import io
import json

import numpy as np
import pytest

from mvdhpe.errors import DataError
from mvdhpe.io.keypoints2d import Detections2D, load_coco_keypoints, load_openpose_folder, save_coco_keypoints


def test_coco_round_trip(tmp_path, rng):
    kp = np.concatenate([rng.uniform(0, 500, (2, 17, 2)), rng.uniform(0.1, 1, (2, 17, 1))], axis=-1)
    kp[0, 3] = [np.nan, np.nan, 0.0]
    det = Detections2D("coco17", {("a", 4): kp, ("b", 4): kp[:1], ("b", 5): np.zeros((0, 17, 3))})
    path = save_coco_keypoints(tmp_path / "k.json", det)
    back = load_coco_keypoints(path)
    assert sorted(back.keypoints) == [("a", 4), ("b", 4), ("b", 5)]
    np.testing.assert_allclose(back.get("a", 4), kp, equal_nan=True, atol=5e-4)  # written to 1/1000 px
    np.testing.assert_allclose(back.boxes[("a", 4)], det.boxes[("a", 4)], equal_nan=True, atol=1e-3)
    assert back.get("b", 5).shape == (0, 17, 3)
    first = json.loads(path.read_text())["annotations"][0]
    assert all(len(repr(v).partition(".")[2]) <= 3 for v in first["keypoints"] + first["bbox"])
    assert all(len(repr(v).partition(".")[2]) <= 6 for v in first["keypoint_scores"])
    again = load_coco_keypoints(save_coco_keypoints(tmp_path / "again.json", back))
    np.testing.assert_allclose(again.get("a", 4), back.get("a", 4), equal_nan=True, atol=5e-4)


def test_plain_coco_file_with_visibility_flags(tmp_path):
    kps = [0.0] * 51
    kps[0:3] = [100, 50, 2]
    kps[15:18] = [90, 80, 1]
    ann = {"id": 1, "image_id": 7, "keypoints": kps, "bbox": [80, 40, 30, 60], "score": 0.9}
    doc = {"images": [{"id": 7, "file_name": "cam3/color/000012.jpg"}], "annotations": [ann]}
    (tmp_path / "k.json").write_text(json.dumps(doc))
    det = load_coco_keypoints(tmp_path / "k.json")
    kp = det.get("cam3", 12)[0]
    assert kp[0].tolist() == [100, 50, 1.0] and kp[5].tolist() == [90, 80, 1.0]
    assert np.isnan(kp[1, 0]) and kp[1, 2] == 0
    assert det.boxes[("cam3", 12)][0].tolist() == pytest.approx([80, 40, 110, 100, 0.9], abs=1e-7)


def test_results_list_with_given_view(tmp_path):
    kps = np.tile([10.0, 20.0, 0.7], 17).tolist()
    (tmp_path / "r.json").write_text(json.dumps([{"image_id": 3, "keypoints": kps, "score": 0.8}]))
    det = load_coco_keypoints(tmp_path / "r.json", view="left")
    assert det.get("left", 3)[0, 0].tolist() == pytest.approx([10, 20, 0.7], abs=1e-7)


def test_openpose_folder(tmp_path):
    person = np.zeros((25, 3))
    person[:, :2] = np.arange(50).reshape(25, 2)
    person[:, 2] = 0.8
    person[4] = 0  # right wrist not found
    for f in (0, 1):
        doc = {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": person.reshape(-1).tolist()}]}
        (tmp_path / f"clip_{f:012d}_keypoints.json").write_text(json.dumps(doc))
    det = load_openpose_folder(tmp_path, "cam0")
    assert det.skeleton == "body25" and det.frames == [0, 1]
    coco = det.to_skeleton("coco17").get("cam0", 1)[0]
    np.testing.assert_allclose(coco[5, :2], person[5, :2])  # left shoulder
    assert np.isnan(coco[10, 0]) and coco[10, 2] == 0  # right wrist stays missing


def test_bad_files(tmp_path):
    (tmp_path / "k.json").write_text("{")
    with pytest.raises(DataError, match="not valid JSON"):
        load_coco_keypoints(tmp_path / "k.json")
    (tmp_path / "k.json").write_text(json.dumps([{"image_id": 0, "keypoints": [1, 2, 3]}]))
    with pytest.raises(DataError, match="1 keypoints per person; expected 17"):
        load_coco_keypoints(tmp_path / "k.json")
    with pytest.raises(DataError, match="no OpenPose JSON"):
        load_openpose_folder(tmp_path / "empty", "c")


def test_openpose_layouts_a_camera_without_people_and_merging_keep_the_feet(tmp_path):
    rng = np.random.default_rng(0)
    for name, values in (("halpe", 78), ("coco", 51), ("empty", None)):
        folder = tmp_path / name
        folder.mkdir()
        people = [] if values is None else [{"pose_keypoints_2d": (rng.random(values) * 100 + 1).tolist()}]
        (folder / f"{name}_000003.json").write_text(json.dumps({"people": people}))
    halpe, coco = load_openpose_folder(tmp_path / "halpe", "a"), load_openpose_folder(tmp_path / "coco", "b")
    assert (halpe.skeleton, coco.skeleton) == ("halpe26", "coco17")
    empty = load_openpose_folder(tmp_path / "empty", "c", skeleton="halpe26")  # nobody seen: the named layout
    assert empty.skeleton == "halpe26" and empty.get("c", 3).shape == (0, 26, 3)
    assert load_openpose_folder(tmp_path / "empty", "c").merged(halpe).skeleton == "halpe26"  # no people: no say
    assert coco.merged(halpe).skeleton == "halpe26" and halpe.merged(coco).get("b", 3).shape == (1, 26, 3)
    with pytest.raises(DataError, match="78 values per person, but body25b has 75"):
        load_openpose_folder(tmp_path / "halpe", "a", skeleton="body25b")


def _frontal_person() -> np.ndarray:
    """(1, 17, 3) COCO-17 keypoints of a person facing the camera, 145 px tall."""
    xy = [(100, 40), (97, 37), (103, 37), (94, 39), (106, 39), (85, 60), (115, 60), (80, 85), (120, 85),
          (78, 110), (122, 110), (90, 115), (110, 115), (90, 150), (110, 150), (90, 185), (110, 185)]  # fmt: skip
    return np.concatenate([np.array(xy, float), np.ones((17, 1))], axis=1)[None]


@pytest.mark.parametrize("swapped", ["body", "legs"])
def test_a_neighbour_detected_left_right_swapped_is_blended_uncrossed(swapped):
    """A detector's left-right swap in the neighbouring frame (whole body, or the legs alone) must not
    put the blended limbs halfway between the two sides: the partner's sides are crossed back."""
    from mvdhpe.io.keypoints2d import blend_detections
    from mvdhpe.skeleton import mirror_indices

    kp = _frontal_person()
    moved = kp + [4.0, 0.0, 0.0]
    mirror = np.array(mirror_indices("coco17"))
    order = mirror if swapped == "body" else np.where(np.arange(17) >= 11, mirror, np.arange(17))
    other = moved[:, order]
    half = blend_detections(kp, other, 0.5, mirror=tuple(mirror))
    apart = np.linalg.norm(kp[0, :, :2] - kp[0, mirror, :2], axis=1) >= 14.5  # every pair but the eyes and ears
    np.testing.assert_allclose(half[0, apart, :2], kp[0, apart, :2] + [2.0, 0.0])
    np.testing.assert_allclose(half[0, 0, :2], [102.0, 40.0])  # the nose has no other side
    plain = blend_detections(kp, other, 0.5)  # without the mirror: the ankles meet in the middle
    assert abs(plain[0, 15, 0] - 102.0) < 1e-9 and abs(plain[0, 16, 0] - 102.0) < 1e-9


def _coco_doc(rng, n_images=5):
    """A COCO document with categories after the annotations and an image without people."""
    images = [{"id": i, "file_name": f"cam{i % 2}/color/{i:06d}.jpg"} for i in range(n_images)]
    anns = []
    for i in range(n_images - 1):
        for _ in range(i % 3 + 1):
            kp = np.column_stack([rng.uniform(0, 300, (17, 2)), rng.integers(0, 3, 17)]).reshape(-1).tolist()
            anns.append({"id": len(anns), "image_id": i, "keypoints": kp, "bbox": [1, 2, 30, 40], "score": 0.5})
    return {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "person"}]}


def test_streamed_reading_equals_the_whole_document(tmp_path, rng, monkeypatch):
    import mvdhpe.io.keypoints2d as k2d

    doc = _coco_doc(rng)
    (tmp_path / "k.json").write_text(json.dumps(doc, indent=1))
    monkeypatch.setattr(k2d, "ANNOTATION_BATCH", 2)  # several batches
    whole = k2d.Detections2D._of_rows(*k2d._document_rows(doc, tmp_path / "k.json", None))
    for block in (1, 7, 64, 1 << 20):  # values and numbers cut by the blocks' ends, or the file in one block
        monkeypatch.setattr(k2d, "TEXT_BLOCK", block)
        assert k2d._streamed_rows(tmp_path / "k.json", None) is not None
        streamed = load_coco_keypoints(tmp_path / "k.json")
        assert list(streamed.keypoints) == list(whole.keypoints) and ("cam0", 4) in streamed.keypoints
        for key in whole.keypoints:
            np.testing.assert_array_equal(streamed.keypoints[key], whole.keypoints[key])
            np.testing.assert_array_equal(streamed.boxes[key], whole.boxes[key])
        anns: list = []
        text = json.dumps({**doc, "version": 123456, "note": "x y"}, indent=1)
        scanned = k2d._scan_coco(k2d._Text(io.StringIO(text)), anns.extend)  # numbers cut by a block's end
        assert anns == doc["annotations"] and scanned == {**doc, "annotations": [], "version": 123456, "note": "x y"}
    (tmp_path / "bad.json").write_text(json.dumps(doc)[:-2])  # cut short: the whole-document reader names it
    with pytest.raises(DataError, match="not valid JSON"):
        load_coco_keypoints(tmp_path / "bad.json")


def test_detections_are_packed_per_camera_and_behave_as_a_mapping(rng):
    import pickle

    kp = rng.uniform(1, 100, (3, 17, 3))
    det = Detections2D("coco17", {("b", 2): kp[:2], ("a", 7): kp[2:], ("a", 1): np.zeros((0, 17, 3))})
    assert list(det.keypoints) == [("a", 1), ("a", 7), ("b", 2)] and len(det.boxes) == 3
    assert det.views == ["a", "b"] and det.frames == [1, 2, 7] and ("a", 3) not in det.keypoints
    np.testing.assert_array_equal(det.get("b", 2), kp[:2].astype(np.float32))  # stored in single precision
    assert det.get("c", 2).shape == (0, 17, 3) and det.keypoints.get(("a", 9)) is None
    det.keypoints[("b", 2)][1, 0, 2] = 0.25  # handed out as float64 copies: the stored rows stay as they were
    assert det.get("b", 2).dtype == np.float64 and det.get("b", 2)[1, 0, 2] == np.float32(kp[1, 0, 2])
    back = pickle.loads(pickle.dumps(det))
    np.testing.assert_array_equal(back.get("b", 2), det.get("b", 2))
    merged = det.merged(Detections2D("coco17", {("b", 2): kp[:1], ("b", 3): kp[1:2]}))
    assert [len(merged.get("b", f)) for f in (2, 3)] == [1, 1] and len(merged.get("a", 7)) == 1
    with pytest.raises(AttributeError):
        det.skeleton = "halpe26"


def test_mapped_detections_pickle_as_file_names_and_read_the_same(rng, tmp_path):
    import pickle

    kp = rng.uniform(1, 100, (400, 17, 3))
    det = Detections2D("coco17", {**{("a", f): kp[4 * f : 4 * f + 4] for f in range(100)}, ("b", 3): kp[:0]})
    blob = pickle.dumps(det.mapped(tmp_path))
    assert len(blob) < len(pickle.dumps(det)) / 20  # what a worker process receives
    back = pickle.loads(blob)
    assert list(back.keypoints) == list(det.keypoints) and back.frames == det.frames
    for key in det.keypoints:
        np.testing.assert_array_equal(back.keypoints[key], det.keypoints[key])
        np.testing.assert_array_equal(back.boxes[key], det.boxes[key])
    assert back.get("a", 0)[0, 0, 2] == np.float32(kp[0, 0, 2])
