"""The paper's PCP tables on simulated recordings: Table 2 (methods per scene), Table 3 (ablations).

Every row runs the same chain on the same session: appearance labels (3D descriptor) feed
calibration; with the row's cameras the people are associated by geometry and reconstructed.
The baseline rows (mvpose- and UncaliPose-style) triangulate the 2D detections of two or
more views and nothing else: no depth, no body priors, no left-right swap fixing.
PCP follows the COCO-13 protocol (:mod:`mvdhpe.evaluation.pose_metrics`), every true person
scored (a person nobody reconstructed scores 0); estimates are compared in the camera-0 gauge
(rows without metric scale after the similarity that maps their cameras onto the true ones).
Rows marked offline also use later frames (``[reconstruct] track_gap`` and ``fill_gaps``, both
:data:`OFFLINE_GAP`, ``skeleton_fit`` and ``smoothing = "savgol"``), as the paper's per-frame rows do not; rows
marked causal use earlier frames only (``track_gap`` = :data:`CAUSAL_GAP` with ``track_causal``, which
also holds joints that no view placed, and the skeleton fit's causal form), as a live stream can, but
for the people's bone lengths: every row takes them as medians over the recording, where a live
stream has those of the frames so far.
Rows on a camera subset also give ``pcp.in_view``: the PCP of the true joints inside a set
camera's picture (:func:`mvdhpe.evaluation.in_view`), what its fields of view allow.
"""

from __future__ import annotations

import itertools
import logging
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..association.session import associate, associate_with_cameras
from ..calibration.calibrate import CalibrationConfig, calibrate
from ..evaluation import evaluate_cameras, evaluate_poses, gauge_transform, in_view
from ..io.labels import Labels, load_labels
from ..io.session import Session
from ..observations import lift_detections
from ..reconstruction.depth_constrained import ReconstructionConfig
from ..reconstruction.gaps import fill_gaps
from ..reconstruction.session import ALL_JOINTS, mode_config, reconstruct
from ..reconstruction.smoothing import smooth_poses
from .common import open_session, similarity_aligned

log = logging.getLogger(__name__)

TABLE2_PRESETS = ("office", "garage", "classroom", "classroom-v2")
OFFLINE_GAP = 15  # frames: the offline rows' track gap (ReconstructionConfig.track_gap) and gaps filled (fill_gaps)
CAUSAL_GAP = 5  # frames: the causal rows' track gap (with ReconstructionConfig.track_causal)


@dataclass(frozen=True)
class Row:
    """One table row: which cameras (``"true"`` or a calibration config) and which reconstruction mode."""

    name: str
    cameras: str | CalibrationConfig
    mode: str = "selected"  # a reconstruction mode, "plain" (the baselines, see plain_config) or "pictorial"
    n_cameras: int | None = None  # the first n cameras of the session only
    similarity: bool = False  # scored after the similarity that best maps the cameras onto the true ones
    subset: tuple[int, ...] | None = None  # these cameras only, associated by appearance among themselves
    offline: bool = False  # lone joints take their track's depth, skeleton fit, gaps filled (OFFLINE_GAP), smoothed
    causal: bool = False  # joints one view sees take the depth of their last position two views placed (CAUSAL_GAP),
    # joints no view placed are held, and each frame is solved from the frames before (skeleton filter)


def table2_rows(seed: int = 0) -> tuple[Row, ...]:
    ours = CalibrationConfig(seed=seed)
    return (
        Row("plain triangulation, true cameras (mvpose-style)", "true", "plain"),
        Row(
            "RGB-only calibration + plain triangulation (UncaliPose-style), similarity-aligned",
            replace(ours, method="rgb"),
            "plain",
            similarity=True,
        ),
        Row("mvdhpe, estimated cameras", ours),
        Row("mvdhpe, true cameras", "true"),
    )


def table3_rows(n_cameras: int, seed: int = 0) -> tuple[Row, ...]:
    ours = CalibrationConfig(seed=seed)
    rows = [
        Row("mvdhpe", ours),
        Row("naive triangulation", ours, "naive"),
        Row("naive triangulation, true cameras", "true", "naive"),
        Row("w = 1 for every depth point", ours, "all_depth"),
        Row("w = 1 for every depth point, true cameras", "true", "all_depth"),
        Row("calibration w/o depth guidance", replace(ours, depth_guidance=False)),
        Row("calibration w/o ICP", replace(ours, icp=False)),
        Row("calibration w/o depth guidance and ICP", replace(ours, depth_guidance=False, icp=False)),
    ]
    rows += [Row(f"mvdhpe, {n} cameras", ours, n_cameras=n) for n in range(n_cameras - 1, 1, -1)]
    rows += [Row(f"mvdhpe, {n} cameras, causal (earlier frames, skeleton fit)", ours, n_cameras=n, causal=True)
             for n in (3, 2) if n < n_cameras]  # fmt: skip
    rows += [Row(f"mvdhpe, {n} cameras, offline (tracks, skeleton fit)", ours, n_cameras=n, offline=True)
             for n in (3, 2) if n < n_cameras]  # fmt: skip
    rows += [Row("mvdhpe + pictorial structure", ours, "pictorial")]
    rows += [Row("mvdhpe + pictorial structure, 3 cameras", ours, "pictorial", n_cameras=3)] if n_cameras > 3 else []
    return tuple(rows)


