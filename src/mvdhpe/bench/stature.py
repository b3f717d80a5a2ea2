"""``mvdhpe bench stature``: the metric scale of colour-only calibration, from an assumed or a given stature.

Without depth the scale comes from the people's height. Each cell simulates a preset (its people
1.50-1.95 m tall, drawn per seed) without depth, calibrates it as ``mvdhpe run`` does on a
colour-only session (bounded sample, RGB appearance association, ``rgb`` calibration with a real
detector's tolerances and the geometric second round), once with the default stature
(:data:`~mvdhpe.calibration.scale.ASSUMED_STATURE_M`) and once with the people's true mean height
given, and reports the scale error: the calibrated camera distances over the true ones, less 1.
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..association.session import associate
from ..calibration.sample import calibration_frames
from ..calibration.scale import ASSUMED_STATURE_M
from ..config import AssociateSettings, CalibrateSettings
from ..evaluation import evaluate_cameras
from ..io.atomic import write_json, write_text
from ..io.calibration import dumps_calibration, load_calibration, load_metadata
from ..io.session import CAMERAS_FILE, Session, is_session, load_session
from ..rounds import calibrate_with_settings
from ..synth.generate import synthesize
from ..synth.presets import get_preset

log = logging.getLogger(__name__)

STATURES = "statures.json"  # beside each simulated session: its people's true heights


def _recording(root: Path, preset: str, seed: int, frames: int) -> tuple[Session, list[float]]:
    path = root / f"{preset}-small-seed{seed}-{frames}"
    if not (is_session(path) and (path / STATURES).is_file()):
        res = synthesize(get_preset(preset), path, frames, seed, size="small", overwrite=True)
        _colour_only(path)
        write_text(path / STATURES, json.dumps([lk.height for lk in res.looks]))
    return load_session(path), json.loads((path / STATURES).read_text())


def _colour_only(path: Path) -> None:
    """Turn a simulated session into a colour-only one: no depth sensors in cameras.toml, no depth frames."""
    cams = [replace(c, depth=None, depth_to_color=None) for c in load_calibration(path / CAMERAS_FILE, False)]
    write_text(path / CAMERAS_FILE, dumps_calibration(cams, load_metadata(path / CAMERAS_FILE), with_pose=False))
    for cam in cams:
        shutil.rmtree(path / cam.name / "depth", ignore_errors=True)


def scale_error(session: Session, seed: int, stature_m: float) -> float:
    """(calibrated / true camera distances) - 1 of the RGB-only calibration with people of ``stature_m``."""
    det, names = session.load_keypoints_cached(), [c.name for c in session.cameras]
    sample = session.subset(calibration_frames(det, names, session.frames, AssociateSettings().sample_frames))
    labels = associate(sample, "rgb", seed=seed).labels
    res = calibrate_with_settings(sample, labels, CalibrateSettings(method="rgb", stature_m=stature_m), seed)
    m = evaluate_cameras(res.cameras, session.load_gt_cameras()).summary()
    return 1.0 / m["camera.similarity.scale"] - 1.0


def run_stature_bench(out_dir: str | Path, presets, seeds, frames: int = 150) -> list[dict]:
    """One row per (preset, seed): true statures, scale errors with the default and the given mean."""
    out = Path(out_dir)
    rows = []
    for preset in presets:
        for seed in seeds:
            session, heights = _recording(out / "sessions", preset, seed, frames)
            mean = float(np.mean(heights))
            row = {"preset": preset, "seed": seed, "statures_m": heights, "mean_m": mean,
                   "default_error": scale_error(session, seed, ASSUMED_STATURE_M),
                   "given_error": scale_error(session, seed, mean)}  # fmt: skip
            log.warning("stature %s seed %d: default %+.2f %%, given %+.2f %%", preset, seed,
                        100 * row["default_error"], 100 * row["given_error"])  # fmt: skip
            rows.append(row)
            write_json(out / "stature.json", rows)
    write_text(out / "stature.md", stature_markdown(rows))
    return rows


def stature_markdown(rows: list[dict]) -> str:
    """Per cell the people's statures and the two scale errors; then the mean absolute errors."""
    lines = [f"| preset | seed | statures (m) | mean | scale error, assumed {ASSUMED_STATURE_M:g} m | "
             "scale error, mean given |", "|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        heights = ", ".join(f"{h:.2f}" for h in r["statures_m"])
        lines.append(f"| {r['preset']} | {r['seed']} | {heights} | {r['mean_m']:.3f} | "
                     f"{100 * r['default_error']:+.2f} % | {100 * r['given_error']:+.2f} % |")  # fmt: skip
    for key, name in (("default_error", "assumed"), ("given_error", "given")):
        errs = np.abs([r[key] for r in rows])
        lines.append(f"\n{name}: mean |error| {100 * errs.mean():.2f} %, largest {100 * errs.max():.2f} %")
    return "\n".join(lines) + "\n"
