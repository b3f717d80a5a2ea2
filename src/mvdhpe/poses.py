"""3D poses of several persons over frames, and their JSON-lines / NPZ files.

JSON lines (``.jsonl``): one line per frame,
``{"frame": 12, "skeleton": "coco17", "persons": [{"id": 0, "joints": [[x, y, z], ...],
"confidence": [...], "views": [...]}]}`` with metres and ``null`` for a missing joint.
NPZ: arrays ``frames (T,)``, ``ids (T, K)`` (-1 = empty slot), ``joints (T, K, J, 3)``
(NaN = missing), optional ``confidence (T, K, J)`` and ``views (T, K, J)``, and
``skeleton`` (a string).
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import DataError, InputError
from .io.atomic import write_bytes, write_lines
from .skeleton import convert, joint_set


@dataclass(frozen=True, eq=False)
class Poses3D:
    """Persons' 3D joints per frame, padded to the largest person count K.

    Attributes:
        frames: (T,) frame indices, increasing.
        ids: (T, K) person ids, -1 where a slot is empty (its joints are NaN).
        joints: (T, K, J, 3) metres, NaN where missing.
        skeleton: joint set name of J (see :mod:`mvdhpe.skeleton`).
        confidence: optional (T, K, J) per-joint confidence.
        views: optional (T, K, J) number of views that supported each joint.
    """

    frames: np.ndarray
    ids: np.ndarray
    joints: np.ndarray
    skeleton: str = "coco17"
    confidence: np.ndarray | None = None
    views: np.ndarray | None = None

    def __post_init__(self) -> None:
        frames = _whole("frames", self.frames).reshape(-1)
        ids = _whole("ids", self.ids)
        joints = np.asarray(self.joints, dtype=np.float64)
        J = len(joint_set(self.skeleton))
        T = len(frames)
        if ids.ndim != 2 or ids.shape[0] != T or joints.shape != (T, ids.shape[1], J, 3):
            raise InputError(
                f"Poses3D needs frames (T,), ids (T, K), joints (T, K, {J}, 3); "
                f"got {frames.shape}, {ids.shape}, {joints.shape}"
            )
        if T > 1 and np.any(np.diff(frames) <= 0):
            raise InputError("Poses3D frames must be strictly increasing")
        empty = ids < 0
        object.__setattr__(self, "frames", frames)
        object.__setattr__(self, "ids", np.where(empty, -1, ids))
        object.__setattr__(self, "joints", np.where(empty[..., None, None], np.nan, joints))
        for name, dtype, blank in (("confidence", np.float64, np.nan), ("views", np.int64, 0)):
            val = getattr(self, name)
            if val is not None:
                val = np.asarray(val, dtype=dtype) if dtype is np.float64 else _whole(name, val)
                if val.shape != joints.shape[:3]:
                    raise InputError(f"{name} must be {joints.shape[:3]}, got {val.shape}")
                object.__setattr__(self, name, np.where(empty[..., None], blank, val).astype(dtype, copy=False))

    @classmethod
    def from_dict(cls, per_frame: dict[int, dict[int, np.ndarray]], skeleton: str = "coco17") -> Poses3D:
        """From ``{frame: {person id: (J, 3) joints}}``."""
        frames = sorted(per_frame)
        K = max((len(p) for p in per_frame.values()), default=0)
        J = len(joint_set(skeleton))
        ids = np.full((len(frames), K), -1, dtype=np.int64)
        joints = np.full((len(frames), K, J, 3), np.nan)
        for t, f in enumerate(frames):
            for k, pid in enumerate(sorted(per_frame[f])):
                ids[t, k] = pid
                joints[t, k] = per_frame[f][pid]
        return cls(np.array(frames, dtype=np.int64), ids, joints, skeleton)

    @property
    def num_frames(self) -> int:
        return len(self.frames)

    def person_ids(self) -> np.ndarray:
        """Sorted unique person ids."""
        return np.unique(self.ids[self.ids >= 0])

    def tracks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each person's joints along the frames: ids (P,), tracks (T, P, J, 3) (NaN where the person is
        absent) and the (T, K) slot of each track (-1 for empty slots), for :meth:`with_tracks`."""
        persons = self.person_ids()
        tracks = np.full((len(self.frames), len(persons)) + self.joints.shape[2:], np.nan)
        slot = np.full(self.ids.shape, -1)
        for i, pid in enumerate(persons):
            t, k = np.nonzero(self.ids == pid)
            tracks[t, i] = self.joints[t, k]
            slot[t, k] = i
        return persons, tracks, slot

    def with_tracks(self, tracks: np.ndarray, slot: np.ndarray, views: np.ndarray | None = None) -> Poses3D:
        """The same persons with joints from ``tracks`` (T, P, J, 3) (and ``views`` (T, P, J)) by ``slot``."""
        joints = self.joints.copy()
        out_views = None if self.views is None else self.views.copy()
        t, k = np.nonzero(slot >= 0)
        joints[t, k] = tracks[t, slot[t, k]]
        if views is not None and out_views is not None:
            out_views[t, k] = views[t, slot[t, k]]
        return Poses3D(self.frames, self.ids, joints, self.skeleton, self.confidence, out_views)

    def frame(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Persons of one frame: ids (K',) and joints (K', J, 3); empty if the frame is absent."""
        hit = np.nonzero(self.frames == frame)[0]
        if len(hit) == 0:
            return np.zeros(0, np.int64), np.zeros((0, len(joint_set(self.skeleton)), 3))
        t = hit[0]
        used = self.ids[t] >= 0
        return self.ids[t, used], self.joints[t, used]

    def at_frames(self, frames) -> Poses3D:
        """These poses on the frames that are also in ``frames`` (in order)."""
        keep = np.isin(self.frames, np.asarray(list(frames), dtype=self.frames.dtype))
        conf = None if self.confidence is None else self.confidence[keep]
        views = None if self.views is None else self.views[keep]
        return Poses3D(self.frames[keep], self.ids[keep], self.joints[keep], self.skeleton, conf, views)

    def to_skeleton(self, skeleton: str) -> Poses3D:
        """The same persons in another joint set (see :func:`mvdhpe.skeleton.convert`)."""
        if skeleton == self.skeleton:
            return self
        return Poses3D(self.frames, self.ids, convert(self.joints, self.skeleton, skeleton), skeleton)

    def transformed(self, pose) -> Poses3D:
        """The same persons with every joint mapped by a rigid ``pose`` (:class:`mvdhpe.camera.Pose`)."""
        return Poses3D(self.frames, self.ids, pose.apply(self.joints), self.skeleton, self.confidence, self.views)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Poses3D):
            return NotImplemented
        same = self.skeleton == other.skeleton and all(
            np.array_equal(a, b, equal_nan=True)
            for a, b in ((self.frames, other.frames), (self.ids, other.ids), (self.joints, other.joints))
        )
        for name in ("confidence", "views"):
            a, b = getattr(self, name), getattr(other, name)
            same &= (a is None and b is None) or (
                a is not None and b is not None and np.array_equal(a, b, equal_nan=True)
            )
        return bool(same)


def _whole(name: str, values) -> np.ndarray:
    """``values`` as int64; InputError when they are not whole numbers (NaN, 1.5, 1e30, text)."""
    arr = np.asarray(values)
    if arr.dtype.kind == "f" and not np.all((arr == np.round(arr)) & (np.abs(arr) < 2**62)):
        raise InputError(f"Poses3D {name} must be whole numbers")
    if arr.dtype.kind not in "iuf" and arr.size:
        raise InputError(f"Poses3D {name} must be numbers, got {arr.dtype}")
    return arr.astype(np.int64)


def save_poses(path: str | Path, poses: Poses3D) -> Path:
    """Write poses atomically as ``.jsonl`` or ``.npz`` (chosen by the suffix)."""
    path = Path(path)
    if path.suffix == ".npz":
        arrays = {"frames": poses.frames, "ids": poses.ids, "joints": poses.joints, "skeleton": poses.skeleton}
        for name in ("confidence", "views"):
            if getattr(poses, name) is not None:
                arrays[name] = getattr(poses, name)
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        return write_bytes(path, buf.getvalue())
    if path.suffix == ".jsonl":
        return write_lines(path, (json.dumps(rec) + "\n" for rec in _records(poses)))
    raise InputError(f"poses file must end in .jsonl or .npz, got {path.name}")


def _nullable(a: np.ndarray) -> list:
    return [None if not np.all(np.isfinite(v)) else np.asarray(v).tolist() for v in a]


def _records(poses: Poses3D):
    for t, frame in enumerate(poses.frames):
        persons = []
        for k in np.nonzero(poses.ids[t] >= 0)[0]:
            rec = {"id": int(poses.ids[t, k]), "joints": _nullable(poses.joints[t, k])}
            if poses.confidence is not None:
                rec["confidence"] = _nullable(poses.confidence[t, k])
            if poses.views is not None:
                rec["views"] = poses.views[t, k].tolist()
            persons.append(rec)
        yield {"frame": int(frame), "skeleton": poses.skeleton, "persons": persons}


def load_poses(path: str | Path) -> Poses3D:
    """Read a ``.jsonl`` or ``.npz`` poses file written by :func:`save_poses`."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"poses file not found: {path}")
    if path.suffix not in (".npz", ".jsonl"):
        raise DataError(f"poses file must end in .jsonl or .npz, got {path.name}")
    try:
        return _from_npz(path) if path.suffix == ".npz" else _from_records(path)
    except _BAD_FILE as exc:
        raise DataError(f"{path} is not a valid poses file: {exc!r}") from None


_BAD_FILE = (KeyError, ValueError, TypeError, IndexError, AttributeError, OverflowError, EOFError, RecursionError,
             UnicodeDecodeError, zipfile.BadZipFile, InputError)  # fmt: skip


def _from_npz(path: Path) -> Poses3D:
    try:
        z = np.load(path, allow_pickle=False)
    except OSError as exc:  # numpy's word for "not an .npy / .npz file"
        raise ValueError(str(exc)) from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ValueError("an .npy array, not an .npz archive")
    with z:
        extra = {k: z[k] for k in ("confidence", "views") if k in z}
        if z["skeleton"].shape != () or z["skeleton"].dtype.kind != "U":
            raise ValueError("'skeleton' must be a string")
        return Poses3D(z["frames"], z["ids"], z["joints"], str(z["skeleton"]), **extra)


def _from_records(path: Path) -> Poses3D:
    recs = [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
    skeleton = str(recs[0].get("skeleton", "coco17")) if recs else "coco17"
    J = len(joint_set(skeleton))
    frames = [int(r["frame"]) for r in recs]
    K = max((len(r["persons"]) for r in recs), default=0)
    ids = np.full((len(recs), K), -1, np.int64)
    joints = np.full((len(recs), K, J, 3), np.nan)
    conf = np.full((len(recs), K, J), np.nan)
    views = np.zeros((len(recs), K, J), np.int64)
    has_conf = has_views = False
    for t, rec in enumerate(recs):
        for k, p in enumerate(rec["persons"]):
            ids[t, k] = p["id"]
            joints[t, k] = [[np.nan] * 3 if j is None else j for j in p["joints"]]
            if "confidence" in p:
                has_conf = True
                conf[t, k] = [np.nan if c is None else c for c in p["confidence"]]
            if "views" in p:
                has_views = True
                views[t, k] = p["views"]
    return Poses3D(
        np.array(frames, np.int64), ids, joints, skeleton, conf if has_conf else None, views if has_views else None
    )
