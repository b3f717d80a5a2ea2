"""BVH motion capture: parsing, forward kinematics, COCO-17 joint centres and HALPE_26 feet.

BVH (Biovision Hierarchy): a joint tree with offsets and per-frame channel values
(root position, then Euler angles in the order each joint lists, intrinsic, degrees).
Positions are returned in the file's units with its y axis up; :func:`to_z_up` turns
them into this project's z-up world.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import DataError
from ..skeleton import COCO17
from .feet import FOOT_LENGTH, HEEL_BACK, HEEL_DOWN, SMALL_TOE_BACK, SMALL_TOE_SIDE, assemble_feet


@dataclass(frozen=True)
class BVHMotion:
    """A parsed BVH file.

    Attributes:
        names: (B,) joint names; end sites are named ``<parent>_end``.
        parents: (B,) parent index, -1 for the root.
        offsets: (B, 3) rest offsets from the parent.
        channels: per joint, its channel names (empty for end sites).
        values: (T, C) channel values of every frame.
        frame_time: seconds per frame.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    values: np.ndarray
    frame_time: float

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time


def load_bvh(path: str | Path) -> BVHMotion:
    """Parse a BVH file; raises DataError naming the line for malformed input."""
    path = Path(path)
    try:
        text = path.read_text()
    except (FileNotFoundError, UnicodeDecodeError) as exc:
        raise DataError(f"cannot read BVH file {path}: {exc}") from None
    head, sep, motion = text.partition("MOTION")
    if not sep:
        raise DataError(f"{path}: no MOTION section")
    names, parents, offsets, channels = _parse_hierarchy(head.split(), path)
    lines = [ln for ln in motion.strip().splitlines() if ln.strip()]
    try:
        n_frames = int(lines[0].split(":")[1])
        frame_time = float(lines[1].split(":")[1])
        values = np.array([ln.split() for ln in lines[2 : 2 + n_frames]], dtype=np.float64)
    except (IndexError, ValueError) as exc:
        raise DataError(f"{path}: malformed MOTION section: {exc}") from None
    n_channels = sum(len(c) for c in channels)
    if values.shape != (n_frames, n_channels):
        raise DataError(f"{path}: expected {n_frames} frames of {n_channels} values, got {values.shape}")
    return BVHMotion(tuple(names), np.array(parents), np.array(offsets), tuple(channels), values, frame_time)


def _parse_hierarchy(tokens: list[str], path: Path):
    names, parents, offsets, channels = [], [], [], []
    stack: list[int] = []
    i = 0
    try:
        while i < len(tokens):
            tok = tokens[i]
            if tok in ("ROOT", "JOINT") or (tok == "End" and tokens[i + 1] == "Site"):
                name = tokens[i + 1] if tok != "End" else f"{names[stack[-1]]}_end"
                names.append(name)
                parents.append(stack[-1] if stack else -1)
                offsets.append([0.0, 0.0, 0.0])
                channels.append(())
                i += 2
            elif tok == "{":
                stack.append(len(names) - 1)
                i += 1
            elif tok == "}":
                stack.pop()
                i += 1
            elif tok == "OFFSET":
                offsets[-1] = [float(v) for v in tokens[i + 1 : i + 4]]
                i += 4
            elif tok == "CHANNELS":
                n = int(tokens[i + 1])
                channels[-1] = tuple(tokens[i + 2 : i + 2 + n])
                i += 2 + n
            else:
                i += 1
    except (IndexError, ValueError) as exc:
        raise DataError(f"{path}: malformed HIERARCHY near token {i}: {exc}") from None
    if not names:
        raise DataError(f"{path}: no joints in HIERARCHY")
    return names, parents, offsets, channels


def forward_kinematics(motion: BVHMotion) -> np.ndarray:
    """Global joint positions (T, B, 3) in the file's units and axes."""
    return global_transforms(motion)[0]


def global_transforms(motion: BVHMotion) -> tuple[np.ndarray, np.ndarray]:
    """Global joint positions (T, B, 3) and rotations (T, B, 3, 3) in the file's units and axes.

    A joint's rotation takes its children's offsets to the file's axes.
    """
    T = len(motion.values)
    B = len(motion.names)
    rot = np.zeros((T, B, 3, 3))
    pos = np.zeros((T, B, 3))
    col = 0
    for j, chans in enumerate(motion.channels):
        local_t = np.broadcast_to(motion.offsets[j], (T, 3)).copy()
        angles, axes = [], ""
        for c in chans:
            v = motion.values[:, col]
            col += 1
            if c.endswith("position"):
                local_t[:, "XYZ".index(c[0])] += v
            else:
                angles.append(v)
                axes += c[0]
        local_r = Rotation.from_euler(axes, np.stack(angles, 1), degrees=True).as_matrix() if axes else np.eye(3)
        p = motion.parents[j]
        if p < 0:
            rot[:, j], pos[:, j] = local_r, local_t
        else:
            rot[:, j] = rot[:, p] @ local_r
            pos[:, j] = pos[:, p] + np.einsum("tij,tj->ti", rot[:, p], local_t)
    return pos, rot


def to_z_up(points: np.ndarray) -> np.ndarray:
    """Y-up (..., 3) -> z-up (..., 3) by a +90 degree rotation about x: (x, y, z) -> (x, -z, y)."""
    return np.stack([points[..., 0], -points[..., 2], points[..., 1]], axis=-1)


