"""Device recordings, one per camera, into a session folder (``mvdhpe import``).

Each recording is read twice, packet by packet, so memory does not grow with its length: first
the capture times only, to pair frames across cameras, then the frames that were paired are
decoded and written. Captures are paired by device time on the cameras' shared clock (wired
sync: the subordinate delay taken off) on a grid of one frame period that starts when the last
camera started; session frame *k* is grid slot *k*. A slot where some camera has no whole
capture (a dropped frame, a colour image without depth) is left out of the session for every
camera, so frame numbers keep their time: nothing is shifted. Every gap is logged and summed up.

Recordings on clocks of their own (cameras without a sync cable) are paired from each one's first
capture and the session is marked ``synchronised = false``: ``mvdhpe run`` then finds each
camera's time offset from the people's motion (:mod:`mvdhpe.time_offsets`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..errors import DataError
from .azure_kinect import K4ARecording
from .realsense import BagRecording
from .session import SessionWriter

log = logging.getLogger(__name__)

Recording = K4ARecording | BagRecording
Times = Sequence[tuple[int, bool]]  # (shared-clock time in ns, capture complete) of one camera's captures


@dataclass
class Pairing:
    """Which capture of each camera becomes which session frame.

    Attributes:
        frames: per camera, capture index -> session frame (grid slot).
        slots: length of the grid (slots from the last camera's start to the first camera's end).
        missing: per camera, the slots with no capture at all (dropped frames).
        incomplete: per camera, the slots whose capture lacks colour or depth.
        extra: per camera, captures outside the shared time span or a second one in a slot.
        off_grid_ns: per camera, the largest distance of a capture from its slot's time.
    """

    frames: list[dict[int, int]]
    slots: int
    missing: list[list[int]]
    incomplete: list[list[int]]
    extra: list[int]
    off_grid_ns: list[int]

    @property
    def kept(self) -> list[int]:
        return sorted(self.frames[0].values()) if self.frames else []


def pair_captures(times: Sequence[Times], fps: float) -> Pairing:
    """Pair the captures of several cameras (see the module docstring)."""
    period = 1e9 / fps
    firsts, lasts = [ts[0][0] for ts in times], [ts[-1][0] for ts in times]
    t0, t_end = max(firsts), min(lasts)
    if t_end < t0 - period / 2:
        raise DataError("the recordings do not overlap in time (no moment when every camera was recording)")
    slots = round((t_end - t0) / period) + 1
    per_cam, incomplete, extra, off = [], [], [], []
    for ts in times:
        whole: dict[int, int] = {}
        partial, n_extra, worst = set(), 0, 0
        for idx, (t, complete) in enumerate(ts):
            k = round((t - t0) / period)
            if not 0 <= k < slots or k in whole or k in partial:
                n_extra += 1
                continue
            worst = max(worst, abs(t - (t0 + k * period)))
            if complete:
                whole[k] = idx
            else:
                partial.add(k)
        per_cam.append(whole)
        incomplete.append(sorted(partial))
        extra.append(n_extra)
        off.append(int(worst))
    common = sorted(set.intersection(*(set(w) for w in per_cam)))
    frames = [{w[k]: k for k in common} for w in per_cam]
    missing = [sorted(set(range(slots)) - set(w) - set(p)) for w, p in zip(per_cam, incomplete, strict=True)]
    return Pairing(frames, slots, missing, incomplete, extra, off)


def open_recording(path: str | Path) -> Recording:
    """Open one camera's recording by its file type (.mkv: Azure Kinect, .bag: RealSense)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".mkv":
        from .azure_kinect import open_recording as open_mkv

        return open_mkv(path)
    if suffix == ".bag":
        from .realsense import open_bag

        return open_bag(path)
    raise DataError(
        f"{path}: unknown recording type {suffix!r}; mvdhpe import reads Azure Kinect .mkv and RealSense .bag files"
    )


@dataclass
class ImportReport:
    """What :func:`import_recordings` wrote and what it had to leave out (``lines``: the summary)."""

    root: Path
    cameras: list[str]
    frames: int
    slots: int
    seconds: float
    lines: list[str] = field(default_factory=list)

    @property
    def frames_per_second(self) -> float:
        """Session frames (all cameras) written per second of import."""
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


def _names(recs: Sequence[Recording]) -> list[str]:
    """Camera names: serial numbers, or file names when serials repeat or are missing."""
    serials = [r.serial for r in recs]
    names = serials if len(set(serials)) == len(serials) else [r.path.stem for r in recs]
    if len(set(names)) != len(names):
        raise DataError(f"recordings {[str(r.path) for r in recs]} name the same camera twice ({names})")
    return names


