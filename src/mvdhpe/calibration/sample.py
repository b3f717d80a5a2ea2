"""Which frame-sets calibrate: a bounded sample, spread over the recording.

Calibration (and the appearance association that feeds it) costs time in the number of
frame-sets, but the cameras do not get better beyond a few hundred of them: what counts is
people in many places of the shared views. The recording is cut into ``budget`` equal spans of
time and each span gives its best frame-set: the most cameras that see someone, then the most
well-detected people. Spans spread the sample in time, hence over the places people walked.
"""

from __future__ import annotations

import numpy as np

from ..io.keypoints2d import Detections2D

GOOD_KEYPOINTS = 8  # a detection with this many keypoints of score >= GOOD_SCORE is a well-detected person
GOOD_SCORE = 0.3


def frame_scores(det: Detections2D, cameras: list[str], frames) -> np.ndarray:
    """(F,) score of each frame-set: 1000 x cameras seeing a well-detected person + such persons."""
    scores = np.zeros(len(frames))
    for i, frame in enumerate(frames):
        per_cam = []
        for cam in cameras:
            kp = det.get(cam, int(frame), "coco17")  # the same choice with or without feet
            per_cam.append(int(((kp[..., 2] >= GOOD_SCORE).sum(axis=-1) >= GOOD_KEYPOINTS).sum()) if len(kp) else 0)
        per_cam = np.array(per_cam)
        scores[i] = 1000 * (per_cam > 0).sum() + per_cam.sum()
    return scores


def calibration_frames(det: Detections2D, cameras: list[str], frames, budget: int) -> tuple[int, ...]:
    """At most ``budget`` frame numbers (all of them when ``budget`` is 0 or not smaller), sorted:
    the best-scoring frame-set of each of ``budget`` equal spans of ``frames``."""
    frames = [int(f) for f in frames]
    if budget <= 0 or len(frames) <= budget:
        return tuple(frames)
    scores = frame_scores(det, cameras, frames)
    picks = [span[int(np.argmax(scores[span]))] for span in np.array_split(np.arange(len(frames)), budget)]
    return tuple(frames[i] for i in picks)
