"""``mvdhpe detect``: people in every image a path names -> COCO keypoint JSON and overlays."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from ..io.keypoints2d import Detections2D, save_coco_keypoints
from ..overlay import draw_boxes, draw_skeletons, save_image
from .base import Detector, detect_images
from .feet import BlazePoseFeet
from .images import find_images
from .movenet import MoveNet, MoveNetConfig
from .refine import RefineConfig, TopDownRefiner

log = logging.getLogger(__name__)

KEYPOINTS_FILE = "keypoints2d.json"
OVERLAY_DIR = "overlays"
OVERLAY_WIDTH = 960


@dataclass
class DetectionRun:
    """What :func:`detect_path` found and wrote.

    Attributes:
        detections: COCO-17 people per (view, frame) (HALPE_26 with feet).
        images: the source image of every (view, frame).
        keypoints_file: the COCO keypoint JSON written.
        overlays: overlay image per (view, frame) (empty when not asked for).
        seconds: time spent reading, detecting and refining.
    """

    detections: Detections2D
    images: dict[tuple[str, int], Path]
    keypoints_file: Path
    overlays: dict[tuple[str, int], Path] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)


def overlay_image(image: np.ndarray, kps: np.ndarray, boxes: np.ndarray, ids: np.ndarray | None = None) -> np.ndarray:
    """Image scaled to ``OVERLAY_WIDTH`` wide with the boxes and skeletons drawn on it."""
    scale = OVERLAY_WIDTH / image.shape[1]
    small = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    draw_boxes(small, boxes, scale, ids)
    return draw_skeletons(small, kps, scale, ids=ids)


BACKENDS = ("movenet", "yolo")


def build_detector(
    backend: str = "movenet", input_sizes: tuple[int, ...] = (), person_threshold: float | None = None,
    keypoint_threshold: float | None = None, model_path: str | Path | None = None,
) -> Detector:  # fmt: skip
    """A detector by back-end name; settings left as None keep the back-end's defaults."""
    given = {k: v for k, v in (("person_threshold", person_threshold), ("keypoint_threshold", keypoint_threshold))
             if v is not None}  # fmt: skip
    if backend == "movenet":
        sizes = {"input_size": input_sizes[0], "extra_sizes": tuple(input_sizes[1:])} if input_sizes else {}
        return MoveNet(MoveNetConfig(**sizes, **given), model_path)
    if backend == "yolo":
        from .yolo import YoloConfig, YoloPose

        if len(input_sizes) > 1:
            raise InputError("the YOLO back-end takes one input size (that of its ONNX export)")
        return YoloPose(YoloConfig(**({"input_size": input_sizes[0]} if input_sizes else {}), **given), model_path)
    raise InputError(f"unknown detector back-end {backend!r}; choose one of {', '.join(BACKENDS)}")


def detect_path(
    path: str | Path,
    out: str | Path,
    detector: Detector | None = None,
    refine: RefineConfig | None = None,
    overlays: bool = True,
    feet: BlazePoseFeet | None = None,
) -> DetectionRun:
    """Detect people in an image, a folder of images, per-camera folders or a session.

    Writes ``OUT/keypoints2d.json`` (COCO keypoints; each image entry names its camera, frame
    and source file) and, with ``overlays``, ``OUT/overlays/<view>_<frame>.jpg``. Every file is
    written atomically; the JSON last.

    Args:
        detector: default :class:`~.movenet.MoveNet` with its defaults.
        refine: top-down second pass (MoveNet only).
        feet: last pass that adds heels and big toes (HALPE_26 detections).
    """
    images = find_images(path)
    model = detector if detector is not None else MoveNet()
    if refine is not None and not isinstance(model, MoveNet):
        raise InputError("top-down refinement needs the MoveNet back-end")
    refiner = TopDownRefiner(model, refine).refine if refine is not None else None
    out = Path(out)
    entries, written = {}, {}

    def keep(key, image, found):
        entries[key] = (str(images[key]), image.shape[1], image.shape[0])
        if overlays:
            picture = overlay_image(image, found.keypoints, found.boxes)
            written[key] = save_image(out / OVERLAY_DIR / f"{key[0]}_{key[1]:06d}.jpg", picture)

    det, seconds = detect_images(model, images, refiner, keep, feet=feet.add_feet if feet is not None else None)
    keypoints_file = save_coco_keypoints(out / KEYPOINTS_FILE, det, entries)
    log.info("%d images, %d people", len(images), sum(len(k) for k in det.keypoints.values()))
    return DetectionRun(det, images, keypoints_file, written, seconds)
