"""Pictures to check a simulated session by eye: per-camera colour, depth and 2D skeletons,
and a top view of the room with the cameras and everyone's path."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..camera import Camera
from ..io.session import Session
from ..overlay import PALETTE, draw_skeletons, save_image
from ..poses import Poses3D
from .presets import Preset

TILE_W = 480


def depth_colormap(depth: np.ndarray, max_depth: float = 4.0) -> np.ndarray:
    """(H, W) metres -> (H, W, 3) RGB, black where there is no reading."""
    scaled = np.clip(depth / max_depth * 255, 0, 255).astype(np.uint8)
    rgb = cv2.cvtColor(cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO), cv2.COLOR_BGR2RGB)
    rgb[depth <= 0] = 0
    return rgb


def camera_sheet(session: Session, frame: int) -> np.ndarray:
    """One row per camera: colour with 2D detections, and depth, for one frame."""
    det = session.load_keypoints()
    rows = []
    for cam in session.cameras:
        scale = TILE_W / cam.color.width
        color = cv2.resize(session.color_image(cam.name, frame), None, fx=scale, fy=scale)
        if det is not None:
            draw_skeletons(color, det.get(cam.name, frame), scale)
        depth = depth_colormap(session.depth_image(cam.name, frame))
        depth = cv2.resize(depth, (int(depth.shape[1] * color.shape[0] / depth.shape[0]), color.shape[0]))
        cv2.putText(color, f"{cam.name} frame {frame}", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
        rows.append(np.hstack([color, depth]))
    width = max(r.shape[1] for r in rows)
    return np.vstack([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows])


def top_view(preset: Preset, cameras: list[Camera], poses: Poses3D, px_per_m: float = 80.0) -> np.ndarray:
    """The room from above: walls, furniture, walk area, cameras with viewing directions, paths."""
    room = preset.room
    margin = 0.5
    W, H = int((room.width + 2 * margin) * px_per_m), int((room.depth + 2 * margin) * px_per_m)
    img = np.full((H, W, 3), 255, np.uint8)

    def px(x, y):
        return int((x + room.width / 2 + margin) * px_per_m), int((room.depth / 2 + margin - y) * px_per_m)

    cv2.rectangle(img, px(-room.width / 2, room.depth / 2), px(room.width / 2, -room.depth / 2), (0, 0, 0), 2)
    x0, x1, y0, y1 = room.walk_area
    cv2.rectangle(img, px(x0, y1), px(x1, y0), (200, 200, 200), 1)
    for box in room.furniture:
        color = tuple(int(255 * c) for c in box.color)
        cv2.rectangle(img, px(box.lo[0], box.hi[1]), px(box.hi[0], box.lo[1]), color, -1)
    for k in range(poses.joints.shape[1]):
        hips = poses.joints[:, k, 11:13, :2].mean(axis=1)
        pts = np.array([px(*h) for h in hips if np.isfinite(h).all()], np.int32)
        if len(pts):
            cv2.polylines(img, [pts], False, PALETTE[k % len(PALETTE)], 2, cv2.LINE_AA)
            cv2.circle(img, tuple(pts[0]), 5, PALETTE[k % len(PALETTE)], -1)
    for cam in cameras:
        c = cam.center
        forward = cam.pose.R[2, :2] / max(np.linalg.norm(cam.pose.R[2, :2]), 1e-9)
        cv2.arrowedLine(img, px(*c[:2]), px(*(c[:2] + 0.6 * forward)), (0, 0, 0), 2, tipLength=0.3)
        cv2.putText(
            img, f"{cam.name} {c[2]:.1f}m", px(c[0] + 0.1, c[1] + 0.1), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1
        )
    return img


def write_preview(session: Session, preset: Preset, cameras: list[Camera], poses: Poses3D, out: Path) -> list[Path]:
    """Save ``cameras_<frame>.png`` for the first and middle frame and ``top_view.png``."""
    frames = sorted({session.frames[0], session.frames[len(session.frames) // 2]})
    paths = [save_image(out / f"cameras_{f:06d}.png", camera_sheet(session, f)) for f in frames]
    paths.append(save_image(out / "top_view.png", top_view(preset, cameras, poses)))
    return paths
