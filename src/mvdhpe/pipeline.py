"""``mvdhpe run``: every stage on one session, each result stored and reused while still valid.

Stages and what they write in the output folder:

- ``detect`` (only when the session holds no 2D detections): MoveNet on every colour frame
  -> ``detections2d.json``, which the later stages then read
- ``synchronise`` (only for cameras without a sync cable: ``synchronised = false`` in
  ``cameras.toml``): each camera's time offset from the people's motion
  (:mod:`.time_offsets`) -> ``time_offsets.json``; the later stages read the session on the
  first camera's clock, each offset applied to the nearest frame
- ``associate``: appearance association and tracking, on at most ``[associate] sample_frames``
  frame-sets spread over the recording (it feeds calibration only; :mod:`.calibration.sample`)
  -> ``associations_appearance.json``
- ``calibrate``: cameras from the people -> ``calibration.toml``, ``calibration_report.json``;
  with a given calibration (``[calibrate] file``, ``--calibration``: ours, Pose2Sim's, aniposelib's)
  its extrinsics instead (:mod:`.calibration.given`), under the same self-checks (those that need
  no depth, on the people associated by geometry), and ``associate`` does not apply
- ``reassociate``: geometric association with those cameras, tracked in 3D -> ``associations.json``
- ``reconstruct``: depth-constrained triangulation -> ``poses3d.npz``, ``poses3d.jsonl``
- ``export``: one OpenSim TRC file per person -> ``trc/person_<id>.trc``, and the 2D
  detections of every camera as COCO keypoint JSON -> ``keypoints2d.json``
- ``evaluate`` (only when the session has true cameras; poses scored when it has true poses, also after
  similarity alignment: ``similarity.*``) -> ``metrics.json``
- ``report``: one self-contained page with a 3D view, overlays, tables and timings -> ``report.html``

``reassociate`` and ``reconstruct`` work through the recording in chunks of frame-sets (in
``workers`` processes) and keep each finished chunk under ``.partial/<stage>/`` until the
stage's outputs are written: a run killed in the middle of one resumes from its last finished
chunk (only chunks of the same inputs are read back).

A session without depth (colour-only cameras) is associated with the RGB descriptor and
calibrated RGB-only: metric scale from an assumed stature, pixel tolerances of a real 2D
detector (``real_detector_tolerance``), then a geometric second round.

A run owns its output folder: it holds an exclusive lock on ``.mvdhpe.lock`` there (see
:mod:`mvdhpe.io.lock`) from start to end, and a second run into the same folder is refused at
once with the first one's PID. The kernel drops the lock of a killed run, so its lock file
never blocks the next one.

``stages.json`` records, per stage, a digest of everything it read, taken before it read it:
the session (``cameras.toml``, frame numbers and keypoint files by content; every colour and
depth frame by relative path, size and modification time; for ``evaluate`` also ``gt/`` by
content), the upstream results, its own settings and the mvdhpe version (another version's
results are not trusted); and a content digest of every output it
wrote (every file of ``trc/`` for ``export``). A rerun skips a stage only when both still
match, so a changed input, or a lost, truncated or edited output, reruns it; ``from_stage``
forces that stage and all after it. A stage that no longer applies (``evaluate`` once ``gt/``
is gone, ``detect`` once the session has detections) has its outputs and record removed. An
unreadable ``stages.json`` counts as nothing recorded. Every file is written atomically,
``trc/`` as a whole (it holds exactly the current persons), and a stage's record only after
its outputs, so an interrupted run never leaves a result that a rerun would trust.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field, replace
from pathlib import Path

from . import __version__
from .calibration.given import given_cameras
from .config import RunConfig, load_config
from .errors import DataError, InputError
from .io.atomic import remove, write_dir, write_json, write_text
from .io.keypoints2d import load_coco_keypoints
from .io.lock import folder_lock
from .io.partial import PartialResults
from .io.session import CAMERAS_FILE, GT_CALIBRATION, GT_POSES, GT_TIME_OFFSETS, KEYPOINTS_FILE, Session, load_session
from .io.session_checks import check_color
from .io.video import VideoFrame
from .parallel import Engine, using_engine

log = logging.getLogger(__name__)

STAGES = (
    "detect", "synchronise", "associate", "calibrate", "reassociate", "reconstruct", "export", "evaluate", "report",
)  # fmt: skip
DETECTIONS = "detections2d.json"
RECORD = "stages.json"
OFFSETS = "time_offsets.json"
TRC_DIR = "trc"
PARTIAL = ".partial"  # finished chunks of a stage that has not finished (see _partial_results)
OUTPUTS = {
    "detect": (DETECTIONS,),
    "synchronise": (OFFSETS,),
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
    "synchronise": (DETECTIONS,),
    "associate": (DETECTIONS, OFFSETS),
    "calibrate": (DETECTIONS, OFFSETS, "associations_appearance.json"),
    "reassociate": (DETECTIONS, OFFSETS, "calibration.toml"),
    "reconstruct": (DETECTIONS, OFFSETS, "calibration.toml", "associations.json"),
    "export": (DETECTIONS, OFFSETS, "poses3d.npz"),
    "evaluate": (OFFSETS, "calibration.toml", "poses3d.npz"),
    "report": (
        OFFSETS,
        "calibration.toml",
        "calibration_report.json",
        "associations.json",
        "poses3d.npz",
        "metrics.json",
    ),
}
SESSION_INPUTS = {"evaluate": ("recording", "gt")}  # parts of the session a stage reads; default: the recording


@dataclass
class RunResult:
    """Per stage ``{"seconds": float, "skipped": bool}`` and the metrics (empty without ground truth)."""

    out_dir: Path
    stages: dict[str, dict] = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    checks: dict = field(default_factory=dict)  # the calibration's self-checks (see calibration.checks)


def _file_digest(path: Path) -> str:
    """SHA-256 of a file's content, read a block at a time (``missing`` when there is none)."""
    if not path.is_file():
        return "missing"
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _fingerprint(path: Path, root: Path) -> str:
    """Make-like stamp of a large file: relative path, size and modification time (ns)."""
    st = path.stat()
    return f"{path.relative_to(root).as_posix()} {st.st_size} {st.st_mtime_ns}"


