"""Temporal smoothing: less noise, no lag (savgol) or under a frame of lag (One Euro), gaps respected."""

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
