"""2D person detections per view and frame, and the COCO / OpenPose JSON files that hold them.

- COCO keypoint JSON (what mmpose, detectron2, RTMPose write): ``images`` and
  ``annotations`` with ``keypoints`` as J x (x, y, v-or-score), ``bbox`` as (x, y, w, h) and
  ``score``; optional ``keypoint_scores``. J is 17 (COCO-17), 26 (HALPE_26) or 133
  (COCO-WholeBody: its body and feet are kept, as HALPE_26), or the joint set that the
  category's ``keypoints`` names. Our files add ``camera`` and ``frame`` to each image entry;
  other files are mapped to (view, frame) through their ``file_name``.
- OpenPose per-frame JSON: one ``*_<12 digits>_keypoints.json`` per frame with
  ``people[].pose_keypoints_2d`` (BODY_25 or COCO-18 layout).
"""

from __future__ import annotations

import json
import logging
import re
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..errors import DataError, InputError
from ..skeleton import COCO17_FIRST, JOINT_SETS, convert, joint_set, richest_skeleton
from .atomic import write_lines

log = logging.getLogger(__name__)
_FRAME_RE = re.compile(r"(\d+)(?!.*\d)")


def boxes_from_keypoints(kps: np.ndarray, min_score: float = 0.0) -> np.ndarray:
    """(N, J, 3) keypoints -> (N, 5) boxes x0, y0, x1, y1, mean score over confident joints."""
    out = np.full((len(kps), 5), np.nan)
    for n, person in enumerate(kps):
        ok = np.isfinite(person[:, :2]).all(axis=1) & (person[:, 2] > min_score)
        if ok.any():
            out[n, :2] = person[ok, :2].min(axis=0)
            out[n, 2:4] = person[ok, :2].max(axis=0)
            out[n, 4] = person[ok, 2].mean()
    return out


STORED = np.float32  # keypoints and boxes are held in single precision (1e-4 px at 2000 px): half the memory


class _ViewRows(NamedTuple):
    """One camera's detections, packed: frames (F,) increasing, row offsets (F + 1,) into keypoints
    (M, J, 3) and boxes (M, 5) (both ``STORED``); frame ``frames[i]`` holds rows ``starts[i]:starts[i + 1]``."""

    frames: np.ndarray
    starts: np.ndarray
    keypoints: np.ndarray
    boxes: np.ndarray

    def span(self, frame) -> slice | None:
        """The rows of ``frame``, None when the camera has no entry for it."""
        i = int(np.searchsorted(self.frames, frame))
        if i < len(self.frames) and self.frames[i] == frame:
            return slice(int(self.starts[i]), int(self.starts[i + 1]))
        return None


class KeyedRows(Mapping):
    """Read-only ``{(view, frame): rows}`` over a :class:`Detections2D`'s packed cameras: each value is a
    float64 copy of the stored rows (keypoints (N, J, 3) or boxes (N, 5)); keys in (view, frame) order."""

    def __init__(self, rows: dict[str, _ViewRows], part: str):
        self._rows, self._part = rows, part

    def __getitem__(self, key) -> np.ndarray:
        try:
            view, frame = key
            found = self._rows[view]
            span = found.span(frame)
        except (KeyError, TypeError, ValueError):
            raise KeyError(key) from None
        if span is None:
            raise KeyError(key)
        return getattr(found, self._part)[span].astype(np.float64)

    def __iter__(self) -> Iterator[tuple[str, int]]:
        for view in sorted(self._rows):
            yield from ((view, f) for f in self._rows[view].frames.tolist())

    def __len__(self) -> int:
        return sum(len(r.frames) for r in self._rows.values())


def _stacked(parts: list[np.ndarray], empty: tuple[int, ...]) -> np.ndarray:
    """``parts`` concatenated as ``STORED`` (``empty``-shaped zeros when there are none)."""
    return np.concatenate(parts, dtype=STORED) if parts else np.zeros(empty, dtype=STORED)


def _packed_view(items: list[tuple[int, np.ndarray, np.ndarray]], J: int) -> _ViewRows:
    """``[(frame, keypoints (N, J, 3), boxes (N, 5)), ...]`` of one camera (distinct frames) -> its packed rows."""
    items = sorted(items, key=lambda item: item[0])
    starts = np.concatenate([[0], np.cumsum([len(kp) for _, kp, _ in items], dtype=np.int64)])
    kps, boxes = _stacked([kp for _, kp, _ in items], (0, J, 3)), _stacked([b for _, _, b in items], (0, 5))
    return _ViewRows(np.array([f for f, _, _ in items], dtype=np.int64), starts, kps, boxes)


def _mapped_rows(files: dict[str, list[str]]) -> dict[str, _ViewRows]:
    """Each camera's packed rows memory-mapped (copy on write) from its ``.npy`` files (``_ViewRows`` order)."""
    return {view: _ViewRows(*(np.load(path, mmap_mode="c") for path in paths)) for view, paths in files.items()}