def _frame_files(session: Session) -> list[Path]:
    """Every colour and depth frame file of the session's frames (a video once)."""
    frames = [files[cam.name][frame] for cam in session.cameras for files in (session.color_files, session.depth_files)
              if cam.name in files for frame in session.frames if frame in files[cam.name]]  # fmt: skip
    return list(dict.fromkeys(f.path if isinstance(f, VideoFrame) else f for f in frames))


def _session_digests(session: Session) -> dict[str, str]:
    """``recording``: camera file, frames, keypoint files (content) and every colour and depth frame
    (fingerprint); ``gt``: the true cameras and poses (content)."""
    rec = hashlib.sha256(_file_digest(session.root / CAMERAS_FILE).encode())
    rec.update(json.dumps([int(f) for f in session.frames]).encode())
    for cam in session.cameras:
        rec.update(_file_digest(session.root / cam.name / KEYPOINTS_FILE).encode())
    for path in _frame_files(session):
        rec.update(_fingerprint(path, session.root).encode())
    gt = [_file_digest(session.root / p) for p in (GT_CALIBRATION, *GT_POSES, GT_TIME_OFFSETS)]
    return {"recording": rec.hexdigest(), "gt": hashlib.sha256(" ".join(gt).encode()).hexdigest()}


def source_digest(root: Path, version: str) -> str:
    """SHA-256 of a version string and of the names and contents of every ``*.py`` file under ``root``."""
    digest = hashlib.sha256(version.encode())
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """:func:`source_digest` of this package: results that other code computed are never reused, even
    where the version number stayed the same (a development install, a patched copy)."""
    return source_digest(Path(__file__).parent, __version__)