OFFLINE_SUFFIX = ", offline"
CAUSAL_SUFFIX = ", causal"


def subset_rows(n_cameras: int, size: int, seed: int = 0, cameras: str | None = None) -> tuple[Row, ...]:
    """mvdhpe on every set of ``size`` of the ``n_cameras`` cameras: estimated from the set's own views,
    or the true ones (``cameras="true"``); each set per frame, causal, then offline (one calibration for all)."""
    ours = cameras or CalibrationConfig(seed=seed)
    kinds = (("", False, False), (CAUSAL_SUFFIX, True, False), (OFFLINE_SUFFIX, False, True))
    sets = itertools.combinations(range(n_cameras), size)
    return tuple(Row("cameras " + "+".join(str(i) for i in c) + suffix, ours, subset=c, causal=causal,
                     offline=offline)
                 for c in sets for suffix, causal, offline in kinds)  # fmt: skip


def subset_summaries(rows: dict[str, dict]) -> dict[str, dict[str, float]]:
    """:func:`subset_summary` of the per-frame rows, of the causal rows and of the offline rows."""
    groups = {kind: {k: r for k, r in rows.items() if k.endswith(suffix)}
              for kind, suffix in (("causal", CAUSAL_SUFFIX), ("offline", OFFLINE_SUFFIX))}  # fmt: skip
    per_frame = {k: r for k, r in rows.items() if not any(k in g for g in groups.values())}
    return {"per_frame": subset_summary(per_frame)} | {kind: subset_summary(g) for kind, g in groups.items() if g}


def subset_summary(rows: dict[str, dict]) -> dict[str, float]:
    """Mean, smallest and largest PCP and MPJPE over the rows, and how many calibrations failed their checks."""
    pcp = np.array([r["pcp.average"] for r in rows.values()])
    mpjpe = np.array([r["mpjpe_mm"] for r in rows.values()])
    failed = sum(r.get("calibration") == "failed" for r in rows.values())
    wrong = [r.get("camera.rotation_deg_mean", 0.0) >= 1.0 or r.get("camera.position_mm_mean", 0.0) >= 100.0
             for r in rows.values()]  # fmt: skip
    silent = sum(w and r.get("calibration") == "ok" for w, r in zip(wrong, rows.values(), strict=True))
    seen = np.array([r.get("pcp.in_view", np.nan) for r in rows.values()])
    return {"rows": len(rows), "calibration_failed": failed, "calibration_wrong": sum(wrong),
            "calibration_silently_wrong": silent, "pcp.in_view.mean": float(seen.mean()),
            "pcp.in_view.min": float(seen.min()), "pcp.mean": float(pcp.mean()), "pcp.min": float(pcp.min()),
            "pcp.max": float(pcp.max()), "mpjpe_mm.mean": float(mpjpe.mean()), "mpjpe_mm.min": float(mpjpe.min()),
            "mpjpe_mm.max": float(mpjpe.max())}  # fmt: skip


def plain_config() -> ReconstructionConfig:
    """The baselines' reconstruction: multi-view triangulation only (no depth, body priors or swap fixing)."""
    return ReconstructionConfig(mode="naive", single_view_depth=False, limb_tolerance=None, fix_swaps=False)


def _row_config(mode: str) -> ReconstructionConfig:
    if mode == "plain":
        return plain_config()
    return mode_config("selected", pictorial=True) if mode == "pictorial" else mode_config(mode)


def with_cameras(session: Session, n: int | None, subset: tuple[int, ...] | None = None) -> Session:
    """The session seen by its first ``n`` cameras only, or by the ``subset`` (all when both are None)."""
    if subset is not None:
        return session.replaced(cameras=tuple(session.cameras[i] for i in subset))
    return session if n is None else session.replaced(cameras=session.cameras[:n])