#: COCO-17 body joints and the BVH names that hold them (CMU and Mixamo-style spellings).
_BODY_JOINTS = {
    f"{side}_{part}": [f"{Side}{name}" for name in names]
    for side, Side in (("left", "Left"), ("right", "Right"))
    for part, names in {
        "shoulder": ("Arm", "Shoulder"),
        "elbow": ("ForeArm", "Elbow"),
        "wrist": ("Hand", "Wrist"),
        "hip": ("UpLeg", "Hip"),
        "knee": ("Leg", "Knee"),
        "ankle": ("Foot", "Ankle"),
    }.items()
}


def _joint(motion: BVHMotion, positions: np.ndarray, candidates: list[str]) -> np.ndarray:
    for name in candidates:
        if name in motion.names:
            return positions[:, motion.names.index(name)]
    raise DataError(f"BVH skeleton has none of the joints {candidates}; joints: {list(motion.names)}")


def coco_from_bvh(motion: BVHMotion, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """COCO-17 joints (T, 17, 3) and head tops (T, 3) from z-up FK positions (T, B, 3).

    Body joints are the BVH joints of the same name; the face (nose, eyes, ears) is placed
    on the head segment (``Head`` to its end site) in a frame whose forward axis is
    perpendicular to the shoulder and hip lines.
    """
    out = {name: _joint(motion, positions, cands) for name, cands in _BODY_JOINTS.items()}
    base = _joint(motion, positions, ["Head"])
    top = _joint(motion, positions, ["Head_end"])
    length = np.linalg.norm(top - base, axis=-1, keepdims=True)
    up = (top - base) / np.maximum(length, 1e-9)
    left = out["left_shoulder"] - out["right_shoulder"] + out["left_hip"] - out["right_hip"]
    fwd = np.cross(left, up)
    fwd /= np.maximum(np.linalg.norm(fwd, axis=-1, keepdims=True), 1e-9)
    left = np.cross(up, fwd)
    L = np.maximum(length, 0.12 * np.median(np.linalg.norm(out["left_hip"] - out["left_ankle"], axis=-1)))
    centre = base + 0.5 * L * up
    out["nose"] = centre + L * (0.55 * fwd - 0.1 * up)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        out[f"{side}_eye"] = centre + L * (0.45 * fwd + 0.05 * up + sign * 0.17 * left)
        out[f"{side}_ear"] = centre + L * (0.0 * fwd + sign * 0.4 * left)
    return np.stack([out[n] for n in COCO17], axis=1), centre + 0.55 * L * up


#: Toe joints (the ball of the foot; their child, an end site or Mixamo's ``*Toe_End``, is the toe
#: tip), Mixamo and CMU spellings.
_TOES = ("ToeBase", "Toe")


def _index(motion: BVHMotion, candidates: list[str]) -> int | None:
    return next((motion.names.index(n) for n in candidates if n in motion.names), None)


def feet_from_bvh(motion: BVHMotion, positions: np.ndarray, rotations: np.ndarray, scale: float) -> np.ndarray | None:
    """HALPE_26 feet (T, 6, 3) from z-up positions (T, B, 3) in units of stature and the file's
    global rotations (T, B, 3, 3); ``scale`` turns file units into statures. None without toe joints.

    The foot is the BVH foot (ankle, toe joint, toe tip: the big toe) moved by the mocap's ankle and toe
    rotations, with its toe segments scaled to a FOOT_LENGTH foot. The heel is a fixed point of
    the ankle's segment and the small toe of the toe's, placed in the rest pose (BVH rest poses
    stand with the feet flat and the file's y axis up) as :mod:`mvdhpe.synth.feet` sizes them.
    """
    up = np.array([0.0, 1.0, 0.0])
    feet = {}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        ankle = _index(motion, _BODY_JOINTS[f"{side}_ankle"])
        toe = _index(motion, [f"{side.capitalize()}{name}" for name in _TOES])
        if ankle is None or toe is None:
            return None
        tip = next((j for j, parent in enumerate(motion.parents) if parent == toe), None)  # end site or joint
        to_toe = motion.offsets[toe] * scale
        to_tip = motion.offsets[tip] * scale if tip is not None else np.zeros(3)
        reach = to_toe + to_tip
        sole = reach - up * reach[1]
        sole /= max(np.linalg.norm(sole), 1e-9)
        k = (FOOT_LENGTH - HEEL_BACK) / max(reach @ sole, 1e-9)  # the rest foot is FOOT_LENGTH long
        lateral = sign * np.cross(up, sole)
        heel = -(HEEL_BACK * sole + HEEL_DOWN * up)
        small = k * to_tip + SMALL_TOE_SIDE * lateral - SMALL_TOE_BACK * sole
        base = positions[:, ankle] + to_z_up(rotations[:, ankle] @ (k * to_toe))

        def moved(origin: np.ndarray, joint: int, offset: np.ndarray) -> np.ndarray:
            return origin + to_z_up(rotations[:, joint] @ offset)

        points = [moved(positions[:, ankle], ankle, heel), moved(base, toe, k * to_tip), moved(base, toe, small)]
        feet[side] = np.stack(points, axis=-2)
    return assemble_feet(feet)