def _stage_digest(stage: str, session_digests: dict[str, str], out: Path, settings: dict) -> str:
    parts = [stage, code_digest(), json.dumps(settings, sort_keys=True)]
    parts += [session_digests[part] for part in SESSION_INPUTS.get(stage, ("recording",))]
    parts += [_file_digest(out / name) for name in INPUTS[stage]]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def _runners(ctx: dict, out: Path, cfg: RunConfig) -> dict[str, Callable[[], None]]:
    """Stage functions; ``ctx["session"]`` is the session they read (with the detect stage's
    detections once it has run), ``ctx["detected"]`` whether those came from the detect stage."""
    from .association.session import associate, associate_with_cameras, auto_method
    from .calibration.calibrate import auto_tolerance
    from .calibration.checks import save_if_accepted, sync_hint
    from .calibration.sample import calibration_frames
    from .detection import RefineConfig, TopDownRefiner, detect_images
    from .detection.feet import BlazePoseFeet
    from .detection.run import build_detector
    from .evaluation import evaluate, time_offset_errors
    from .io.calibration import load_calibration
    from .io.keypoints2d import save_coco_keypoints
    from .io.labels import load_labels, save_labels
    from .io.trc import save_trc
    from .poses import load_poses, save_poses
    from .reconstruction.gaps import fill_gaps
    from .reconstruction.session import mode_config, reconstruct, with_calibration
    from .reconstruction.smoothing import smooth_poses
    from .report import write_report
    from .rounds import calibrate_given, calibrate_with_settings
    from .time_offsets import best_window, estimate_time_offsets, second_window, with_drift

    def s() -> Session:
        return ctx["session"]

    def do_detect():
        d = cfg.detect
        threshold = d.person_threshold if d.person_threshold >= 0 else None
        detector = build_detector(d.backend, tuple(d.input_size), threshold, d.keypoint_threshold, d.model or None)
        if d.refine and d.backend != "movenet":
            raise InputError("[detect] refine needs the movenet back-end")
        refine = TopDownRefiner(detector, RefineConfig()).refine if d.refine else None
        feet = BlazePoseFeet(model_path=d.feet_model or None).add_feet if d.feet else None
        images = {(v, f): s().color_files[v][f] for v in s().color_files for f in s().frames}
        found = detect_images(detector, images, refine, workers=cfg.workers, feet=feet)[0]
        save_coco_keypoints(out / DETECTIONS, found)

    def do_synchronise():
        c, det, names = cfg.synchronise, s().load_keypoints_cached(), [cam.name for cam in s().cameras]

        def measured(window: list[int]):
            log.info("time offsets from frames %d-%d", window[0], window[-1])
            labels = associate(s().subset(window), auto_method(s()), seed=cfg.seed, workers=cfg.workers).labels
            return estimate_time_offsets(det, labels, s().cameras, window, s().fps, round(c.max_offset_s * s().fps),
                                         cfg.workers)  # fmt: skip

        window = best_window(det, names, s().frames, c.window_frames)
        res = measured(window)
        later = second_window(det, names, s().frames, c.window_frames, window) if c.drift else None
        if later is not None:  # a long recording: the clocks' drift too
            try:
                res = with_drift(res, measured(later), s().frames)
            except DataError as exc:
                log.warning("clock drift not measured (%s); the offsets are those of frames %d-%d", exc, *res.window)
        write_json(out / OFFSETS, {**res.to_json(), "keypoints": "interpolated" if c.interpolate else "nearest frame"})

    def do_associate():
        method = cfg.associate.method if cfg.associate.method != "auto" else auto_method(s())
        det, names = s().load_keypoints_cached(), [c.name for c in s().cameras]
        sample = s().subset(calibration_frames(det, names, s().frames, cfg.associate.sample_frames))
        log.info("appearance association (for calibration) on %d of %d frame-sets", len(sample.frames), len(s().frames))
        labels = associate(sample, method, seed=cfg.seed, workers=cfg.workers).labels
        save_labels(out / "associations_appearance.json", labels)

    def do_calibrate():
        c = cfg.calibrate
        if c.file:
            if c.stature_m or c.baseline:
                log.warning("the given calibration %s fixes the scale: the stature and baseline are not used", c.file)
            tolerance = c.tolerance_scale or auto_tolerance(s().cameras, ctx["detected"])
            cams, report = calibrate_given(s(), c.file, cfg.associate.sample_frames, tolerance)
            write_json(out / "calibration_report.json", report)
            save_if_accepted(out, cams, report["checks"], c.accept_doubtful, {"source": f"given: {c.file}"},
                             sync_hint(s()))  # fmt: skip
            return
        labels = load_labels(out / "associations_appearance.json")
        sample = s().subset(sorted({f for _, f in labels} & set(s().frames)))
        res = calibrate_with_settings(sample, labels, c, cfg.seed, ctx["detected"])  # and the second round
        offsets = json.loads((out / OFFSETS).read_text()) if (out / OFFSETS).is_file() else None
        write_json(out / "calibration_report.json", {**res.report, "timings_s": res.timings, "time_offsets": offsets})
        save_if_accepted(out, res.cameras, res.report["checks"], c.accept_doubtful, {"source": "mvdhpe run"},
                         sync_hint(s()))  # fmt: skip

    def do_reassociate():
        cams = load_calibration(out / "calibration.toml")
        labels = associate_with_cameras(s(), cams, workers=cfg.workers, partial=ctx["partial"]).labels
        save_labels(out / "associations.json", labels)

    def do_reconstruct():
        labels, cams = load_labels(out / "associations.json"), load_calibration(out / "calibration.toml")
        r = cfg.reconstruct
        rc = mode_config(r.mode, r.fix_swaps, r.pictorial, r.track_gap, r.track_causal, r.skeleton_fit)
        if len(cams) <= 3 and not cfg.reconstruct.track_gap:
            log.info("with %d cameras, [reconstruct] track_gap = 15 and fill_gaps = 15 place the joints that one "
                     "view sees, or none, from their tracks, skeleton_fit = true solves each person over the "
                     "frames and smoothing = \"savgol\" evens them out (offline); track_gap = 5 with "
                     "track_causal = true (and skeleton_fit = true) uses earlier frames only", len(cams))  # fmt: skip
        poses = reconstruct(s(), labels, cams, rc, workers=cfg.workers, partial=ctx["partial"])
        poses, _ = fill_gaps(poses, cfg.reconstruct.fill_gaps)
        poses = smooth_poses(poses, s().fps, cfg.reconstruct.smoothing)
        save_poses(out / "poses3d.npz", poses)
        save_poses(out / "poses3d.jsonl", poses)

    def do_export():
        poses = load_poses(out / "poses3d.npz")
        if cfg.export.trc and len(poses.person_ids()):  # the folder as a whole: exactly the current persons
            write_dir(out / TRC_DIR, lambda folder: save_trc(folder, poses, cfg.export.fps or s().fps))
        else:
            remove(out / TRC_DIR)
        save_coco_keypoints(out / "keypoints2d.json", s().load_keypoints_cached())

    def do_evaluate():
        cams, poses = load_calibration(out / "calibration.toml"), load_poses(out / "poses3d.npz")
        gt_poses = s().load_gt_poses()  # scored on the frames the session reads (every camera has them)
        gt_poses = gt_poses.at_frames(s().frames) if gt_poses is not None else None
        metrics = evaluate(cams, s().load_gt_cameras(), poses, gt_poses)  # also similarity.* for poses
        if (out / OFFSETS).is_file() and s().load_gt_time_offsets() is not None:
            metrics["time_offsets"] = time_offset_errors(json.loads((out / OFFSETS).read_text()),
                                                         s().load_gt_time_offsets())  # fmt: skip
        write_json(out / "metrics.json", metrics)

    def do_report():
        metrics = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").is_file() else {}
        calib = json.loads((out / "calibration_report.json").read_text())
        cams = with_calibration(s(), load_calibration(out / "calibration.toml"))
        timings = {k: v["seconds"] for k, v in ctx["stages"].items() if not v["skipped"]}
        write_report(out / "report.html", s(), cams, load_poses(out / "poses3d.npz"), calib, metrics,
                     load_labels(out / "associations.json"), timings)  # fmt: skip

    return {"detect": do_detect, "synchronise": do_synchronise, "associate": do_associate, "calibrate": do_calibrate,
            "reassociate": do_reassociate, "reconstruct": do_reconstruct, "export": do_export,
            "evaluate": do_evaluate, "report": do_report}  # fmt: skip


