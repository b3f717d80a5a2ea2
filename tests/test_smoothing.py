"""Temporal smoothing: less noise, no lag (savgol) or under a frame of lag (One Euro), gaps respected;
short gaps filled."""

from __future__ import annotations

import numpy as np
import pytest

from mvdhpe.errors import InputError
from mvdhpe.reconstruction.smoothing import one_euro, savgol, smooth_poses
from mvdhpe.synth.procedural import walking_people

FPS = 30.0


@pytest.fixture(scope="module")
def walk():
    return walking_people(n_people=2, n_frames=150, rng=np.random.default_rng(0))


def _rms_mm(a, b):
    return 1000 * float(np.sqrt(np.nanmean((a - b) ** 2)))


def _lag_frames(truth, filtered):
    """How far (frames) the filtered hips trail the true ones along their motion."""
    hip, out = truth[:, :, 11:13].mean(axis=2), filtered[:, :, 11:13].mean(axis=2)
    v = np.gradient(hip, axis=0)
    return float(np.median(np.sum((hip - out)[5:] * v[5:], axis=-1) / np.sum(v[5:] ** 2, axis=-1)))


def test_savgol_halves_the_noise_without_lag(walk):
    noisy = walk.joints + np.random.default_rng(1).normal(0, 0.02, walk.joints.shape)
    assert _rms_mm(savgol(noisy, FPS), walk.joints) < 0.6 * _rms_mm(noisy, walk.joints)  # measured 10.3 vs 19.9
    assert _rms_mm(savgol(walk.joints, FPS), walk.joints) < 2.0  # a clean walk is barely bent (0.8 mm)
    assert abs(_lag_frames(walk.joints, savgol(walk.joints, FPS))) < 0.05


def test_one_euro_follows_a_walk_within_a_frame_and_calms_a_still_joint(walk):
    assert 0 < _lag_frames(walk.joints, one_euro(walk.joints, FPS)) < 1.0  # measured 0.8 at 1.1 m/s
    still = np.zeros((90, 1, 3)) + np.random.default_rng(2).normal(0, 0.01, (90, 1, 3))
    assert _rms_mm(one_euro(still, FPS)[30:], 0.0) < 0.5 * _rms_mm(still[30:], 0.0)


def test_gaps_are_kept_and_not_smeared(walk):
    poses = walk.to_skeleton("coco17")
    poses.joints[40:45, 0] = np.nan  # person 0 unseen for five frames
    for method in ("savgol", "one_euro"):
        out = smooth_poses(poses, FPS, method)
        assert np.isnan(out.joints[40:45, 0]).all() and np.isfinite(out.joints[45:, 0]).all()
        assert (out.ids == poses.ids).all()
        # the first frame after the gap restarts the filter: no pull toward the frame before the gap
        assert np.abs(out.joints[45, 0] - poses.joints[45, 0]).max() < 0.02
    with pytest.raises(InputError, match="unknown smoothing"):
        smooth_poses(poses, FPS, "kalman")


def test_short_gaps_are_filled_from_the_frames_around_them():
    from mvdhpe.poses import Poses3D
    from mvdhpe.reconstruction.gaps import fill_gaps
    from mvdhpe.skeleton import COCO17
    from mvdhpe.synth.procedural import walking_people

    truth = walking_people(2, 40, rng=np.random.default_rng(2))  # walking: the wrist moves with the body
    wrist, hip = COCO17.index("left_wrist"), COCO17.index("left_hip")
    joints = truth.joints.copy()
    joints[10:13, 0, wrist] = np.nan  # 3 frames: filled
    joints[20:26, 0, wrist] = np.nan  # 6 frames: longer than the gap allowed
    joints[37:, 1, wrist] = np.nan  # the track's end: nothing after it
    joints[5:7, 1, hip] = np.nan  # a trunk joint: filled by position
    views = np.full(joints.shape[:3], 2)
    poses = Poses3D(truth.frames, truth.ids, joints, views=views)
    filled, n = fill_gaps(poses, max_gap=5)
    assert n == 3 + 2
    err = np.linalg.norm(filled.joints[10:13, 0, wrist] - truth.joints[10:13, 0, wrist], axis=-1)
    assert err.max() < 0.05  # a walking wrist interpolated as an offset from the trunk
    assert np.linalg.norm(filled.joints[5:7, 1, hip] - truth.joints[5:7, 1, hip], axis=-1).max() < 0.05
    assert np.isnan(filled.joints[20:26, 0, wrist]).all() and np.isnan(filled.joints[37:, 1, wrist]).all()
    assert (filled.views[10:13, 0, wrist] == 0).all() and (filled.views[14:20, 0, wrist] == 2).all()
    assert fill_gaps(poses, 0)[0] == poses
    with pytest.raises(InputError, match="0 or more"):
        fill_gaps(poses, -1)


def test_the_causal_hold_keeps_a_missing_joints_offset_from_the_trunk_from_earlier_frames_only():
    from mvdhpe.reconstruction.gaps import hold_missing
    from mvdhpe.skeleton import COCO17
    from mvdhpe.synth.procedural import walking_people

    truth = walking_people(2, 40, rng=np.random.default_rng(2)).joints  # (40, 2, 17, 3)
    wrist, hip = COCO17.index("left_wrist"), COCO17.index("left_hip")
    joints = truth.copy()
    joints[10:13, 0, wrist] = np.nan  # 3 frames: held
    joints[20:28, 0, wrist] = np.nan  # 8 frames: the first 5 held, the rest left missing
    joints[5:7, 1, hip] = np.nan  # a trunk joint: held at its position
    joints[30:33, 1] = np.nan  # the person absent: nothing held
    before = truth[:3].copy()
    joints[0, 0, wrist] = np.nan  # the first frame: held from the frames before, when given
    out, held = hold_missing(joints, 5, before)
    assert held.sum() == 1 + 3 + 5 + 2
    assert held[0, 0, wrist] and held[10:13, 0, wrist].all() and held[20:25, 0, wrist].all()
    assert np.isnan(out[25:28, 0, wrist]).all() and np.isnan(out[30:33, 1]).all()
    np.testing.assert_array_equal(out[~held], joints[~held])  # placed joints untouched
    # the wrist keeps its offset from the trunk of frame 9: it walks on with the body, errs by its swing only
    trunk = truth[:, 0, [5, 6, 11, 12]].mean(axis=1)
    np.testing.assert_allclose(out[10:13, 0, wrist], trunk[10:13] + truth[9, 0, wrist] - trunk[9], atol=1e-12)
    assert np.linalg.norm(out[10:13, 0, wrist] - truth[10:13, 0, wrist], axis=-1).max() < 0.1
    np.testing.assert_array_equal(out[5:7, 1, hip], truth[[4, 4], 1, hip])  # no trunk there: held in place
    # causal: a frame's result does not depend on any later frame
    later = joints.copy()
    later[13:] += 1.0
    np.testing.assert_array_equal(hold_missing(later, 5, before)[0][:13], out[:13])
    assert not hold_missing(joints, 5)[1][0].any()  # without frames before, the first frame holds nothing
