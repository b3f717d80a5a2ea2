"""Time and peak memory of rendering a simulated session.

    python benchmarks/synth_speed.py [--preset classroom] [--frames 100] [--size default] [--mocap DIR]

Prints wall time, time per camera-frame and the peak resident memory of one process (the
main one or a camera worker, whichever is larger).
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

from mvdhpe.synth.generate import synthesize
from mvdhpe.synth.presets import get_preset

DEFAULT_MOCAP = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "mocap"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--preset", default="classroom")
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--size", default="default")
    p.add_argument("--mocap", default=str(DEFAULT_MOCAP) if DEFAULT_MOCAP.is_dir() else None)
    args = p.parse_args()
    preset = get_preset(args.preset)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        synthesize(preset, Path(tmp) / "s", args.frames, seed=0, size=args.size, mocap=args.mocap)
        seconds = time.perf_counter() - t0
        size_mb = sum(f.stat().st_size for f in Path(tmp).rglob("*") if f.is_file()) / 2**20
    peak_mb = max(resource.getrusage(who).ru_maxrss for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)) / 1024
    views = args.frames * preset.n_cameras
    print("| preset | frames | cameras | size | wall s | ms per camera-frame | peak RSS MiB | output MiB |")
    print("|---|---|---|---|---|---|---|---|")
    print(f"| {preset.name} | {args.frames} | {preset.n_cameras} | {args.size} | {seconds:.1f} | "
          f"{1000 * seconds / views:.0f} | {peak_mb:.0f} | {size_mb:.0f} |")  # fmt: skip
    print(f"mocap: {args.mocap or 'procedural gait'}")


if __name__ == "__main__":
    main()
