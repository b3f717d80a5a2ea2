"""Drawing 2D skeletons and boxes on images, for pictures a user checks by eye."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .io.atomic import write_bytes
from .skeleton import COCO17, HALPE26, LIMBS

EDGES = [(COCO17.index(a), COCO17.index(b)) for _, a, b in LIMBS] + [
    (COCO17.index("left_shoulder"), COCO17.index("right_shoulder")),
    (COCO17.index("left_hip"), COCO17.index("right_hip")),
    (COCO17.index("left_shoulder"), COCO17.index("left_hip")),
    (COCO17.index("right_shoulder"), COCO17.index("right_hip")),
    (COCO17.index("nose"), COCO17.index("left_eye")),
    (COCO17.index("nose"), COCO17.index("right_eye")),
]
#: HALPE_26's feet: ankle to heel and big toe, heel to big toe, big toe to small toe (drawn for 26 joints).
FOOT_EDGES = [
    (HALPE26.index(f"{side}_{a}"), HALPE26.index(f"{side}_{b}"))
    for side in ("left", "right")
    for a, b in (("ankle", "heel"), ("ankle", "big_toe"), ("heel", "big_toe"), ("big_toe", "small_toe"))
]
PALETTE = [(230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
           (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 190)]  # fmt: skip


def skeleton_edges(n_joints: int) -> list[tuple[int, int]]:
    """The joint pairs drawn for a skeleton of ``n_joints``: COCO-17's, and HALPE_26's feet for 26."""
    return EDGES + (FOOT_EDGES if n_joints == len(HALPE26) else [])


def person_color(index: int) -> tuple[int, int, int]:
    """RGB colour of person ``index`` (negative: grey, for people without an identity)."""
    return (160, 160, 160) if index < 0 else PALETTE[index % len(PALETTE)]


def draw_skeletons(
    img: np.ndarray,
    people: np.ndarray,
    scale: float = 1.0,
    min_score: float = 0.0,
    ids: np.ndarray | None = None,
    thickness: int = 2,
) -> np.ndarray:
    """Draw (N, 17, 3) COCO-17 or (N, 26, 3) HALPE_26 keypoints (x, y, score) on an RGB image in
    place, one colour per person (HALPE_26: the feet too).

    Args:
        ids: (N,) identity per person for its colour (default: its index).
    """
    for n, kp in enumerate(people):
        color = person_color(int(ids[n]) if ids is not None else n)
        ok = np.isfinite(kp[:, :2]).all(axis=1) & (kp[:, 2] > min_score)
        pts = np.where(ok[:, None], kp[:, :2] * scale, 0).astype(int)
        for a, b in skeleton_edges(len(kp)):
            if ok[a] and ok[b]:
                cv2.line(img, tuple(pts[a]), tuple(pts[b]), color, thickness, cv2.LINE_AA)
        for j in np.nonzero(ok)[0]:
            cv2.circle(img, tuple(pts[j]), thickness + 1, color, -1, cv2.LINE_AA)
    return img


def draw_boxes(img: np.ndarray, boxes: np.ndarray, scale: float = 1.0, ids: np.ndarray | None = None) -> np.ndarray:
    """Draw (N, 5) boxes x0, y0, x1, y1, score with their scores on an RGB image in place."""
    for n, box in enumerate(boxes):
        if not np.isfinite(box[:4]).all():
            continue
        color = person_color(int(ids[n]) if ids is not None else n)
        x0, y0, x1, y1 = (box[:4] * scale).astype(int)
        cv2.rectangle(img, (x0, y0), (x1, y1), color, 2)
        label = f"{box[4]:.2f}" if ids is None or ids[n] < 0 else f"#{int(ids[n])} {box[4]:.2f}"
        cv2.putText(img, label, (x0 + 2, max(y0 - 6, 14)), cv2.FONT_HERSHEY_SIMPLEX, 0.6, color, 2, cv2.LINE_AA)
    return img


def save_image(path: str | Path, rgb: np.ndarray, quality: int = 90) -> Path:
    """Write an RGB image atomically (format from the suffix: .jpg or .png)."""
    path = Path(path)
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if path.suffix.lower() in (".jpg", ".jpeg") else []
    ok, buf = cv2.imencode(path.suffix, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
    return write_bytes(path, buf.tobytes())


def draw_reprojection(
    img: np.ndarray, detected: np.ndarray, detected_ids: np.ndarray, projected: np.ndarray, projected_ids: np.ndarray,
    scale: float = 1.0,
) -> np.ndarray:  # fmt: skip
    """2D detections (thin, with joints) under reprojected 3D skeletons (thick, no joints), coloured by person.

    Args:
        detected: (N, J, 3) keypoints (COCO-17 or HALPE_26); detected_ids: (N,) person of each (negative: none).
        projected: (K, J', 2) pixels of the 3D skeletons (COCO-17 or HALPE_26); projected_ids: (K,) their persons.
    """
    draw_skeletons(img, detected, scale, ids=detected_ids, thickness=1)
    for kp, pid in zip(projected, projected_ids, strict=True):
        ok = np.isfinite(kp).all(axis=1)
        pts = np.where(ok[:, None], kp * scale, 0).astype(int)
        for a, b in skeleton_edges(len(kp)):
            if ok[a] and ok[b]:
                cv2.line(img, tuple(pts[a]), tuple(pts[b]), person_color(int(pid)), 4, cv2.LINE_AA)
    return img


def reprojection_picture(session, camera, frame_index: int, poses, labels: dict, width: int) -> np.ndarray:
    """One camera's frame, ``width`` pixels wide, with its detections (thin, coloured by ``labels``)
    and the reprojected 3D skeletons of ``poses`` at ``frame_index`` (thick).

    Args:
        session: the :class:`~mvdhpe.io.session.Session` (colour frames and detections).
        camera: the calibrated camera; poses: COCO-17 or HALPE_26 :class:`~mvdhpe.poses.Poses3D`
            (the feet are drawn for HALPE_26 poses and detections).
        labels: ``{(camera, frame): (N,)}`` person of each detection.
    """
    frame = int(poses.frames[frame_index])
    if camera.name in session.keypoints_only:  # no pixels: the keypoints on a dark canvas
        img = np.full((camera.color.height, camera.color.width, 3), 40, np.uint8)
    else:
        img = session.color_image(camera.name, frame)
    scale = width / img.shape[1]
    small = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    seen = poses.ids[frame_index] >= 0
    J = poses.joints.shape[2]
    uv = camera.project(poses.joints[frame_index, seen].reshape(-1, 3)).reshape(-1, J, 2)
    det = session.load_keypoints_cached()
    kps = det.get(camera.name, frame, poses.skeleton) if det is not None else np.zeros((0, J, 3))
    ids = labels.get((camera.name, frame), np.full(len(kps), -1))
    return draw_reprojection(small, kps, ids, uv, poses.ids[frame_index, seen], scale)
