"""Evaluation of estimated cameras and 3D poses against ground truth."""

from .camera_metrics import CameraErrors, evaluate_cameras
from .pose_metrics import PoseScores, evaluate_poses, match_persons, pcp_correct

__all__ = ["CameraErrors", "PoseScores", "evaluate_cameras", "evaluate_poses", "match_persons", "pcp_correct"]