def _output_digests(stage: str, out: Path) -> dict[str, str]:
    """Content digest of each of the stage's outputs (``missing`` for an absent one); for export also
    of every entry of ``trc/``, so that a lost, changed or extra TRC file makes it stale."""
    names = list(OUTPUTS[stage])
    if stage == "export" and (out / TRC_DIR).is_dir():
        names += sorted(f"{TRC_DIR}/{p.name}" for p in (out / TRC_DIR).iterdir())
    return {name: _file_digest(out / name) for name in names}


def _is_fresh(entry, inputs: str, stage: str, out: Path) -> bool:
    """Whether a stage's record matches its inputs now and its outputs still are what it wrote."""
    if not isinstance(entry, dict) or entry.get("inputs") != inputs:
        return False
    return entry.get("outputs") == _output_digests(stage, out)


def _load_record(path: Path) -> dict:
    """``stages.json``; an unreadable one counts as nothing recorded (every stage is recomputed)."""
    if not path.exists():
        return {}
    try:
        record = json.loads(path.read_text())
        if isinstance(record, dict):
            return record
        problem = "not a JSON object"
    except (OSError, ValueError) as exc:  # ValueError: not JSON, not UTF-8
        problem = str(exc)
    log.warning("%s is unreadable (%s): every stage is recomputed", path, problem)
    return {}


