"""Pose2Sim trials in and out: a trial folder becomes a session, our results go back in its layout.

A Pose2Sim trial (the folder ``Pose2Sim.runAll()`` runs in) holds::

    TRIAL/Config.toml              settings ([pose] pose_model, [project] frame_rate, participant_height)
    TRIAL/videos/cam01.mp4 ...     one video per camera (optional when pose/ is there)
    TRIAL/pose/cam01_json/         OpenPose-format JSON per frame: cam01_000000.json ...
    TRIAL/calibration/Calib*.toml  cameras (Pose2Sim picks the newest .toml); or in the project
                                   folder above a batch of trials, with its own Config.toml

:func:`import_trial` writes a session: cameras named after the videos or JSON folders (sorted by
their last number, the order in which Pose2Sim pairs them with the calibration's cameras), their intrinsics from the
calibration, each video hard-linked (copied across file systems) as ``<camera>/color.<ext>``,
the 2D keypoints as ``<camera>/keypoints2d.json`` in their own joint set (HALPE_26 keeps its
feet), the frame rate, and the mean of ``participant_height`` as ``[metadata] stature_m`` (the
metric scale without depth). ``mvdhpe run SESSION --calibration TRIAL/calibration/Calib.toml``
then uses the trial's extrinsics; without it the cameras are calibrated from the people.

:func:`export_trial` writes a results folder back: ``Calib_mvdhpe.toml`` beside the calibration the
trial uses (the newest .toml there, so Pose2Sim's later stages use it) and
``pose-3d/<trial>_P<n>_<first>-<last>.trc`` per
person (``<trial>_<first>-<last>.trc`` for one), the markers named as Pose2Sim names them and their
gaps filled as Pose2Sim fills its own (:data:`POSE2SIM_MAX_GAP`), so that ``Pose2Sim.filtering()``,
``markerAugmentation()`` and ``kinematics()`` run on them (a marker no view ever placed, such as the
small toes that BlazePose does not give, stays NaN; the marker augmentation needs the small toes).
"""

from __future__ import annotations

import logging
import os
import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import DataError, InputError
from ..poses import Poses3D, load_poses
from .atomic import write_dir, write_text
from .calibration import dumps_calibration, load_calibration, read_toml
from .keypoints2d import WHOLEBODY, Detections2D, load_openpose_folder
from .session import SessionWriter
from .trc import save_trc
from .video import VIDEO_SUFFIXES, video_info

log = logging.getLogger(__name__)

#: Pose2Sim's ``pose_model`` names (lower case) -> the layout of its JSON files (see ``load_openpose_folder``).
POSE_MODELS = {
    "body_with_feet": "halpe26", "halpe_26": "halpe26", "lower_body": "halpe26", "body": "coco17",
    "coco_17": "coco17", "whole_body": WHOLEBODY, "whole_body_wrist": WHOLEBODY, "coco_133": WHOLEBODY,
    "coco_133_wrist": WHOLEBODY, "body_25": "body25", "body_25b": "body25b", "coco": "openpose18",
}  # fmt: skip
EXPORTED_CALIBRATION = "Calib_mvdhpe.toml"
#: Gaps interpolated in the exported TRC files (Pose2Sim's ``interp_if_gap_smaller_than``); longer ones and
#: the ends take the nearest value, as Pose2Sim's own triangulation fills them.
POSE2SIM_MAX_GAP = 20


def is_trial(path: str | Path) -> bool:
    """A folder with Pose2Sim's ``pose/`` JSON folders or ``videos/``, and a Config.toml here or above."""
    p = Path(path)
    return p.is_dir() and ((p / "pose").is_dir() or (p / "videos").is_dir()) and _config_path(p) is not None


def _config_path(trial: Path) -> Path | None:
    return next((d / "Config.toml" for d in (trial, trial.parent) if (d / "Config.toml").is_file()), None)


def trial_config(trial: Path) -> dict:
    """The trial's settings: the project's Config.toml above it, overridden by its own."""
    out: dict = {}
    for d in (trial.parent, trial):
        if (d / "Config.toml").is_file():
            for section, table in read_toml(d / "Config.toml").items():
                out[section] = {**out.get(section, {}), **table} if isinstance(table, dict) else table
    return out


def trial_calibration(trial: str | Path) -> Path | None:
    """The calibration file Pose2Sim would use: the newest .toml of ``calibration/`` in the trial, else the project."""
    for d in (Path(trial) / "calibration", Path(trial).parent / "calibration"):
        files = sorted(d.glob("*.toml")) if d.is_dir() else []
        if files:
            return max(files, key=lambda f: f.stat().st_mtime_ns)
    return None


