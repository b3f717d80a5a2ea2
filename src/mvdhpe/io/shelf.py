"""Reader of the Shelf benchmark as laid out by the 4D Association repository.

Folder: ``calibration.json`` (K, world-to-camera RT in metres, image size per camera
"0".."4"), ``gt.txt`` (SHELF15 3D poses of test frames 300-600) and
``detection/<camera>.txt`` (OpenPose BODY_25 part candidates and part-affinity scores,
not grouped into persons). Frames are numbered as in the Shelf test split (300-600).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import Camera, Intrinsics, Pose
from ..errors import DataError
from ..poses import Poses3D
from .keypoints2d import Detections2D
from .paf_grouping import BODY25_PAF_PAIRS, GroupingConfig, group_body25

FIRST_FRAME = 300


def is_shelf(root: Path) -> bool:
    return (root / "calibration.json").is_file() and (root / "gt.txt").is_file()


def load_shelf_cameras(root: str | Path) -> list[Camera]:
    """The five Shelf cameras (names "0".."4"), no lens distortion."""
    path = Path(root) / "calibration.json"
    try:
        doc = json.loads(path.read_text())
        cams = []
        for name in sorted(doc, key=int):
            entry = doc[name]
            K = np.asarray(entry["K"], dtype=np.float64).reshape(3, 3)
            w, h = (int(v) for v in entry["imgSize"])
            pose = Pose.from_matrix(np.asarray(entry["RT"], dtype=np.float64).reshape(3, 4))
            cams.append(Camera(name, Intrinsics(K, w, h), pose))
    except FileNotFoundError:
        raise DataError(f"Shelf calibration not found: {path}") from None
    except (KeyError, ValueError, TypeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path} is not a Shelf calibration file: {exc}") from None
    return cams


class _Tokens:
    """Whitespace-separated numbers of a text file, read in order."""

    def __init__(self, path: Path):
        try:
            self.values = np.array(path.read_text().split(), dtype=np.float64)
        except FileNotFoundError:
            raise DataError(f"file not found: {path}") from None
        except ValueError as exc:
            raise DataError(f"{path} holds a non-number: {exc}") from None
        self.pos = 0
        self.path = path

    def take(self, n: int) -> np.ndarray:
        if self.pos + n > len(self.values):
            raise DataError(f"{self.path} ends early (needed {n} more numbers at position {self.pos})")
        out = self.values[self.pos : self.pos + n]
        self.pos += n
        return out

    def int(self) -> int:
        return int(self.take(1)[0])


def load_shelf_gt(root: str | Path) -> Poses3D:
    """SHELF15 ground truth of every test frame, metres, person ids 0-3.

    A joint whose fourth row (a validity flag) is 0 is NaN.
    """
    tok = _Tokens(Path(root) / "gt.txt")
    n_joints, n_frames = tok.int(), tok.int()
    if n_joints != 15:
        raise DataError(f"{tok.path}: expected 15 joints, header says {n_joints}")
    per_frame: dict[int, dict[int, np.ndarray]] = {}
    for t in range(n_frames):
        persons = {}
        for _ in range(tok.int()):
            pid = tok.int()
            rows = tok.take(4 * 15).reshape(4, 15)
            joints = rows[:3].T.copy()
            joints[rows[3] == 0] = np.nan
            persons[pid] = joints
        per_frame[FIRST_FRAME + t] = persons
    return Poses3D.from_dict(per_frame, "shelf15")


@dataclass(frozen=True)
class BottomUpFrame:
    """OpenPose output of one image before grouping.

    Attributes:
        candidates: 25 arrays (n_j, 3): x, y in pixels and score.
        pafs: 26 arrays (n_a, n_b) of part-affinity scores, BODY25_PAF_PAIRS order.
    """

    candidates: list[np.ndarray]
    pafs: list[np.ndarray]


def load_shelf_candidates(root: str | Path, camera: Camera) -> dict[int, BottomUpFrame]:
    """Ungrouped BODY_25 candidates of one camera per frame (pixel coordinates)."""
    tok = _Tokens(Path(root) / "detection" / f"{camera.name}.txt")
    _, n_frames = tok.int(), tok.int()
    scale = np.array([camera.color.width - 1, camera.color.height - 1], dtype=np.float64)
    out = {}
    for t in range(n_frames):
        cands = []
        for _ in range(25):
            n = tok.int()
            xyz = tok.take(3 * n).reshape(3, n).T.copy()
            xyz[:, :2] *= scale
            cands.append(xyz)
        sizes = [(len(cands[a]), len(cands[b])) for a, b in BODY25_PAF_PAIRS]
        pafs = [tok.take(na * nb).reshape(na, nb) for na, nb in sizes]
        out[FIRST_FRAME + t] = BottomUpFrame(cands, pafs)
    return out


def load_shelf_detections(
    root: str | Path, cameras: list[Camera] | None = None, config: GroupingConfig | None = None
) -> Detections2D:
    """Shelf's OpenPose candidates grouped into BODY_25 persons, for every camera and frame."""
    cameras = cameras or load_shelf_cameras(root)
    kps = {}
    for cam in cameras:
        for frame, bu in load_shelf_candidates(root, cam).items():
            kps[(cam.name, frame)] = group_body25(bu.candidates, bu.pafs, config)
    return Detections2D("body25", kps)
