"""2D person detection: boxes and COCO-17 keypoints per image.

Back-ends: :class:`~.movenet.MoveNet` (default: Google MoveNet MultiPose Lightning via LiteRT),
and detections computed elsewhere, read from COCO keypoint JSON
(:func:`mvdhpe.io.keypoints2d.load_coco_keypoints`) or OpenPose JSON
(:func:`mvdhpe.io.keypoints2d.load_openpose_folder`). :class:`~.refine.TopDownRefiner` adds
an optional per-person second pass; :class:`~.feet.BlazePoseFeet` an optional last one that
adds heels and big toes (HALPE_26 detections).
"""

from .base import Detector, PersonDetections, detect_images
from .feet import BlazePoseFeet, FeetConfig
from .images import read_image
from .movenet import MoveNet, MoveNetConfig
from .refine import RefineConfig, TopDownRefiner

__all__ = [
    "BlazePoseFeet",
    "Detector",
    "FeetConfig",
    "MoveNet",
    "MoveNetConfig",
    "PersonDetections",
    "RefineConfig",
    "TopDownRefiner",
    "detect_images",
    "read_image",
]
