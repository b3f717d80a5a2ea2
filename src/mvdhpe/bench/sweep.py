"""``mvdhpe bench calibration-sweep``: how often calibration is right, and whether it knows when it is not.

Every cell is what ``mvdhpe run`` does up to calibration on a simulated recording: the bounded
sample of frame-sets, appearance association, calibration with its self-checks and recovery.
The shorter lengths are prefixes of one simulated recording per preset and seed. A cell is

- ``success``: accurate (mean rotation < 1 degree and position < 100 mm against the truth,
  after similarity alignment for the colour-only route) and every self-check ok;
- ``false alarm``: accurate, but the checks called it doubtful or failed;
- ``flagged failure``: wrong, and the checks (or a calibration error) said so;
- ``silent failure``: wrong, yet every self-check ok - the case that must not happen.

Results are appended to ``sweep.json`` as each cell finishes (a rerun skips finished cells), and
``sweep.md`` holds the table.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

from ..association.session import associate
from ..calibration.calibrate import CalibrationConfig, calibrate
from ..calibration.checks import failures
from ..calibration.sample import calibration_frames
from ..config import AssociateSettings
from ..errors import CalibrationError
from ..evaluation import evaluate_cameras
from ..io.atomic import write_json, write_text
from ..io.session import Session, is_session, load_session
from ..synth.generate import synthesize
from ..synth.presets import get_preset

log = logging.getLogger(__name__)

PRESETS = ("office", "garage", "classroom", "classroom-v2")
GRIDS = {  # name -> (sizes, seeds, frame counts, routes)
    "small": ("small", (0, 1, 2, 3, 4), (30, 60, 150, 300), ("depth",)),
    "default": ("default", (0, 1), (60, 150), ("depth",)),
    "rgb": ("small", (0, 1), (60, 150), ("rgb",)),
}
SAMPLE_FRAMES = AssociateSettings().sample_frames
MAX_ROTATION_DEG = 1.0
MAX_POSITION_MM = 100.0


def _recording(root: Path, preset: str, size: str, seed: int, frames: int, mocap: str | None) -> Session:
    """The simulated recording of (preset, size, seed) with at least ``frames`` frames (made once; a
    longer one of the same preset, size and seed is reused: its prefix is the same recording)."""
    for made in sorted(root.glob(f"{preset}-{size}-seed{seed}-*")):
        if is_session(made) and made.name.rsplit("-", 1)[1].isdigit() and int(made.name.rsplit("-", 1)[1]) >= frames:
            return load_session(made)
    path = root / f"{preset}-{size}-seed{seed}-{frames}"
    synthesize(get_preset(preset), path, frames, seed, size=size, mocap=mocap)
    return load_session(path)


def sweep_cell(session: Session, frames: int, seed: int, route: str, sample_frames: int = SAMPLE_FRAMES) -> dict:
    """Associate and calibrate the first ``frames`` frames (at most ``sample_frames`` of them, chosen as
    ``mvdhpe run`` does); accuracy, verdict and outcome."""
    det, names = session.load_keypoints_cached(), [c.name for c in session.cameras]
    sample = session.subset(calibration_frames(det, names, session.frames[:frames], sample_frames))
    t0 = time.perf_counter()
    cell: dict = {"frames": frames, "seed": seed, "route": route, "calibration_frames": len(sample.frames)}
    try:
        labels = associate(sample, "3d" if route == "depth" else "rgb", seed=seed).labels
        res = calibrate(sample, labels, CalibrationConfig(method="ours" if route == "depth" else "rgb", seed=seed))
    except CalibrationError as exc:
        cell.update(verdict="error", error=str(exc), seconds=time.perf_counter() - t0, outcome="flagged failure")
        return cell
    m = evaluate_cameras(res.cameras, session.load_gt_cameras()).summary()
    key = "camera." if route == "depth" else "camera.similarity."
    rot, pos = m[key + "rotation_deg_mean"], m[key + "position_mm_mean"]
    accurate = rot < MAX_ROTATION_DEG and pos < MAX_POSITION_MM
    verdict = res.report["checks"]["verdict"]
    outcome = ("success" if verdict == "ok" else "false alarm") if accurate else (
        "silent failure" if verdict == "ok" else "flagged failure")  # fmt: skip
    cell.update(rotation_deg=rot, position_mm=pos, verdict=verdict, outcome=outcome,
                flags=failures(res.report["checks"], "doubtful"),
                recovered=res.report.get("recovery", {}).get("kept"), seconds=time.perf_counter() - t0)  # fmt: skip
    return cell


def run_sweep(out_dir: str | Path, grid: str = "small", presets=PRESETS, mocap: str | None = None) -> list[dict]:
    """Every cell of ``grid`` (see :data:`GRIDS`) for ``presets``; resumes from ``out_dir/sweep.json``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    done_path = out / "sweep.json"
    cells = json.loads(done_path.read_text()) if done_path.is_file() else []
    done = {(c["preset"], c["size"], c["seed"], c["frames"], c["route"]) for c in cells}
    size, seeds, lengths, routes = GRIDS[grid]
    for preset in presets:
        for seed in seeds:
            session = _recording(out / "sessions", preset, size, seed, max(lengths), mocap)
            for route in routes:
                for n in lengths:
                    if (preset, size, seed, n, route) in done:
                        continue
                    cell = {"preset": preset, "size": size, **sweep_cell(session, n, seed, route)}
                    log.warning("sweep %s %s seed %d, %d frames, %s: %s (%s)", preset, size, seed, n, route,
                                cell["outcome"], cell["verdict"])  # fmt: skip
                    cells.append(cell)
                    write_json(done_path, cells)
    write_text(out / "sweep.md", sweep_markdown(cells))
    return cells


OUTCOMES = ("success", "false alarm", "flagged failure", "silent failure")


def sweep_markdown(cells: list[dict]) -> str:
    """Per (size, route, frames): counts of each outcome and the median time; then the totals."""
    groups: dict[tuple, list[dict]] = {}
    for c in cells:
        groups.setdefault((c["size"], c["route"], c["frames"]), []).append(c)
    head = "| size | route | frames | cells | " + " | ".join(OUTCOMES) + " | median s |"
    lines = [head, "|" + "---|" * (5 + len(OUTCOMES))]
    for (size, route, frames), group in sorted(groups.items()):
        secs = sorted(c["seconds"] for c in group)
        counts = " | ".join(str(sum(c["outcome"] == o for c in group)) for o in OUTCOMES)
        lines.append(f"| {size} | {route} | {frames} | {len(group)} | {counts} | {secs[len(secs) // 2]:.1f} |")
    total = " | ".join(str(sum(c["outcome"] == o for c in cells)) for o in OUTCOMES)
    lines.append(f"| all | | | {len(cells)} | {total} | |")
    wrong = [c for c in cells if c["outcome"] != "success"]
    lines += ["", "Cells that were not a success:", ""] if wrong else []
    lines += [f"- {c['preset']} {c['size']} seed {c['seed']}, {c['frames']} frames, {c['route']}: {c['outcome']}"
              f" ({c['verdict']}; " + (f"{c['rotation_deg']:.2f} deg, {c['position_mm']:.0f} mm)" if "rotation_deg"
                                       in c else f"{c.get('error', '')})") for c in wrong]  # fmt: skip
    return "\n".join(lines) + "\n"