def _packed_rows(keys: list[tuple[str, int]], kps: np.ndarray, boxes: np.ndarray,
                 empty: Iterable[tuple[str, int]]) -> dict[str, _ViewRows]:  # fmt: skip
    """Packed cameras of rows keyed ``keys`` (N,) with keypoints (N, J, 3) and boxes (N, 5) (taken as they are
    when they hold one camera in frame order), plus the ``empty`` keys (images without people); rows of one
    key keep their order."""
    index: dict[str, list[int]] = {}
    for i, (view, _) in enumerate(keys):
        index.setdefault(view, []).append(i)
    none: dict[str, list[int]] = {}
    for view, frame in empty:
        none.setdefault(view, []).append(frame)
        index.setdefault(view, [])
    out = {}
    for view, idx in index.items():
        idx = np.array(idx, dtype=np.int64)
        own = np.array([keys[i][1] for i in idx], dtype=np.int64)
        order = idx[np.argsort(own, kind="stable")]
        frames = np.union1d(own, np.array(none.get(view, []), dtype=np.int64))
        counts = np.bincount(np.searchsorted(frames, own), minlength=len(frames))
        starts = np.concatenate([[0], np.cumsum(counts, dtype=np.int64)])
        whole = len(order) == len(kps) and bool(np.all(order == np.arange(len(kps))))  # one camera, in order
        out[view] = _ViewRows(frames, starts, _stored(kps if whole else kps[order]),
                              _stored(boxes if whole else boxes[order]))  # fmt: skip
    return out


def _stored(rows: np.ndarray) -> np.ndarray:
    """``rows`` as ``STORED`` (not copied when they already are)."""
    return rows.astype(STORED, copy=False)


def _box_rows(key, kp: np.ndarray, boxes: Mapping) -> np.ndarray:
    """The (N, 5) boxes of one key: the given ones, else derived from its (N, J, 3) keypoints."""
    if key not in boxes:
        return boxes_from_keypoints(kp)
    box = np.asarray(boxes[key]).reshape(-1, 5)
    if len(box) != len(kp):
        raise InputError(f"boxes of {key} must be ({len(kp)}, 5), got {np.shape(boxes[key])}")
    return box


class Detections2D:
    """2D persons per (view, frame), stored as one array per camera (a long recording holds few objects).

    Attributes:
        skeleton: joint set of the keypoints.
        keypoints: ``{(view, frame): (N, J, 3)}`` pixel x, y and score in [0, 1] (a read-only mapping; the
            rows are stored in single precision and handed out as float64 copies).
        boxes: ``{(view, frame): (N, 5)}`` x0, y0, x1, y1, score; derived from the keypoints where a
            detector gave none.
    """

    __slots__ = ("_skeleton", "_rows", "_files")

    def __init__(self, skeleton: str, keypoints: Mapping, boxes: Mapping | None = None):
        """``keypoints`` ``{(view, frame): (N, J, 3)}`` and optional ``boxes`` ``{(view, frame): (N, 5)}`` (copied)."""
        J, boxes = len(joint_set(skeleton)), boxes if boxes is not None else {}
        per_view: dict[str, list] = {}
        for key, kp in keypoints.items():
            if kp.ndim != 3 or kp.shape[1:] != (J, 3):
                raise InputError(f"keypoints of {key} must be (N, {J}, 3), got {kp.shape}")
            per_view.setdefault(key[0], []).append((int(key[1]), kp, _box_rows(key, kp, boxes)))
        self._set(skeleton, {view: _packed_view(items, J) for view, items in per_view.items()})

    def _set(self, skeleton: str, rows: dict[str, _ViewRows], files: dict[str, list[str]] | None = None) -> None:
        object.__setattr__(self, "_skeleton", skeleton)
        object.__setattr__(self, "_rows", rows)
        object.__setattr__(self, "_files", files)

    def __setattr__(self, name, value) -> None:
        raise AttributeError(f"Detections2D is read-only (cannot set {name!r})")

    @classmethod
    def _of_rows(cls, skeleton: str, rows: dict[str, _ViewRows], files: dict[str, list[str]] | None = None
                 ) -> Detections2D:  # fmt: skip
        out = cls.__new__(cls)
        out._set(skeleton, rows, files)
        return out

    def __getstate__(self) -> tuple:
        if self._files is not None:  # mapped: the file names, not the arrays
            return self._skeleton, None, self._files
        return self._skeleton, self._rows

    def __setstate__(self, state: tuple) -> None:
        if state[1] is None:
            self._set(state[0], _mapped_rows(state[2]), state[2])
        else:
            self._set(*state)

    def mapped(self, folder: Path) -> Detections2D:
        """These detections saved under ``folder`` (one ``.npy`` per array) and memory-mapped: they pickle
        as the file names, so that worker processes on this machine share one copy in the page cache
        instead of each receiving and holding its own. A process's writes stay its own (copy on
        write). ``folder`` must outlive them."""
        files = {}
        for i, (view, rows) in enumerate(self._rows.items()):
            files[view] = [str(Path(folder) / f"{i}-{field}.npy") for field in _ViewRows._fields]
            for path, array in zip(files[view], rows, strict=True):
                np.save(path, array)
        return Detections2D._of_rows(self._skeleton, _mapped_rows(files), files)

    def __repr__(self) -> str:
        return f"Detections2D({self._skeleton!r}, {len(self.keypoints)} images of cameras {self.views})"

    @property
    def skeleton(self) -> str:
        return self._skeleton

    @property
    def keypoints(self) -> KeyedRows:
        return KeyedRows(self._rows, "keypoints")

    @property
    def boxes(self) -> KeyedRows:
        return KeyedRows(self._rows, "boxes")

    @property
    def views(self) -> list[str]:
        return sorted(self._rows)

    @property
    def frames(self) -> list[int]:
        return np.unique(np.concatenate([r.frames for r in self._rows.values()] or [[]])).astype(int).tolist()

    def get(self, view: str, frame: int, skeleton: str | None = None) -> np.ndarray:
        """(N, J, 3) keypoints of one view and frame, (0, J, 3) when none; in ``skeleton`` when given
        (converted as :meth:`to_skeleton` does)."""
        rows = self._rows.get(view)
        span = rows.span(frame) if rows is not None else None
        kp = rows.keypoints[span] if span is not None else np.zeros((0, len(joint_set(self.skeleton)), 3))
        kp = kp.astype(np.float64)
        return kp if skeleton is None else keypoints_in(kp, self.skeleton, skeleton)

    def to_skeleton(self, skeleton: str) -> Detections2D:
        """Convert keypoints to another joint set (confidence combined like positions; image by image)."""
        if skeleton == self.skeleton:
            return self
        rows = {}
        for view, r in self._rows.items():
            parts = [convert(kp, self.skeleton, skeleton) for _, kp, _ in _unpacked(r).values()]
            kps = np.concatenate(parts) if parts else np.zeros((0, len(joint_set(skeleton)), 3))
            kps[..., 2] = np.nan_to_num(kps[..., 2], nan=0.0)
            rows[view] = r._replace(keypoints=_stored(kps))
        return Detections2D._of_rows(skeleton, rows)

    def merged(self, other: Detections2D) -> Detections2D:
        """Union of two detection sets (other wins on a shared key), in one joint set: the one with
        people when the other has none, else HALPE_26 when either has feet, else this one's."""
        if other.skeleton != self.skeleton:
            if not any(len(r.keypoints) for r in self._rows.values()):
                target = other.skeleton
            elif not any(len(r.keypoints) for r in other._rows.values()):
                target = self.skeleton
            else:
                wide = "halpe26" in {richest_skeleton(self.skeleton), richest_skeleton(other.skeleton)}
                target = "halpe26" if wide else self.skeleton
            self, other = self.to_skeleton(target), other.to_skeleton(target)
        rows = {**self._rows, **other._rows}
        for view in set(self._rows) & set(other._rows):
            mine, theirs = _unpacked(self._rows[view]), _unpacked(other._rows[view])
            rows[view] = _packed_view(list({**mine, **theirs}.values()), len(joint_set(self.skeleton)))
        return Detections2D._of_rows(self.skeleton, rows)


