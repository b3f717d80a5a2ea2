"""Detector speed, and the whole chain on real photographs: ``mvdhpe bench detector`` and
``mvdhpe bench panoptic-demo``."""

from __future__ import annotations

import logging
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from .detection import RefineConfig, TopDownRefiner, detect_images, read_image
from .detection.images import find_images
from .detection.run import OVERLAY_WIDTH, build_detector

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


def _write_overlays(session, cams, det, labels, poses, out: Path) -> list[Path]:
    from .overlay import draw_reprojection, save_image

    paths = []
    for t, frame in enumerate(poses.frames):
        seen = poses.ids[t] >= 0
        for cam in cams:
            img = session.color_image(cam.name, int(frame))
            scale = OVERLAY_WIDTH / img.shape[1]
            small = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            uv = cam.project(poses.joints[t, seen].reshape(-1, 3)).reshape(-1, 17, 2)
            key = (cam.name, int(frame))
            draw_reprojection(small, det.get(*key), labels[key], uv, poses.ids[t, seen], scale)
            paths.append(save_image(out / f"{cam.name}_{int(frame):06d}.jpg", small))
    return paths


def bench_panoptic_demo(
    root: str | Path, out: str | Path | None = None, input_sizes: tuple[int, ...] = (), refine: bool = False,
    seed: int = 0, model_path: str | None = None, backend: str = "movenet",
) -> dict:  # fmt: skip
    """The whole RGB-only chain on Panoptic HD photographs, scored against their true calibration.

    Detections -> RGB appearance association -> RGB-only calibration with known intrinsics
    (metric scale from an assumed 1.70 m stature; pixel tolerances of real detectors; a geometric
    second round) -> geometric association with the estimated cameras -> triangulation. Camera
    errors are after similarity alignment (rotation in degrees, centre in mm). With ``out``, the
    session, the detections and overlays (thin: detections, thick: reprojected 3D skeletons, one
    colour per person) are kept there.
    """
    from .association.geometric import label_frames
    from .association.session import associate
    from .calibration.calibrate import CalibrationConfig, calibrate, real_detector_tolerance
    from .evaluation import evaluate_cameras
    from .io.panoptic import panoptic_images_session
    from .io.session import load_session, save_session_keypoints
    from .reconstruction.session import mode_config, reconstruct, with_calibration

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(out) if out is not None else Path(tmp)
        session = load_session(panoptic_images_session(root, folder / "session", overwrite=True))
        images = {(v, f): session.color_files[v][f] for v in session.color_files for f in session.frames}
        model = build_detector(backend, input_sizes, model_path=model_path)
        refiner = TopDownRefiner(model).refine if refine else None
        det, seconds = detect_images(model, images, refiner)
        save_session_keypoints(session.root, det)
        session = load_session(session.root)
        t0 = time.perf_counter()
        labels = associate(session, "rgb", seed=seed).labels
        t_assoc = time.perf_counter() - t0
        t0 = time.perf_counter()
        tolerance = real_detector_tolerance(session.cameras)
        cfg = CalibrationConfig(method="rgb", icp=False, floor=False, reassociate=True, seed=seed,
                                tolerance_scale=tolerance)  # fmt: skip
        res = calibrate(session, labels, cfg)
        t_calib = time.perf_counter() - t0
        cams = with_calibration(session, res.cameras)
        geo = label_frames(det, cams, session.frames)
        poses = reconstruct(session, geo, cams, mode_config("naive"))
        errors = evaluate_cameras(cams, session.load_gt_cameras()).summary()
        reproj = _reprojection_px(cams, det, geo, poses)
        if out is not None:
            _write_overlays(session, cams, det, geo, poses, folder / "overlays")
    counts = {f"{v}/{f}": len(k) for (v, f), k in sorted(det.keypoints.items())}
    return {
        "dataset": str(root), "cameras": len(cams), "frames": len(session.frames), "backend": backend,
        "input_sizes": list(input_sizes) or "default", "refine": refine, "alignment": "similarity",
        "camera.rotation_deg_mean": errors["camera.similarity.rotation_deg_mean"],
        "camera.position_mm_mean": errors["camera.similarity.position_mm_mean"],
        "camera.scale_ratio": errors["camera.similarity.scale"],
        "camera.reference_gauge.rotation_deg_mean": errors["camera.rotation_deg_mean"],
        "camera.reference_gauge.position_mm_mean": errors["camera.position_mm_mean"],
        "scale_source": res.report["scale"]["source"], "tolerance_scale": tolerance,
        "detection.people": int(sum(counts.values())), "detection.per_image": counts,
        "poses.person_frames": int((poses.ids >= 0).sum()),
        "poses.reprojection_px_median": float(np.median(reproj)) if len(reproj) else float("nan"),
        "seconds.detect_per_image": (seconds["detect"] + seconds["refine"]) / len(images),
        "seconds.associate": t_assoc, "seconds.calibrate": t_calib,
    }  # fmt: skip
