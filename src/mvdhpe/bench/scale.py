"""``mvdhpe bench scale``: wall time and peak memory of ``mvdhpe run`` over the recording's length.

Simulated recordings of one preset at several lengths (made once under ``OUT/sessions``) are
run from scratch with each worker count, every run in a process of its own so that its peak
memory is its own: the main process's peak resident set and the largest of its worker
processes'. Per stage the wall time; per run the frame-sets per second of the chain after
detection (``associate`` to ``export``) and of the whole run. A straight line through the
lengths projects time and memory to 10,000 frame-sets. Optionally the detector (MoveNet) on
the colour images of the first frame-sets, with 1 and with several workers.
"""

from __future__ import annotations

import json
import logging
import resource
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..io.atomic import dumps_json, write_text
from ..io.session import is_session, load_session
from ..synth.generate import synthesize
from ..synth.presets import get_preset

log = logging.getLogger(__name__)

LENGTHS = (300, 1000, 3000)
CHAIN = ("associate", "calibrate", "reassociate", "reconstruct", "export")  # after detection
PROJECT_TO = 10_000


def _recording(root: Path, preset: str, size: str, seed: int, frames: int) -> Path:
    """The simulated recording ``root/<preset>-<size>-seed<seed>-<frames>`` (made when absent)."""
    path = root / f"{preset}-{size}-seed{seed}-{frames}"
    if not is_session(path):
        log.warning("simulating %s (%d frame-sets)", path.name, frames)
        synthesize(get_preset(preset), path, frames, seed, size=size)
    return path


def measure_run(session: Path, out: Path, workers: int, engine: str = "local") -> dict:
    """``mvdhpe run`` from scratch in a fresh process: per-stage seconds, peak memory (MB) and metrics.

    On the Ray engine a local Ray instance is started (not counted in the stages), and the
    memory of Ray's worker processes is not in the figures (they are not this process's children).
    """
    cmd = [sys.executable, "-m", "mvdhpe.bench.scale", str(session), str(out), str(workers), engine]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-2000:]}")
    res = json.loads(done.stdout.strip().splitlines()[-1])
    res["process_s"] = time.perf_counter() - t0
    return res


