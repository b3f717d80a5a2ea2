"""Person labels of 2D detections: ``{camera: {frame: [id, ...]}}`` JSON, one id per detection.

The same layout holds the simulator's true identities (``gt/detection_ids.json``) and the
track ids that association writes, so every consumer reads both the same way. Ids follow the
order of the detections in that camera's ``keypoints2d.json``; -1 marks a detection that
belongs to nobody.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import DataError
from .atomic import write_text

Labels = dict[tuple[str, int], np.ndarray]


def dumps_labels(labels: Labels) -> str:
    doc: dict[str, dict[str, list[int]]] = {}
    for (view, frame), ids in sorted(labels.items()):
        doc.setdefault(view, {})[str(frame)] = [int(i) for i in ids]
    return json.dumps(doc)


def save_labels(path: str | Path, labels: Labels) -> Path:
    """Write ``labels[(camera, frame)]`` (N,) atomically."""
    return write_text(path, dumps_labels(labels))


def load_labels(path: str | Path) -> Labels:
    """Read a file written by :func:`save_labels`."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        out = {(v, int(f)): np.array(ids, dtype=np.int64) for v, frames in doc.items() for f, ids in frames.items()}
    except (AttributeError, ValueError, TypeError, OverflowError, RecursionError, UnicodeDecodeError) as exc:
        raise DataError(f"{path} is not a detection label file: {exc}") from None
    bad = next((key for key, ids in out.items() if ids.ndim != 1), None)
    if bad is not None:
        raise DataError(f"{path} is not a detection label file: {bad} must be a flat list of ids")
    return out
