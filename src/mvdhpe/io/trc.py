"""TRC marker files for OpenSim, one per person, in the layout Pose2Sim writes.

Header: ``PathFileType 4 (X/Y/Z) <name>``, then ``DataRate CameraRate NumFrames NumMarkers
Units OrigDataRate OrigDataStartFrame OrigNumFrames`` and its values, then the marker names
and ``X1 Y1 Z1 ...``; one tab-separated row per frame: ``Frame#`` (from 1), ``Time`` (s) and
the coordinates in metres, missing markers as ``NaN`` (OpenSim's reader loses empty fields at the
end of a row; it and pandas read ``NaN`` as missing). OpenSim is Y-up: the vertical of
the people (median neck-to-ankle direction) becomes +Y, the world x axis (made horizontal) +Z.

Markers carry Pose2Sim's names (``LBigToe``, ``Head`` for the head top, ``Hip`` for the pelvis),
so that its OpenSim scaling and inverse-kinematics setups (``Scaling_Setup_Pose2Sim_Halpe26.xml``,
``..._Coco17.xml``) find them: every joint of the poses' set, plus ``Neck`` and ``Hip`` as the
shoulders' and hips' midpoints where the set has none (as Pose2Sim writes COCO-17).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DataError, InputError
from ..poses import Poses3D
from ..skeleton import COCO17, COCO17_FIRST, joint_set
from .atomic import write_text

SNAP_DEG = 5.0  # a vertical this close to a world axis is taken to be that axis
_NAMES = {"head_top": "Head", "pelvis": "Hip"}  # Pose2Sim's names that do not follow from ours
_MIDPOINTS = {"neck": ("left_shoulder", "right_shoulder"), "pelvis": ("left_hip", "right_hip")}


def pose2sim_name(joint: str) -> str:
    """Pose2Sim's marker name of one of our joints: ``left_big_toe`` -> ``LBigToe``, ``pelvis`` -> ``Hip``."""
    if joint in _NAMES:
        return _NAMES[joint]
    side, rest = {"left": "L", "right": "R"}.get(joint.split("_")[0], ""), joint.split("_")
    return side + "".join(w.capitalize() for w in (rest[1:] if side else rest))


def trc_markers(skeleton: str) -> tuple[str, ...]:
    """Marker names of a TRC file for poses of ``skeleton`` (its joints, then the added midpoints)."""
    names = joint_set(skeleton)
    return tuple(pose2sim_name(n) for n in names) + tuple(pose2sim_name(n) for n in _MIDPOINTS if n not in names)


def _with_midpoints(joints: np.ndarray, skeleton: str) -> np.ndarray:
    """Joints (..., J, 3) of ``skeleton`` and the midpoints it lacks -> (..., len(trc_markers(skeleton)), 3)."""
    names = joint_set(skeleton)
    extra = [joints[..., [names.index(a), names.index(b)], :].mean(axis=-2) for n, (a, b) in _MIDPOINTS.items()
             if n not in names]  # fmt: skip
    return np.concatenate([joints, *(e[..., None, :] for e in extra)], axis=-2)


def people_up(joints: np.ndarray) -> np.ndarray:
    """Unit vertical of COCO-17 poses (..., 17, 3): median of mid-ankle -> mid-shoulder directions,
    snapped to a world axis within ``SNAP_DEG``."""
    j = {n: i for i, n in enumerate(COCO17)}
    top = joints[..., [j["left_shoulder"], j["right_shoulder"]], :].mean(axis=-2)
    bottom = joints[..., [j["left_ankle"], j["right_ankle"]], :].mean(axis=-2)
    v = (top - bottom).reshape(-1, 3)
    v = v[np.isfinite(v).all(axis=1)]
    if len(v) == 0:
        raise DataError("no pose with shoulders and ankles: cannot tell which way is up for the TRC file")
    up = np.median(v / np.linalg.norm(v, axis=1, keepdims=True), axis=0)
    up /= np.linalg.norm(up)
    axis = np.argmax(np.abs(up))
    if np.degrees(np.arccos(min(1.0, abs(up[axis])))) < SNAP_DEG:
        up = np.sign(up[axis]) * np.eye(3)[axis]
    return up


def to_opensim_frame(up: np.ndarray) -> np.ndarray:
    """(3, 3) rotation whose rows are the OpenSim X, Y (= ``up``), Z axes in world coordinates."""
    ref = np.eye(3)[0] if abs(up[0]) < 0.9 else np.eye(3)[1]
    z = ref - ref.dot(up) * up
    z /= np.linalg.norm(z)
    return np.stack([np.cross(up, z), up, z])


