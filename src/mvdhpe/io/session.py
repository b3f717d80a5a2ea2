"""The session folder: what N RGBD cameras recorded, and optionally the ground truth.

Layout (all names fixed, frame numbers zero-padded to six digits)::

    SESSION/
      cameras.toml                 intrinsics of every camera (calibration layout, no extrinsics)
      <camera>/color/000000.jpg    colour frames (.jpg or .png), 8-bit
      <camera>/color.mp4           or one video of them (.mp4 .avi .mov .mkv .m4v): frame i = its i-th frame
      <camera>/depth/000000.png    depth frames, uint16 millimetres, 0 = no reading
      <camera>/keypoints2d.json    optional 2D detections (COCO keypoint JSON); a camera may have
                                   them and no colour frames (keypoints only: its frames are the
                                   file's, and only the stages that need pixels cannot run)
      gt/calibration.toml          optional true extrinsics (read only by evaluation)
      gt/poses3d.npz               optional true 3D poses (or poses3d.jsonl)
      gt/detection_ids.json        optional true person id of every 2D detection (simulations)
      gt/time_offsets.json         optional true time offsets of unsynchronised cameras (simulations)

``cameras.toml`` uses the tables of :mod:`mvdhpe.io.calibration` without ``rotation`` and
``translation``; a ``[metadata]`` table may give ``fps`` and ``stature_m`` (the people's mean
height in metres, when known: the metric scale of cameras without depth). A camera with ``depth_*`` keys
must have a ``depth/`` folder. Frame *i* of every camera was taken at the same time unless
``[metadata]`` says ``synchronised = false`` (cameras started by hand, without a sync cable):
then each camera's frame numbers are its own, and :mod:`mvdhpe.time_offsets` finds how they
line up (:meth:`Session.shifted` applies that). Offsets known otherwise (a clap, a flash) go
in ``[metadata] time_offsets = {camera = frames, ...}`` (frames after the first camera's
start): the session is then read on the first camera's clock as loaded.
``cameras.toml`` is written last, so an interrupted write never looks like a session.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from ..camera import Camera
from ..depth import depth_from_mm, depth_to_mm, register_depth_to_color
from ..errors import DataError, InputError
from ..poses import Poses3D, load_poses, save_poses
from ..skeleton import mirror_indices
from .atomic import write_bytes, write_text
from .calibration import dumps_calibration, load_calibration, load_metadata, save_calibration
from .image_files import decode_image
from .keypoints2d import (
    Detections2D,
    blend_detections,
    keypoints_in,
    load_coco_keypoints,
    paired_keypoints,
    save_coco_keypoints,
)
from .labels import load_labels, save_labels
from .session_checks import check_depth, check_detections, check_fps, check_keypoint_files
from .video import VIDEO_SUFFIXES, VideoFrame, read_video_frame, video_info

log = logging.getLogger(__name__)

CAMERAS_FILE = "cameras.toml"
COLOR_SUFFIXES = (".jpg", ".jpeg", ".png")
GT_CALIBRATION = Path("gt") / "calibration.toml"
GT_POSES = (Path("gt") / "poses3d.npz", Path("gt") / "poses3d.jsonl")
KEYPOINTS_FILE = "keypoints2d.json"
GT_DETECTION_IDS = Path("gt") / "detection_ids.json"
GT_TIME_OFFSETS = Path("gt") / "time_offsets.json"
PARTIAL_FILE = ".mvdhpe-partial"  # a SessionWriter is (or was, when interrupted) writing this folder


def is_session(root: Path) -> bool:
    return (root / CAMERAS_FILE).is_file()


class FrameFiles(Mapping):
    """Read-only ``{frame: path}`` of one folder's frame files, held as the folder and each file's name (a long
    recording's paths are made when asked for, not kept as path objects)."""

    def __init__(self, folder: Path, names: dict[int, str]):
        self._folder, self._names = folder, names

    def __getitem__(self, frame: int) -> Path:
        return self._folder / self._names[frame]

    def __iter__(self) -> Iterator[int]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def __repr__(self) -> str:
        return f"FrameFiles({str(self._folder)!r}, {len(self)} frames)"

    def renumbered(self, move: int) -> FrameFiles:
        """The same files with frame ``f`` as ``f - move``."""
        return FrameFiles(self._folder, {f - move: name for f, name in self._names.items()})


def _renumbered(files: Mapping, move: int) -> Mapping:
    """``{frame: file}`` with frame ``f`` as ``f - move``."""
    if isinstance(files, FrameFiles):
        return files.renumbered(move)
    return {f - move: p for f, p in files.items()}


def _frame_files(folder: Path, suffixes: tuple[str, ...]) -> FrameFiles:
    names = {}
    for f in sorted(folder.iterdir()) if folder.is_dir() else []:
        if f.suffix.lower() in suffixes and f.stem.isdigit():
            names[int(f.stem)] = f.name
    return FrameFiles(folder, names)


@dataclass(frozen=True, eq=False)
class Session:
    """An opened session folder (see the module docstring).

    Attributes:
        root: the folder.
        cameras: cameras with intrinsics (identity extrinsics: unknown).
        frames: synchronised frame numbers present for every camera.
        fps: frame rate (30 when the folder does not say).
        synchronised: whether frame *i* of every camera is one moment (``[metadata] synchronised``).
        frame_shifts: per camera, its own frame number minus the session's (empty: none; see
            :meth:`shifted`).
        stature_m: the people's mean height (metres; 0: not given).
        sub_frames: for cameras whose keypoints were moved to the true instant between two of
            their frames (:meth:`shifted`), what is needed to read depth at that instant too.
    """

    root: Path
    cameras: tuple[Camera, ...]
    frames: tuple[int, ...]
    fps: float
    color_files: dict[str, Mapping[int, Path | VideoFrame]] = field(repr=False)
    depth_files: dict[str, Mapping[int, Path]] = field(repr=False)
    synchronised: bool = True
    frame_shifts: dict[str, int] = field(default_factory=dict)
    stature_m: float = 0.0
    sub_frames: SubFrames | None = field(default=None, repr=False)

    def camera(self, name: str) -> Camera:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise InputError(f"no camera {name!r} in {self.root}; cameras: {[c.name for c in self.cameras]}")

    @property
    def keypoints_only(self) -> list[str]:
        """Cameras with 2D keypoints but no colour frames."""
        return [c.name for c in self.cameras if c.name not in self.color_files]

    def _file(self, files: dict, view: str, frame: int, what: str) -> Path | VideoFrame:
        self.camera(view)
        if view not in files and what == "colour":
            raise DataError(f"{self.root}: camera {view!r} has keypoints only, no colour frames; add them as "
                            f"{view}/color/000000.jpg ... or {view}/color.mp4")  # fmt: skip
        try:
            return files[view][frame]
        except KeyError:
            raise DataError(f"{self.root}: camera {view!r} has no {what} frame {frame}") from None

    def color_image(self, view: str, frame: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB colour frame."""
        path = self._file(self.color_files, view, frame, "colour")
        img = read_video_frame(path) if isinstance(path, VideoFrame) else decode_image(path, cv2.IMREAD_COLOR)
        cam = self.camera(view)
        if img.shape[:2] != (cam.color.height, cam.color.width):
            raise DataError(
                f"{path} is {img.shape[1]}x{img.shape[0]} but {CAMERAS_FILE} says {cam.color.width}x{cam.color.height}"
            )
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def depth_image(self, view: str, frame: int) -> np.ndarray:
        """(Hd, Wd) float32 depth in metres (0 = no reading) in the depth sensor's grid."""
        cam = self.camera(view)
        if cam.depth is None:
            raise DataError(f"camera {view!r} has no depth sensor in {self.root / CAMERAS_FILE}")
        path = self._file(self.depth_files, view, frame, "depth")
        img = decode_image(path, cv2.IMREAD_UNCHANGED)
        if img.dtype != np.uint16 or img.ndim != 2:
            raise DataError(
                f"{path} is {img.dtype} with shape {img.shape}; depth must be single-channel uint16 millimetres"
                + (" (metres x 1000)" if img.dtype.kind == "f" else "")
            )
        if img.shape != (cam.depth.height, cam.depth.width):
            raise DataError(
                f"{path} is {img.shape[1]}x{img.shape[0]} but {CAMERAS_FILE} says depth "
                f"{cam.depth.width}x{cam.depth.height}"
            )
        return depth_from_mm(img)

    def registered_depth(self, view: str, frame: int) -> np.ndarray:
        """(H, W) float32 depth in metres mapped into the colour image's grid (0 = none)."""
        cam = self.camera(view)
        return register_depth_to_color(self.depth_image(view, frame), cam.depth, cam.depth_to_color, cam.color)

    def check_frames(self) -> int:
        """Read every colour and depth frame once; raises DataError on the first bad one.

        Returns the number of images read.
        """
        count = 0
        for cam in self.cameras:
            color = cam.name not in self.keypoints_only
            for frame in self.frames:
                if color:
                    self.color_image(cam.name, frame)
                if cam.depth is not None:
                    self.depth_image(cam.name, frame)
                count += color + (cam.depth is not None)
        return count

    @property
    def gt_calibration_path(self) -> Path | None:
        p = self.root / GT_CALIBRATION
        return p if p.is_file() else None

    @property
    def gt_poses_path(self) -> Path | None:
        return next((self.root / p for p in GT_POSES if (self.root / p).is_file()), None)

    def load_gt_cameras(self) -> list[Camera] | None:
        """True extrinsics (and intrinsics) if the session has them."""
        return load_calibration(self.gt_calibration_path) if self.gt_calibration_path else None

    def load_gt_poses(self) -> Poses3D | None:
        return load_poses(self.gt_poses_path) if self.gt_poses_path else None

    def load_gt_detection_ids(self) -> dict[tuple[str, int], np.ndarray] | None:
        """True identity of each detection in ``keypoints2d.json`` order: the person id of the 3D
        ground truth, -1 for a false detection, and ids past the last person for static
        person-shaped objects (a mannequin) that have no 3D ground truth."""
        path = self.root / GT_DETECTION_IDS
        return load_labels(path) if path.is_file() else None

    def load_keypoints_cached(self) -> Detections2D | None:
        """:meth:`load_keypoints`, read once per Session object."""
        if "_keypoints" not in self.__dict__:
            object.__setattr__(self, "_keypoints", self.load_keypoints())
        return self.__dict__["_keypoints"]

    def subset(self, frames: Sequence[int]) -> Session:
        """This session restricted to ``frames`` (a subset of its own), detections kept as loaded."""
        missing = sorted(set(int(f) for f in frames) - set(self.frames))
        if missing:
            raise InputError(f"frames {missing[:5]} are not in the session {self.root}")
        out = replace(self, frames=tuple(int(f) for f in frames))
        out._keep_detections(self.load_keypoints_cached())
        return out

    def shifted(self, offsets: dict[str, float], interpolate: bool = False) -> Session:
        """This session on one clock: camera c's own frame ``t - round(offsets[c])`` becomes frame t.

        ``offsets`` (frames, see :mod:`mvdhpe.time_offsets`) say when each camera started after the
        first one; each is applied to the nearest whole frame. Frames are those every camera then
        has; detections (as loaded) move with their frames. With ``interpolate``, the keypoints of
        a camera whose offset has a fraction are blended with those of its neighbouring frame at
        the true instant (:func:`~.keypoints2d.blend_detections`, left-right swaps undone), and
        :attr:`sub_frames` says how, so that their depth can be read at that instant too
        (:func:`mvdhpe.observations.lift_detections`); colour images stay the nearest frame's.
        Raises InputError for an unknown camera, or when no frame is left."""
        unknown = sorted(set(offsets) - {c.name for c in self.cameras})
        if unknown:
            raise InputError(f"time offsets name cameras {unknown} that {self.root} does not have")
        shifts = {c.name: -round(float(offsets.get(c.name, 0.0))) + self.frame_shifts.get(c.name, 0)
                  for c in self.cameras}  # fmt: skip
        move = {name: shifts[name] - self.frame_shifts.get(name, 0) for name in shifts}

        def rekey(files: dict[str, Mapping]) -> dict[str, Mapping]:
            return {v: _renumbered(per, move[v]) for v, per in files.items()}

        color, depth = rekey(self.color_files), rekey(self.depth_files)
        own = {c.name: {f - move[c.name] for f in self.frames} for c in self.cameras}
        frames = tuple(sorted(set.intersection(*own.values())))
        if not frames:
            raise InputError(f"{self.root}: with time offsets {offsets} no moment is seen by every camera")
        out = replace(self, frames=frames, color_files=color, depth_files=depth, frame_shifts=shifts)
        det = self.load_keypoints_cached()
        if det is not None:
            kps = {(v, f - move[v]): kp for (v, f), kp in det.keypoints.items()}
            boxes = {(v, f - move[v]): b for (v, f), b in det.boxes.items()}
            if interpolate:
                fraction = {c.name: float(offsets.get(c.name, 0.0)) - round(float(offsets.get(c.name, 0.0)))
                            for c in self.cameras}  # fmt: skip
                sub = SubFrames(Detections2D(det.skeleton, kps, boxes), fraction)
                kps, boxes = sub.blended()
                out = replace(out, sub_frames=sub)
            out._keep_detections(Detections2D(det.skeleton, kps, boxes))
        return out

    def load_gt_time_offsets(self) -> dict[str, float] | None:
        """True time offsets (frames) of an unsynchronised simulated session, if it has them."""
        path = self.root / GT_TIME_OFFSETS
        if not path.is_file():
            return None
        try:
            return {str(k): float(v) for k, v in json.loads(path.read_text(encoding="utf-8")).items()}
        except (ValueError, TypeError, AttributeError) as exc:
            raise DataError(f"{path} is not a time offset file ({{camera: frames}}): {exc}") from None

    def with_detections(self, det: Detections2D) -> Session:
        """This session with ``det`` as its 2D detections (instead of its keypoint files)."""
        out = replace(self, sub_frames=None)  # these detections are the frames' own
        out._keep_detections(det)
        return out

    def replaced(self, **changes) -> Session:
        """:func:`dataclasses.replace` that keeps the detections of a session made by :meth:`subset`,
        :meth:`shifted` or :meth:`with_detections` (they are no field: a plain replace would read the
        keypoint files again, at the frames of the recording)."""
        out = replace(self, **changes)
        if "_derived_keypoints" in self.__dict__:
            out._keep_detections(self.__dict__["_derived_keypoints"])
        return out

    def for_workers(self, folder: Path) -> Session:
        """This session for worker processes on this machine: its loaded detections memory-mapped from
        files under ``folder`` (:meth:`Detections2D.mapped`), so that they pickle as file names."""
        det = self.__dict__.get("_keypoints")
        if det is None:
            return self
        out = replace(self)
        out._keep_detections(det.mapped(folder))
        return out

    def _keep_detections(self, det: Detections2D | None) -> None:
        """Make ``det`` this derived session's detections: its keypoint files are the original session's."""
        object.__setattr__(self, "_keypoints", det)
        object.__setattr__(self, "_derived_keypoints", det)

    def load_keypoints(self) -> Detections2D | None:
        """Precomputed 2D detections (every camera's ``keypoints2d.json``, or None when no camera has one).

        A session made by :meth:`subset`, :meth:`shifted` or :meth:`with_detections` gives the
        detections it was made with.

        Raises DataError when only some cameras have the file, or a file names another camera,
        frames the session does not have, or lies mostly outside the camera's image.
        """
        if "_derived_keypoints" in self.__dict__:  # a subset, shifted or given: not the files' frames
            return self.__dict__["_derived_keypoints"]
        paths = {cam.name: self.root / cam.name / KEYPOINTS_FILE for cam in self.cameras}
        out = None
        for name in check_keypoint_files(paths):
            det = load_coco_keypoints(paths[name], view=name)
            check_detections(self, paths[name], name, det)
            out = det if out is None else out.merged(det)
        return out


@dataclass(frozen=True)
class SubFrames:
    """Keypoints of cameras whose time offset has a fraction, before they are moved to the true instant.

    Attributes:
        nearest: each camera's detections of its nearest own frame, keyed by session frame.
        fraction: per camera, its offset minus the nearest whole frame (in [-0.5, 0.5]).
    """

    nearest: Detections2D
    fraction: dict[str, float]

    @property
    def mirror(self) -> tuple[int, ...]:
        return mirror_indices(self.nearest.skeleton)

    def _other(self, view: str, frame: int) -> tuple[int, float] | None:
        f = self.fraction.get(view, 0.0)
        return (frame - int(np.sign(f)), abs(f)) if abs(f) > 1e-6 else None

    def blended(self) -> tuple[dict, dict]:
        """Keypoints and boxes at the true instants: session frame t of a camera whose offset has
        fraction f is its nearest own frame blended by |f| with the frame before (f > 0) or after; the
        boxes of blended frames are recomputed."""
        kps, boxes = dict(self.nearest.keypoints), dict(self.nearest.boxes)
        for (view, frame), kp in self.nearest.keypoints.items():
            other = self._other(view, frame)
            partner = self.nearest.keypoints.get((view, other[0])) if other else None
            if partner is not None and len(kp) and len(partner):
                kps[(view, frame)] = blend_detections(kp, partner, other[1], mirror=self.mirror)
                boxes.pop((view, frame), None)
        return kps, boxes

    def between(self, view: str, frame: int, skeleton: str) -> tuple[np.ndarray, int, np.ndarray, float] | None:
        """How keypoints of ``(view, frame)`` were blended: the nearest frame's own (N, J, 3), the other
        frame, its persons in the same order (N, J, 3; NaN where not blended) and the other's weight;
        None when they were not. Keypoints in ``skeleton``."""
        other = self._other(view, frame)
        own = self.nearest.get(view, frame)
        partner = self.nearest.get(view, other[0]) if other else own[:0]
        if not (len(own) and len(partner)):
            return None
        joints = self.nearest.skeleton
        partner = paired_keypoints(own, partner, mirror=self.mirror)
        return keypoints_in(own, joints, skeleton), other[0], keypoints_in(partner, joints, skeleton), other[1]


def save_session_keypoints(root: str | Path, det: Detections2D) -> list[Path]:
    """Store 2D detections in a session folder, one ``<camera>/keypoints2d.json`` per camera
    (each written atomically; cameras without a detection in ``det`` keep their file)."""
    paths = []
    for view in det.views:
        sub = Detections2D(
            det.skeleton,
            {k: v for k, v in det.keypoints.items() if k[0] == view},
            {k: v for k, v in det.boxes.items() if k[0] == view},
        )
        paths.append(save_coco_keypoints(Path(root) / view / KEYPOINTS_FILE, sub))
    return paths


def _color_frames(root: Path, cam: Camera, fps: float) -> dict[int, Path | VideoFrame]:
    """A camera's colour frames: its ``color/`` images, else the frames of its ``color.<video>`` file."""
    images = _frame_files(root / cam.name / "color", COLOR_SUFFIXES)
    videos = [root / cam.name / f"color{s}" for s in VIDEO_SUFFIXES if (root / cam.name / f"color{s}").is_file()]
    if images and videos or len(videos) > 1:
        raise DataError(f"{root / cam.name}: colour frames both as {', '.join(str(v.name) for v in videos)}"
                        + (" and a color/ folder" if images else "") + "; keep one")  # fmt: skip
    if not videos:
        return images
    count, video_fps, size = video_info(videos[0])
    if size != (cam.color.width, cam.color.height):
        raise DataError(
            f"{videos[0]} is {size[0]}x{size[1]} but {CAMERAS_FILE} says {cam.color.width}x{cam.color.height}"
        )
    if video_fps > 0 and abs(video_fps - fps) > 0.01 * fps:
        log.warning("%s runs at %.3g frames/s, %s says %.3g: frame numbers follow the video", videos[0], video_fps,
                    CAMERAS_FILE, fps)  # fmt: skip
    return {i: VideoFrame(videos[0], i) for i in range(count)}


def _synchronise(root: Path, names: list[str], files: dict[str, dict[int, Path]], sync: str) -> tuple[int, ...]:
    sets = {n: set(files[n]) for n in names}
    common = set.intersection(*sets.values())
    union = set.union(*sets.values())
    if common == union:
        return tuple(sorted(common))
    gaps = {n: sorted(union - s)[:5] for n, s in sets.items() if union - s}
    if sync != "common":
        detail = "; ".join(f"{n} lacks {g}" for n, g in gaps.items())
        raise DataError(
            f"{root}: cameras do not have the same frames ({detail}); add the missing frames or remove the extra "
            f'ones, or keep the frames every camera has: frames = "common" under [metadata] in {CAMERAS_FILE} '
            "(in Python, load_session(..., sync='common'))"
        )
    log.warning("%s: keeping the %d frames all cameras share (of %d)", root, len(common), len(union))
    return tuple(sorted(common))


def load_session(root: str | Path, sync: str = "strict") -> Session:
    """Open a session folder and check its layout.

    Args:
        sync: "strict" (every camera must have the same frame numbers) or "common"
            (keep the frames that every camera has); ``[metadata] frames = "common"`` in the
            session's cameras.toml asks for "common" too.
    """
    root = Path(root)
    if not (root / CAMERAS_FILE).is_file():
        raise DataError(f"{root} is not a session folder: {CAMERAS_FILE} is missing")
    cameras = load_calibration(root / CAMERAS_FILE, with_pose=False)
    meta = load_metadata(root / CAMERAS_FILE)
    _check_metadata_keys(root / CAMERAS_FILE, meta)
    fps = check_fps(meta.get("fps", 30.0), f"{root / CAMERAS_FILE} [metadata] fps")
    synchronised = meta.get("synchronised", True)
    if not isinstance(synchronised, bool):
        raise DataError(f"{root / CAMERAS_FILE} [metadata] synchronised must be true or false, got {synchronised!r}")
    names = [c.name for c in cameras]
    strays = sorted(p.name for p in root.iterdir() if (p / "color").is_dir() and p.name not in names)
    if strays:
        raise DataError(f"{root}: camera folders {strays} are not in {CAMERAS_FILE} (it lists {names})")
    color = {c.name: _color_frames(root, c, fps) for c in cameras}
    depth = {c.name: _frame_files(root / c.name / "depth", (".png",)) for c in cameras if c.depth is not None}
    files = {**{f"{k}/color": v for k, v in color.items()}, **{f"{k}/depth": v for k, v in depth.items()}}
    for name in [n for n, v in color.items() if not v and (root / n / KEYPOINTS_FILE).is_file()]:
        del files[f"{name}/color"], color[name]  # keypoints only
        files[f"{name}/{KEYPOINTS_FILE}"] = dict.fromkeys(_keypoint_frames(root / name / KEYPOINTS_FILE, name))
    empty = [k for k, v in files.items() if not v]
    if empty:
        raise DataError(f"{root}: no frames in {', '.join(k + '/' for k in empty)} (expected files like 000000.png, "
                        f"a color.mp4, or, for keypoints only, a {KEYPOINTS_FILE})")  # fmt: skip
    rule = meta.get("frames", "all")
    if rule not in ("all", "common"):
        raise DataError(f'{root / CAMERAS_FILE} [metadata] frames must be "all" (every camera has every frame) or '
                        f'"common" (keep the frames every camera has), got {rule!r}')  # fmt: skip
    frames = _synchronise(root, list(files), files, "common" if rule == "common" else sync)
    stature = meta.get("stature_m", 0.0)
    if isinstance(stature, bool) or not isinstance(stature, int | float) or not (stature == 0 or 0.5 <= stature <= 2.5):
        raise DataError(f"{root / CAMERAS_FILE} [metadata] stature_m must be the people's height in metres "
                        f"(0.5 to 2.5), got {stature!r}")  # fmt: skip
    session = Session(root, tuple(cameras), frames, fps, color, depth, synchronised, stature_m=float(stature))
    _check_gt_cameras(session)
    check_depth(session)
    given = _given_offsets(root, meta, [c.name for c in cameras])
    return session.shifted(given).replaced(synchronised=True) if given is not None else session


#: The keys ``[metadata]`` of a session's ``cameras.toml`` may have (``adjusted`` and ``error``: Pose2Sim's
#: calibration keys, which the calibration layout carries and a session ignores).
METADATA_KEYS = ("fps", "synchronised", "time_offsets", "stature_m", "frames", "adjusted", "error")


def _check_metadata_keys(path: Path, meta: dict) -> None:
    """DataError naming a ``[metadata]`` key the session does not know (a misspelt ``synchronised``
    would otherwise read unsynchronised cameras as one clock), with the nearest known key."""
    import difflib

    for key in sorted(set(meta) - set(METADATA_KEYS)):
        near = difflib.get_close_matches(key, METADATA_KEYS, n=1, cutoff=0.6)
        hint = f"did you mean {near[0]!r}? " if near else ""
        raise DataError(f"{path}: unknown key {key!r} in [metadata]; {hint}known keys: {', '.join(METADATA_KEYS)}")


def _keypoint_frames(path: Path, view: str) -> list[int]:
    """The frames a camera's keypoint file covers (every image entry, with or without people)."""
    det = load_coco_keypoints(path, view=view)
    return sorted({f for v, f in det.keypoints if v == view})


def _given_offsets(root: Path, meta: dict, names: list[str]) -> dict[str, float] | None:
    """``[metadata] time_offsets`` (frames after the first camera's start, per camera), if given."""
    given = meta.get("time_offsets")
    if given is None:
        return None
    where = f"{root / CAMERAS_FILE} [metadata] time_offsets"
    if not isinstance(given, dict) or not all(isinstance(v, int | float) and not isinstance(v, bool)
                                              for v in given.values()):  # fmt: skip
        raise DataError(f"{where} must be a table of frame counts per camera, e.g. {{ kinect_1 = 12.5 }}")
    unknown = sorted(set(given) - set(names))
    if unknown:
        raise DataError(f"{where} names cameras {unknown} that the session does not have ({names})")
    return {str(k): float(v) for k, v in given.items()}


def _check_gt_cameras(session: Session) -> None:
    gt = session.load_gt_cameras()
    if gt is not None and sorted(c.name for c in gt) != sorted(c.name for c in session.cameras):
        raise DataError(
            f"{session.gt_calibration_path} has cameras {[c.name for c in gt]} "
            f"but {CAMERAS_FILE} has {[c.name for c in session.cameras]}"
        )


class SessionWriter:
    """Writes a session folder frame by frame; :meth:`finish` writes ``cameras.toml`` last.

    Use as a context manager: the folder becomes a session only when the block ends
    without an error. An existing session is never overwritten unless ``overwrite``; then
    its frame, keypoint and ground-truth files are removed first (other files are kept).
    A folder that a writer left unfinished (``PARTIAL_FILE``, no ``cameras.toml``: interrupted,
    killed) is cleared the same way, so that no frame of the earlier attempt survives.
    """

    def __init__(
        self,
        root: str | Path,
        cameras: Sequence[Camera],
        fps: float = 30.0,
        color_format: str = ".jpg",
        overwrite: bool = False,
        metadata: dict | None = None,
    ):
        """``metadata``: more ``[metadata]`` keys of ``cameras.toml`` (e.g. ``{"synchronised": False}``)."""
        self.root = Path(root)
        if (self.root / CAMERAS_FILE).exists() and not overwrite:
            raise DataError(
                f"{self.root} already holds a session; choose another folder or replace it "
                "(--overwrite; overwrite=True in Python)"
            )
        if color_format not in (".jpg", ".png"):
            raise InputError(f"color_format must be '.jpg' or '.png', got {color_format!r}")
        dumps_calibration(cameras, with_pose=False)  # validates names before anything is written
        self.cameras = {c.name: c for c in cameras}
        self.fps = check_fps(fps, "fps", InputError)
        self.color_format = color_format
        self.metadata = dict(metadata or {})
        finished = (self.root / CAMERAS_FILE).exists()
        if (overwrite and finished) or (not finished and (self.root / PARTIAL_FILE).exists()):
            self._clear_previous()
        self.root.mkdir(parents=True, exist_ok=True)
        (self.root / PARTIAL_FILE).touch()

    def _clear_previous(self) -> None:
        """Remove the files of the session being replaced (cameras.toml first), nothing else."""
        (self.root / CAMERAS_FILE).unlink(missing_ok=True)
        videos = [f"color{s}" for s in VIDEO_SUFFIXES]
        old = [p.name for p in self.root.iterdir() if any((p / n).exists() for n in ("color", KEYPOINTS_FILE, *videos))]
        for name in old:
            for sub, suffixes in (("color", COLOR_SUFFIXES), ("depth", (".png",))):
                for f in _frame_files(self.root / name / sub, suffixes).values():
                    f.unlink()
            for f in (KEYPOINTS_FILE, *videos):
                (self.root / name / f).unlink(missing_ok=True)
        for f in (GT_CALIBRATION, *GT_POSES, GT_DETECTION_IDS, GT_TIME_OFFSETS):
            (self.root / f).unlink(missing_ok=True)

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.finish()

    def write_frame(self, view: str, frame: int, color: np.ndarray, depth: np.ndarray | None = None) -> None:
        """Write one camera's frame: colour (H, W, 3) uint8 RGB and depth (Hd, Wd) metres."""
        cam = self.cameras.get(view)
        if cam is None:
            raise InputError(f"unknown camera {view!r}; cameras: {list(self.cameras)}")
        self._write_color(cam, frame, color)
        if (depth is None) != (cam.depth is None):
            raise InputError(f"camera {view} {'needs' if cam.depth is not None else 'has no'} depth frames")
        if depth is not None:
            self._check_depth(cam, depth)
            if np.nanmax(depth, initial=0.0) > 65.535:
                raise InputError(f"depth frame of {view} reads up to {np.nanmax(depth):g}: write_frame takes metres")
            self._write_depth_mm(view, frame, depth_to_mm(depth))

    def _write_color(self, cam: Camera, frame: int, color: np.ndarray) -> None:
        color = np.asarray(color)
        if color.dtype != np.uint8 or color.shape != (cam.color.height, cam.color.width, 3):
            expected = (cam.color.height, cam.color.width, 3)
            raise InputError(f"colour frame of {cam.name} must be uint8 {expected}, got {color.dtype} {color.shape}")
        ok, buf = cv2.imencode(self.color_format, cv2.cvtColor(color, cv2.COLOR_RGB2BGR))
        write_bytes(self.root / cam.name / "color" / f"{frame:06d}{self.color_format}", buf.tobytes())

    @staticmethod
    def _check_depth(cam: Camera, depth: np.ndarray) -> None:
        if depth.shape != (cam.depth.height, cam.depth.width):
            expected = (cam.depth.height, cam.depth.width)
            raise InputError(f"depth frame of {cam.name} must be {expected}, got {depth.shape}")

    def _write_depth_mm(self, view: str, frame: int, depth_mm: np.ndarray) -> None:
        ok, buf = cv2.imencode(".png", depth_mm)
        write_bytes(self.root / view / "depth" / f"{frame:06d}.png", buf.tobytes())

    def write_recorded_frame(self, view: str, frame: int, color: np.ndarray | bytes, depth_mm: np.ndarray) -> None:
        """Write one RGBD camera's frame as a device recorded it: colour (H, W, 3) uint8 RGB or the bytes of
        a JPEG (stored as they are; checked by the reader), depth (Hd, Wd) uint16 millimetres (stored as they are)."""
        cam = self.cameras.get(view)
        if cam is None or cam.depth is None:
            raise InputError(f"{view!r} is not an RGBD camera of this session; cameras: {list(self.cameras)}")
        depth_mm = np.asarray(depth_mm)
        if depth_mm.dtype != np.uint16:
            raise InputError(f"depth frame of {view} must be uint16 millimetres, got {depth_mm.dtype}")
        self._check_depth(cam, depth_mm)
        if isinstance(color, bytes):
            if not color.startswith(b"\xff\xd8"):
                raise InputError(f"colour frame {frame} of {view} is not JPEG bytes")
            write_bytes(self.root / view / "color" / f"{frame:06d}.jpg", color)
        else:
            self._write_color(cam, frame, color)
        self._write_depth_mm(view, frame, depth_mm)

    def write_ground_truth(
        self,
        cameras: Sequence[Camera] | None = None,
        poses: Poses3D | None = None,
        detection_ids: dict[tuple[str, int], np.ndarray] | None = None,
        time_offsets: dict[str, float] | None = None,
    ) -> None:
        """Store true extrinsics, 3D poses, the true person of each 2D detection and/or the true time
        offsets (frames per camera) under ``gt/``."""
        if cameras is not None:
            save_calibration(self.root / GT_CALIBRATION, cameras)
        if poses is not None:
            save_poses(self.root / GT_POSES[0], poses)
        if detection_ids is not None:
            save_labels(self.root / GT_DETECTION_IDS, detection_ids)
        if time_offsets is not None:
            write_text(self.root / GT_TIME_OFFSETS, json.dumps(time_offsets))

    def copy_frame(self, view: str, frame: int, color_file: str | Path) -> None:
        """Store an existing colour image file (JPEG or PNG) as one camera's frame, byte for byte."""
        cam = self.cameras.get(view)
        if cam is None:
            raise InputError(f"unknown camera {view!r}; cameras: {list(self.cameras)}")
        if cam.depth is not None:
            raise InputError(f"camera {view} has a depth sensor: write its frames with write_frame")
        color_file = Path(color_file)
        suffix = color_file.suffix.lower().replace(".jpeg", ".jpg")
        if suffix not in (".jpg", ".png"):
            raise InputError(f"{color_file}: colour frames must be .jpg or .png")
        img = decode_image(color_file, cv2.IMREAD_UNCHANGED)
        if img.shape[:2] != (cam.color.height, cam.color.width):
            raise DataError(f"{color_file}: expected a {cam.color.width}x{cam.color.height} image of {view}, "
                            f"got {img.shape[1]}x{img.shape[0]}")  # fmt: skip
        write_bytes(self.root / view / "color" / f"{frame:06d}{suffix}", color_file.read_bytes())

    def write_keypoints(self, det: Detections2D) -> None:
        """Store 2D detections per camera as ``<camera>/keypoints2d.json``."""
        save_session_keypoints(self.root, det)

    def finish(self) -> Path:
        """Write ``cameras.toml``; returns the session folder."""
        text = dumps_calibration(list(self.cameras.values()), {"fps": self.fps, **self.metadata}, with_pose=False)
        write_text(self.root / CAMERAS_FILE, text)
        (self.root / PARTIAL_FILE).unlink(missing_ok=True)
        return self.root