def _run_here(session: str, out: str, workers: int, engine: str) -> dict:
    """In the measuring process: run every stage, then read this process's and its workers' peaks."""
    from ..parallel import Engine, using_engine
    from ..pipeline import run

    with using_engine(Engine(engine)):
        res = run(session, out, workers=workers)
    mb = 1024.0  # ru_maxrss is in KiB on Linux
    metrics = {k: v for k, v in res.metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    return {
        "stages_s": {k: v["seconds"] for k, v in res.stages.items()},
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / mb,
        "workers_peak_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / mb,
        "metrics": metrics,
    }


def _row(frames: int, workers: int, engine: str, res: dict) -> dict:
    stages = res["stages_s"]
    chain = sum(stages.get(s, 0.0) for s in CHAIN)
    total = sum(stages.values())
    rate = {"chain_fps": frames / chain if chain else float("nan"),
            "total_fps": frames / total if total else float("nan")}  # fmt: skip
    return {"frames": frames, "workers": workers, "engine": engine, **res, "chain_s": chain, "total_s": total, **rate}


def _projection(rows: list[dict], key: str) -> float:
    """``key`` at :data:`PROJECT_TO` frame-sets from a least-squares line through the rows."""
    x = np.array([r["frames"] for r in rows], float)
    y = np.array([r[key] for r in rows], float)
    if len(set(x)) < 2:
        return float("nan")
    slope, intercept = np.polyfit(x, y, 1)
    return float(slope * PROJECT_TO + intercept)


def bench_detection(session: Path, frames: int, worker_counts: Sequence[int]) -> dict:
    """Seconds of MoveNet over the colour images of the first ``frames`` frame-sets per worker count."""
    from ..detection import detect_images
    from ..detection.run import build_detector

    s = load_session(session)
    images = {(v, f): s.color_files[v][f] for v in s.color_files for f in s.frames[:frames]}
    out = {"images": len(images)}
    for w in worker_counts:
        detector = build_detector("movenet")
        t0 = time.perf_counter()
        detect_images(detector, images, workers=w)
        out[f"workers_{w}_s"] = time.perf_counter() - t0
    return out


def bench_scale(
    out_dir: str | Path, lengths: Sequence[int] = LENGTHS, worker_counts: Sequence[int] = (1, 2),
    preset: str = "office", size: str = "small", seed: int = 0, detect_frames: int = 0,
    engines: Sequence[str] = ("local",),
) -> dict:  # fmt: skip
    """Every (length, worker count) run of :func:`measure_run` on the local engine, and one with
    the most workers on each other engine; the growth with length and the projection to 10,000
    frame-sets; written to ``out_dir/scale.json`` and ``scale.md``."""
    out = Path(out_dir)
    runs = [(w, "local") for w in worker_counts if "local" in engines]
    runs += [(max(worker_counts), e) for e in engines if e != "local"]
    rows = []
    for n in lengths:
        session = _recording(out / "sessions", preset, size, seed, n)
        for w, engine in runs:
            run_dir = out / "runs" / f"{session.name}-w{w}-{engine}"
            if run_dir.exists():
                shutil.rmtree(run_dir)
            rows.append(_row(n, w, engine, measure_run(session, run_dir, w, engine)))
            log.warning("%d frame-sets, %d workers, %s: chain %.1f s (%.1f frame-sets/s), peak %.0f MB", n, w, engine,
                        rows[-1]["chain_s"], rows[-1]["chain_fps"], rows[-1]["peak_mb"])  # fmt: skip
    result = {"preset": preset, "size": size, "seed": seed, "rows": rows, "projection": {}}
    for w, engine in runs:
        mine = [r for r in rows if r["workers"] == w and r["engine"] == engine]
        result["projection"][f"{w} {engine}"] = {k: _projection(mine, k) for k in ("chain_s", "total_s", "peak_mb")}
    if detect_frames:
        result["detection"] = bench_detection(_recording(out / "sessions", preset, size, seed, min(lengths)),
                                              detect_frames, worker_counts)  # fmt: skip
    write_text(out / "scale.json", dumps_json(result))
    write_text(out / "scale.md", scale_markdown(result))
    return result


def scale_markdown(result: dict) -> str:
    """The tables of :func:`bench_scale`."""
    stages = [s for s in result["rows"][0]["stages_s"]] if result["rows"] else []
    head = ["frame-sets", "workers", "engine", *stages, "chain s", "chain fps", "all fps", "peak MB",
            "workers' peak MB", "PCP %", "rotation deg", "position mm"]  # fmt: skip
    title = f"`mvdhpe bench scale`: {result['preset']} ({result['size']}, seed {result['seed']}), seconds per stage"
    lines = [title, "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in result["rows"]:
        m = r["metrics"]
        cells = [r["frames"], r["workers"], r["engine"], *(f"{r['stages_s'].get(s, 0.0):.1f}" for s in stages),
                 f"{r['chain_s']:.1f}", f"{r['chain_fps']:.1f}", f"{r['total_fps']:.1f}", f"{r['peak_mb']:.0f}",
                 f"{r['workers_peak_mb']:.0f}", f"{m.get('pcp.average', float('nan')):.1f}",
                 f"{m.get('camera.rotation_deg_mean', float('nan')):.2f}",
                 f"{m.get('camera.position_mm_mean', float('nan')):.0f}"]  # fmt: skip
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    lines.append("")
    for key, p in result["projection"].items():
        w, engine = key.split()
        lines.append(f"Projected to {PROJECT_TO} frame-sets with {w} worker(s), {engine}: chain "
                     f"{p['chain_s']:.0f} s, whole run {p['total_s']:.0f} s, peak {p['peak_mb']:.0f} MB "
                     "(a line through the lengths).")  # fmt: skip
        mine = sorted((r for r in result["rows"] if r["workers"] == int(w) and r["engine"] == engine),
                      key=lambda r: r["frames"])  # fmt: skip
        if len(mine) > 1:
            lo, hi = mine[0], mine[-1]
            ratio_t, ratio_m = hi["total_s"] / lo["total_s"], hi["peak_mb"] / lo["peak_mb"]
            lines.append(f"{w} worker(s), {engine}, {hi['frames']} against {lo['frames']} frame-sets: time x "
                         f"{ratio_t:.2f}, peak memory x {ratio_m:.2f}.")  # fmt: skip
    if "detection" in result:
        d = result["detection"]
        times = ", ".join(f"{k.split('_')[1]} worker(s) {v:.1f} s" for k, v in d.items() if k.startswith("workers_"))
        lines.append(f"Detection (MoveNet) on {d['images']} colour images: {times}.")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # one measured run (see measure_run)
    logging.basicConfig(level=logging.WARNING)
    print(json.dumps(_run_here(sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4])))
