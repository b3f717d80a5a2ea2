"""The ``mvdhpe`` command line."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from . import __version__
from .bench.commands import add_bench_parsers
from .cli_args import ASSOCIATIONS_FILE, parse_sizes, seed_arg
from .errors import InputError, MvdhpeError
from .io.atomic import dumps_json

log = logging.getLogger("mvdhpe")


def _print_info(info) -> None:
    types = ", ".join(f"{n} {t}" for t, n in sorted(info.camera_types().items()))
    print(f"{info.path}  ({info.kind})")
    print(f"  cameras: {len(info.cameras)} ({types})")
    print(f"  frames:  {info.frames}")
    what = "estimated" if info.kind == "results" else "ground truth"
    print(
        f"  {what}: cameras {'yes' if info.gt_cameras else 'no'}, "
        f"3D poses {'yes' if info.gt_poses else 'no'}" + (f" ({info.persons} persons)" if info.persons else "")
    )
    for note in info.notes:
        print(f"  {note}")
    by_type: dict[str, list] = {}
    for cam in info.cameras:
        by_type.setdefault(cam[1], []).append(cam)
    for kind, cams in sorted(by_type.items()):
        if len(cams) > 40:
            print(f"  {kind}: {len(cams)} cameras (not listed)")
            continue
        print(f"  {kind}:")
        for name, _, w, h, depth in cams:
            print(f"    {name:12s} {w}x{h}" + ("  + depth" if depth else ""))


def _cmd_info(args: argparse.Namespace) -> int:
    from .io.datasets import describe

    info = describe(args.path)
    if args.check:
        if info.kind != "session":
            raise MvdhpeError(f"--check reads the frames of a session folder; {args.path} is a {info.kind} folder")
        from .io.session import load_session

        info.notes.append(f"check: all {load_session(args.path).check_frames()} images read")
    if args.json:
        print(dumps_json(info.to_dict()))
    else:
        _print_info(info)
    return 0


def _scale_source(folder: Path) -> str | None:
    """Where a results folder's calibration took its metric scale from ("depth", "assumed stature 1.7 m",
    ...; its calibration_report.json), None when unknown."""
    try:
        return json.loads((folder / "calibration_report.json").read_text()).get("scale", {}).get("source")
    except (OSError, ValueError, AttributeError):
        return None


def _scaled_without_depth(source: str | None) -> bool:
    return source is not None and "depth" not in source and not source.startswith("given")


def _cmd_eval(args: argparse.Namespace) -> int:
    from .evaluation import ALIGNED, evaluate
    from .io.datasets import load_reference

    pred_cams, pred_poses = load_reference(args.pred)
    gt_cams, gt_poses = load_reference(args.gt)
    actors = [int(a) for a in args.actors.split(",")] if args.actors else None
    out = evaluate(pred_cams, gt_cams, pred_poses, gt_poses, args.reference, actors, args.alpha)
    if not out:
        raise MvdhpeError(f"nothing to compare: {args.pred} and {args.gt} share neither cameras nor 3D poses")
    if args.json:
        print(dumps_json(out))
        return 0
    source = _scale_source(Path(args.pred))
    if any(k.startswith(ALIGNED) for k in out):
        print(f"poses: metric (as estimated, in the reference camera's gauge) and {ALIGNED}* (after the similarity "
              "that maps the estimated camera centres onto the true ones: right up to scale)")  # fmt: skip
    if _scaled_without_depth(source):
        print(f"the metric scale is from {source}, not from depth: the similarity-aligned figures come first")
        out = dict(sorted(out.items(), key=lambda kv: not kv[0].startswith(("camera.similarity.", ALIGNED))))
    for key, value in out.items():
        shown = ", ".join(f"{k}: {v:.1f}" for k, v in value.items()) if isinstance(value, dict) else value
        print(f"{key:38s} {shown:.3f}" if isinstance(shown, float) else f"{key:38s} {shown}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    res = run_demo(args.out, n_frames=args.frames, seed=args.seed, size=args.size)
    m = res.metrics
    print(f"mvdhpe demo: simulated office, {res.persons} people, {res.cameras} RGBD cameras, {res.frames} frames")
    print("  2D: simulated detector; association, cameras and 3D poses: estimated (no ground truth used)")
    print(f"  {'camera rotation error (mean)':34s} {m['camera.rotation_deg_mean']:7.3f} deg")
    print(f"  {'camera position error (mean)':34s} {m['camera.position_mm_mean']:7.1f} mm")
    print(f"  {'PCP (13-joint protocol)':34s} {m['pcp.average']:7.1f} %")
    print(f"  {'MPJPE, triangulated':34s} {m['mpjpe_mm']:7.1f} mm")
    for stage, seconds in res.timings.items():
        print(f"  {'time ' + stage:34s} {seconds:7.2f} s")
    print(f"  results: {Path(res.out_dir).resolve()}")
    print(f"  report:  {(Path(res.out_dir) / 'report.html').resolve()}")
    return 0


def _offsets_arg(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected frame counts like 0,-7,3,12.5, got {text!r}") from None


def _cmd_synth(args: argparse.Namespace) -> int:
    from .io.session import load_session
    from .synth.generate import synthesize
    from .synth.presets import get_preset
    from .synth.preview import write_preview

    preset = get_preset(args.preset, args.cameras, args.people)
    res = synthesize(preset, args.out, args.frames, args.seed, args.size, args.detector, args.mocap,
                     distortion=args.distortion, overwrite=args.overwrite, time_offsets=args.time_offsets,
                     skeleton=args.skeleton)  # fmt: skip
    print(f"mvdhpe synth: {preset.name}, {preset.n_cameras} cameras, {preset.n_people} people, "
          f"{args.frames} frames in {res.seconds:.1f} s -> {Path(res.root).resolve()}")  # fmt: skip
    if args.preview:
        for path in write_preview(load_session(res.root), preset, res.cameras, res.poses, Path(res.root) / "preview"):
            print(f"  preview: {path}")
    return 0


def _cmd_import(args: argparse.Namespace) -> int:
    from .io.pose2sim import import_trial, is_trial, trial_calibration
    from .io.recordings import import_recordings

    if is_trial(args.out):
        raise InputError(f"{args.out} is a Pose2Sim trial: the session to write comes first (mvdhpe import "
                         "SESSION_OUT TRIAL)")  # fmt: skip
    if len(args.recordings) == 1 and Path(args.recordings[0]).is_dir() and not is_trial(args.recordings[0]):
        raise InputError(f"{args.recordings[0]} is a folder but not a Pose2Sim trial (videos/ or pose/, and a "
                         "Config.toml there or in the folder above); recordings are .mkv or .bag files")  # fmt: skip
    if len(args.recordings) == 1 and is_trial(args.recordings[0]):
        lines = import_trial(args.recordings[0], args.out, args.overwrite)
        print(f"mvdhpe import: Pose2Sim trial {args.recordings[0]} -> {Path(args.out).resolve()}")
        for line in lines:
            print(f"  {line}")
        calib = trial_calibration(args.recordings[0])
        print(f"  next: mvdhpe run {args.out} --out RESULTS [--calibration {calib}] (with it: the trial's cameras)")
        return 0
    report = import_recordings(args.out, args.recordings, args.overwrite, ".png" if args.png else ".jpg")
    n = len(report.cameras)
    print(f"mvdhpe import: {n} camera{'s' * (n != 1)} -> {Path(report.root).resolve()}")
    for line in report.lines:
        print(f"  {line}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from .io.pose2sim import export_trial

    paths = export_trial(args.results, args.pose2sim, args.fps, args.overwrite)
    print(f"mvdhpe export: {Path(args.results)} -> Pose2Sim trial {Path(args.pose2sim).resolve()}")
    for path in paths:
        print(f"  {path}")
    return 0


def _cmd_associate(args: argparse.Namespace) -> int:
    from .association.session import associate
    from .io.labels import save_labels
    from .io.session import load_session

    session = load_session(args.session)
    if args.calibration:
        from .association.session import associate_with_cameras
        from .io.calibration import load_calibration

        res = associate_with_cameras(session, load_calibration(args.calibration))
    else:
        res = associate(session, args.method, seed=args.seed)
    path = save_labels(Path(args.out) / ASSOCIATIONS_FILE, res.labels)
    tracks = {int(i) for ids in res.labels.values() for i in ids if i >= 0}
    print(f"mvdhpe associate: {len(session.frames)} frames, {len(tracks)} tracks "
          f"(describe {res.describe_seconds:.1f} s, associate {res.associate_seconds:.1f} s) -> {path}")  # fmt: skip
    return 0


def _cmd_detect(args: argparse.Namespace) -> int:
    from .detection.feet import BlazePoseFeet
    from .detection.refine import RefineConfig
    from .detection.run import build_detector, detect_path
    from .io.session import is_session, save_session_keypoints

    if args.write_session and not is_session(Path(args.input)):
        raise MvdhpeError(f"--write-session needs a session folder; {args.input} is not one")
    sizes = parse_sizes(args.input_size) if args.input_size else ()
    detector = build_detector(args.backend, sizes, args.person_threshold, args.keypoint_threshold, args.model)
    refine = RefineConfig(crop_size=args.refine_size) if args.refine else None
    feet = BlazePoseFeet(model_path=args.feet_model) if args.feet or args.feet_model else None
    res = detect_path(args.input, args.out, detector, refine, overlays=not args.no_overlays, feet=feet)
    if args.write_session:
        save_session_keypoints(args.input, res.detections)
    for (view, frame), kps in sorted(res.detections.keypoints.items()):
        print(f"  {view} frame {frame}: {len(kps)} people")
    n = len(res.images)
    ms = 1000 * sum(res.seconds[k] for k in ("detect", "refine", "feet") if k in res.seconds) / max(n, 1)
    print(f"mvdhpe detect: {n} images, {sum(len(k) for k in res.detections.keypoints.values())} people, "
          f"{ms:.0f} ms per image -> {res.keypoints_file}" + (f", overlays in {Path(args.out) / 'overlays'}"
                                                              if res.overlays else ""))  # fmt: skip
    return 0


def _labels_for(session, args: argparse.Namespace, cameras=None):
    """Association labels: --labels, else OUT/associations.json, else computed now (and saved): by
    geometry with calibrated ``cameras``, else by appearance (the descriptor ``mvdhpe run`` picks)."""
    from .association.session import associate, associate_with_cameras, auto_method
    from .io.labels import load_labels, save_labels

    given = Path(args.labels) if args.labels else Path(args.out) / ASSOCIATIONS_FILE
    if given.is_file():
        return load_labels(given)
    if args.labels:
        raise MvdhpeError(f"label file {given} does not exist")
    if cameras is not None:
        log.warning("no association labels given; associating %s by geometry first", session.root)
        labels = associate_with_cameras(session, cameras).labels
    else:
        log.warning("no association labels given; associating %s first (%s)", session.root, auto_method(session))
        labels = associate(session, auto_method(session), seed=args.seed).labels
    save_labels(given, labels)
    return labels


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from .calibration.calibrate import CalibrationConfig, auto_method, real_keypoints
    from .calibration.checks import save_if_accepted, sync_hint
    from .io.atomic import write_json
    from .io.session import load_session
    from .rounds import calibrate_rounds

    session = load_session(args.session)
    method = auto_method(session.cameras) if args.method == "auto" else args.method
    reassociate = args.reassociate or real_keypoints(session.cameras)  # as mvdhpe run
    tolerance = _tolerance(args.tolerance_scale, session)
    scale = _scale_settings(args)
    if "stature_m" not in scale and not scale["baseline"] and session.stature_m:
        scale["stature_m"] = session.stature_m  # the session's [metadata] stature_m, as mvdhpe run takes it
    cfg = CalibrationConfig(method=method, icp=not args.no_icp, floor=not args.no_floor, seed=args.seed,
                            tolerance_scale=tolerance, **scale)  # fmt: skip
    res = calibrate_rounds(session, _labels_for(session, args), cfg, reassociate)
    out = Path(args.out)
    report = {**res.report, "timings_s": res.timings}
    gt = session.load_gt_cameras()
    if gt:
        from .evaluation import evaluate_cameras

        report["ground_truth"] = evaluate_cameras(res.cameras, gt).summary()
    write_json(out / "calibration_report.json", report)
    _print_checks(report["checks"])
    world = report.get("world", {}).get("frame", "reference camera")
    meta = {"source": f"mvdhpe calibrate ({method})", "world": world}
    save_if_accepted(out, res.cameras, report["checks"], args.accept_doubtful, meta, sync_hint(session))
    _print_calibration(report, res, out)
    return 0


def _tolerance(value: str, session) -> float:
    """--tolerance-scale: 'auto' (as mvdhpe run: a real detector's without depth, else 1), 'real' or a number."""
    from .calibration.calibrate import auto_tolerance, real_detector_tolerance
    from .config import check_setting

    if value in ("auto", "real"):
        return auto_tolerance(session.cameras) if value == "auto" else real_detector_tolerance(session.cameras)
    try:
        tolerance = float(value)
    except ValueError:
        raise MvdhpeError(f"--tolerance-scale takes a number, 'auto' or 'real', got {value!r}") from None
    check_setting("--tolerance-scale", tolerance, "calibrate", "tolerance_scale")
    return tolerance


def _scale_settings(args: argparse.Namespace) -> dict:
    """--stature and --baseline as ``CalibrationConfig`` fields (the scale without depth)."""
    from .config import CalibrateSettings, scale_settings

    baseline = " ".join(args.baseline) if args.baseline else ""
    try:
        return scale_settings(CalibrateSettings(stature_m=args.stature or 0.0, baseline=baseline))
    except MvdhpeError as exc:
        raise MvdhpeError(str(exc).replace("[calibrate] stature_m", "--stature").replace(
            "[calibrate] baseline", "--baseline")) from None  # fmt: skip


def _print_calibration(report: dict, res, out: Path) -> None:
    print(f"mvdhpe calibrate: {len(res.cameras)} cameras, method {report['method']}")
    print(f"  {'camera':12s} {'observations':>12s} {'reproj. RMS px':>14s} {'depth res. mm':>13s} {'ICP':>8s}")
    for cam in res.cameras:
        r = report.get("cameras", {}).get(cam.name, {})
        icp = "kept" if r.get("icp_accepted") else ("-" if "icp_accepted" not in r else "rejected")
        icp = "ref." if cam.name == report.get("reference") else icp
        rms, dz = r.get("reprojection_rms_px", float("nan")), r.get("depth_residual_mm", float("nan"))
        print(f"  {cam.name:12s} {r.get('observations', 0):12d} {rms:14.2f} {dz:13.1f} {icp:>8s}")
    if "ground_truth" in report:
        g = report["ground_truth"]
        print(f"  vs ground truth: rotation {g['camera.rotation_deg_mean']:.3f} deg, "
              f"position {g['camera.position_mm_mean']:.1f} mm (camera-0 gauge)")  # fmt: skip
    print("  time " + ", ".join(f"{k} {v:.1f} s" for k, v in res.timings.items()))
    print(f"  results: {out.resolve() / 'calibration.toml'}")


def _print_checks(checks: dict) -> None:
    """Self-check verdict of the rig and each camera, with the checks that are not ok."""
    from .calibration.checks import failures

    print(f"  self-checks: {checks['verdict']}  (" + ", ".join(f"{n} {c['verdict']}" for n, c in
                                                      checks["cameras"].items()) + ")")  # fmt: skip
    for line in failures(checks, "doubtful"):
        print(f"    {line}")


def _cmd_reconstruct(args: argparse.Namespace) -> int:
    from .io.calibration import load_calibration
    from .io.session import load_session
    from .poses import save_poses
    from .reconstruction.gaps import fill_gaps
    from .reconstruction.session import mode_config, reconstruct
    from .reconstruction.smoothing import smooth_poses

    session = load_session(args.session)
    cameras = load_calibration(args.calibration)
    config = mode_config(args.mode, fix_swaps=not args.keep_swaps, pictorial=args.pictorial, track_gap=args.track_gap,
                         track_causal=args.track_causal, skeleton_fit=args.skeleton_fit)  # fmt: skip
    poses = reconstruct(session, _labels_for(session, args, cameras), cameras, config)
    poses, _ = fill_gaps(poses, args.fill_gaps)
    poses = smooth_poses(poses, session.fps, args.smooth)
    out = Path(args.out)
    save_poses(out / "poses3d.npz", poses)
    save_poses(out / "poses3d.jsonl", poses)
    people = len(poses.person_ids())
    single = int(((poses.views == 1) & (poses.ids[..., None] >= 0)).sum())
    source = "one view's depth" if any(c.is_rgbd for c in session.cameras) else "one view (no depth: body prior)"
    print(f"mvdhpe reconstruct: {poses.num_frames} frames, {people} persons, {single} joints from {source} "
          f"-> {out.resolve() / 'poses3d.npz'}")  # fmt: skip
    gt = session.load_gt_poses()
    if gt is not None and session.load_gt_cameras():
        from .evaluation import evaluate

        m = evaluate(cameras, session.load_gt_cameras(), poses, gt)
        for line in _score_lines(m, _scale_source(Path(args.calibration).parent)):
            if not line.startswith("cameras"):
                print(f"  vs ground truth: {line}" if line.startswith("poses") else f"  {line}")
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from .io.calibration import load_calibration
    from .io.session import load_session
    from .live import replay, to_poses
    from .poses import save_poses
    from .reconstruction.depth_constrained import ReconstructionConfig

    session = load_session(args.session)
    if args.skeleton_fit and not args.track_gap:
        raise InputError("--skeleton-fit live needs --track-gap (5, say): the frame-sets it may look back on")
    config = ReconstructionConfig(track_gap=args.track_gap, track_causal=True, skeleton_fit=args.skeleton_fit)
    config = config if args.track_gap else None
    stats = replay(session, load_calibration(args.calibration), args.realtime, args.fps, config, workers=args.workers)
    s = stats.summary()
    rate = f" at {args.fps or session.fps:g} frame-sets/s" if args.realtime else " as fast as it goes"
    print(f"mvdhpe replay: {session.root}{rate}: {s['processed']} frame-sets processed, {s['dropped']} dropped, "
          f"{s['frames_per_s']:.1f} frame-sets/s; latency p50 {s['latency_ms_p50']:.1f} ms, p95 "
          f"{s['latency_ms_p95']:.1f} ms, p99 {s['latency_ms_p99']:.1f} ms")  # fmt: skip
    if args.out:
        poses = to_poses(stats.people)
        save_poses(Path(args.out) / "poses3d.npz", poses)
        save_poses(Path(args.out) / "poses3d.jsonl", poses)
        print(f"  -> {Path(args.out).resolve() / 'poses3d.npz'}")
    return 0


def _workers_arg(text: str) -> int:
    """argparse type of ``--workers``: 0 (every core) or a positive whole number."""
    if not text.isdigit() or int(text) > 1024:
        raise argparse.ArgumentTypeError(f"must be 0 (every core) or a whole number up to 1024, got {text!r}")
    return int(text)


def _run_config(args: argparse.Namespace):
    """The run settings: ``--config`` (or the defaults) with ``--calibration``, ``--stature`` and ``--baseline``."""
    from dataclasses import replace

    from .config import RunConfig, load_config

    cfg = load_config(args.config) if args.config else RunConfig()
    given = {"file": args.calibration, "stature_m": args.stature, "baseline": " ".join(args.baseline or ())}
    given = {k: v for k, v in given.items() if v}
    if given:
        _scale_settings(args)  # a bad --stature or --baseline named as such
        cfg = replace(cfg, calibrate=replace(cfg.calibrate, **given))
    return cfg


def _cmd_run(args: argparse.Namespace) -> int:
    from .parallel import Engine
    from .pipeline import run

    engine = Engine(args.engine, args.address)
    res = run(args.session, args.out, args.from_stage, args.seed, _run_config(args), args.accept_doubtful or None,
              args.workers, engine)  # fmt: skip
    print(f"mvdhpe run: {Path(args.session)} -> {Path(args.out).resolve()}")
    for stage, info in res.stages.items():
        print(f"  {stage:12s} " + ("up to date, skipped" if info["skipped"] else f"{info['seconds']:7.1f} s"))
    if res.checks:
        _print_checks(res.checks)
    if res.metrics:
        for line in _score_lines(res.metrics, _scale_source(Path(args.out))):
            print(f"  {line}")
    return 0


def _score_lines(m: dict, source: str | None) -> list[str]:
    """Camera and pose figures, metric and after similarity alignment; the aligned ones first (with the
    reason) when the scale is not from depth. With fewer than 3 cameras there is no alignment."""
    first = _scaled_without_depth(source)
    cams = [f"cameras{' (metric)' * first}: rotation {m['camera.rotation_deg_mean']:.3f} deg, position "
            f"{m['camera.position_mm_mean']:.1f} mm"]  # fmt: skip
    if m.get("camera.similarity.rotation_deg_mean") is not None:
        cams.append(f"cameras after similarity alignment: rotation {m['camera.similarity.rotation_deg_mean']:.3f} "
                    f"deg, position {m['camera.similarity.position_mm_mean']:.1f} mm")  # fmt: skip
    poses = []
    for prefix, name in (("", "poses (metric)"), ("similarity.", "poses after similarity alignment")):
        if m.get(f"{prefix}pcp.average") is not None:
            poses.append(f"{name}: PCP {m[prefix + 'pcp.average']:.1f} %, MPJPE {m[prefix + 'mpjpe_mm']:.1f} mm")
    if len(cams) == 1:
        return [cams[0] + " (no similarity alignment with fewer than 3 cameras)", *poses]
    if not first:
        return [cams[0] + f" ({cams[1].split(': ', 1)[1]} after similarity alignment)", *poses]
    why = f"scale from {source}, not from depth: scored up to scale first"
    return [f"({why})", cams[1], *poses[1:], cams[0], *poses[:1]]


def _cmd_config(args: argparse.Namespace) -> int:
    from .config import default_config_text, load_config

    if args.check:
        load_config(args.check)
        print(f"{args.check}: valid")
        return 0
    text = default_config_text()
    if args.out:
        from .io.atomic import write_text

        print(f"defaults written to {write_text(args.out, text)}")
    else:
        print(text, end="")
    return 0


def _add_engine_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--engine", default="local", choices=["local", "ray"], help="where the per-frame work runs: "
                        "worker processes here (default) or tasks on a Ray cluster (pip install 'mvdhpe[ray]'); "
                        "the results are the same")  # fmt: skip
    parser.add_argument("--address", help="the Ray cluster to join (e.g. auto, ray://head:10001; default: start "
                        "Ray on this machine)")  # fmt: skip


