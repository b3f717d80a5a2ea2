"""Detector speed, and the whole chain on real photographs: ``mvdhpe bench detector`` and
``mvdhpe bench panoptic-demo``."""

from __future__ import annotations

import json
import logging
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from ..detection import RefineConfig, TopDownRefiner, detect_images, read_image
from ..detection.images import find_images
from ..detection.run import OVERLAY_WIDTH, build_detector

log = logging.getLogger(__name__)

SPEED_SIZES = (256, 384, 512, 640)
SPEED_RESOLUTIONS = ((1280, 720), (1920, 1080))


def _time_ms(detector, batch: list[np.ndarray], refine, repeats: int) -> float:
    detector.detect(batch[0])  # first call per input shape builds the interpreter: not timed
    t0 = time.perf_counter()
    for _ in range(repeats):
        detect_images(detector, {("v", i): img for i, img in enumerate(batch)}, refine)
    return 1000 * (time.perf_counter() - t0) / (repeats * len(batch))


def bench_detector(path: str | Path, repeats: int = 3, model_path: str | None = None, backend: str = "movenet") -> dict:
    """Milliseconds per image at several input sizes (MoveNet: with and without top-down refinement;
    YOLO: its export's size) on the images ``path`` names, resized to 1280x720 and 1920x1080."""
    images = [read_image(p) for _, p in sorted(find_images(path).items())][:10]
    out: dict = {"images": len(images), "backend": backend}
    for size in SPEED_SIZES if backend == "movenet" else (640,):
        detector = build_detector(backend, (size,), model_path=model_path)
        passes = {"detect": None}
        if backend == "movenet":
            passes["detect+refine"] = TopDownRefiner(detector, RefineConfig()).refine
        for w, h in SPEED_RESOLUTIONS:
            batch = [cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA) for img in images]
            for name, refine in passes.items():
                ms = _time_ms(detector, batch, refine, repeats)
                out[f"{backend}.{size}.{w}x{h}.{name}_ms"] = ms
                out[f"{backend}.{size}.{w}x{h}.{name}_images_per_s"] = 1000 / ms
    return out


def _reprojection_px(cams, det, labels, poses) -> np.ndarray:
    """Distances (px) between every detected joint and its person's reprojected 3D joint."""
    errs = []
    for t, frame in enumerate(poses.frames):
        for cam in cams:
            kp, ids = det.get(cam.name, int(frame)), labels[(cam.name, int(frame))]
            for n, pid in enumerate(ids):
                k = np.nonzero(poses.ids[t] == pid)[0]
                if len(k):
                    e = np.linalg.norm(cam.project(poses.joints[t, k[0]]) - kp[n, :, :2], axis=1)
                    errs.append(e[np.isfinite(e)])
    return np.concatenate(errs) if errs else np.zeros(0)


def bench_panoptic_demo(
    root: str | Path, out: str | Path | None = None, input_sizes: tuple[int, ...] = (), refine: bool = False,
    seed: int = 0, model_path: str | None = None, backend: str = "movenet",
) -> dict:  # fmt: skip
    """``mvdhpe run`` on Panoptic HD photographs turned into a colour-only session, scored
    against their true calibration.

    The run detects people, associates them by RGB appearance, calibrates RGB-only with the
    file's intrinsics (metric scale from an assumed 1.70 m stature; real-detector pixel
    tolerances; a geometric second round), re-associates by geometry and triangulates. Camera
    errors are after similarity alignment (rotation in degrees, centre in mm). With ``out``,
    the session, the run's results and an overlay per image (thin: detections, thick:
    reprojected 3D skeletons, one colour per person) are kept there.
    """
    from ..config import DetectSettings, RunConfig
    from ..io.calibration import load_calibration
    from ..io.keypoints2d import load_coco_keypoints
    from ..io.labels import load_labels
    from ..io.panoptic import panoptic_images_session
    from ..io.session import load_session
    from ..overlay import reprojection_picture, save_image
    from ..pipeline import DETECTIONS, run
    from ..poses import load_poses
    from ..reconstruction.session import with_calibration

    detect = DetectSettings(backend=backend, input_size=list(input_sizes), refine=refine, model=model_path or "")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(out) if out is not None else Path(tmp)
        session = load_session(panoptic_images_session(root, folder / "session", overwrite=True))
        res = run(session.root, folder / "run", from_stage="detect", config=RunConfig(seed=seed, detect=detect))
        det = load_coco_keypoints(folder / "run" / DETECTIONS)
        session = session.with_detections(det)
        cams = with_calibration(session, load_calibration(folder / "run" / "calibration.toml"))
        poses, labels = load_poses(folder / "run" / "poses3d.npz"), load_labels(folder / "run" / "associations.json")
        report = json.loads((folder / "run" / "calibration_report.json").read_text())
        if out is not None:
            for t, frame in enumerate(poses.frames):
                for cam in cams:
                    picture = reprojection_picture(session, cam, t, poses, labels, OVERLAY_WIDTH)
                    save_image(folder / "overlays" / f"{cam.name}_{int(frame):06d}.jpg", picture)
    m, reproj = res.metrics, _reprojection_px(cams, det, labels, poses)
    counts = {f"{v}/{f}": len(k) for (v, f), k in sorted(det.keypoints.items())}
    return {
        "dataset": str(root), "cameras": len(cams), "frames": len(poses.frames), "backend": backend,
        "input_sizes": list(input_sizes) or "default", "refine": refine, "alignment": "similarity",
        "camera.rotation_deg_mean": m["camera.similarity.rotation_deg_mean"],
        "camera.position_mm_mean": m["camera.similarity.position_mm_mean"],
        "camera.scale_ratio": m["camera.similarity.scale"],
        "camera.reference_gauge.rotation_deg_mean": m["camera.rotation_deg_mean"],
        "camera.reference_gauge.position_mm_mean": m["camera.position_mm_mean"],
        "scale_source": report["scale"]["source"], "detection.people": int(sum(counts.values())),
        "detection.per_image": counts, "poses.person_frames": int((poses.ids >= 0).sum()),
        "poses.reprojection_px_median": float(np.median(reproj)) if len(reproj) else float("nan"),
        **{f"seconds.{stage}": info["seconds"] for stage, info in res.stages.items()},
    }  # fmt: skip
