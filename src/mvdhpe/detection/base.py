"""What every 2D person detector returns, and running one over many images."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from ..errors import InputError
from ..io.keypoints2d import Detections2D
from ..parallel import ordered_map
from ..progress import progress
from ..skeleton import joint_set
from .images import read_image

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PersonDetections:
    """People found in one image.

    Attributes:
        keypoints: (N, J, 3) pixel x, y and score in [0, 1] of the joint set ``skeleton``
            (COCO-17: J = 17; with feet, HALPE_26: J = 26); a joint below the detector's
            keypoint threshold has x = y = NaN and score 0.
        boxes: (N, 5) x0, y0, x1, y1, person score.
        skeleton: "coco17" or "halpe26".
    """

    keypoints: np.ndarray
    boxes: np.ndarray
    skeleton: str = "coco17"

    def __post_init__(self) -> None:
        J = len(joint_set(self.skeleton))
        if self.keypoints.ndim != 3 or self.keypoints.shape[1:] != (J, 3):
            raise InputError(f"keypoints must be (N, {J}, 3), got {self.keypoints.shape}")
        if self.boxes.shape != (len(self.keypoints), 5):
            raise InputError(f"boxes must be ({len(self.keypoints)}, 5), got {self.boxes.shape}")

    def __len__(self) -> int:
        return len(self.keypoints)

    @staticmethod
    def empty(skeleton: str = "coco17") -> PersonDetections:
        return PersonDetections(np.zeros((0, len(joint_set(skeleton)), 3)), np.zeros((0, 5)), skeleton)


def finalize(
    kps: np.ndarray, boxes: np.ndarray, hw: tuple[int, int], person_threshold: float, keypoint_threshold: float,
    nms_iou: float,
) -> PersonDetections:  # fmt: skip
    """A network's raw people in image pixels -> the returned ones: boxes clipped to the image,
    people below ``person_threshold`` dropped, overlapping boxes suppressed (IoU above ``nms_iou``,
    OpenCV's NMS), best first; joints below ``keypoint_threshold`` or outside the image -> NaN, 0.

    Args:
        kps: (N, 17, 3) x, y, score; boxes: (N, 5) x0, y0, x1, y1, score; hw: image height, width.
    """
    h, w = hw
    boxes, kps = boxes.copy(), kps.copy()
    boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(0, w - 1)
    boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(0, h - 1)
    keep = boxes[:, 4] >= person_threshold
    kps, boxes = kps[keep], boxes[keep]
    if len(boxes):
        xywh = np.column_stack([boxes[:, :2], boxes[:, 2:4] - boxes[:, :2]])
        order = np.asarray(cv2.dnn.NMSBoxes(xywh.tolist(), boxes[:, 4].tolist(), person_threshold, nms_iou), int)
        order = order.reshape(-1)[np.argsort(-boxes[order.reshape(-1), 4], kind="stable")]
        kps, boxes = kps[order], boxes[order]
    inside = (kps[..., 0] >= 0) & (kps[..., 0] < w) & (kps[..., 1] >= 0) & (kps[..., 1] < h)
    kps[(kps[..., 2] < keypoint_threshold) | ~inside] = [np.nan, np.nan, 0.0]
    return PersonDetections(kps, boxes)


class Detector(Protocol):
    """Images in, people out: ``detect`` takes one (H, W, 3) uint8 RGB image."""

    name: str

    def detect(self, image: np.ndarray) -> PersonDetections: ...


def detect_images(
    detector: Detector,
    images: Mapping[tuple[str, int], str | Path | np.ndarray],
    refine: Callable[[np.ndarray, PersonDetections], PersonDetections] | None = None,
    on_image: Callable[[tuple[str, int], np.ndarray, PersonDetections], None] | None = None,
    workers: int = 1,
    feet: Callable[[np.ndarray, PersonDetections], PersonDetections] | None = None,
) -> tuple[Detections2D, dict[str, float]]:
    """Run a detector over many views and frames.

    Args:
        images: ``{(view, frame): image file, video frame or (H, W, 3) RGB array}``.
        refine: optional second pass (e.g. :func:`~.refine.TopDownRefiner.refine`).
        on_image: called with (key, RGB image, people) after each image (overlays, sizes).
        workers: processes that detect (0: every core), each with a one-thread network; the
            detections are the same for any number.
        feet: optional last pass that turns COCO-17 people into HALPE_26 ones
            (:meth:`~.feet.BlazePoseFeet.add_feet`).

    Returns:
        COCO-17 detections keyed like ``images`` (HALPE_26 with ``feet``), and timings (seconds:
        read, detect, refine, and feet with ``feet``; summed over the workers).
    """
    kps, boxes = {}, {}
    timing = {"read": 0.0, "detect": 0.0, "refine": 0.0, **({"feet": 0.0} if feet is not None else {})}
    keys = sorted(images)
    jobs = [(key, images[key]) for key in keys]
    context = (detector, refine, workers != 1, on_image is not None, feet)
    found_all = ordered_map(_detect_one, jobs, workers, _DetectJob, context)
    for key, (img, found, seconds) in zip(keys, progress(found_all, "detect images", total=len(keys)), strict=True):
        for name, value in seconds.items():
            timing[name] += value
        kps[key], boxes[key] = found.keypoints, found.boxes
        if on_image is not None:
            on_image(key, img, found)
        log.debug("%s frame %d: %d people", key[0], key[1], len(found))
    return Detections2D("halpe26" if feet is not None else "coco17", kps, boxes), timing


@dataclass
class _DetectJob:
    """What a worker detects with: the detector (one network thread when ``single_thread``), the
    refinement, whether the image goes back with the people (for ``on_image``), and the feet pass."""

    detector: Detector
    refine: Callable[[np.ndarray, PersonDetections], PersonDetections] | None
    single_thread: bool
    return_image: bool
    feet: Callable[[np.ndarray, PersonDetections], PersonDetections] | None = None

    def __post_init__(self) -> None:
        if self.single_thread and hasattr(self.detector, "single_threaded"):
            self.detector = self.detector.single_threaded()
            owner = getattr(self.refine, "__self__", None)  # a refiner's bound method: its model too
            if owner is not None and hasattr(owner, "model"):
                owner.model = self.detector
        feet_owner = getattr(self.feet, "__self__", None)
        if self.single_thread and hasattr(feet_owner, "single_threaded"):
            self.feet = getattr(feet_owner.single_threaded(), self.feet.__name__)


def _detect_one(job: _DetectJob, item: tuple) -> tuple[np.ndarray | None, PersonDetections, dict[str, float]]:
    """(image or None, people, seconds) of one (key, image or file) item."""
    _, img = item
    t0 = time.perf_counter()
    img = img if isinstance(img, np.ndarray) else read_image(img)  # a file or a video frame
    t1 = time.perf_counter()
    found = job.detector.detect(img)
    t2 = time.perf_counter()
    if job.refine is not None and len(found):
        found = job.refine(img, found)
    t3 = time.perf_counter()
    seconds = {"read": t1 - t0, "detect": t2 - t1, "refine": t3 - t2}
    if job.feet is not None:
        found = job.feet(img, found)
        seconds["feet"] = time.perf_counter() - t3
    return (img if job.return_image else None), found, seconds
