"""Recognise a folder or file (session, Shelf, Panoptic, results) and load what it holds."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from ..camera import Camera
from ..errors import DataError
from ..poses import Poses3D, load_poses
from . import panoptic, session, shelf
from .calibration import load_calibration

RESULT_POSES = ("poses3d.npz", "poses3d.jsonl")
RESULT_CALIBRATION = "calibration.toml"


@dataclass
class DatasetInfo:
    """What a folder holds, for ``mvdhpe info``.

    Attributes:
        kind: "session", "shelf", "panoptic", "panoptic-images" or "results".
        cameras: (name, type, width, height, has depth) per camera.
        frames: number of synchronised frames (0 when unknown).
        gt_cameras, gt_poses: whether true extrinsics / 3D poses are present.
        persons: distinct person ids in the 3D poses (0 when none).
        notes: extra lines to show.
    """

    kind: str
    path: Path
    cameras: list[tuple[str, str, int, int, bool]]
    frames: int
    gt_cameras: bool
    gt_poses: bool
    persons: int = 0
    notes: list[str] = field(default_factory=list)

    def camera_types(self) -> Counter:
        return Counter(c[1] for c in self.cameras)

    def to_dict(self) -> dict:
        """Plain JSON-ready form."""
        return {
            "kind": self.kind,
            "path": str(self.path),
            "frames": self.frames,
            "cameras": [{"name": n, "type": t, "size": [w, h], "depth": d} for n, t, w, h, d in self.cameras],
            "gt_cameras": self.gt_cameras,
            "gt_poses": self.gt_poses,
            "persons": self.persons,
            "notes": self.notes,
        }


def _rows(cameras: list[Camera], kind: str = "rgb") -> list[tuple[str, str, int, int, bool]]:
    return [(c.name, "rgbd" if c.is_rgbd else kind, c.color.width, c.color.height, c.is_rgbd) for c in cameras]


def _results_poses(root: Path) -> Path | None:
    return next((root / n for n in RESULT_POSES if (root / n).is_file()), None)


def _kind(root: Path) -> str:
    if root.is_file():
        return "file"
    if not root.is_dir():
        raise DataError(f"no such file or folder: {root}")
    if session.is_session(root):
        return "session"
    if shelf.is_shelf(root):
        return "shelf"
    if (root / RESULT_CALIBRATION).is_file() or _results_poses(root):
        return "results"  # before Panoptic: our calibration_report.json matches its calibration_*.json
    calib = panoptic.find_calibration(root)
    if calib is not None:
        return "panoptic" if (root / "hdPose3d_stage1_coco19").is_dir() else "panoptic-images"
    raise DataError(
        f"{root} is not a session (cameras.toml), Shelf (calibration.json + gt.txt), "
        f"Panoptic (calibration_*.json) or results folder (calibration.toml / poses3d.npz)"
    )


def describe(path: str | Path) -> DatasetInfo:
    """Summarise a session, Shelf, Panoptic or results folder."""
    root = Path(path)
    kind = _kind(root)
    if kind == "session":
        s = session.load_session(root)
        gt = s.load_gt_poses()
        only = [f"keypoints only (no colour frames): {', '.join(s.keypoints_only)}"] if s.keypoints_only else []
        if not s.synchronised:
            only.append("clock: unsynchronised (mvdhpe run finds the cameras' time offsets from the people)")
        elif s.frame_shifts:
            only.append("clock: one, from the time offsets given in cameras.toml ([metadata] time_offsets)")
        return DatasetInfo(
            kind,
            root,
            _rows(list(s.cameras)),
            len(s.frames),
            s.gt_calibration_path is not None,
            gt is not None,
            len(gt.person_ids()) if gt else 0,
            [f"fps: {s.fps:g}", *only],
        )
    if kind == "shelf":
        gt = shelf.load_shelf_gt(root)
        notes = ["2D: OpenPose BODY_25 candidates (detection/)" if (root / "detection").is_dir() else "2D: none"]
        return DatasetInfo(
            kind, root, _rows(shelf.load_shelf_cameras(root)), gt.num_frames, True, True, len(gt.person_ids()), notes
        )
    if kind in ("panoptic", "panoptic-images"):
        return _describe_panoptic(root, kind)
    cams, poses = load_reference(root)
    return DatasetInfo(
        "results",
        root,
        _rows(cams or []),
        poses.num_frames if poses else 0,
        cams is not None,
        poses is not None,
        len(poses.person_ids()) if poses else 0,
    )


def _describe_panoptic(root: Path, kind: str) -> DatasetInfo:
    cams = panoptic.load_panoptic_cameras(panoptic.find_calibration(root))
    if kind == "panoptic":
        poses = panoptic.load_panoptic_poses(root / "hdPose3d_stage1_coco19")
        rows = [(c.camera.name, c.type, c.camera.color.width, c.camera.color.height, False) for c in cams]
        return DatasetInfo(kind, root, rows, poses.num_frames, True, True, len(poses.person_ids()))
    images = panoptic.find_panoptic_images(root)
    rows = [
        (c.camera.name, c.type, c.camera.color.width, c.camera.color.height, False)
        for c in cams
        if c.camera.name in images
    ]
    stamps = set.intersection(*(set(v) for v in images.values())) if images else set()
    notes = [f"calibration lists {len(cams)} cameras; images for {len(images)}"]
    return DatasetInfo(kind, root, rows, len(stamps), True, False, 0, notes)


def load_reference(path: str | Path) -> tuple[list[Camera] | None, Poses3D | None]:
    """Cameras and 3D poses a folder or file provides (ground truth or estimates).

    Sessions give their ``gt/``; Shelf and Panoptic their calibration and poses; a results
    folder its ``calibration.toml`` and ``poses3d.npz`` / ``poses3d.jsonl``; a ``.toml``
    file is a calibration and a ``.npz`` / ``.jsonl`` file holds poses.
    """
    root = Path(path)
    kind = _kind(root)
    if kind == "file":
        if root.suffix == ".toml":
            return load_calibration(root), None
        return None, load_poses(root)
    if kind == "session":
        s = session.load_session(root)
        return s.load_gt_cameras(), s.load_gt_poses()
    if kind == "shelf":
        return shelf.load_shelf_cameras(root), shelf.load_shelf_gt(root)
    if kind in ("panoptic", "panoptic-images"):
        cams = [c.camera for c in panoptic.load_panoptic_cameras(panoptic.find_calibration(root))]
        if kind == "panoptic-images":
            images = panoptic.find_panoptic_images(root)
            return [c for c in cams if c.name in images], None
        return cams, panoptic.load_panoptic_poses(root / "hdPose3d_stage1_coco19")
    calib = root / RESULT_CALIBRATION
    poses = _results_poses(root)
    return (load_calibration(calib) if calib.is_file() else None), (load_poses(poses) if poses else None)
