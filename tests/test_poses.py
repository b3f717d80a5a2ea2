import numpy as np
import pytest

from mvdhpe.errors import DataError, InputError
from mvdhpe.poses import Poses3D, load_poses, save_poses


def sample(rng, with_extras=True):
    joints = rng.normal(size=(3, 2, 17, 3))
    joints[0, 1, 4] = np.nan
    ids = np.array([[0, 1], [0, -1], [2, 1]])
    joints[1, 1] = np.nan
    extra = {}
    if with_extras:
        extra = {"confidence": rng.random((3, 2, 17)), "views": rng.integers(0, 5, (3, 2, 17))}
    return Poses3D(np.array([10, 11, 15]), ids, joints, "coco17", **extra)


@pytest.mark.parametrize("suffix", [".jsonl", ".npz"])
@pytest.mark.parametrize("extras", [True, False])
def test_round_trip(tmp_path, rng, suffix, extras):
    poses = sample(rng, extras)
    path = save_poses(tmp_path / f"p{suffix}", poses)
    assert load_poses(path) == poses


def test_frame_access(rng):
    poses = sample(rng)
    ids, joints = poses.frame(11)
    assert ids.tolist() == [0] and joints.shape == (1, 17, 3)
    assert poses.frame(99)[0].size == 0
    assert poses.person_ids().tolist() == [0, 1, 2]
    assert poses.to_skeleton("shelf15").joints.shape == (3, 2, 15, 3)


def test_from_dict_pads_persons():
    poses = Poses3D.from_dict({5: {3: np.zeros((15, 3))}, 2: {}}, "shelf15")
    assert poses.frames.tolist() == [2, 5] and poses.ids.tolist() == [[-1], [3]]


def test_bad_input():
    with pytest.raises(InputError, match="increasing"):
        Poses3D(np.array([2, 1]), np.zeros((2, 1)), np.zeros((2, 1, 17, 3)))
    with pytest.raises(InputError, match="joints"):
        Poses3D(np.array([1]), np.zeros((1, 1)), np.zeros((1, 1, 15, 3)))


def test_bad_files(tmp_path):
    with pytest.raises(DataError, match="not found"):
        load_poses(tmp_path / "missing.npz")
    (tmp_path / "bad.jsonl").write_text('{"frame": 1, "persons": [{"id": 0, "joints": [[1, 2]]}]}\n')
    with pytest.raises(DataError, match="not a valid poses file"):
        load_poses(tmp_path / "bad.jsonl")
    with pytest.raises(InputError, match=".jsonl or .npz"):
        save_poses(tmp_path / "p.csv", Poses3D(np.array([0]), np.zeros((1, 0)), np.zeros((1, 0, 17, 3))))
