import numpy as np
import pytest

from mvdhpe.errors import InputError
from mvdhpe.skeleton import (
    BODY25,
    COCO13_INDICES,
    COCO13_PCP,
    COCO17,
    COCO17_SYMMETRIC_BONES,
    SHELF15,
    SHELF_PCP,
    bone_lengths,
    convert,
)


def coco_person(rng):
    return rng.normal(size=(17, 3))


def test_coco13_drops_eyes_and_ears():
    assert len(COCO13_INDICES) == 13
    assert {COCO17[i] for i in COCO13_INDICES}.isdisjoint({"left_eye", "right_eye", "left_ear", "right_ear"})


@pytest.mark.parametrize("other", ["shelf15", "panoptic19", "body25", "openpose18"])
def test_round_trip_keeps_every_shared_joint(rng, other):
    x = coco_person(rng)
    back = convert(convert(x, "coco17", other), other, "coco17")
    shared = [i for i, n in enumerate(COCO17) if n in convert.__globals__["JOINT_SETS"][other]]
    np.testing.assert_allclose(back[shared], x[shared], atol=1e-12)


def test_virtual_joints_of_shelf():
    x = np.zeros((17, 3))
    idx = {n: i for i, n in enumerate(COCO17)}
    x[idx["left_shoulder"]], x[idx["right_shoulder"]] = [0.2, 0, 1.4], [-0.2, 0, 1.4]
    x[idx["left_ear"]], x[idx["right_ear"]] = [0.08, 0, 1.6], [-0.08, 0, 1.6]
    x[idx["left_hip"]], x[idx["right_hip"]] = [0.1, 0, 0.9], [-0.1, 0, 0.9]
    s = convert(x, "coco17", "shelf15")
    np.testing.assert_allclose(s[SHELF15.index("neck")], [0, 0, 1.5], atol=1e-9)
    np.testing.assert_allclose(s[SHELF15.index("head_top")], [0, 0, 1.7], atol=1e-9)
    np.testing.assert_allclose(s[SHELF15.index("pelvis")], [0, 0, 0.9], atol=1e-9)
    x[idx["left_ear"]] = np.nan  # ears missing: falls back to the eyes, then the nose
    x[idx["left_eye"]] = np.nan
    x[idx["nose"]] = [0, 0.05, 1.6]
    np.testing.assert_allclose(convert(x, "coco17", "shelf15")[SHELF15.index("neck")], [0, 0.025, 1.5], atol=1e-9)


def test_body25_mapping_and_missing_joints(rng):
    x = coco_person(rng)
    b = convert(x, "coco17", "body25")
    np.testing.assert_allclose(b[BODY25.index("neck")], (x[5] + x[6]) / 2, atol=1e-9)
    assert np.isnan(b[BODY25.index("left_heel")]).all()
    assert np.isnan(convert(convert(x, "coco17", "shelf15"), "shelf15", "coco17")[COCO17.index("nose")]).all()


def test_batched_with_confidence_channel(rng):
    x = rng.random((4, 3, 17, 4))
    assert convert(x, "coco17", "panoptic19").shape == (4, 3, 19, 4)


def test_unknown_set_and_wrong_shape():
    with pytest.raises(InputError, match="unknown joint set"):
        convert(np.zeros((17, 3)), "coco17", "h36m")
    with pytest.raises(InputError, match="17"):
        convert(np.zeros((15, 3)), "coco17", "shelf15")


def test_pcp_tables_and_bones(rng):
    assert SHELF_PCP.part_names == COCO13_PCP.part_names
    assert len(SHELF_PCP.parts) == 10
    x = coco_person(rng)
    ends = COCO13_PCP.endpoints(x)
    np.testing.assert_allclose(ends[-1, 0], (x[5] + x[6]) / 2, atol=1e-9)  # torso starts at mid-shoulder
    np.testing.assert_allclose(ends[-1, 1], (x[11] + x[12]) / 2, atol=1e-9)
    lengths = bone_lengths(x[None])
    assert lengths.shape == (1, 12)
    assert np.linalg.norm(x[5] - x[7]) == pytest.approx(lengths[0, 0])
    assert ("left_upper_arm", "right_upper_arm") in COCO17_SYMMETRIC_BONES