class _Record:
    """``stages.json``, rewritten (atomically) whenever an entry changes."""

    def __init__(self, path: Path):
        self.path = path
        self.entries = _load_record(path)

    def set(self, stage: str, entry: dict | None) -> None:
        """Record ``entry`` for ``stage``; None drops the stage's record."""
        if entry is None and stage not in self.entries:
            return
        self.entries.pop(stage, None)
        if entry is not None:
            self.entries[stage] = entry
        write_text(self.path, json.dumps(self.entries, indent=2))


def _run_stage(stage: str, runner, record: _Record, inputs: str, out: Path) -> dict:
    """Run one stage; its record is dropped while it runs and written after its outputs, with the
    digest of its inputs taken before it read them and the digests of the outputs it wrote."""
    t0 = time.perf_counter()
    record.set(stage, None)  # no stale record while the stage runs
    runner()
    record.set(stage, {"inputs": inputs, "outputs": _output_digests(stage, out)})
    seconds = time.perf_counter() - t0
    log.info("%s: %.1f s", stage, seconds)
    return {"seconds": seconds, "skipped": False}


def _drop_stage(stage: str, out: Path, record: _Record) -> None:
    """Remove the record and outputs of a stage that does not apply to this session (any more)."""
    stale = [name for name in OUTPUTS[stage] if (out / name).exists()]
    record.set(stage, None)
    for name in stale:
        (out / name).unlink()
    if stale:
        log.info("%s does not apply to this session: removed %s", stage, ", ".join(stale))


def _partial_results(out: Path, stage: str, inputs: str, forced: bool) -> PartialResults:
    """Where a stage keeps its finished chunks for these inputs (those of other inputs, or all of
    them when the stage is forced, are removed): a killed run's chunks are read back by the next."""
    folder = out / PARTIAL / stage
    if folder.is_dir():
        for old in folder.iterdir():
            if forced or old.name != inputs[:16]:
                remove(old)
    return PartialResults(folder / inputs[:16])


def _drop_partial(out: Path, stage: str) -> None:
    remove(out / PARTIAL / stage)
    if (out / PARTIAL).is_dir() and not any((out / PARTIAL).iterdir()):
        (out / PARTIAL).rmdir()


def _remove_leftovers(out: Path) -> None:
    """Temporary files and folders of an interrupted run (only ever removed under the folder's lock)."""
    names = [n for files in OUTPUTS.values() for n in files] + [RECORD, TRC_DIR]
    for name in names:
        for tmp in out.glob(f".{name}.*.tmp"):
            remove(tmp)