def _camera_order(name: str) -> tuple:
    """Sort key of camera names as Pose2Sim sorts them: by their last number (cam2 before cam10), then by name."""
    numbers = re.findall(r"\d+", name)
    return (int(numbers[-1]) if numbers else -1, name)


def _sources(trial: Path) -> dict[str, dict[str, Path]]:
    """Per camera name (in Pose2Sim's order), its ``video`` and its ``pose`` JSON folder (either may be absent)."""
    out: dict[str, dict[str, Path]] = {}
    videos = trial / "videos"
    for f in sorted(videos.iterdir()) if videos.is_dir() else []:
        if f.suffix.lower() in VIDEO_SUFFIXES:
            out.setdefault(f.stem, {})["video"] = f
    pose = trial / "pose"
    for d in sorted(pose.iterdir()) if pose.is_dir() else []:
        if d.is_dir() and d.name.endswith("_json"):
            out.setdefault(d.name[: -len("_json")], {})["pose"] = d
    if not out:
        raise DataError(f"{trial}: no videos in videos/ and no <camera>_json folders in pose/")
    for later in ("pose-sync", "pose-associated"):
        if (trial / later).is_dir():
            log.warning("%s: %s/ is left aside: mvdhpe reads pose/ and does its own synchronisation and association "
                        "(cameras without a sync cable: set [metadata] synchronised = false in the session's "
                        "cameras.toml)", trial, later)  # fmt: skip
    return dict(sorted(out.items(), key=lambda item: _camera_order(item[0])))


def _cameras(trial: Path, names: list[str]) -> list[Camera]:
    """Intrinsics of each camera from the trial's calibration, matched by name, else in order."""
    path = trial_calibration(trial)
    if path is None:
        raise DataError(f"{trial}: no calibration/*.toml in the trial or its project: the cameras' intrinsics "
                        "are needed (Pose2Sim's calibration; its extrinsics may be left out)")  # fmt: skip
    cams = load_calibration(path, with_pose=False)
    by_name = {c.name: c for c in cams}
    if set(names) <= set(by_name):
        return [by_name[n] for n in names]
    if len(cams) != len(names):
        raise DataError(f"{path} has {len(cams)} cameras ({', '.join(by_name)}) but the trial {len(names)} "
                        f"({', '.join(names)}): they are paired in order, so the counts must agree")  # fmt: skip
    return [replace(c, name=n) for n, c in zip(names, cams, strict=True)]


def _fps(config: dict, sources: dict[str, dict[str, Path]]) -> float:
    rate = config.get("project", {}).get("frame_rate", "auto")
    if isinstance(rate, int | float) and not isinstance(rate, bool) and rate > 0:
        return float(rate)
    video = next((s["video"] for s in sources.values() if "video" in s), None)
    fps = video_info(video)[1] if video is not None else 0.0
    return fps if fps > 0 else 30.0


def _stature(config: dict) -> float | None:
    """The mean of ``participant_height`` (one height or a list; 'auto': None)."""
    h = config.get("project", {}).get("participant_height", "auto")
    heights = h if isinstance(h, list) else [h]
    if not heights or not all(isinstance(v, int | float) and not isinstance(v, bool) and 0.5 <= v <= 2.5
                              for v in heights):  # fmt: skip
        return None
    return float(np.mean(heights))


def _keypoints(sources: dict[str, dict[str, Path]], pose_model: str) -> Detections2D | None:
    """Every camera's pose JSON, in the layout ``pose_model`` names (DataError for one mvdhpe does not read)."""
    hint = POSE_MODELS.get(pose_model.lower())
    if hint is None and any("pose" in s for s in sources.values()):
        raise DataError(f"Config.toml [pose] pose_model = {pose_model!r}: mvdhpe reads the JSON of "
                        f"{', '.join(sorted(POSE_MODELS))}")  # fmt: skip
    det = None
    for name, src in sources.items():
        if "pose" in src:
            one = load_openpose_folder(src["pose"], name, hint)
            det = one if det is None else det.merged(one)
    return det