def _unpacked(rows: _ViewRows) -> dict[int, tuple[int, np.ndarray, np.ndarray]]:
    """``{frame: (frame, keypoints (N, J, 3), boxes (N, 5))}`` of one packed camera."""
    spans = zip(rows.frames.tolist(), rows.starts[:-1].tolist(), rows.starts[1:].tolist(), strict=True)
    return {f: (f, rows.keypoints[a:b], rows.boxes[a:b]) for f, a, b in spans}


LINK_GATE = 0.3  # a person in the neighbouring frame is the same within this fraction of its size
SWAP_MIN_SEPARATION = 0.1  # left-right pairs closer than this fraction of the person's size are never crossed


def keypoints_in(kp: np.ndarray, skeleton: str, target: str) -> np.ndarray:
    """Keypoints (N, J, 3) of ``skeleton`` in the joint set ``target`` (N, J', 3): a slice for COCO-17 of a
    set that starts with it, else converted as :meth:`Detections2D.to_skeleton` does."""
    if target == skeleton:
        return kp
    if target == "coco17" and skeleton in COCO17_FIRST:
        return kp[:, :17]
    out = convert(kp, skeleton, target)
    out[..., 2] = np.nan_to_num(out[..., 2], nan=0.0)
    return out


def blend_detections(
    kp: np.ndarray, other: np.ndarray, weight: float, min_score: float = 0.3, mirror: Sequence[int] | None = None
) -> np.ndarray:
    """Keypoints (N, J, 3) moved ``weight`` of the way toward the same persons in ``other`` (M, J, 3), paired
    by :func:`paired_keypoints`; a joint either lacks (score below ``min_score``) and an unpaired person stay
    as in ``kp``."""
    partner = paired_keypoints(kp, other, min_score, mirror)
    both = np.isfinite(partner[..., :2]).all(axis=-1)
    out = kp.copy()
    out[both, :2] = (1 - weight) * kp[both, :2] + weight * partner[both, :2]
    return out


