"""Feet for the people a whole-image detector found: Google's BlazePose (full) landmark network
on each person's crop, run with LiteRT, gives heels and big toes -> HALPE_26 keypoints.

The weights are not part of this package: they are read at run time from the PyPI package
``mediapipe`` (member ``mediapipe/modules/pose_landmark/pose_landmark_full.tflite``, Apache-2.0),
installed without its requirements (none of its code is used), or from a ``.tflite`` file the
user names. The network takes a (256, 256, 3) float RGB crop in [0, 1] and returns 39 landmarks
x (x, y, z, visibility logit, presence logit) in crop pixels (33 body landmarks, then auxiliary
ones), a pose-presence score, a segmentation mask, (64, 64, 39) heatmap logits (used to refine
x, y, as MediaPipe does) and world landmarks.

The crop is a square around the person's box (grown by ``scale``, as BlazePose's ROI is), turned
so that the hip-to-shoulder direction points up (BlazePose's alignment) when both hips and both
shoulders are known, upright otherwise. COCO-17 stays the whole-image detector's; BlazePose
gives the heels (its landmarks 29, 30) and the big toes (its "foot index" 31, 32, the tip of
the foot); small toes, head top, neck and pelvis are left missing (NaN, score 0).
"""

from __future__ import annotations

import copy
import importlib.metadata
import logging
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from ..errors import DataError, InputError
from ..skeleton import COCO17, COCO17_MIRROR, HALPE26
from .base import PersonDetections

log = logging.getLogger(__name__)

WEIGHTS_PACKAGE = "mediapipe"
MODEL_MEMBER = "mediapipe/modules/pose_landmark/pose_landmark_full.tflite"
INSTALL_HINT = (
    'install the feet model with: pip install "mvdhpe[detect]" && pip install --no-deps mediapipe==0.10.21 '
    "(only the BlazePose weights inside it are read; --no-deps: its own requirements pin numpy<2 and a GUI "
    "OpenCV), or pass the path of a BlazePose pose_landmark_full.tflite file"
)
INPUT = 256  # the network's square input side
HEATMAP = 64  # side of its heatmaps
KERNEL = 7  # heatmap window of MediaPipe's landmark refinement
#: BlazePose landmark of every COCO-17 joint (nose, eyes, ears, shoulders ... ankles).
BLAZE_COCO17 = np.array([0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28])
#: (HALPE_26 index, BlazePose landmark) of the feet it gives: heels and big toes (its foot index).
BLAZE_FEET = tuple(
    (HALPE26.index(name), lm)
    for name, lm in (("left_heel", 29), ("right_heel", 30), ("left_big_toe", 31), ("right_big_toe", 32))
)
#: ``landmarks[BLAZE_MIRROR]`` swaps BlazePose's left and right landmarks (eyes 1-3 <-> 4-6, then pairs).
BLAZE_MIRROR = np.array([0, 4, 5, 6, 1, 2, 3] + [i + 1 if i % 2 else i - 1 for i in range(7, 33)])
_ANKLES = (COCO17.index("left_ankle"), COCO17.index("right_ankle"))
_HIPS = [COCO17.index("left_hip"), COCO17.index("right_hip")]
_SHOULDERS = [COCO17.index("left_shoulder"), COCO17.index("right_shoulder")]