def _cmd_batch(args: argparse.Namespace) -> int:
    from .batch import run_batch
    from .parallel import Engine

    rows = run_batch(args.sessions, args.out, _run_config(args), args.workers, Engine(args.engine, args.address),
                     args.accept_doubtful or None)  # fmt: skip
    print(f"mvdhpe batch: {sum(r['status'] == 'ok' for r in rows)} of {len(rows)} sessions done -> "
          f"{(Path(args.out) / 'index.html').resolve()}")  # fmt: skip
    for r in rows:
        pcp = r["metrics"].get("pcp.average")
        score = f", PCP {pcp:.1f} %" if pcp is not None else ""
        print(f"  {r['name']}: {r['status']} ({r['seconds']:.1f} s{score})" + (f": {r['error']}" if r["error"] else ""))
    return max((r["exit_status"] for r in rows), default=0)


def _add_scale_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--stature", type=float, metavar="METRES",
                        help="the people's height, for the metric scale without depth (default: 1.70)")  # fmt: skip
    parser.add_argument("--baseline", nargs=3, metavar=("CAM_A", "CAM_B", "METRES"),
                        help="distance between two camera centres, for the metric scale without depth")  # fmt: skip


def _add_given_calibration(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--calibration", metavar="FILE", help="use this calibration (ours, Pose2Sim's Calib.toml, "
                        "aniposelib's) instead of calibrating from the people; overrides [calibrate] file")  # fmt: skip
    _add_scale_args(parser)


def _add_accept_doubtful(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--accept-doubtful",
        action="store_true",
        help="go on with a calibration whose self-checks are doubtful (never with a failed one)",
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mvdhpe", description="Multi-person 3D poses from uncalibrated RGBD cameras.")
    p.add_argument("--version", action="version", version=f"mvdhpe {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    p.add_argument("-q", "--quiet", action="store_true", help="log only errors")
    sub = p.add_subparsers(dest="command", required=True)

    info = sub.add_parser("info", help="describe a session, Shelf, Panoptic or results folder")
    info.add_argument("path")
    info.add_argument("--json", action="store_true", help="print JSON")
    info.add_argument("--check", action="store_true", help="read every frame of a session to find bad files")
    info.set_defaults(func=_cmd_info)

    ev = sub.add_parser("eval", help="score estimated cameras / 3D poses against ground truth")
    ev.add_argument("pred", help="results folder, calibration .toml or poses .npz/.jsonl")
    ev.add_argument("gt", help="dataset or session folder, or a file as for PRED")
    ev.add_argument("--json", action="store_true", help="print JSON")
    ev.add_argument("--actors", help="comma-separated true person ids to score (default: all)")
    ev.add_argument("--alpha", type=float, default=0.5, help="PCP threshold as a fraction of part length")
    ev.add_argument("--reference", help="reference camera name (default: the first true camera)")
    ev.set_defaults(func=_cmd_eval)

    syn = sub.add_parser("synth", help="simulate an RGBD session with ground truth")
    syn.add_argument("--preset", default="office", help="office, garage, classroom or classroom-v2")
    syn.add_argument("--frames", type=int, default=200)
    syn.add_argument("--seed", type=seed_arg, default=0)
    syn.add_argument("--out", required=True, help="session folder to write")
    syn.add_argument("--size", default="default", help="default (1280x720 colour, 640x576 depth) or small (1/4)")
    syn.add_argument("--detector", default="realistic", choices=["realistic", "clean"], help="2D detector errors")
    syn.add_argument("--mocap", help="folder of BVH files (default: a procedural gait)")
    syn.add_argument("--cameras", type=int, help="override the preset's camera count (2-8)")
    syn.add_argument("--people", type=int, help="override the preset's person count")
    syn.add_argument("--distortion", action="store_true", help="give the colour lenses radial distortion")
    syn.add_argument("--skeleton", default="coco17", choices=["coco17", "halpe26"],
                     help="joint set of the ground truth and the 2D detections (halpe26: with head top, neck, "
                          "pelvis and feet)")  # fmt: skip
    syn.add_argument("--time-offsets", type=_offsets_arg, metavar="F0,F1,...",
                     help="cameras not synchronised: when each camera started after the first, in frames "
                          "(one per camera, the first 0; fractions allowed)")  # fmt: skip
    syn.add_argument("--preview", action="store_true", help="save pictures of the result under OUT/preview")
    syn.add_argument("--overwrite", action="store_true", help="replace an existing session at OUT")
    syn.set_defaults(func=_cmd_synth)

    imp = sub.add_parser("import", help="Azure Kinect .mkv or RealSense .bag recordings (one per camera), or a "
                         "Pose2Sim trial folder, into a session folder")  # fmt: skip
    imp.add_argument("out", metavar="SESSION_OUT", help="session folder to write")
    imp.add_argument("recordings", nargs="+", metavar="RECORDING", help="one recording per camera, or one Pose2Sim "
                     "trial (a folder with videos/ or pose/, Config.toml and calibration/ here or above)")  # fmt: skip
    imp.add_argument(
        "--png", action="store_true", help="store raw colour (NV12, YUY2, BGRA; every .bag colour) as PNG, not JPEG"
    )
    imp.add_argument("--overwrite", action="store_true", help="replace an existing session at SESSION_OUT")
    imp.set_defaults(func=_cmd_import)

    exp = sub.add_parser("export", help="a results folder into another tool's layout: a Pose2Sim trial's "
                         "calibration/ and pose-3d/")  # fmt: skip
    exp.add_argument("results", help="results folder of mvdhpe run")
    exp.add_argument("--pose2sim", required=True, metavar="TRIAL", help="the Pose2Sim trial folder to write into")
    exp.add_argument("--fps", type=float, help="frame rate of the TRC files (default: the trial's)")
    exp.add_argument("--overwrite", action="store_true", help="replace the trial's pose-3d/ folder when it holds files")
    exp.set_defaults(func=_cmd_export)

    add_bench_parsers(sub)

    det = sub.add_parser("detect", help="find people and COCO-17 keypoints in images")
    det.add_argument("input", help="an image, a folder of images, one folder per camera, or a session")
    det.add_argument("--out", required=True, help="output folder for keypoints2d.json and overlays/")
    det.add_argument(
        "--backend",
        default="movenet",
        choices=["movenet", "yolo"],
        help="movenet (default, Apache-2.0) or yolo (YOLO11n-pose, AGPL-3.0 weights, opt-in extra)",
    )
    det.add_argument("--input-size", help="longer side fed to the network, a multiple of 32 (MoveNet default 512); "
                     "several, comma-separated (e.g. 256,512), run each and merge")  # fmt: skip
    det.add_argument("--person-threshold", type=float, help="minimum person score (MoveNet 0.2, YOLO 0.25)")
    det.add_argument("--keypoint-threshold", type=float, help="joints below this score are dropped (0.1)")
    det.add_argument("--refine", action="store_true", help="second, top-down pass on each person's crop")
    det.add_argument("--refine-size", type=int, default=256, help="network input side of the crops")
    det.add_argument("--model", help="model file: MoveNet .tflite, YOLO .onnx or .pt (default: the installed one)")
    det.add_argument("--feet", action="store_true",
                     help="heels and big toes from BlazePose on each person's crop: HALPE_26 keypoints "
                     "(pip install --no-deps mediapipe==0.10.21 for its weights)")  # fmt: skip
    det.add_argument("--feet-model", help="BlazePose pose_landmark_full.tflite (implies --feet; default: the one "
                     "in the installed mediapipe)")  # fmt: skip
    det.add_argument("--no-overlays", action="store_true", help="do not write overlay images")
    det.add_argument("--write-session", action="store_true",
                     help="also store the detections in the session (<camera>/keypoints2d.json)")  # fmt: skip
    det.set_defaults(func=_cmd_detect)

    aso = sub.add_parser("associate", help="match people across views and track them; writes associations.json")
    aso.add_argument("session")
    aso.add_argument("--out", required=True, help="output folder")
    aso.add_argument("--method", default="3d", choices=["3d", "rgb", "embedding", "3d+embedding"],
                     help="appearance descriptor (embedding: MobileNetV2, needs mvdhpe[embedding])")  # fmt: skip
    aso.add_argument("--calibration", help="calibration.toml: associate by geometry and track in 3D instead")
    aso.add_argument("--seed", type=seed_arg, default=0)
    aso.set_defaults(func=_cmd_associate)

    calib = sub.add_parser("calibrate", help="estimate every camera's pose from the people in a session")
    calib.add_argument("session")
    calib.add_argument("--out", required=True, help="output folder for calibration.toml and calibration_report.json")
    calib.add_argument("--labels", help="association labels (default: OUT/associations.json, else associate now)")
    calib.add_argument("--method", default="auto", choices=["auto", "ours", "paper", "rgb"],
                       help="pairwise estimator (auto: ours with depth, rgb without, as mvdhpe run)")  # fmt: skip
    calib.add_argument("--no-icp", action="store_true", help="skip the scene ICP refinement")
    calib.add_argument("--no-floor", action="store_true", help="keep the reference camera as the world frame")
    calib.add_argument("--reassociate", action="store_true", help="second round: re-associate with geometry and "
                       "the first cameras; kept if it fits better (always without depth, as mvdhpe run)")  # fmt: skip
    calib.add_argument("--tolerance-scale", default="auto", help="multiply every pixel threshold: 1 for simulated "
                       "detections, 'real' for a real 2D detector's (4 at 1920 px wide, in proportion); "
                       "auto (default): 'real' without depth, else 1, as mvdhpe run")  # fmt: skip
    _add_scale_args(calib)
    calib.add_argument("--seed", type=seed_arg, default=0)
    _add_accept_doubtful(calib)
    calib.set_defaults(func=_cmd_calibrate)

    runp = sub.add_parser("run", help="every stage on a session, resuming what is still valid")
    runp.add_argument("session")
    runp.add_argument("--out", required=True, help="output folder")
    runp.add_argument("--from", dest="from_stage", metavar="STAGE", help="force this stage and all after it: "
                      "detect, associate, calibrate, reassociate, reconstruct, export or evaluate")  # fmt: skip
    runp.add_argument("--config", help="mvdhpe.toml with the settings to change (mvdhpe config --print-defaults)")
    runp.add_argument("--seed", type=seed_arg, help="seed of every random choice (overrides the config's; default 0)")
    runp.add_argument("--workers", type=_workers_arg, metavar="N", help="worker processes for detection, the "
                      "time offsets of camera pairs, the appearance description, the geometric association and "
                      "reconstruction (overrides the config's; "
                      "default 0: every core); results do not depend on it")  # fmt: skip
    _add_engine_args(runp)
    _add_accept_doubtful(runp)
    _add_given_calibration(runp)
    runp.set_defaults(func=_cmd_run)

    batch = sub.add_parser("batch", help="mvdhpe run on many sessions, one results folder each, and a page "
                           "listing them (OUT/index.html)")  # fmt: skip
    batch.add_argument("sessions", nargs="+", metavar="SESSION")
    batch.add_argument("--out", required=True, help="folder for one results folder per session and index.html")
    batch.add_argument("--config", help="mvdhpe.toml for every session")
    batch.add_argument("--workers", type=_workers_arg, metavar="N", help="worker processes (as for mvdhpe run)")
    _add_engine_args(batch)
    _add_accept_doubtful(batch)
    _add_given_calibration(batch)
    batch.set_defaults(func=_cmd_batch)

    conf = sub.add_parser("config", help="the settings file of mvdhpe run: print the defaults or check a file")
    conf.add_argument("--print-defaults", action="store_true", help="print every key with its default (the default)")
    conf.add_argument("--out", help="write the defaults to this file instead of printing them")
    conf.add_argument("--check", metavar="FILE", help="check a settings file and say what is wrong")
    conf.set_defaults(func=_cmd_config)

    rec = sub.add_parser("reconstruct", help="3D poses of every person from calibrated cameras")
    rec.add_argument("session")
    rec.add_argument("--calibration", required=True, help="calibration.toml (from mvdhpe calibrate)")
    rec.add_argument("--out", required=True, help="output folder for poses3d.npz and poses3d.jsonl")
    rec.add_argument("--labels", help="association labels (default: OUT/associations.json, else associate now "
                     "by geometry with the calibration)")  # fmt: skip
    rec.add_argument("--mode", default="selected", choices=["selected", "all_depth", "naive"],
                     help="depth constraint: selected depth points (default), every depth point, or none")  # fmt: skip
    rec.add_argument("--seed", type=seed_arg, default=0)
    rec.add_argument(
        "--keep-swaps",
        action="store_true",
        help="triangulate left-right swapped 2D detections as they are (default: mirror them back)",
    )
    rec.add_argument("--pictorial", action="store_true",
                     help="choose each body joint among its pair candidates by a pictorial-structure score "
                     "(reprojection in every view + the person's bone lengths; about 20 %% slower)")  # fmt: skip
    rec.add_argument("--smooth", default="none", choices=["none", "savgol", "one_euro"],
                     help="temporal smoothing: savgol (offline, no lag) or one_euro (causal)")  # fmt: skip
    rec.add_argument("--fill-gaps", type=int, default=0, metavar="FRAMES",
                     help="interpolate joints missing at most this many frames between two frames that place "
                     "them (offline; default 0: off)")  # fmt: skip
    rec.add_argument("--track-gap", type=int, default=0, metavar="FRAMES",
                     help="a joint that one view sees takes the depth its track gives between two frames, at most "
                     "this many apart, that two views placed (offline; helps 2-3 cameras; default 0: off)")  # fmt: skip
    rec.add_argument("--track-causal", action="store_true",
                     help="with --track-gap: the depth of the last frame, at most that many back, that two views "
                     "placed the joint in, and a joint that no view placed held at its last offset from the trunk "
                     "(earlier frames only, as a live stream has them)")  # fmt: skip
    rec.add_argument("--skeleton-fit", action="store_true",
                     help="solve each person's joints together over the frames: every view's detections, the "
                     "person's bone lengths, smooth motion (helps 2-3 cameras; with --track-causal its causal "
                     "form, frame by frame from the frames before)")  # fmt: skip
    rec.set_defaults(func=_cmd_reconstruct)

    rep = sub.add_parser("replay", help="feed a session's frame-sets one at a time through live reconstruction")
    rep.add_argument("session", help="a session with 2D detections (keypoints2d.json per camera)")
    rep.add_argument("--calibration", required=True, help="calibration.toml (from mvdhpe calibrate or run)")
    rep.add_argument("--realtime", action="store_true",
                     help="frame-sets arrive at the recording's frame rate; those overtaken while waiting are "
                     "dropped (default: as fast as it goes)")  # fmt: skip
    rep.add_argument("--fps", type=float, help="frame rate for --realtime (default: the session's)")
    rep.add_argument("--track-gap", type=int, default=0, metavar="FRAMES",
                     help="a joint that one view sees takes the depth of its last position, at most this many "
                     "frame-sets back, that two views placed (helps 2-3 cameras; default 0: off)")  # fmt: skip
    rep.add_argument("--skeleton-fit", action="store_true",
                     help="with --track-gap: solve each frame-set's people from every view's detections, their "
                     "bone lengths and where the two frame-sets before carry them (helps 2-3 cameras)")  # fmt: skip
    rep.add_argument("--out", help="also write the live poses here (poses3d.npz, poses3d.jsonl)")
    rep.add_argument("--workers", type=_workers_arg, default=0, metavar="N",
                     help="processes in all: above 1, the depth is lifted in N - 1 worker processes while this "
                     "one associates (default 0: every core; 1: all in this process); the people do not "
                     "depend on it")  # fmt: skip
    rep.set_defaults(func=_cmd_replay)

    demo = sub.add_parser("demo", help="the whole pipeline on a built-in simulated office")
    demo.add_argument("--out", default="mvdhpe-demo", help="output folder (default: ./mvdhpe-demo)")
    demo.add_argument("--frames", type=int, default=60)
    demo.add_argument("--seed", type=seed_arg, default=0)
    demo.add_argument("--size", default="small", help="image size of the simulation: small or default")
    demo.set_defaults(func=_cmd_demo)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    level = logging.DEBUG if args.verbose else logging.ERROR if args.quiet else logging.WARNING
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    from .progress import enable_progress

    enable_progress(not args.quiet and sys.stderr.isatty())
    try:
        return args.func(args)
    except BrokenPipeError:  # output piped into a program that stopped reading
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:  # Ctrl-C: every file is written atomically, so nothing half-written is left
        print("mvdhpe: interrupted; run the same command again to go on (run and import resume where they stopped)",
              file=sys.stderr)  # fmt: skip
        return 130
    except (MvdhpeError, OSError) as exc:  # OSError: permissions, full disk, ...
        print(f"mvdhpe: error: {exc}", file=sys.stderr)
        return getattr(exc, "exit_status", 2)


if __name__ == "__main__":
    sys.exit(main())