def import_trial(trial: str | Path, out: str | Path, overwrite: bool = False) -> list[str]:
    """Write a session at ``out`` from a Pose2Sim trial (see the module docstring); returns what it did, by line."""
    trial = Path(trial)
    config, sources = trial_config(trial), _sources(trial)
    names = list(sources)
    missing = [n for n, s in sources.items() if "video" not in s and "pose" not in s]
    if missing:
        raise DataError(f"{trial}: cameras {missing} have neither a video nor pose JSON")
    cameras = _cameras(trial, names)
    pose_model = str(config.get("pose", {}).get("pose_model", "Body_with_feet"))
    det = _keypoints(sources, pose_model)
    if det is not None and set(det.views) != set(names):
        lacking = sorted(set(names) - set(det.views))
        raise DataError(f"{trial}: cameras {lacking} have a video but no pose/<camera>_json folder: run Pose2Sim's "
                        "pose estimation on every video, or leave out the camera's video")  # fmt: skip
    stature = _stature(config)
    meta = {"stature_m": stature} if stature else {}
    lines = [f"cameras {', '.join(names)} (intrinsics from {trial_calibration(trial)})"]
    with SessionWriter(out, cameras, _fps(config, sources), overwrite=overwrite, metadata=meta) as writer:
        for name, src in sources.items():
            if "video" in src:
                _link(src["video"], Path(out) / name / f"color{src['video'].suffix.lower()}")
        if det is not None:
            writer.write_keypoints(det)
            lines.append(f"2D keypoints: {det.skeleton}, {len(det.frames)} frames")
    if not any("video" in s for s in sources.values()):
        lines.append("no videos: keypoints only (give the calibration: mvdhpe run --calibration FILE)")
    if stature:
        lines.append(f"stature {stature:.2f} m (participant_height) for the metric scale without depth")
    return lines


def _link(src: Path, dest: Path) -> None:
    """``dest`` as a hard link to ``src`` (a copy across file systems)."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.unlink(missing_ok=True)
    try:
        os.link(src, dest)
    except OSError:
        shutil.copyfile(src, dest)


def export_trial(
    results: str | Path, trial: str | Path, fps: float | None = None, overwrite: bool = False
) -> list[Path]:
    """Write a results folder's calibration and poses into a Pose2Sim trial; returns the files written.

    The TRC files replace ``pose-3d/`` as a whole (only with ``overwrite`` when it holds files:
    Pose2Sim's later stages read every TRC there); the calibration goes last, beside the one the
    trial uses (``calibration/`` of the trial, else of its project).

    Raises:
        DataError: ``trial`` is not a Pose2Sim trial, the results folder lacks ``calibration.toml`` or
            ``poses3d.npz``, or ``pose-3d/`` holds files and ``overwrite`` is not given.
        InputError: ``fps`` is not positive.
    """
    results, trial = Path(results), Path(trial)
    if not is_trial(trial):
        raise DataError(f"{trial} is not a Pose2Sim trial (videos/ or pose/, and a Config.toml here or in the "
                        "folder above): give the trial the session was imported from")  # fmt: skip
    for name in ("calibration.toml", "poses3d.npz"):
        if not (results / name).is_file():
            raise DataError(f"{results} has no {name}: give the --out folder of mvdhpe run")
    rate = float(fps) if fps is not None else _fps(trial_config(trial), _sources(trial))
    if not rate > 0:
        raise InputError(f"--fps must be positive, got {fps}")
    folder = trial / "pose-3d"
    held = sorted(p.name for p in folder.iterdir()) if folder.is_dir() else []
    if held and not overwrite:
        raise DataError(f"{folder} already holds {', '.join(held[:4])}{' ...' * (len(held) > 4)}: Pose2Sim's later "
                        "stages read every TRC file there; move them, or replace the folder (--overwrite)")  # fmt: skip
    poses = load_poses(results / "poses3d.npz")
    names = trial_trc_names(poses, trial.resolve().name)
    write_dir(folder, lambda tmp: save_trc(tmp, poses, rate, names=names, fill_gaps=POSE2SIM_MAX_GAP))
    used = trial_calibration(trial)
    calib = (used.parent if used is not None else trial / "calibration") / EXPORTED_CALIBRATION
    cams = load_calibration(results / "calibration.toml")
    return [folder / n for n in names.values()] + [write_text(calib, dumps_calibration(cams, {"source": "mvdhpe"}))]


def trial_trc_names(poses: Poses3D, trial: str) -> dict[int, str]:
    """Per person id, the TRC file name Pose2Sim gives it: ``<trial>_P<n>_<first>-<last>.trc`` (n from 0 in
    id order; no ``_P<n>`` for one person), first and last the frames it spans."""
    ids = [int(p) for p in poses.person_ids()]
    out = {}
    for n, pid in enumerate(ids):
        rows = np.flatnonzero((poses.ids == pid).any(axis=1))
        stem = f"{trial}_P{n}" if len(ids) > 1 else trial
        out[pid] = f"{stem}_{int(poses.frames[rows[0]])}-{int(poses.frames[rows[-1]])}.trc"
    return out
