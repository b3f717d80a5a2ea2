"""Decoding image files with errors that name the file and say what is wrong with it.

OpenCV decodes a truncated JPEG or PNG without failing (the missing rows come out grey), so
files are also checked for their end marker: JPEG's EOI (``FF D9``), PNG's ``IEND`` chunk.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import DataError

_JPEG_START, _JPEG_END = b"\xff\xd8", b"\xff\xd9"
_PNG_START, _PNG_END = b"\x89PNG", b"IEND"


def _truncated(data: bytes) -> bool:
    if data.startswith(_JPEG_START):
        return _JPEG_END not in data[-64:]  # some writers pad after EOI
    if data.startswith(_PNG_START):
        return _PNG_END not in data[-16:]
    return False


def decode_image(path: str | Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    """The image in ``path`` as OpenCV reads it (colour images BGR).

    Raises:
        DataError: the file is missing, empty, truncated or not a decodable image.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise DataError(f"image not found: {path}") from None
    if not data:
        raise DataError(f"{path} is empty (0 bytes): re-export or re-copy the image")
    if _truncated(data):
        raise DataError(f"{path} is truncated (the file ends before the image does): re-copy it")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None or img.size == 0:
        raise DataError(f"{path} is not a readable image (corrupt or unsupported format; use JPEG or PNG)")
    return img
