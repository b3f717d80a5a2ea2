"""``mvdhpe synth``: render a preset scene into a session folder with ground truth."""

from __future__ import annotations

import logging
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..camera import Camera, Pose
from ..errors import InputError
from ..io.keypoints2d import Detections2D
from ..io.session import SessionWriter
from ..parallel import die_with
from ..poses import Poses3D
from .motion import SKELETONS, Clip, load_clips, place_groups, place_people, procedural_clip
from .presets import Preset, rig
from .render import SensorRays, lambert, noise_image, render, room_layer, shade
from .scene import Appearance, Room, body_primitives, joint_radii, random_appearance
from .sensors import DETECTOR_LEVELS, DepthNoise, DetectorNoise, detect

log = logging.getLogger(__name__)

COLOR_NOISE = 2.0  # colour sensor noise std in 8-bit levels
CAMERA_CLEARANCE = 1.0  # metres people keep from a camera (Azure Kinect minimum range 0.5 m)
_parent: int | None = None  # in a render worker: the process it stops without (see _die_with)


@dataclass
class SynthResult:
    """What was written and how long it took."""

    root: Path
    cameras: list[Camera]
    poses: Poses3D
    looks: list[Appearance]
    seconds: float


def _people(preset: Preset, cams: list[Camera], clips: list[Clip], n_frames: int, fps: float, rng):
    """Tracks (T, K, J, 3) (J as the clips') and appearances; nobody walks through furniture or
    within CAMERA_CLEARANCE of a camera."""
    looks = [random_appearance(rng) for _ in range(preset.n_people)]
    if preset.twins and len(looks) >= 2:
        a = looks[0]
        looks[1] = replace(looks[1], hair=a.hair, shirt=a.shirt, trousers=a.trousers, shoes=a.shoes,
                           stripes=a.stripes, long_sleeves=a.long_sleeves)  # fmt: skip
    heights = np.array([lk.height for lk in looks])
    area = preset.room.walk_area
    obstacles = preset.room.obstacles() + [
        (c.center[:2] - CAMERA_CLEARANCE, c.center[:2] + CAMERA_CLEARANCE) for c in cams
    ]
    if preset.groups:
        tracks = place_groups(preset.groups, heights, n_frames, fps, area, rng, obstacles=obstacles,
                              skeleton=clips[0].skeleton)  # fmt: skip
    else:
        tracks = place_people(clips, heights, n_frames, fps, area, rng, obstacles=obstacles)
    return tracks, looks


def _mannequin(tracks: np.ndarray, preset: Preset, rng: np.random.Generator, skeleton: str = "coco17"):
    """A still standing figure (J, 3) placed away from everyone's path, and its appearance."""
    look = random_appearance(rng, height=1.8)
    pose = procedural_clip(skeleton=skeleton).joints[0] * look.height
    x0, x1, y0, y1 = preset.room.walk_area
    hips = tracks[:, :, 11:13, :2].mean(axis=2)
    for _ in range(500):
        p = rng.uniform([x0, y0], [x1, y1])
        if np.linalg.norm(hips - p, axis=-1).min() > 0.9:
            break
    return pose - np.append(pose[11:13, :2].mean(axis=0) - p, 0.0), look


@dataclass(frozen=True)
class _CameraJob:
    """Everything one worker needs to render all frames of one camera."""

    room: Room
    poses: np.ndarray  # (T, K', J, 3): people, then static figures; J = 17 or 26 (HALPE_26)
    looks: list[Appearance]
    n_people: int  # the first n_people of poses are in the ground truth
    detector: DetectorNoise
    depth_noise: DepthNoise
    writer: SessionWriter
    n_frames: int  # frames per camera; poses[i] is the scene at time i + first_time (frames)
    first_time: int = 0

    def run(self, cam: Camera, seed: int, offset: float = 0.0) -> dict[tuple[str, int], tuple[np.ndarray, np.ndarray]]:
        """Render, measure and write every frame of ``cam`` (frame k taken at time k + ``offset``);
        returns its detections and their ids."""
        rng = np.random.default_rng(seed)
        extra_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])  # HALPE_26's extra joints
        color_rays = SensorRays(cam.color, cam.pose)
        depth_rays = SensorRays(cam.depth, cam.depth_to_color.inverse().compose(cam.pose))
        room_c, room_d = room_layer(color_rays, self.room), room_layer(depth_rays, self.room)
        room_shaded = lambert(room_c)
        grain = noise_image(cam.color.height, cam.color.width, COLOR_NOISE, rng)
        bias = self.depth_noise.camera_bias(rng)
        skeleton = "coco17" if self.poses.shape[2] == 17 else "halpe26"
        radii = np.stack([joint_radii(lk, skeleton) for lk in self.looks])
        out = {}
        for t, poses in enumerate(_at_times(self.poses, np.arange(self.n_frames) + offset - self.first_time)):
            _stop_if_orphaned()
            prims = body_primitives(poses[:, :17], self.looks)  # rendered from COCO-17 whatever the skeleton
            color_layer = render(color_rays, room_c, prims, self.looks)
            depth = self.depth_noise.apply(render(depth_rays, room_d, prims, self.looks), bias, rng)
            kp, ids = detect(cam, poses, color_layer, radii, self.detector, rng, extra_rng)
            out[(cam.name, t)] = (kp, ids)  # ids >= n_people: static figures, not in the 3D ground truth
            self.writer.write_frame(cam.name, t, shade(color_layer, room_shaded, grain, rng), depth)
        log.info("camera %s: %d frames rendered", cam.name, self.n_frames)
        return out


