"""Video files as a camera's colour frames, read frame by frame (nothing is extracted to disk).

A colour-only camera may bring one video (``.mp4``, ``.avi``, ``.mov``, ``.mkv``; any codec
OpenCV's FFmpeg reads) instead of a folder of images: frame i of the session is the video's
i-th decoded frame. :class:`VideoFrame` names one frame; :func:`read_video_frame` decodes it,
keeping each file open and reading on from the last frame, so frames read in order cost one
decode each (a frame out of order is reached by seeking, then checked against the position
the decoder reports). FFmpeg's own messages are silenced (a bad file gets one error naming it);
set ``OPENCV_FFMPEG_LOGLEVEL`` (e.g. 24, warnings) to see them.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import DataError

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v")
_OPEN: dict[Path, tuple[cv2.VideoCapture, int]] = {}  # path -> (capture, index of the next frame it reads)
_MAX_OPEN = 16


@dataclass(frozen=True)
class VideoFrame:
    """Frame ``index`` (0-based, in decoding order) of the video at ``path``."""

    path: Path
    index: int

    def __str__(self) -> str:
        return f"{self.path}[frame {self.index}]"


def is_video(path: str | Path) -> bool:
    return Path(path).suffix.lower() in VIDEO_SUFFIXES


def _capture(path: Path) -> cv2.VideoCapture:
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # read when FFmpeg first opens a file
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise DataError(f"{path} is not a video OpenCV can read (missing, corrupt, or a codec its FFmpeg lacks)")
    return cap


def video_info(path: str | Path) -> tuple[int, float, tuple[int, int]]:
    """Frames (counted by decoding them, as container headers can be wrong), frames per second and
    (width, height) of a video."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"video not found: {path}")
    cap = _capture(path)
    fps, size = (
        cap.get(cv2.CAP_PROP_FPS),
        (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))),
    )
    count = 0
    while cap.grab():
        count += 1
    cap.release()
    if count == 0:
        raise DataError(f"{path} holds no decodable frame")
    return count, float(fps), size


def read_video_frame(frame: VideoFrame) -> np.ndarray:
    """(H, W, 3) uint8 BGR image of one video frame; DataError when the video has no such frame."""
    path = frame.path
    cap, nxt = _OPEN.pop(path, (None, 0))
    if cap is None:
        if len(_OPEN) >= _MAX_OPEN:
            old, _ = _OPEN.pop(next(iter(_OPEN)))
            old.release()
        cap = _capture(path)
    if frame.index != nxt:
        cap.set(cv2.CAP_PROP_POS_FRAMES, frame.index)
        at = int(cap.get(cv2.CAP_PROP_POS_FRAMES))
        if at != frame.index:
            cap.release()
            raise DataError(f"{path}: cannot seek to frame {frame.index} (the decoder is at {at}); "
                            "re-encode the video with regular key frames (e.g. ffmpeg -g 30)")  # fmt: skip
    ok, img = cap.read()
    if not ok or img is None:
        cap.release()
        raise DataError(f"{path} has no frame {frame.index} (it ends earlier, or the file is truncated)")
    _OPEN[path] = (cap, frame.index + 1)
    return img
