"""Write long simulated RealSense recordings, one per camera of a session, to time ``mvdhpe import``.

    python benchmarks/realsense_bags.py SESSION OUT_DIR [--frames 300]
    /usr/bin/time -v mvdhpe import imported OUT_DIR/*.bag

The session's frames are repeated (frame i shows session frame i mod n) so that a short simulated
session gives a recording of any length.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from mvdhpe.io.session import load_session
from mvdhpe.synth.realsense_bag import BagSettings, write_realsense_bag

log = logging.getLogger("realsense_bags")


class Repeated:
    """A session whose frames 0..frames-1 show its frames in turn."""

    def __init__(self, session, frames: int):
        self.session, self.frames, self.n = session, tuple(range(frames)), len(session.frames)

    def camera(self, view):
        return self.session.camera(view)

    def color_image(self, view, i):
        return self.session.color_image(view, self.session.frames[i % self.n])

    def depth_image(self, view, i):
        return self.session.depth_image(view, self.session.frames[i % self.n])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("session")
    p.add_argument("out")
    p.add_argument("--frames", type=int, default=300)
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    src = Repeated(load_session(args.session), args.frames)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for i, cam in enumerate(src.session.cameras):
        start = time.perf_counter()
        path = out / f"{cam.name}.bag"
        write_realsense_bag(path, src, cam.name, BagSettings(f"8{i:02d}512340"))
        log.info("%s: %d frames, %.0f MB in %.1f s", path, args.frames, path.stat().st_size / 1e6,
                 time.perf_counter() - start)  # fmt: skip


if __name__ == "__main__":
    main()