def paired_keypoints(
    kp: np.ndarray, other: np.ndarray, min_score: float = 0.3, mirror: Sequence[int] | None = None
) -> np.ndarray:
    """``other``'s persons (M, J, 3) in the order of ``kp``'s (N, J, 3): (N, J, 3), NaN x and y (score 0)
    where a person has no partner or either lacks the joint (score below ``min_score``).

    Persons are paired one to one by their median keypoint distance (Hungarian, within ``LINK_GATE`` of
    the person's size). With ``mirror`` (the joint set's :func:`~mvdhpe.skeleton.mirror_indices`), a
    detector's left-right swap in either frame is undone: a partner may be paired mirrored, and each of
    its left-right joint pairs is crossed where that lies closer to ``kp``'s."""
    from scipy.optimize import linear_sum_assignment

    a, b = _scored_xy(kp, min_score), _scored_xy(other, min_score)
    cost = _median_distance(a, b)
    if mirror is not None:
        cost = np.fmin(cost, _median_distance(a, b[:, list(mirror)]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # persons without a shared joint
        size = np.array([np.nanmax(np.ptp(p[np.isfinite(p).all(axis=1)], axis=0), initial=0.0) if
                         np.isfinite(p).all(axis=1).sum() >= 2 else 0.0 for p in a])  # fmt: skip
    cost = np.where(np.isfinite(cost), cost, 1e9)
    out = np.zeros_like(kp)
    out[..., :2] = np.nan
    for r, c in zip(*linear_sum_assignment(cost), strict=True):
        if cost[r, c] < LINK_GATE * size[r]:
            partner = other[c] if mirror is None else _crossed_where_closer(a[r], other[c], size[r], min_score, mirror)
            both = np.isfinite(a[r]).all(axis=1) & np.isfinite(_scored_xy(partner, min_score)).all(axis=1)
            out[r, both] = partner[both]
    return out


def _scored_xy(kp: np.ndarray, min_score: float) -> np.ndarray:
    """(..., J, 2) pixel positions, NaN where the score is below ``min_score``."""
    return np.where((kp[..., 2:] >= min_score), kp[..., :2], np.nan)


def _median_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) median over shared joints of the pixel distance between persons a (N, J, 2) and b (M, J, 2)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # persons without a shared joint
        return np.nanmedian(np.linalg.norm(a[:, None] - b[None], axis=-1), axis=-1)


def _crossed_where_closer(
    own: np.ndarray, partner: np.ndarray, size: float, min_score: float, mirror: Sequence[int]
) -> np.ndarray:
    """``partner`` (J, 3) with each left-right pair swapped where the swapped pair lies closer to ``own``
    (J, 2) by more than the pair's own separation, for pairs at least ``SWAP_MIN_SEPARATION`` of the
    person's ``size`` apart (the eyes, or both sides of a person seen side on, would flip on noise, and
    blending them either way costs little); pairs either lacks stay."""
    left = np.array([j for j, m in enumerate(mirror) if m > j], dtype=int)
    right = np.asarray(mirror)[left]
    p = _scored_xy(partner, min_score)

    def dist(x, y):
        return np.linalg.norm(x - y, axis=-1)

    separation = dist(own[left], own[right])
    straight = dist(own[left], p[left]) + dist(own[right], p[right])
    crossed = dist(own[left], p[right]) + dist(own[right], p[left])
    swap = (crossed + separation < straight) & (separation >= SWAP_MIN_SEPARATION * size)  # False if any is missing
    out = partner.copy()
    out[left[swap]], out[right[swap]] = partner[right[swap]], partner[left[swap]]
    return out


def save_coco_keypoints(
    path: str | Path, det: Detections2D, images: dict[tuple[str, int], tuple[str, int, int]] | None = None
) -> Path:
    """Write COCO keypoint JSON atomically.

    Args:
        det: detections; a joint set that does not start with COCO-17's joints is converted
            (to HALPE_26 when it has feet, else to COCO-17), so that the first 17 are COCO-17's.
        images: optional ``{(view, frame): (file_name, width, height)}``.
    """
    if det.skeleton not in COCO17_FIRST:
        det = det.to_skeleton(richest_skeleton(det.skeleton))
    return write_lines(path, _coco_parts_text(det, images or {}))


def _coco_parts_text(det: Detections2D, images: dict) -> Iterator[str]:
    """The text of a COCO keypoint file, image by image (a long recording is never held whole)."""
    keys = sorted(det.keypoints)
    yield '{"images": ['
    for image_id, (view, frame) in enumerate(keys):
        file_name, w, h = images.get((view, frame), (f"{view}/{frame:06d}.jpg", 0, 0))
        entry = {"id": image_id, "file_name": file_name, "width": w, "height": h, "camera": view, "frame": frame}
        yield ("" if image_id == 0 else ", ") + json.dumps(entry)
    yield '], "annotations": ['
    n = 0
    for image_id, key in enumerate(keys):
        for kp, box in zip(det.keypoints[key], det.boxes[key], strict=True):
            yield ("" if n == 0 else ", ") + json.dumps(_coco_annotation(n, image_id, kp, box))
            n += 1
    yield '], "categories": [' + json.dumps(_coco_category(det.skeleton)) + "]}"


def _coco_category(skeleton: str) -> dict:
    return {"id": 1, "name": "person", "keypoints": list(joint_set(skeleton)), "skeleton": []}


PIXEL_DECIMALS, SCORE_DECIMALS = 3, 6  # written precision: about that of the single-precision rows


def _coco_annotation(ann_id: int, image_id: int, kp: np.ndarray, box: np.ndarray) -> dict:
    ok = np.isfinite(kp[:, :2]).all(axis=1) & (kp[:, 2] > 0)
    flat = np.where(ok[:, None], np.round(np.nan_to_num(kp[:, :2]), PIXEL_DECIMALS), 0.0)
    vis = np.where(ok, 2, 0)
    box = np.nan_to_num(box, nan=0.0)
    x0, y0, x1, y1 = np.round(box[:4], PIXEL_DECIMALS).tolist()
    score = round(float(box[4]), SCORE_DECIMALS)
    scores = np.maximum(np.round(kp[:, 2], SCORE_DECIMALS), 10.0**-SCORE_DECIMALS)  # a detected joint stays one
    return {
        "id": ann_id,
        "image_id": image_id,
        "category_id": 1,
        "keypoints": np.column_stack([flat, vis]).reshape(-1).tolist(),
        "keypoint_scores": np.where(ok, scores, 0.0).tolist(),
        "num_keypoints": int(ok.sum()),
        "bbox": [x0, y0, round(x1 - x0, PIXEL_DECIMALS), round(y1 - y0, PIXEL_DECIMALS)],
        "area": round((x1 - x0) * (y1 - y0), PIXEL_DECIMALS),
        "score": score,
        "iscrowd": 0,
    }


MAX_COORDINATE = 1e6  # pixels; a keypoint farther out (or not finite) is read as missing


def _image_key(img: dict, view: str | None) -> tuple[str, int]:
    if "camera" in img and "frame" in img:
        return str(img["camera"]), int(img["frame"])
    name = Path(str(img.get("file_name", "")))
    match = _FRAME_RE.search(name.stem)
    frame = int(match.group(1)) if match else int(img["id"])
    cam = view if view is not None else (name.parent.name if name.parent.name else "0")
    if cam in ("color", "images"):
        cam = name.parent.parent.name or "0"
    return cam, frame


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataError(f"keypoint file not found: {path}") from None
    except UnicodeDecodeError as exc:
        raise DataError(f"{path} is not valid JSON: {exc}") from None


def _json_of(text: str, path: Path):
    try:
        return json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise DataError(f"{path} is not valid JSON: {exc}") from None


def _read_json(path: Path):
    return _json_of(_read_text(path), path)


def _coco_parts(doc, path: Path) -> tuple[list, list]:
    """``(annotations, images)`` of a COCO document (a bare results list has no images)."""
    if isinstance(doc, list):
        anns, images = doc, []
    elif isinstance(doc, dict):
        anns, images = doc.get("annotations", []), doc.get("images", [])
    else:
        raise DataError(f"{path}: a COCO keypoint file holds an object or a list, not {type(doc).__name__}")
    for key, value in (("annotations", anns), ("images", images)):
        if not isinstance(value, list):
            raise DataError(f"{path}: '{key}' must be a list of objects, not {type(value).__name__}")
        bad = next((i for i, v in enumerate(value) if not isinstance(v, dict)), None)
        if bad is not None:
            raise DataError(f"{path}: '{key}' must be a list of objects; entry {bad} is {value[bad]!r:.40}")
    if not all("id" in img for img in images):
        raise DataError(f"{path}: every entry of 'images' needs an 'id'")
    return anns, images


def _keys(images: list, view: str | None, path: Path) -> dict:
    """``{image id: (view, frame)}``."""
    out = {}
    for img in images:
        try:
            out[img["id"]] = _image_key(img, view)
        except (KeyError, ValueError, TypeError, OverflowError) as exc:
            raise DataError(f"{path}: bad image {img['id']!r}: {exc!r}") from None
    return out


def load_coco_keypoints(path: str | Path, view: str | None = None) -> Detections2D:
    """Read COCO keypoint JSON (a dataset file, or a bare results list of annotations).

    Keypoints with a score that is not a positive finite number, or with coordinates that are
    not finite or farther than 1e6 px, are read as missing; a file whose every score is not a
    number is an error. The joint set is the one the category names, else it follows from
    the number of keypoints (see the module docstring). The file is read :data:`TEXT_BLOCK`
    characters at a time and the annotations turned into arrays :data:`ANNOTATION_BATCH` at a
    time, so that a long recording's file is never held whole, as text or as Python objects.

    Args:
        view: camera name for files that do not say it (bare results lists and files
            whose image names carry no camera folder).
    """
    path = Path(path)
    found = _streamed_rows(path, view)
    if found is None:  # not of the plain form: read whole, each annotation alone where needed
        found = _document_rows(_read_json(path), path, view)
    return Detections2D._of_rows(*found)


ANNOTATION_BATCH = 1000  # annotations turned into arrays at a time by the streaming reader
TEXT_BLOCK = 1 << 20  # characters of a keypoint file read at a time by the streaming reader
_WHITESPACE = re.compile(r"[ \t\n\r]*")
_DECODER = json.JSONDecoder()


class _NotPlain(Exception):
    """A keypoint file that the streaming reader leaves to the whole-document one."""


class _Text:
    """A text file read a block at a time: the window ``text``, of which ``text[i:]`` is still to be decoded."""

    def __init__(self, file) -> None:
        self._file, self.text, self.i = file, "", 0

    def _more(self) -> bool:
        """Append the next block to what is left of the window; False at the end of the file. A value longer
        than a block doubles the read, so that decoding it again costs linear time."""
        block = self._file.read(max(TEXT_BLOCK, len(self.text) - self.i))
        if not block:
            return False
        self.text, self.i = self.text[self.i :] + block, 0
        return True

    def peek(self) -> str:
        """The next character after whitespace ('' at the end of the file)."""
        while True:
            self.i = _WHITESPACE.match(self.text, self.i).end()
            if self.i < len(self.text) or not self._more():
                return self.text[self.i : self.i + 1]

    def take(self, char: str) -> bool:
        """Move past ``char`` when it is the next character after whitespace."""
        if self.peek() != char:
            return False
        self.i += 1
        return True

    def value(self):
        """The JSON value at the position (after whitespace), moved past; ValueError where there is none."""
        self.peek()
        while True:
            try:
                value, end = _DECODER.raw_decode(self.text, self.i)
            except json.JSONDecodeError:
                if not self._more():
                    raise
                continue
            if end < len(self.text) or not self._more():  # a number may go on in the next block
                self.i = end
                return value


def _scan_array(src: _Text, on_items: Callable[[list], None]) -> None:
    """Decode the JSON array whose '[' was just taken an item at a time, handing them to ``on_items``
    in batches."""
    batch: list = []
    if src.take("]"):
        return
    while True:
        batch.append(src.value())
        if len(batch) == ANNOTATION_BATCH:
            on_items(batch)
            batch = []
        if src.take("]"):
            break
        if not src.take(","):
            raise _NotPlain
    if batch:
        on_items(batch)


def _scan_object(src: _Text, on_annotations: Callable[[list], None]) -> dict:
    """The JSON object whose '{' was just taken, its ``annotations`` array handed to ``on_annotations`` in
    batches (left empty in the object)."""
    doc: dict = {}
    if src.take("}"):
        return doc
    while True:
        if src.peek() != '"':
            raise _NotPlain
        key = src.value()
        if key in doc or not src.take(":"):
            raise _NotPlain
        if key == "annotations" and src.take("["):
            doc[key] = []
            _scan_array(src, on_annotations)
        else:
            doc[key] = src.value()
        if src.take("}"):
            return doc
        if not src.take(","):
            raise _NotPlain


def _scan_coco(src: _Text, on_annotations: Callable[[list], None]) -> dict | list:
    """The top level of a COCO document, its annotations (all of a bare results list) handed to
    ``on_annotations`` in batches; raises _NotPlain (or ValueError) where it is not of that form."""
    if src.take("["):
        doc: dict | list = []
        _scan_array(src, on_annotations)
    elif src.take("{"):
        doc = _scan_object(src, on_annotations)
    else:
        raise _NotPlain
    if src.peek():
        raise _NotPlain
    return doc


class _Batches:
    """Annotations turned into arrays a batch at a time (:func:`_parse_all`), with the joint count of the
    first one; raises _NotPlain on a batch that is not of the plain form."""

    def __init__(self) -> None:
        self.first: list[dict] = []
        self.J: int | None = None
        self.parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.image_ids: list = []

    def add(self, anns: list) -> None:
        if self.J is None:
            first = anns[0].get("keypoints") if isinstance(anns[0], dict) else None
            if not isinstance(first, list) or not first or len(first) % 3:
                raise _NotPlain
            self.first, self.J = [anns[0]], len(first) // 3
        parsed = _parse_all(anns, self.J)
        if parsed is None:
            raise _NotPlain
        self.parts.append(parsed)
        self.image_ids += [a["image_id"] for a in anns]

    def joined(self, J: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Keypoints (N, J, 3), boxes (N, 5) and the summed counts (3,) of every batch."""
        kps = np.concatenate([p[0] for p in self.parts]) if self.parts else np.zeros((0, J, 3))
        boxes = np.concatenate([p[1] for p in self.parts]) if self.parts else np.zeros((0, 5))
        return kps, boxes, sum((p[2].sum(axis=0) for p in self.parts), np.zeros(3, dtype=int))


def _streamed_rows(path: Path, view: str | None) -> tuple[str, dict[str, _ViewRows]] | None:
    """The joint set and packed cameras of a COCO file of the plain form, read a block of text and a batch of
    annotations at a time; None for any other file (invalid JSON or UTF-8 included: the whole-document reader
    names the problem)."""
    batches = _Batches()
    try:
        with open(path, encoding="utf-8", newline="") as file:
            doc = _scan_coco(_Text(file), batches.add)
    except FileNotFoundError:
        raise DataError(f"keypoint file not found: {path}") from None
    except (_NotPlain, ValueError, RecursionError):  # UnicodeDecodeError is a ValueError
        return None
    _, images = _coco_parts(doc, path)
    skeleton, J = _file_skeleton(doc, batches.first, path)
    if batches.J not in (None, J):
        return None
    keys = _keys(images, view, path)
    try:
        found = [keys[i] if i in keys else _image_key({"id": i}, view) for i in batches.image_ids]
    except (KeyError, ValueError, TypeError, OverflowError):
        return None
    return _finished_rows(path, skeleton, found, *batches.joined(J), keys)


def _document_rows(doc, path: Path, view: str | None) -> tuple[str, dict[str, _ViewRows]]:
    """The joint set and packed cameras of a whole COCO document (each annotation read alone when they are
    not all of the plain form, the first bad one named)."""
    anns, images = _coco_parts(doc, path)
    skeleton, J = _file_skeleton(doc, anns, path)
    keys = _keys(images, view, path)
    found_keys, kps, boxes = [], [], []
    parsed = _parse_all(anns, J)
    counts = np.zeros(3, dtype=int)  # NaN scores, absurd coordinates, usable keypoints
    for i, ann in enumerate(anns):
        try:
            key = keys[ann["image_id"]] if ann["image_id"] in keys else _image_key({"id": ann["image_id"]}, view)
            kp, box, found = (None, None, parsed[2][i]) if parsed else _parse_annotation(ann, J)
        except (KeyError, ValueError, TypeError, OverflowError) as exc:
            raise DataError(f"{path}: bad annotation {ann.get('id', '?')!r}: {exc!r}") from None
        counts += found
        found_keys.append(key)
        kps.append(kp)
        boxes.append(box)
    if parsed:
        kps, boxes = parsed[0], parsed[1]
    kps = np.array(kps, dtype=np.float64).reshape(-1, J, 3)
    return _finished_rows(path, skeleton, found_keys, kps, np.array(boxes, dtype=np.float64).reshape(-1, 5),
                          counts, keys)  # fmt: skip


def _finished_rows(
    path: Path, skeleton: str, found: list, kps: np.ndarray, boxes: np.ndarray, counts: np.ndarray, keys: dict
) -> tuple[str, dict[str, _ViewRows]]:
    """Checked (:func:`_check_broken`) and packed rows keyed ``found`` (N,): keypoints (N, J, 3) of the file's
    ``skeleton`` (COCO-WholeBody's kept as HALPE_26), boxes (N, 5); the images ``keys`` without people too."""
    _check_broken(path, *counts)
    keep = _WHOLEBODY_TO_HALPE if skeleton == WHOLEBODY else slice(None)
    rows = _packed_rows(found, _kept(kps, keep), boxes, keys.values())
    return ("halpe26" if skeleton == WHOLEBODY else skeleton), rows


WHOLEBODY = "coco_wholebody"  # 133 keypoints: body 0-16, feet 17-22, face, hands
#: Per HALPE_26 joint, its index among COCO-WholeBody's keypoints (-1: WholeBody has none).
_WHOLEBODY_TO_HALPE = np.array(list(range(17)) + [-1, -1, -1, 17, 20, 18, 21, 19, 22])
_COUNTS = {17: "coco17", 26: "halpe26", 133: WHOLEBODY}


def _kept(kp: np.ndarray, keep) -> np.ndarray:
    """(N, J, 3) keypoints -> the joints ``keep`` indexes (-1: missing)."""
    if isinstance(keep, slice):
        return kp
    out = kp[:, np.maximum(keep, 0)]
    out[:, keep < 0] = (np.nan, np.nan, 0.0)
    return out


def _file_skeleton(doc, anns: list, path: Path) -> tuple[str, int]:
    """The joint set of a COCO file and its keypoints per person: named by ``categories``, else by count."""
    cats = doc.get("categories") if isinstance(doc, dict) else None
    names = cats[0].get("keypoints") if isinstance(cats, list) and cats and isinstance(cats[0], dict) else None
    if isinstance(names, list):
        named = next((k for k, v in JOINT_SETS.items() if tuple(names) == v), None)
        if named is not None:
            return named, len(names)
    first = next((a["keypoints"] for a in anns if isinstance(a, dict) and isinstance(a.get("keypoints"), list)), None)
    count = len(names) if isinstance(names, list) and names else len(first) // 3 if first else 17
    if count not in _COUNTS:
        raise DataError(
            f"{path}: {count} keypoints per person; expected 17 (COCO-17), 26 (HALPE_26) or 133 "
            f"(COCO-WholeBody), or a joint set named in categories[0].keypoints ({', '.join(JOINT_SETS)})"
        )
    return _COUNTS[count], count


def _check_broken(path: Path, nan_scores: int, far: int, usable: int) -> None:
    """Error when the keypoints with a score are all unusable, else a warning counting the unusable ones."""
    if not (nan_scores or far):
        return
    if not usable:
        what = (
            "every keypoint score is NaN"
            if not far
            else (f"no keypoint is usable (scores NaN, coordinates not finite or beyond {MAX_COORDINATE:g} px)")
        )
        raise DataError(f"{path}: {what}; the detector's output is broken: detect again")  # fmt: skip
    log.warning("%s: %d NaN scores and %d coordinates not finite or beyond %g px (%d keypoints usable); "
                "those keypoints are read as missing", path, nan_scores, far, MAX_COORDINATE, usable)  # fmt: skip


def _numbers(value, size: int, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.size != size:
        raise ValueError(f"expected {size} numbers in '{what}', got {arr.size}")
    return arr


def _parse_annotation(ann: dict, J: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Keypoints (J, 3), box (5,) and the counts of NaN scores, absurd coordinates and usable keypoints."""
    raw = _numbers(ann["keypoints"], 3 * J, "keypoints").reshape(J, 3)
    if "keypoint_scores" in ann:
        score = _numbers(ann["keypoint_scores"], J, "keypoint_scores")
    elif np.all(np.isin(raw[:, 2], (0, 1, 2))):
        score = (raw[:, 2] > 0).astype(float)  # COCO visibility flags
    else:
        score = raw[:, 2]
    scored = np.isfinite(score) & (score > 0)
    near = np.all(np.abs(raw[:, :2]) <= MAX_COORDINATE, axis=1)
    ok = scored & near
    kp = np.column_stack([np.where(ok[:, None], raw[:, :2], np.nan), np.where(ok, score, 0.0)])
    box = np.full(5, np.nan)
    if "bbox" in ann:
        x, y, w, h = _numbers(ann["bbox"], 4, "bbox")
        box[:4] = (x, y, x + w, y + h)
    finite = np.where(np.isfinite(score), score, np.nan)
    box[4] = float(ann.get("score", np.nanmean(finite) if np.any(finite > 0) else 0.0))
    box[4] = box[4] if np.isfinite(box[4]) else 0.0
    if not np.all(np.abs(box[:4]) <= MAX_COORDINATE):
        box[:4] = boxes_from_keypoints(kp[None])[0, :4]
    return kp, box, np.array([np.isnan(score).sum(), (scored & ~near).sum(), ok.sum()])


def _parse_all(anns: list, J: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """:func:`_parse_annotation` of every annotation at once: keypoints (N, J, 3), boxes (N, 5) (both
    ``STORED``) and counts (N, 3); None when one of them is not of the plain form (each is then read alone, and
    the first bad one named)."""
    try:
        if not all(isinstance(a, dict) and "image_id" in a for a in anns):
            return None
        raw = np.array([a["keypoints"] for a in anns], dtype=np.float64).reshape(len(anns), J, 3)
        given = np.array(["keypoint_scores" in a for a in anns], dtype=bool)
        score = np.where(np.all(np.isin(raw[..., 2], (0, 1, 2)), axis=1)[:, None], (raw[..., 2] > 0) * 1.0, raw[..., 2])
        if given.any():
            score[given] = np.array([a["keypoint_scores"] for a in anns if "keypoint_scores" in a], np.float64)
        has_box = np.array(["bbox" in a for a in anns], dtype=bool)
        xywh = np.full((len(anns), 4), np.nan)
        if has_box.any():
            xywh[has_box] = np.array([a["bbox"] for a in anns if "bbox" in a], dtype=np.float64).reshape(-1, 4)
        given_score = [float(a["score"]) if "score" in a else np.nan for a in anns]
    except (KeyError, ValueError, TypeError, OverflowError):
        return None
    scored = np.isfinite(score) & (score > 0)
    near = np.all(np.abs(raw[..., :2]) <= MAX_COORDINATE, axis=-1)
    ok = scored & near
    kp = np.concatenate([np.where(ok[..., None], raw[..., :2], np.nan), np.where(ok, score, 0.0)[..., None]], axis=-1)
    finite = np.where(np.isfinite(score), score, np.nan)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a detection with no finite score
        mean = np.where(np.any(finite > 0, axis=1), np.nanmean(finite, axis=1), 0.0)
    conf = np.where([("score" in a) for a in anns], given_score, mean)
    box = np.column_stack([xywh[:, :2], xywh[:, :2] + xywh[:, 2:], np.where(np.isfinite(conf), conf, 0.0)])
    far = ~np.all(np.abs(box[:, :4]) <= MAX_COORDINATE, axis=1)
    if far.any():
        box[far, :4] = boxes_from_keypoints(kp[far])[:, :4]
    counts = np.stack([np.isnan(score).sum(1), (scored & ~near).sum(1), ok.sum(1)], axis=1)
    return _stored(kp), _stored(box), counts  # a batch at a time: the whole file is never held in float64


#: OpenPose-format JSON (OpenPose, Pose2Sim, AlphaPose converted): values per person -> joint set.
OPENPOSE_LAYOUTS = {51: "coco17", 54: "openpose18", 75: "body25", 78: "halpe26", 399: WHOLEBODY}
_LAYOUT_VALUES = {"body25b": 75, **{name: n for n, name in OPENPOSE_LAYOUTS.items()}}


def load_openpose_folder(folder: str | Path, view: str, skeleton: str | None = None) -> Detections2D:
    """Read OpenPose-format per-frame JSON files (``*_<frame>_keypoints.json``) of one camera.

    The layout follows from the values per person: COCO-17 (51), COCO-18 (54), BODY_25 (75),
    HALPE_26 (78) or COCO-WholeBody (399; its body and feet are kept, as HALPE_26). ``skeleton``
    names the expected one ("body25b" for BODY_25B, which has as many values as BODY_25; a folder
    without any person takes it). Pose2Sim's ``pose/<camera>_json/`` folders hold such files.
    """
    folder = Path(folder)
    if skeleton is not None and skeleton not in _LAYOUT_VALUES:
        raise InputError(f"skeleton {skeleton!r}: OpenPose-format files hold one of {', '.join(_LAYOUT_VALUES)}")
    files = sorted(folder.glob("*.json"))
    if not files:
        raise DataError(f"no OpenPose JSON files in {folder}")
    kps = {(view, _frame_number(f)): _openpose_people(f) for f in files}
    layout = _openpose_layout(kps, folder, skeleton)
    J = _LAYOUT_VALUES[layout] // 3
    out = {}
    for key, arr in kps.items():
        kp = arr.reshape(-1, J, 3)
        bad = ~(np.isfinite(kp[..., 2]) & (kp[..., 2] > 0) & np.all(np.abs(kp[..., :2]) <= MAX_COORDINATE, axis=-1))
        kp[bad] = (np.nan, np.nan, 0.0)  # OpenPose writes (0, 0, 0) for a missing joint
        out[key] = _kept(kp, _WHOLEBODY_TO_HALPE) if layout == WHOLEBODY else kp
    return Detections2D("halpe26" if layout == WHOLEBODY else layout, out)


def _frame_number(path: Path) -> int:
    match = re.search(r"(\d+)(?:_keypoints)?$", path.stem)
    if not match:
        raise DataError(f"{path.name}: no frame number in the file name")
    return int(match.group(1))


def _openpose_layout(kps: dict, folder: Path, skeleton: str | None) -> str:
    """The one joint set of a camera's OpenPose files (``skeleton`` when given, checked; BODY_25 when
    no file has a person and none is given)."""
    counts = sorted({arr.shape[1] for arr in kps.values() if len(arr)})
    known = ", ".join(f"{n} ({k})" for n, k in OPENPOSE_LAYOUTS.items())
    if len(counts) > 1 or (counts and counts[0] not in OPENPOSE_LAYOUTS):
        raise DataError(f"{folder}: {' and '.join(map(str, counts))} values per person; expected one layout of {known}")
    if skeleton is not None and counts and counts[0] != _LAYOUT_VALUES[skeleton]:
        raise DataError(f"{folder}: {counts[0]} values per person, but {skeleton} has {_LAYOUT_VALUES[skeleton]}")
    if skeleton is not None:
        return skeleton
    return OPENPOSE_LAYOUTS[counts[0]] if counts else "body25"


def _openpose_people(path: Path) -> np.ndarray:
    """(N, values) ``pose_keypoints_2d`` of the people in one OpenPose file."""
    doc = _read_json(path)
    try:
        people = doc.get("people", [])
        arr = np.array([p["pose_keypoints_2d"] for p in people], dtype=np.float64)
    except (AttributeError, KeyError, ValueError, TypeError) as exc:
        raise DataError(f"{path}: not an OpenPose keypoint file: {exc!r}") from None
    if len(arr) and arr.ndim != 2:
        raise DataError(f"{path}: 'pose_keypoints_2d' of each person must be a flat list of numbers")
    return arr if len(arr) else np.zeros((0, 0))