def trc_text(
    name: str, frames: np.ndarray, joints: np.ndarray, fps: float, markers: tuple[str, ...], absolute: bool = False
) -> str:
    """TRC file contents for one person: ``joints`` (T, M, 3) of ``markers`` already in the OpenSim frame, metres.

    ``Frame#`` counts from 1 and ``Time`` from 0; with ``absolute``, both are the recording's own
    (frame number, frame / fps), as Pose2Sim writes them.
    """
    T, M = len(frames), len(markers)
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{fps:g}\t{fps:g}\t{T}\t{M}\tm\t{fps:g}\t{int(frames[0]) if T else 0}\t{T}",
        "Frame#\tTime\t" + "\t\t\t".join(markers) + "\t\t\t",  # Pose2Sim's tools look for the three tabs
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(M)) + "\t",
    ]
    for t in range(T):
        cells = ["NaN" if not np.isfinite(v) else f"{v:.6f}" for v in joints[t].reshape(-1)]
        number, time = (int(frames[t]), frames[t] / fps) if absolute else (t + 1, (frames[t] - frames[0]) / fps)
        lines.append(f"{number}\t{time:.6f}\t" + "\t".join(cells))
    return "\n".join(lines) + "\n"


def fill_marker_gaps(joints: np.ndarray, max_gap: int) -> np.ndarray:
    """Markers (T, M, 3) with no missing value, as Pose2Sim's triangulation writes them: gaps of at most
    ``max_gap`` frames interpolated linearly, the others (and the ends) given the nearest value; a
    marker never placed stays NaN."""
    out = joints.copy()
    t = np.arange(len(joints))
    for m in range(joints.shape[1]):
        ok = np.isfinite(joints[:, m]).all(axis=-1)
        if not ok.any() or ok.all():
            continue
        known = t[ok]
        after = np.clip(np.searchsorted(known, t), 0, len(known) - 1)
        before = np.clip(after - 1, 0, len(known) - 1)
        gap = known[after] - known[before] - 1
        inner = ~ok & (t > known[0]) & (t < known[-1]) & (gap <= max_gap)
        for axis in range(3):
            out[inner, m, axis] = np.interp(t[inner], known, joints[ok, m, axis])
        near = np.where(np.abs(t - known[before]) <= np.abs(known[after] - t), known[before], known[after])
        rest = ~ok & ~inner
        out[rest, m] = joints[near[rest], m]
    return out


def save_trc(
    folder: str | Path, poses: Poses3D, fps: float, prefix: str = "person", names: dict[int, str] | None = None,
    fill_gaps: int | None = None,
) -> list[Path]:  # fmt: skip
    """One ``<prefix>_<id>.trc`` per person of ``poses`` (every frame of ``poses``, NaN where the
    person is unseen), written atomically; returns the paths. Poses of a set that does not start
    with COCO-17 (SHELF15, BODY_25, ...) are converted to COCO-17 first.

    ``names``: a file name per person id instead; only those persons are written, each over the
    frames from its first to its last, with the recording's frame numbers and times.
    ``fill_gaps``: fill every marker's gaps as :func:`fill_marker_gaps` does (Pose2Sim's filter and
    marker augmentation need rows without missing values).
    """
    if poses.skeleton not in COCO17_FIRST:
        poses = poses.to_skeleton("coco17")
    if fps <= 0:
        raise InputError(f"fps must be positive, got {fps}")
    R = to_opensim_frame(people_up(poses.joints[..., :17, :]))
    markers = trc_markers(poses.skeleton)
    paths = []
    for pid in poses.person_ids() if names is None else list(names):
        rows = np.flatnonzero((poses.ids == pid).any(axis=1))
        if names is not None and not len(rows):
            raise InputError(f"no person {pid} in the poses")
        span = np.arange(len(poses.frames)) if names is None else np.arange(rows[0], rows[-1] + 1)
        joints = np.full((len(span), len(markers), 3), np.nan)
        for i, t in enumerate(span):
            k = np.nonzero(poses.ids[t] == pid)[0]
            if len(k):
                joints[i] = _with_midpoints(poses.joints[t, k[0]], poses.skeleton) @ R.T
        if fill_gaps is not None:
            joints = fill_marker_gaps(joints, fill_gaps)
        name = f"{prefix}_{int(pid)}.trc" if names is None else names[pid]
        text = trc_text(name, np.asarray(poses.frames)[span], joints, fps, markers, absolute=names is not None)
        paths.append(write_text(Path(folder) / name, text))
    return paths


def read_trc(path: str | Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Marker names, times (T,) and coordinates (T, M, 3) (NaN where missing or empty) of a TRC file."""
    lines = Path(path).read_text().splitlines()
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise DataError(f"{path} is not a TRC file")
    markers = [m for m in lines[3].split("\t")[2:] if m]
    rows = [line.split("\t") for line in lines[5:] if line.strip()]
    times = np.array([float(r[1]) for r in rows])
    values = np.array([[float(v) if v else np.nan for v in r[2:]] for r in rows]).reshape(len(rows), -1, 3)
    return markers, times, values
