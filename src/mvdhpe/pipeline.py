"""``mvdhpe run``: every stage on one session, each result stored and reused while still valid.

Stages and what they write in the output folder:

- ``detect`` (only when the session holds no 2D detections): MoveNet on every colour frame
  -> ``detections2d.json``, which the later stages then read
- ``associate``: appearance association and tracking -> ``associations_appearance.json``
- ``calibrate``: cameras from the people -> ``calibration.toml``, ``calibration_report.json``
- ``reassociate``: geometric association with those cameras, tracked in 3D -> ``associations.json``
- ``reconstruct``: depth-constrained triangulation -> ``poses3d.npz``, ``poses3d.jsonl``
- ``export``: one OpenSim TRC file per person -> ``trc/person_<id>.trc``, and the 2D
  detections of every camera as COCO keypoint JSON -> ``keypoints2d.json``
- ``evaluate`` (only when the session has true cameras; poses scored when it has true poses) -> ``metrics.json``
- ``report``: one self-contained page with a 3D view, overlays, tables and timings -> ``report.html``

A session without depth (colour-only cameras) is associated with the RGB descriptor and
calibrated RGB-only: metric scale from an assumed stature, pixel tolerances of a real 2D
detector (``real_detector_tolerance``), then a geometric second round.

``stages.json`` records, per stage, a digest of everything it read (the session's camera
file and detections, the upstream results, its own settings). A rerun skips a stage whose
digest is unchanged and whose outputs exist; ``from_stage`` forces that stage and all after
it. Every file is written atomically, and a stage's record only after its outputs, so an
interrupted run never leaves a result that a rerun would trust.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

from .config import RunConfig, load_config
from .errors import InputError
from .io.atomic import write_json, write_text
from .io.keypoints2d import load_coco_keypoints
from .io.session import CAMERAS_FILE, KEYPOINTS_FILE, Session, load_session

log = logging.getLogger(__name__)

STAGES = ("detect", "associate", "calibrate", "reassociate", "reconstruct", "export", "evaluate", "report")
DETECTIONS = "detections2d.json"
RECORD = "stages.json"
OUTPUTS = {
    "detect": (DETECTIONS,),
    "associate": ("associations_appearance.json",),
    "calibrate": ("calibration.toml", "calibration_report.json"),
    "reassociate": ("associations.json",),
    "reconstruct": ("poses3d.npz", "poses3d.jsonl"),
    "export": ("keypoints2d.json",),
    "evaluate": ("metrics.json",),
    "report": ("report.html",),
}
INPUTS = {
    "detect": (),
    "associate": (DETECTIONS,),
    "calibrate": (DETECTIONS, "associations_appearance.json"),
    "reassociate": (DETECTIONS, "calibration.toml"),
    "reconstruct": (DETECTIONS, "calibration.toml", "associations.json"),
    "export": (DETECTIONS, "poses3d.npz"),
    "evaluate": ("calibration.toml", "poses3d.npz"),
    "report": ("calibration.toml", "calibration_report.json", "associations.json", "poses3d.npz", "metrics.json"),
}


@dataclass
class RunResult:
    """Per stage ``{"seconds": float, "skipped": bool}`` and the metrics (empty without ground truth)."""

    out_dir: Path
    stages: dict[str, dict] = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)


def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "missing"


def _session_digest(session: Session) -> str:
    h = hashlib.sha256((session.root / CAMERAS_FILE).read_bytes())
    h.update(json.dumps([int(f) for f in session.frames]).encode())
    for cam in session.cameras:
        h.update(_file_digest(session.root / cam.name / KEYPOINTS_FILE).encode())
    return h.hexdigest()


def _stage_digest(stage: str, session_digest: str, out: Path, settings: dict) -> str:
    parts = [stage, session_digest, json.dumps(settings, sort_keys=True)]
    parts += [_file_digest(out / name) for name in INPUTS[stage]]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def _runners(ctx: dict, out: Path, cfg: RunConfig) -> dict[str, Callable[[], None]]:
    """Stage functions; ``ctx["session"]`` is the session they read (with the detect stage's
    detections once it has run), ``ctx["detected"]`` whether those came from the detect stage."""
    from .association.session import associate, associate_with_cameras
    from .calibration.calibrate import CalibrationConfig, calibrate, real_detector_tolerance
    from .detection import RefineConfig, TopDownRefiner, detect_images
    from .detection.run import build_detector
    from .evaluation import evaluate_cameras, evaluate_poses, gauge_transform
    from .io.calibration import load_calibration, save_calibration
    from .io.keypoints2d import save_coco_keypoints
    from .io.labels import load_labels, save_labels
    from .io.trc import save_trc
    from .poses import load_poses, save_poses
    from .reconstruction.session import mode_config, reconstruct, with_calibration
    from .reconstruction.smoothing import smooth_poses
    from .report import write_report

    def s() -> Session:
        return ctx["session"]

    def rgbd() -> bool:
        return any(c.is_rgbd for c in s().cameras)

    def do_detect():
        d = cfg.detect
        threshold = d.person_threshold if d.person_threshold >= 0 else None
        detector = build_detector(d.backend, tuple(d.input_size), threshold, d.keypoint_threshold, d.model or None)
        if d.refine and d.backend != "movenet":
            raise InputError("[detect] refine needs the movenet back-end")
        refine = TopDownRefiner(detector, RefineConfig()).refine if d.refine else None
        images = {(v, f): s().color_files[v][f] for v in s().color_files for f in s().frames}
        save_coco_keypoints(out / DETECTIONS, detect_images(detector, images, refine)[0])

    def do_associate():
        method = cfg.associate.method if cfg.associate.method != "auto" else "3d" if rgbd() else "rgb"
        save_labels(out / "associations_appearance.json", associate(s(), method, seed=cfg.seed).labels)

    def do_calibrate():
        c = cfg.calibrate
        real = ctx["detected"] or not rgbd()  # a real network's keypoints (not simulated ones)
        tolerance = c.tolerance_scale or (real_detector_tolerance(s().cameras) if real else 1.0)
        reassociate = real if c.reassociate == "auto" else c.reassociate == "yes"
        method = c.method if c.method != "auto" else "ours" if rgbd() else "rgb"
        config = CalibrationConfig(method=method, icp=c.icp, floor=c.floor, reassociate=reassociate,
                                   tolerance_scale=tolerance, seed=cfg.seed)  # fmt: skip
        res = calibrate(s(), load_labels(out / "associations_appearance.json"), config)
        write_json(out / "calibration_report.json", {**res.report, "timings_s": res.timings})
        save_calibration(out / "calibration.toml", res.cameras, {"source": "mvdhpe run"})

    def do_reassociate():
        labels = associate_with_cameras(s(), load_calibration(out / "calibration.toml")).labels
        save_labels(out / "associations.json", labels)

    def do_reconstruct():
        labels, cams = load_labels(out / "associations.json"), load_calibration(out / "calibration.toml")
        rc = mode_config(cfg.reconstruct.mode, cfg.reconstruct.fix_swaps, cfg.reconstruct.pictorial)
        poses = reconstruct(s(), labels, cams, rc)
        poses = smooth_poses(poses, s().fps, cfg.reconstruct.smoothing)
        save_poses(out / "poses3d.npz", poses)
        save_poses(out / "poses3d.jsonl", poses)

    def do_export():
        poses = load_poses(out / "poses3d.npz")
        if cfg.export.trc and len(poses.person_ids()):
            save_trc(out / "trc", poses, cfg.export.fps or s().fps)
        save_coco_keypoints(out / "keypoints2d.json", s().load_keypoints_cached())

    def do_evaluate():
        cams, gt_cams = load_calibration(out / "calibration.toml"), s().load_gt_cameras()
        metrics = evaluate_cameras(cams, gt_cams).summary()
        if s().gt_poses_path is not None:
            poses = load_poses(out / "poses3d.npz").transformed(gauge_transform(cams, gt_cams))
            metrics.update(evaluate_poses(poses, s().load_gt_poses()).summary())
        write_json(out / "metrics.json", metrics)

    def do_report():
        metrics = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").is_file() else {}
        calib = json.loads((out / "calibration_report.json").read_text())
        cams = with_calibration(s(), load_calibration(out / "calibration.toml"))
        timings = {k: v["seconds"] for k, v in ctx["stages"].items() if not v["skipped"]}
        write_report(out / "report.html", s(), cams, load_poses(out / "poses3d.npz"), calib, metrics,
                     load_labels(out / "associations.json"), timings)  # fmt: skip

    return {"detect": do_detect, "associate": do_associate, "calibrate": do_calibrate,
            "reassociate": do_reassociate, "reconstruct": do_reconstruct, "export": do_export,
            "evaluate": do_evaluate, "report": do_report}  # fmt: skip


def _run_stage(stage: str, runner, record: dict, record_path: Path, result: RunResult, digest) -> None:
    """Run one stage; its record is dropped while it runs and written (fresh digest) after its outputs."""
    t0 = time.perf_counter()
    record.pop(stage, None)
    write_text(record_path, json.dumps(record, indent=2))  # no stale record while the stage runs
    runner()
    record[stage] = digest(stage)
    write_text(record_path, json.dumps(record, indent=2))
    result.stages[stage] = {"seconds": time.perf_counter() - t0, "skipped": False}
    log.info("%s: %.1f s", stage, result.stages[stage]["seconds"])


def run(
    session_path: str | Path, out_dir: str | Path, from_stage: str | None = None, seed: int | None = None,
    config: RunConfig | str | Path | None = None,
) -> RunResult:  # fmt: skip
    """Run (or resume) every stage on a session; see the module docstring.

    Args:
        config: settings (a :class:`~mvdhpe.config.RunConfig` or an ``mvdhpe.toml`` path);
            default: every default. ``seed`` overrides its seed.
    """
    cfg = config if isinstance(config, RunConfig) else load_config(config) if config else RunConfig()
    if seed is not None:
        cfg = replace(cfg, seed=seed)
    if from_stage is not None and from_stage not in STAGES:
        raise InputError(f"unknown stage {from_stage!r}; stages are {', '.join(STAGES)}")
    session = load_session(session_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    record_path = out / RECORD
    record = json.loads(record_path.read_text()) if record_path.is_file() else {}
    has_gt = session.load_gt_cameras() is not None
    needs_detection = session.load_keypoints_cached() is None
    sdig = _session_digest(session)
    ctx = {"session": session, "detected": needs_detection}
    runners = _runners(ctx, out, cfg)
    result = RunResult(out)
    ctx["stages"] = result.stages

    def digest_of(stage: str) -> str:
        return _stage_digest(stage, sdig, out, cfg.stage_settings(stage))

    forced = False
    for stage in STAGES:
        forced = forced or stage == from_stage  # a stage that does not apply still forces the later ones
        if (stage == "evaluate" and not has_gt) or (stage == "detect" and not needs_detection):
            continue
        fresh = record.get(stage) == digest_of(stage) and all((out / f).is_file() for f in OUTPUTS[stage])
        if fresh and not forced:
            result.stages[stage] = {"seconds": 0.0, "skipped": True}
            log.info("%s: up to date, skipped", stage)
        else:
            _run_stage(stage, runners[stage], record, record_path, result, digest_of)
        if stage == "detect":
            ctx["session"] = session.with_detections(load_coco_keypoints(out / DETECTIONS))
    if (out / "metrics.json").is_file() and has_gt:
        result.metrics = json.loads((out / "metrics.json").read_text())
    return result
