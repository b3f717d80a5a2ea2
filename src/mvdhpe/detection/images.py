"""Reading the images a detector runs on, with errors that say what is wrong with the file."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from ..errors import DataError
from ..io.image_files import decode_image
from ..io.video import VIDEO_SUFFIXES, VideoFrame, is_video, read_video_frame, video_info

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


def read_image(path: str | Path | VideoFrame) -> np.ndarray:
    """(H, W, 3) uint8 RGB image from a file or a video frame (grey images are expanded to three channels).

    Raises:
        DataError: the file is missing, empty, truncated or not a decodable image.
    """
    bgr = read_video_frame(path) if isinstance(path, VideoFrame) else decode_image(path, cv2.IMREAD_COLOR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def check_image(image: np.ndarray) -> np.ndarray:
    """Validate an in-memory image: (H, W, 3) uint8 RGB, or (H, W) grey -> (H, W, 3)."""
    from ..errors import InputError

    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 8 or image.shape[1] < 8:
        raise InputError(f"an image must be (H, W, 3) RGB with H, W >= 8, got shape {image.shape}")
    if image.dtype != np.uint8:
        raise InputError(f"an image must be uint8 (0-255), got {image.dtype}")
    return image


_NUMBER = re.compile(r"(\d+)(?!.*\d)")


def _numbered(files: list[Path]) -> dict[int, Path]:
    """Frame number of each image: the last number in its name, or its sorted position."""
    numbers = [_NUMBER.search(f.stem) for f in files]
    keys = [int(m.group(1)) for m in numbers if m]
    if len(keys) == len(files) and len(set(keys)) == len(keys):
        return dict(zip(keys, files, strict=True))
    return dict(enumerate(files))


def _images_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def _video_frames(path: Path) -> dict[tuple[str, int], VideoFrame]:
    return {(path.stem, i): VideoFrame(path, i) for i in range(video_info(path)[0])}


def find_images(path: str | Path) -> dict[tuple[str, int], Path | VideoFrame]:
    """The images a path names, keyed (view, frame).

    - a session folder: its colour frames;
    - an image file: view = its folder's name, frame = the last number in its name (or 0);
    - a video file: view = its name without the suffix, frame = its frames in order;
    - a folder of images: view = the folder's name;
    - a folder of folders of images (one per camera, e.g. Panoptic's ``<camera>/*.jpg``): view = subfolder;
    - a folder of videos (one per camera): view = the video's name without the suffix.

    Raises:
        DataError: the path does not exist or holds no image.
    """
    from ..io.session import is_session, load_session

    path = Path(path)
    if not path.exists():
        raise DataError(f"{path} does not exist")
    if path.is_file() and is_video(path):
        return _video_frames(path)
    if path.is_file():
        if path.suffix.lower() not in IMAGE_SUFFIXES:
            raise DataError(f"{path} is not an image or video file ({', '.join(IMAGE_SUFFIXES + VIDEO_SUFFIXES)})")
        match = _NUMBER.search(path.stem)
        return {(path.parent.name or "0", int(match.group(1)) if match else 0): path}
    if is_session(path):
        session = load_session(path, sync="common")
        return {(v, f): session.color_files[v][f] for v in session.color_files for f in session.frames}
    out = {(path.name, f): p for f, p in _numbered(_images_in(path)).items()}
    for video in sorted(p for p in path.iterdir() if p.is_file() and is_video(p)):
        out.update(_video_frames(video))
    for sub in sorted(p for p in path.iterdir() if p.is_dir()):
        out.update({(sub.name, f): p for f, p in _numbered(_images_in(sub)).items()})
    if not out:
        raise DataError(f"{path} holds no image ({', '.join(IMAGE_SUFFIXES)}) or video ({', '.join(VIDEO_SUFFIXES)}), "
                        "directly or one folder down")  # fmt: skip
    return out
