"""Top-down refinement: run the keypoint network again on each person's crop.

A person who covers a small part of a large image gets few network pixels in the whole-image
pass; the crop pass sees the same person at ``crop_size`` pixels. The crop detection that
overlaps the first box most replaces the first detection's joints wherever it is more confident.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .base import PersonDetections
from .movenet import STRIDE, MoveNet


@dataclass(frozen=True)
class RefineConfig:
    """Attributes:
    crop_size: side (pixels) of the square network input of each crop.
    margin: the crop is the person's box grown by this fraction of its longer side on every side.
    min_iou: a crop detection is the same person only when its box overlaps the first one this much.
    """

    crop_size: int = 256
    margin: float = 0.15
    min_iou: float = 0.5

    def __post_init__(self) -> None:
        if self.crop_size < STRIDE or self.crop_size % STRIDE:
            raise InputError(f"crop_size must be a positive multiple of {STRIDE}, got {self.crop_size}")


def _iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    lo = np.maximum(box[:2], boxes[:, :2])
    hi = np.minimum(box[2:4], boxes[:, 2:4])
    inter = np.prod((hi - lo).clip(0), axis=1)
    area = lambda b: np.prod((b[..., 2:4] - b[..., :2]).clip(0), axis=-1)  # noqa: E731
    return inter / np.maximum(area(box) + area(boxes) - inter, 1e-9)


def square_crop(box: np.ndarray, margin: float, hw: tuple[int, int]) -> tuple[int, int, int, int]:
    """Square window (x0, y0, x1, y1), integer pixels inside the image, around a grown box."""
    h, w = hw
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    side = max(box[2] - box[0], box[3] - box[1]) * (1 + 2 * margin)
    side = int(np.clip(side, STRIDE, max(h, w)))
    x0 = int(np.clip(round(cx - side / 2), 0, max(w - side, 0)))
    y0 = int(np.clip(round(cy - side / 2), 0, max(h - side, 0)))
    return x0, y0, min(x0 + side, w), min(y0 + side, h)


class TopDownRefiner:
    """Second, per-person pass of a :class:`~.movenet.MoveNet` detector."""

    def __init__(self, model: MoveNet, config: RefineConfig | None = None):
        self.model = model
        self.config = config or RefineConfig()

    def refine(self, image: np.ndarray, found: PersonDetections) -> PersonDetections:
        """Joints of every person in ``found`` re-estimated on its crop of ``image``."""
        cfg = self.config
        kps = found.keypoints.copy()
        for n, box in enumerate(found.boxes):
            x0, y0, x1, y1 = square_crop(box, cfg.margin, image.shape[:2])
            crop = self.model.detect(image[y0:y1, x0:x1], input_size=cfg.crop_size)
            if not len(crop):
                continue
            shifted = crop.boxes[:, :4] + [x0, y0, x0, y0]
            overlap = _iou(box, shifted)
            best = int(np.argmax(overlap))
            if overlap[best] < cfg.min_iou:
                continue
            new = crop.keypoints[best] + [x0, y0, 0.0]
            better = new[:, 2] > kps[n, :, 2]
            kps[n, better] = new[better]
        return PersonDetections(kps, found.boxes.copy())
