"""``mvdhpe demo``: the whole chain on the built-in simulated office.

The simulator renders a small ``office`` session (four Kinect-like RGBD cameras, four
people, simulated 2D detections) into ``OUT/session``; :func:`mvdhpe.pipeline.run` then does
everything a user's session gets (appearance association, calibration from the people,
geometric re-association, depth-constrained reconstruction, exports, scores against the
simulator's ground truth, ``report.html``) with results in ``OUT``. No ground truth enters
the estimate.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

from .io.session import load_session
from .pipeline import run
from .synth.generate import synthesize
from .synth.presets import get_preset

log = logging.getLogger(__name__)


@dataclass
class DemoResult:
    """What the demo measured and wrote."""

    out_dir: Path
    cameras: int
    frames: int
    persons: int
    metrics: dict
    timings: dict[str, float] = field(default_factory=dict)


def run_demo(out_dir: str | Path = "mvdhpe-demo", n_frames: int = 60, seed: int = 0, size: str = "small") -> DemoResult:
    """Simulate the office into ``OUT/session``, then run every stage on it into ``OUT``."""
    out = Path(out_dir)
    t0 = time.perf_counter()
    synthesize(get_preset("office"), out / "session", n_frames, seed, size=size, overwrite=True)
    session = load_session(out / "session")
    timings = {"simulate": time.perf_counter() - t0}
    res = run(out / "session", out, from_stage="associate", seed=seed)  # a new simulation: redo every stage
    timings.update({stage: info["seconds"] for stage, info in res.stages.items()})
    persons = len(session.load_gt_poses().person_ids())
    log.info("demo results written to %s", out)
    return DemoResult(out, len(session.cameras), n_frames, persons, res.metrics, timings)
