"""Evaluation of estimated cameras and 3D poses against ground truth."""

from .camera_metrics import CameraErrors, evaluate_cameras, gauge_transform
from .pose_metrics import PoseScores, evaluate_poses, in_view, match_persons, pcp_correct
from .scores import ALIGNED, aligned_poses, evaluate, time_offset_errors

__all__ = [
    "ALIGNED",
    "aligned_poses",
    "evaluate",
    "CameraErrors",
    "PoseScores",
    "evaluate_cameras",
    "evaluate_poses",
    "gauge_transform",
    "in_view",
    "match_persons",
    "pcp_correct",
    "time_offset_errors",
]