def run_rows(session: Session, labels: Labels, rows: tuple[Row, ...], seed: int = 0) -> dict[str, dict]:
    """PCP per actor, average PCP and MPJPE of every row on one session (a row on a camera subset
    associates the people by appearance among its own cameras, with ``seed``), scored on the session's frames."""
    gt_cams, truth = session.load_gt_cameras(), session.load_gt_poses().at_frames(session.frames)
    lifted = lift_detections(session, joints=ALL_JOINTS)
    calibrations: dict[tuple, list] = {}
    out = {}
    for row in rows:
        t0 = time.perf_counter()
        s = with_cameras(session, row.n_cameras, row.subset)
        if row.cameras == "true":
            cams, verdict = [c for c in gt_cams if c.name in {k.name for k in s.cameras}], "true cameras"
        else:
            key = (repr(row.cameras), row.n_cameras, row.subset)
            if key not in calibrations:
                own = associate(s, "3d", seed=seed).labels if row.subset is not None else labels
                res = calibrate(s, own, row.cameras)
                calibrations[key] = res.cameras, res.report["checks"]["verdict"]
            cams, verdict = calibrations[key]
        geo = associate_with_cameras(s, cams).labels
        gap = OFFLINE_GAP if row.offline else CAUSAL_GAP if row.causal else 0
        config = replace(_row_config(row.mode), track_gap=gap, track_causal=row.causal,
                         skeleton_fit=row.offline or row.causal)  # fmt: skip
        poses = reconstruct(s, geo, cams, config, lifted)
        if row.offline:
            poses, _ = fill_gaps(poses, OFFLINE_GAP)
            poses = smooth_poses(poses, session.fps, "savgol")
        if row.similarity:
            poses = similarity_aligned(poses, cams, gt_cams)
        else:
            poses = poses.transformed(gauge_transform(cams, gt_cams))  # camera-0 gauge
        scores = evaluate_poses(poses, truth).summary()
        out[row.name] = {k: scores[k] for k in ("pcp.average", "pcp.per_actor", "mpjpe_mm")}
        out[row.name].update(cameras=len(s.cameras), seconds=time.perf_counter() - t0, calibration=verdict)
        if row.subset is not None:
            seen = [c for c in gt_cams if c.name in {k.name for k in s.cameras}]
            out[row.name]["pcp.in_view"] = evaluate_poses(in_view(truth, seen), truth).pcp_average
        if row.cameras != "true":
            err = evaluate_cameras(cams, [c for c in gt_cams if c.name in {k.name for k in s.cameras}]).summary()
            keys = ("camera.rotation_deg_mean", "camera.position_mm_mean", "camera.similarity.scale")
            out[row.name].update({k: err[k] for k in keys if k in err})
        log.info("%s: PCP %.2f, MPJPE %.1f mm", row.name, scores["pcp.average"], scores["mpjpe_mm"])
    return out


def session_labels(session: Session, labels: str | Path | None, seed: int) -> Labels:
    """Appearance labels from a file, or from the 3D descriptor now."""
    return load_labels(labels) if labels else associate(session, "3d", seed=seed).labels


def pcp_markdown(title: str, rows: dict[str, dict], actors: int = 4) -> str:
    """One markdown table: a row per method, PCP of the first ``actors`` actors, average, MPJPE."""
    head = " | ".join(f"actor {i + 1}" for i in range(actors))
    lines = [f"**{title}**", "", f"| method | cameras | {head} | average PCP | MPJPE | cameras off |",
             "|---" * (actors + 5) + "|"]  # fmt: skip
    for name, r in rows.items():
        if r.get("calibration") in ("doubtful", "failed"):  # mvdhpe run would stop (failed) or warn
            name = f"{name} (self-checks: {r['calibration']})"
        per = [r["pcp.per_actor"].get(str(i)) for i in range(actors)]
        cells = " | ".join(f"{v:.1f}" if v is not None else "-" for v in per)
        off = (f"{r['camera.rotation_deg_mean']:.2f} deg, {r['camera.position_mm_mean']:.0f} mm"
               if "camera.rotation_deg_mean" in r else "-")  # fmt: skip
        if np.isfinite(r.get("camera.similarity.scale", np.nan)):
            off += f", scale {100.0 * (1.0 / r['camera.similarity.scale'] - 1.0):+.2f} %"
        lines.append(f"| {name} | {r['cameras']} | {cells} | {r['pcp.average']:.1f} | {r['mpjpe_mm']:.0f} mm | {off} |")
    return "\n".join(lines) + "\n"


def bench_table(preset: str, rows_for, frames: int, size: str, seed: int, mocap: str | None,
                session: str | None, labels: str | None) -> dict:  # fmt: skip
    """``rows_for(session)`` of one preset (simulated now, or an existing session)."""

    with tempfile.TemporaryDirectory() as tmp:
        s = open_session(preset, frames, size, seed, mocap, session, tmp)
        todo = rows_for(s)
        lab = session_labels(s, labels, seed) if any(r.subset is None for r in todo) else {}
        rows = run_rows(s, lab, todo, seed)
        return {"preset": preset, "session": str(s.root) if session else None, "frames": len(s.frames),
                "cameras": len(s.cameras), "rows": rows}  # fmt: skip
