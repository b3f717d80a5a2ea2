"""Calibration sequenced with association: what combines the two independent stages.

:mod:`.calibration` knows nothing of :mod:`.association`; the steps that need both are here:

- the geometric second round: every detection re-associated with the first round's cameras
  (:func:`.association.geometric.label_frames`), then calibrated again and kept when it fits
  better (:func:`.calibration.calibrate.second_round`);
- ``mvdhpe run``'s calibration from its ``[calibrate]`` settings (also ``mvdhpe bench stature``):
  a real detector's tolerances and the second round for real keypoints;
- a given calibration checked on the people associated by geometry with it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from .association.geometric import label_frames
from .association.session import associate_with_cameras
from .calibration.calibrate import (
    CalibrationConfig,
    CalibrationResult,
    Relabel,
    auto_method,
    auto_tolerance,
    calibrate,
    real_keypoints,
)
from .calibration.given import check_given, given_cameras
from .calibration.sample import calibration_frames
from .camera import Camera
from .config import CalibrateSettings, scale_settings
from .io.labels import Labels
from .io.session import Session


def geometric_relabel(session: Session) -> Relabel:
    """``relabel(cameras)``: every frame of ``session`` associated by geometry with ``cameras``,
    ``{(camera, frame): (N,)}`` labels unique per frame."""

    def relabel(cameras: Sequence[Camera]) -> Labels:
        return label_frames(session.load_keypoints_cached(), cameras, session.frames)

    return relabel


def calibrate_rounds(
    session: Session, labels: Labels, config: CalibrationConfig | None = None, reassociate: bool = False
) -> CalibrationResult:
    """:func:`.calibration.calibrate.calibrate` on ``labels``; with ``reassociate``, then a geometric second round."""
    return calibrate(session, labels, config, geometric_relabel(session) if reassociate else None)


def run_config(
    session: Session, settings: CalibrateSettings, seed: int, detected: bool = False
) -> tuple[CalibrationConfig, bool]:
    """The calibration of ``[calibrate]`` settings and whether it has the second round: the method
    (auto: ours with depth, rgb without), the tolerance (auto: a real detector's for real keypoints,
    i.e. ``detected`` ones or a rig without depth), the second round (auto: for real keypoints),
    the stature (unset: the session's ``[metadata] stature_m``)."""
    cams = session.cameras
    reassociate = real_keypoints(cams, detected) if settings.reassociate == "auto" else settings.reassociate == "yes"
    method = settings.method if settings.method != "auto" else auto_method(cams)
    if not settings.stature_m and session.stature_m:
        settings = replace(settings, stature_m=session.stature_m)
    config = CalibrationConfig(method=method, icp=settings.icp, floor=settings.floor, feet=settings.feet, seed=seed,
                               tolerance_scale=settings.tolerance_scale or auto_tolerance(cams, detected),
                               **scale_settings(settings))  # fmt: skip
    return config, reassociate


def calibrate_with_settings(
    session: Session, labels: Labels, settings: CalibrateSettings, seed: int, detected: bool = False
) -> CalibrationResult:
    """Calibrate as ``mvdhpe run`` does with ``settings`` (:func:`run_config`); ``detected``: keypoints of the run's
    detector."""
    config, reassociate = run_config(session, settings, seed, detected)
    return calibrate_rounds(session, labels, config, reassociate)


def calibrate_given(
    session: Session, path: str | Path, sample_frames: int, tolerance_scale: float = 1.0
) -> tuple[list[Camera], dict]:
    """The session's cameras with the extrinsics of the file ``path`` and a calibration report holding the
    match (``given``) and the self-checks (``checks``) on at most ``sample_frames`` frame-sets chosen as
    for calibrating (:func:`.calibration.sample.calibration_frames`), associated by geometry with them."""
    cams, given = given_cameras(path, session.cameras)
    names = [c.name for c in session.cameras]
    sample = session.subset(calibration_frames(session.load_keypoints_cached(), names, session.frames, sample_frames))
    checks = check_given(sample, cams, associate_with_cameras(sample, cams).labels, tolerance_scale)
    return cams, {"given": given, "scale": {"source": "given calibration"}, "world": {"frame": "the given one's"},
                  "checks": checks}  # fmt: skip