def _check_out_dir(out: Path, session: Session) -> None:
    """InputError for an output folder that is a file, or the session folder itself."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file; give a folder for the results (it is made when missing)")
    if out.resolve() == session.root.resolve():
        raise InputError(f"--out {out} is the session folder; give another folder (a subfolder will do), so that "
                         "the results do not mix with the recording's files")  # fmt: skip


def run(
    session_path: str | Path, out_dir: str | Path, from_stage: str | None = None, seed: int | None = None,
    config: RunConfig | str | Path | None = None, accept_doubtful: bool | None = None, workers: int | None = None,
    engine: Engine | None = None, calibration: str | Path | None = None,
) -> RunResult:  # fmt: skip
    """Run (or resume) every stage on a session; see the module docstring.

    Args:
        config: settings (a :class:`~mvdhpe.config.RunConfig` or an ``mvdhpe.toml`` path);
            default: every default. ``seed``, ``accept_doubtful``, ``workers`` and ``calibration``
            (a calibration file to use instead of calibrating: ``[calibrate] file``) override its values.
        engine: where the per-frame work runs (:class:`~mvdhpe.parallel.Engine`; default: the
            current one, worker processes here unless inside ``using_engine``). The results are
            the same on every engine.

    Raises:
        mvdhpe.errors.CalibrationRejected: the calibration failed its self-checks; later stages did not run.
        DataError: another run holds ``out_dir`` (or the session is unreadable).
    """
    cfg = config if isinstance(config, RunConfig) else load_config(config) if config else RunConfig()
    if seed is not None:
        cfg = replace(cfg, seed=seed)
    if accept_doubtful is not None:
        cfg = replace(cfg, calibrate=replace(cfg.calibrate, accept_doubtful=accept_doubtful))
    if workers is not None:
        cfg = replace(cfg, workers=workers)
    if calibration is not None:
        cfg = replace(cfg, calibrate=replace(cfg.calibrate, file=str(calibration)))
    if from_stage is not None and from_stage not in STAGES:
        raise InputError(f"unknown stage {from_stage!r}; stages are {', '.join(STAGES)}")
    session = load_session(session_path)
    if session.keypoints_only and not session.synchronised:
        raise DataError(f"{session.root}: cameras without a sync cable are put on one clock from the people's "
                        f"colours, and {', '.join(session.keypoints_only)} have keypoints only: give the time "
                        f"offsets ([metadata] time_offsets in {CAMERAS_FILE}) or the colour frames")  # fmt: skip
    if cfg.calibrate.file:
        given_cameras(cfg.calibrate.file, session.cameras, warn=False)  # a file that does not fit: nothing written
    else:
        check_color(session)  # before any stage: the appearance association needs the people's colours
    out = Path(out_dir)
    _check_out_dir(out, session)
    with using_engine(engine) if engine is not None else nullcontext():  # an unreachable cluster: nothing written
        out.mkdir(parents=True, exist_ok=True)
        with folder_lock(out, "wait for that run to finish, or choose another output folder (--out)"):
            _remove_leftovers(out)
            return _run_stages(session, out, cfg, from_stage)


def _run_stages(session: Session, out: Path, cfg: RunConfig, from_stage: str | None) -> RunResult:
    """Every stage in order, each skipped while fresh; the caller holds the folder's lock."""
    digests = _session_digests(session)  # before any stage reads the session
    record = _Record(out / RECORD)
    has_gt = session.load_gt_cameras() is not None
    needs_detection = session.load_keypoints_cached() is None
    given = cfg.calibrate.file
    ctx = {"session": session, "detected": needs_detection}
    runners = _runners(ctx, out, cfg)
    result = RunResult(out)
    ctx["stages"] = result.stages
    forced = False
    for stage in STAGES:
        forced = forced or stage == from_stage  # a stage that does not apply still forces the later ones
        if ((stage == "evaluate" and not has_gt) or (stage == "detect" and not needs_detection)
                or (stage == "synchronise" and session.synchronised) or (stage == "associate" and given)):  # fmt: skip
            _drop_stage(stage, out, record)
            continue
        settings = cfg.stage_settings(stage)
        if stage == "calibrate" and given:  # the file's content, not only its name; its checks' sample
            settings.update(file=_file_digest(Path(given)), sample_frames=cfg.associate.sample_frames)
        inputs = _stage_digest(stage, digests, out, settings)
        if not forced and _is_fresh(record.entries.get(stage), inputs, stage, out):
            result.stages[stage] = {"seconds": 0.0, "skipped": True}
            log.info("%s: up to date, skipped", stage)
        else:
            ctx["partial"] = _partial_results(out, stage, inputs, forced)
            result.stages[stage] = _run_stage(stage, runners[stage], record, inputs, out)
            _drop_partial(out, stage)  # the stage's outputs are written: its chunks are not needed
        if stage == "detect":
            ctx["session"] = session.with_detections(load_coco_keypoints(out / DETECTIONS))
        if stage == "synchronise":
            found = json.loads((out / OFFSETS).read_text())
            ctx["session"] = ctx["session"].shifted(found["offsets_frames"], found.get("keypoints") == "interpolated")
            log.info("on the first camera's clock: %d of %d frames", len(ctx["session"].frames), len(session.frames))
    if "evaluate" in record.entries:  # fresh or written by this run
        result.metrics = json.loads((out / "metrics.json").read_text())
    report = out / "calibration_report.json"
    result.checks = json.loads(report.read_text()).get("checks", {}) if report.is_file() else {}
    return result