def _shared_times(recs: Sequence[Recording]) -> tuple[list[list[tuple[int, bool]]], bool]:
    """Capture times of every recording on one clock (pass 1), and whether that clock is really shared."""
    times = [[(c.time_ns, c.complete) for c in r.captures(report=True)] for r in recs]
    for r, ts in zip(recs, times, strict=True):
        if not ts:
            raise DataError(f"{r.path} holds no frames")
    mixed = len({type(r) for r in recs}) > 1  # an Azure Kinect's device clock is no RealSense's host clock
    if len(recs) > 1 and (mixed or not all(r.shares_clock for r in recs)):
        alone = [f"{r.path} ({r.clock})" for r in recs if mixed or not r.shares_clock]
        log.warning(
            "%s recorded on a clock of %s: frames are paired from each recording's first capture, and "
            "mvdhpe run finds the cameras' time offsets from the people's motion (the session is marked "
            "synchronised = false)",
            ", ".join(alone),
            "another device family" if mixed else "its own",
        )
        return [[(t - ts[0][0], ok) for t, ok in ts] for ts in times], False
    return times, True


def _summary(names: list[str], recs, times, pairing: Pairing) -> list[str]:
    lines = []
    for i, name in enumerate(names):
        parts = [f"{len(times[i])} captures"]
        if pairing.missing[i]:
            parts.append(f"{len(pairing.missing[i])} dropped (frames {_short(pairing.missing[i])})")
        if pairing.incomplete[i]:
            frames = _short(pairing.incomplete[i])
            parts.append(f"{len(pairing.incomplete[i])} without colour or depth (frames {frames})")
        if pairing.extra[i]:
            parts.append(f"{pairing.extra[i]} outside the shared time span or doubled")
        if pairing.off_grid_ns[i] > 0.25e9 / recs[i].fps:
            parts.append(f"up to {pairing.off_grid_ns[i] / 1e6:.1f} ms off the frame grid: check the sync")
        if recs[i].truncated:
            parts.append(f"truncated: {recs[i].truncated}")
        lines.append(f"{name} ({recs[i].path.name}): " + ", ".join(parts))
    gaps = sorted(set(range(pairing.slots)) - set(pairing.kept))
    lines.append(f"{len(pairing.kept)} of {pairing.slots} frames have every camera"
                 + (f"; left out: {_short(gaps)}" if gaps else ""))  # fmt: skip
    return lines


def _short(values: list[int], n: int = 8) -> str:
    return ", ".join(map(str, values[:n])) + (f" and {len(values) - n} more" if len(values) > n else "")


def import_recordings(
    out: str | Path, paths: Sequence[str | Path], overwrite: bool = False, color_format: str = ".jpg"
) -> ImportReport:
    """Write a session folder at ``out`` from one recording per camera (see the module docstring)."""
    start = time.perf_counter()
    recs = [open_recording(p) for p in paths]
    names = _names(recs)
    fps = {round(r.fps, 3) for r in recs}
    if len(fps) > 1:
        raise DataError(f"the recordings have different frame rates ({sorted(fps)} frames/s); record at one rate")
    cameras = [replace(r.camera, name=n) for n, r in zip(names, recs, strict=True)]
    times, synchronised = _shared_times(recs)
    pairing = pair_captures(times, recs[0].fps)
    lines = _summary(names, recs, times, pairing)
    for line in lines[:-1]:
        (log.warning if "dropped" in line or "without" in line or "truncated" in line else log.info)(line)
    if not pairing.kept:
        raise DataError(f"no moment has a whole capture of every camera: {lines[-1]}")
    meta = {} if synchronised else {"synchronised": False}
    with SessionWriter(out, cameras, recs[0].fps, color_format, overwrite, meta) as writer:
        for rec, name, plan in zip(recs, names, pairing.frames, strict=True):
            for idx, cap in enumerate(rec.captures()):
                if idx in plan:
                    color, depth_mm = rec.decode(cap)
                    writer.write_recorded_frame(name, plan[idx], color, depth_mm)
    seconds = time.perf_counter() - start
    report = ImportReport(Path(out), names, len(pairing.kept), pairing.slots, seconds, lines)
    cams = f"{len(names)} camera{'s' * (len(names) != 1)}"
    report.lines.append(f"imported {report.frames} frames x {cams} in {seconds:.1f} s "
                        f"({report.frames_per_second:.1f} frames/s)")  # fmt: skip
    return report