def _at_times(poses: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(T', K, J, 3) poses at fractional frame ``times`` (T',) of (T, K, J, 3), linearly interpolated."""
    lo = np.clip(np.floor(times).astype(int), 0, len(poses) - 1)
    frac = (times - lo)[:, None, None, None]
    if not np.any(frac):
        return poses[lo]
    hi = np.minimum(lo + 1, len(poses) - 1)
    return poses[lo] * (1 - frac) + poses[hi] * frac


def _run_job(job: _CameraJob, cam: Camera, seed: int, offset: float):
    return job.run(cam, seed, offset)


def _time_offsets(time_offsets, n_cameras: int) -> np.ndarray:
    """(V,) checked offsets in frames, the first camera's 0."""
    if time_offsets is None:
        return np.zeros(n_cameras)
    out = np.asarray(time_offsets, dtype=float).reshape(-1)
    if len(out) != n_cameras or not np.all(np.isfinite(out)) or out[0] != 0:
        raise InputError(f"time offsets need one finite number per camera ({n_cameras}), the first 0; got "
                         f"{list(time_offsets)}")  # fmt: skip
    return out


def _die_with(synth_pid: int) -> None:
    """Render worker initializer: the worker ends with the process that started it (a killed
    ``mvdhpe synth`` leaves no renderer behind): on Linux the kernel kills it (PR_SET_PDEATHSIG),
    elsewhere it stops at its next frame (:func:`_stop_if_orphaned`)."""
    global _parent
    die_with(synth_pid)
    _parent = os.getppid()


def _stop_if_orphaned() -> None:
    """In a render worker whose parent has ended (it was re-parented): stop at once."""
    if _parent is not None and os.getppid() != _parent:
        os._exit(1)


def synthesize(
    preset: Preset,
    out: str | Path,
    n_frames: int = 200,
    seed: int = 0,
    size: str = "default",
    detector: str = "realistic",
    mocap: str | Path | None = None,
    fps: float = 30.0,
    distortion: bool = False,
    overwrite: bool = False,
    workers: int | None = None,
    time_offsets: list[float] | None = None,
    skeleton: str = "coco17",
) -> SynthResult:
    """Simulate ``preset`` for ``n_frames`` and write it as a session folder at ``out``.

    ``time_offsets`` (frames, one per camera, the first 0) simulates cameras that were not
    synchronised: camera c's frame k is taken at frame time k + offset[c] of the first camera.
    The ground truth is on the first camera's time; the session is marked unsynchronised and
    ``gt/time_offsets.json`` holds the offsets.

    Cameras are rendered in parallel by ``workers`` processes (default: one per CPU core);
    each camera has its own random stream, so the same arguments give byte-identical files
    whatever the number of workers. ``mocap`` is a folder of BVH files; without one people
    walk with the procedural gait.

    ``skeleton`` "halpe26" writes the ground truth and the detections as HALPE_26 (COCO-17,
    head top, neck, pelvis, feet). The COCO-17 joints, the images and the COCO-17 detections
    are then those of "coco17" with the same seed: the extra joints draw their detection
    errors from a stream of their own and the bodies are rendered from COCO-17.
    """
    if n_frames < 1:
        raise InputError(f"need at least one frame, got {n_frames}")
    if detector not in DETECTOR_LEVELS:
        raise InputError(f"unknown detector level {detector!r}; choose one of {', '.join(DETECTOR_LEVELS)}")
    if skeleton not in SKELETONS:
        raise InputError(f"unknown joint set {skeleton!r} for simulated people; choose one of {', '.join(SKELETONS)}")
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    cams = rig(preset, size, rng, distortion)
    offsets = _time_offsets(time_offsets, len(cams))
    first, last = int(np.floor(offsets.min())), int(np.ceil(offsets.max()))
    n_times = n_frames + last - first  # the scene from time `first` on, long enough for every camera
    tracks, looks = _people(preset, cams, load_clips(mocap, skeleton), n_times, fps, rng)
    statics = [_mannequin(tracks, preset, rng, skeleton)] if preset.mannequin else []
    poses = np.concatenate([tracks, *[np.broadcast_to(p, (n_times, 1, *p.shape)) for p, _ in statics]], axis=1)
    seeds = [int(s) for s in rng.integers(0, 2**62, len(cams))]
    meta = {"synchronised": False} if np.any(offsets) else {}
    with SessionWriter(out, [c.with_pose(Pose()) for c in cams], fps, overwrite=overwrite, metadata=meta) as writer:
        job = _CameraJob(preset.room, poses, looks + [lk for _, lk in statics], len(looks),
                         DETECTOR_LEVELS[detector], DepthNoise(), writer, n_frames, first)  # fmt: skip
        workers = min(workers or os.cpu_count() or 1, len(cams))
        if workers > 1:
            with ProcessPoolExecutor(workers, initializer=_die_with, initargs=(os.getpid(),)) as pool:
                results = list(pool.map(_run_job, [job] * len(cams), cams, seeds, offsets.tolist()))
        else:
            results = [job.run(cam, s, o) for cam, s, o in zip(cams, seeds, offsets.tolist(), strict=True)]
        merged = {k: v for r in results for k, v in r.items()}
        tracks = tracks[-first : n_frames - first]  # on the first camera's time
        gt = Poses3D(np.arange(n_frames), np.tile(np.arange(len(looks)), (n_frames, 1)), tracks, skeleton)
        true_offsets = {c.name: float(o) for c, o in zip(cams, offsets, strict=True)} if meta else None
        writer.write_ground_truth(cams, gt, {k: ids for k, (_, ids) in merged.items()}, true_offsets)
        writer.write_keypoints(Detections2D(skeleton, {k: kp for k, (kp, _) in merged.items()}))
    return SynthResult(Path(out), cams, gt, looks, time.perf_counter() - t0)
