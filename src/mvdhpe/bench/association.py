"""``mvdhpe bench association``: cross-view matching and tracking scores, simulated and Shelf."""

from __future__ import annotations

import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from ..association.session import METHODS, AssociationResult, associate, score
from ..calibration.calibrate import (
    CalibrationConfig,
)
from ..errors import CalibrationError
from ..io.session import Session
from .common import open_session, shelf_labels

log = logging.getLogger(__name__)


def bench_association(
    preset: str = "office", frames: int = 200, size: str = "default", seed: int = 0, mocap: str | None = None,
    session: str | None = None, calibration: str | None = None, embedding: bool = False, chain: bool = False,
) -> dict:  # fmt: skip
    """Association scores of the 3D descriptor (top-level keys) and the RGB baseline (``rgb.*``),
    with ``embedding`` also of the MobileNetV2 embedding alone and appended to the 3D descriptor
    (``embedding.*``, ``3d+embedding.*``; needs ``mvdhpe[embedding]``), and with a ``calibration``
    file of the geometric association (``geometric.*``) and of the 3D descriptor joined with where
    each person stands (``3d+position.*``, depth sessions).

    With ``chain``, what ``mvdhpe run`` does without any calibration: cameras calibrated from the
    appearance labels, then geometric association with them (``chain.*`` from the 3D descriptor's
    labels, ``rgb.chain.*`` from the RGB baseline's; ``*.calibrate_seconds``).

    Simulates ``preset`` into a temporary folder unless an existing ``session`` is given.
    """
    from ..association.embedding import MobileNetV2Embedder
    from ..association.session import EMBEDDING_METHODS, associate_with_cameras
    from ..io.calibration import load_calibration

    embedder = MobileNetV2Embedder() if embedding else None
    with tempfile.TemporaryDirectory() as tmp:
        s = open_session(preset, frames, size, seed, mocap, session, tmp)
        out: dict = {"preset": str(s.root) if session else preset, "frames": len(s.frames), "cameras": len(s.cameras)}
        for method in METHODS + (EMBEDDING_METHODS if embedding else ()):
            result = associate(s, method, seed=seed, embedder=embedder)
            prefix = "" if method == "3d" else f"{method}."
            out.update({prefix + k: v for k, v in score(s, result).items()})
            if chain and method in METHODS:
                out.update({f"{prefix}chain.{k}": v for k, v in _chain_scores(s, result, seed).items()})
        if calibration:
            cams = load_calibration(calibration)
            scores = score(s, associate_with_cameras(s, cams))
            out.update({"geometric." + k: v for k, v in scores.items() if not k.startswith("speed.describe")})
            if all(c.is_rgbd for c in s.cameras):
                joined = score(s, associate(s, "3d", seed=seed, cameras=cams))
                out.update({"3d+position." + k: v for k, v in joined.items()})
    return out


def _chain_scores(session: Session, appearance: AssociationResult, seed: int) -> dict:
    """Scores of the geometric association with cameras calibrated from ``appearance`` labels
    (the defaults of ``mvdhpe run`` on a simulated session); ``{"error": why}`` when calibration fails."""
    from ..association.session import associate_with_cameras
    from ..calibration.calibrate import calibrate

    t0 = time.perf_counter()
    try:
        cams = calibrate(session, appearance.labels, CalibrationConfig(seed=seed)).cameras
    except CalibrationError as err:
        log.warning("calibration from the appearance labels failed: %s", err)
        return {"error": str(err)}
    seconds = time.perf_counter() - t0
    scores = score(session, associate_with_cameras(session, cams))
    return {**{k: v for k, v in scores.items() if not k.startswith("speed.describe")}, "calibrate_seconds": seconds}


def bench_association_shelf(root: str | Path) -> dict:
    """Geometric association of Shelf's grouped OpenPose detections with its true cameras.

    Reference: each detection's true person from :func:`shelf_labels`; detections that fit no
    annotated person (Shelf leaves some people unannotated) are left out of the scores.
    """
    from ..association.geometric import associate_geometric
    from ..association.metrics import matching_scores
    from ..io.shelf import load_shelf_cameras, load_shelf_detections, load_shelf_gt

    cams, truth = load_shelf_cameras(root), load_shelf_gt(root)
    det = load_shelf_detections(root, cams)
    ref = shelf_labels(cams, truth, det)
    coco = det.to_skeleton("coco17")
    frames, seconds = [], 0.0
    for frame in truth.frames:
        kps = [coco.get(c.name, int(frame)) for c in cams]
        t0 = time.perf_counter()
        pred = associate_geometric(cams, kps)
        seconds += time.perf_counter() - t0
        t = np.concatenate([ref[(c.name, int(frame))] for c in cams])
        p = np.concatenate(pred)
        v = np.concatenate([np.full(len(k), i) for i, k in enumerate(kps)])
        keep = t >= 0
        frames.append((t[keep], p[keep], v[keep]))
    out = {"dataset": "shelf", "frames": len(truth.frames), "cameras": len(cams), **matching_scores(frames)}
    out["speed.associate_fps"] = len(truth.frames) / seconds if seconds else float("inf")
    return out