@dataclass(frozen=True)
class FeetConfig:
    """BlazePose feet settings.

    Attributes:
        scale: the crop's side is the person box's longer side times this (BlazePose's ROI
            margin is 1.25).
        rotate: turn the crop so that mid-hips to mid-shoulders points up (BlazePose's alignment).
        min_presence: the network's pose-presence score below which a crop gives no feet.
        keypoint_threshold: feet scoring below this (score = min(visibility, presence)) are NaN, 0.
        max_person_offset: BlazePose's person must be the detector's: the median distance
            between their confident COCO-17 joints at most this fraction of the crop side.
        max_ankle_offset: a foot is kept only when BlazePose's ankle is within this fraction
            of the crop side of the detector's (or the detector has no such ankle).
        threads: CPU threads of the LiteRT interpreter.
    """

    scale: float = 1.25
    rotate: bool = True
    min_presence: float = 0.5
    keypoint_threshold: float = 0.3
    max_person_offset: float = 0.1
    max_ankle_offset: float = 0.05
    threads: int = 2

    def __post_init__(self) -> None:
        if not 1.0 <= self.scale <= 3.0:
            raise InputError(f"scale must be in [1, 3], got {self.scale}")
        for name in ("min_presence", "keypoint_threshold", "max_person_offset", "max_ankle_offset"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise InputError(f"{name} must be in [0, 1], got {getattr(self, name)}")


def _bundled_model() -> Path:
    try:
        files = importlib.metadata.files(WEIGHTS_PACKAGE) or []
    except importlib.metadata.PackageNotFoundError:
        raise DataError(f"BlazePose weights not found ({WEIGHTS_PACKAGE} is not installed): {INSTALL_HINT}") from None
    found = [f for f in files if str(f) == MODEL_MEMBER]
    if not found:
        raise DataError(f"{WEIGHTS_PACKAGE} is installed but holds no {MODEL_MEMBER}: {INSTALL_HINT}")
    return Path(found[0].locate())


def load_feet_model(path: str | Path | None = None) -> bytes:
    """The BlazePose full landmark TFLite flatbuffer: from ``path`` or the installed ``mediapipe``."""
    path = Path(path) if path is not None else _bundled_model()
    if not path.is_file():
        raise DataError(f"BlazePose model file not found: {path}")
    return path.read_bytes()


def crop_transform(box: np.ndarray, kps: np.ndarray, config: FeetConfig) -> np.ndarray:
    """(2, 3) affine map from crop pixels (continuous, 0..256) to image pixels for one person.

    Args:
        box: (5,) x0, y0, x1, y1, score; kps: (17, 3) the person's COCO-17 x, y, score (NaN: missing).
    """
    centre = np.array([box[0] + box[2], box[1] + box[3]]) / 2
    side = max(box[2] - box[0], box[3] - box[1], 1.0) * config.scale
    angle = 0.0
    hips, shoulders = kps[_HIPS, :2].mean(axis=0), kps[_SHOULDERS, :2].mean(axis=0)
    if config.rotate and np.isfinite(hips).all() and np.isfinite(shoulders).all():
        up = shoulders - hips
        angle = float(np.arctan2(up[0], -up[1]))  # the body axis, clockwise from the image's up
    c, s = np.cos(angle), np.sin(angle)
    linear = side / INPUT * np.array([[c, -s], [s, c]])
    return np.column_stack([linear, centre - linear @ [INPUT / 2, INPUT / 2]])


def warp_crop(image: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """(256, 256, 3) uint8 crop of an RGB image under :func:`crop_transform`'s map (black outside)."""
    # OpenCV samples at pixel centres: crop pixel u is continuous u + 0.5, image index = continuous - 0.5
    cv_map = transform.copy()
    cv_map[:, 2] += transform[:, :2] @ [0.5, 0.5] - 0.5
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    return cv2.warpAffine(image, cv_map, (INPUT, INPUT), flags=flags, borderMode=cv2.BORDER_CONSTANT)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def refine_from_heatmap(xy: np.ndarray, heatmap: np.ndarray, min_confidence: float = 0.5) -> np.ndarray:
    """MediaPipe's landmark refinement: each landmark moves to the sigmoid-weighted mean cell of its
    7x7 heatmap window when the window's peak is at least ``min_confidence``.

    Args:
        xy: (L, 2) crop pixels; heatmap: (64, 64, L) logits. Returns (L, 2) crop pixels.
    """
    out = xy.copy()
    cells = np.floor(xy / INPUT * HEATMAP).astype(int)
    half = (KERNEL - 1) // 2
    for j, (col, row) in enumerate(cells):
        if not (0 <= col < HEATMAP and 0 <= row < HEATMAP):
            continue
        rows = slice(max(0, row - half), min(HEATMAP, row + half + 1))
        cols = slice(max(0, col - half), min(HEATMAP, col + half + 1))
        weight = _sigmoid(heatmap[rows, cols, j].astype(np.float64))
        if weight.max() < min_confidence:
            continue
        r, c = np.mgrid[rows, cols]
        out[j] = np.array([(c * weight).sum(), (r * weight).sum()]) / weight.sum() * (INPUT / HEATMAP)
    return out


class BlazePoseFeet:
    """Second, per-person pass that adds feet (``add_feet``: COCO-17 people in, HALPE_26 out)."""

    name = "blazepose-feet"

    def __init__(self, config: FeetConfig | None = None, model_path: str | Path | None = None):
        self.config = config or FeetConfig()
        self._model = load_feet_model(model_path)
        self._interpreter = None

    def __getstate__(self) -> dict:  # to a worker process: the model, not its interpreter
        return {"config": self.config, "_model": self._model, "_interpreter": None}

    def single_threaded(self) -> BlazePoseFeet:
        """The same stage with one interpreter thread (for one of several worker processes)."""
        other = copy.copy(self)
        other.config, other._interpreter = replace(self.config, threads=1), None
        return other

    def _run(self, crop: np.ndarray) -> tuple[np.ndarray, float]:
        """(39, 5) landmarks (x, y crop pixels, z, visibility, presence in [0, 1]) and the pose score."""
        if self._interpreter is None:
            from .movenet import _interpreter

            self._interpreter = _interpreter(self._model, self.config.threads)
            self._interpreter.allocate_tensors()
        it = self._interpreter
        it.set_tensor(it.get_input_details()[0]["index"], (crop.astype(np.float32) / 255.0)[None])
        it.invoke()
        landmarks, flag, _, heatmap, _ = (it.get_tensor(d["index"])[0] for d in it.get_output_details())
        out = np.array(landmarks, np.float64).reshape(-1, 5)
        out[:, 3:] = _sigmoid(out[:, 3:])
        out[:, :2] = refine_from_heatmap(out[:, :2], heatmap)
        return out, float(np.ravel(flag)[0])

    def landmarks(self, image: np.ndarray, box: np.ndarray, kps: np.ndarray) -> tuple[np.ndarray, float]:
        """BlazePose's 33 landmarks of one person as (33, 3) image x, y and score, and its pose score.

        Args:
            image: (H, W, 3) uint8 RGB; box: (5,) the person's box; kps: (17, 3) its COCO-17 keypoints.
        """
        transform = crop_transform(box, kps, self.config)
        raw, presence = self._run(warp_crop(image, transform))
        xy = raw[:33, :2] @ transform[:, :2].T + transform[:, 2]
        return np.column_stack([xy, np.minimum(raw[:33, 3], raw[:33, 4])]), presence

    def add_feet(self, image: np.ndarray, found: PersonDetections) -> PersonDetections:
        """HALPE_26 people: ``found``'s COCO-17 joints and boxes, and BlazePose's heels and big toes."""
        out = np.full((len(found), len(HALPE26), 3), [np.nan, np.nan, 0.0])
        out[:, :17] = found.keypoints
        for n, (box, kps) in enumerate(zip(found.boxes, found.keypoints, strict=True)):
            blaze, presence = self.landmarks(image, box, kps)
            if presence >= self.config.min_presence:
                side = max(box[2] - box[0], box[3] - box[1], 1.0) * self.config.scale
                out[n] = merge_feet(out[n], blaze, side, image.shape[:2], self.config)
        return PersonDetections(out, found.boxes.copy(), "halpe26")


def merge_feet(
    person: np.ndarray, blaze: np.ndarray, side: float, hw: tuple[int, int], config: FeetConfig
) -> np.ndarray:
    """A HALPE_26 person with the feet of its BlazePose landmarks, when both are the same person.

    BlazePose's left and right follow the detector's ankles; a foot is kept when its score
    passes ``config.keypoint_threshold``, it lies in the image and BlazePose's ankle is near the
    detector's.

    Args:
        person: (26, 3) HALPE_26 x, y, score (COCO-17 filled); blaze: (33, 3) BlazePose landmarks
            in image pixels; side: crop side (pixels); hw: image height, width.
    """
    out = person.copy()
    if not _same_person(person[:17], blaze[BLAZE_COCO17], side, config):
        log.debug("BlazePose found another person (or none) in the crop: no feet")
        return out
    if _swapped(person[list(_ANKLES), :2], blaze[BLAZE_COCO17[list(_ANKLES)], :2]):
        blaze = blaze[BLAZE_MIRROR]
    h, w = hw
    for j, lm in BLAZE_FEET:
        ankle = _ANKLES[0 if HALPE26[j].startswith("left") else 1]
        offset = np.linalg.norm(person[ankle, :2] - blaze[BLAZE_COCO17[ankle], :2])
        near = not np.isfinite(person[ankle, 0]) or offset <= config.max_ankle_offset * side
        x, y, score = blaze[lm]
        if near and score >= config.keypoint_threshold and 0 <= x < w and 0 <= y < h:
            out[j] = x, y, score
    return out


def _same_person(detected: np.ndarray, body: np.ndarray, side: float, config: FeetConfig) -> bool:
    """Whether (17, 3) detected COCO-17 joints and BlazePose's (17, 3) are one person: over at
    least 4 joints confident in both, their median distance (either way round: BlazePose may see
    the person mirrored) within ``max_person_offset`` of the crop side."""
    known = np.isfinite(detected[:, 0]) & (detected[:, 2] >= config.keypoint_threshold)
    medians = []
    for other in (body, body[list(COCO17_MIRROR)]):
        both = known & (other[:, 2] >= 0.5)
        if both.sum() >= 4:
            medians.append(np.median(np.linalg.norm(detected[both, :2] - other[both, :2], axis=1)))
    return bool(medians) and min(medians) <= config.max_person_offset * side


def _swapped(detected: np.ndarray, blaze: np.ndarray) -> bool:
    """Whether BlazePose's (2, 2) left, right ankles match the detector's the other way round."""
    if not np.isfinite(detected).all():
        return False
    straight = np.linalg.norm(detected - blaze, axis=1).sum()
    crossed = np.linalg.norm(detected - blaze[::-1], axis=1).sum()
    return bool(crossed < straight)
