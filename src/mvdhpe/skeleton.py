"""Joint sets, converters between them, bones and PCP part tables.

COCO-17 is the canonical joint set. The MVD-HPE paper evaluates 13 of its joints
(COCO-17 without eyes and ears). Converters map arrays of shape (..., J, D) between
COCO-17 and SHELF15, CMU Panoptic coco19, OpenPose BODY_25, BODY_25B and COCO-18, and
HALPE_26 (COCO-17 plus head top, neck, pelvis and three points per foot: the skeleton with
feet that reconstruction carries); a joint the target set has but the source lacks is NaN.
Joints that are not in the source (a neck, a pelvis, Shelf's head top) are linear
combinations of source joints, with fallbacks when the preferred source joints are missing.
Between two sets that are not COCO-17, joints of the same name are copied (a foot stays a foot).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError

COCO17 = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)  # fmt: skip
SHELF15 = (
    "right_ankle", "right_knee", "right_hip", "left_hip", "left_knee", "left_ankle",
    "right_wrist", "right_elbow", "right_shoulder", "left_shoulder", "left_elbow", "left_wrist",
    "neck", "head_top", "pelvis",
)  # fmt: skip
PANOPTIC19 = (
    "neck", "nose", "pelvis", "left_shoulder", "left_elbow", "left_wrist", "left_hip",
    "left_knee", "left_ankle", "right_shoulder", "right_elbow", "right_wrist", "right_hip",
    "right_knee", "right_ankle", "left_eye", "left_ear", "right_eye", "right_ear",
)  # fmt: skip
BODY25 = (
    "nose", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder",
    "left_elbow", "left_wrist", "pelvis", "right_hip", "right_knee", "right_ankle", "left_hip",
    "left_knee", "left_ankle", "right_eye", "left_eye", "right_ear", "left_ear",
    "left_big_toe", "left_small_toe", "left_heel", "right_big_toe", "right_small_toe", "right_heel",
)  # fmt: skip
#: OpenPose BODY_25B (and Pose2Sim's Body25b): COCO-17, upper neck, head top, feet.
BODY25B = (
    *COCO17, "neck", "head_top",
    "left_big_toe", "left_small_toe", "left_heel", "right_big_toe", "right_small_toe", "right_heel",
)  # fmt: skip
#: HALPE_26 (AlphaPose, RTMPose "body with feet", Pose2Sim's default): COCO-17 first, in its order.
HALPE26 = (
    *COCO17, "head_top", "neck", "pelvis",
    "left_big_toe", "right_big_toe", "left_small_toe", "right_small_toe", "left_heel", "right_heel",
)  # fmt: skip
#: The feet, in HALPE_26 order.
FOOT_JOINTS = HALPE26[20:]
OPENPOSE18 = (
    "nose", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder",
    "left_elbow", "left_wrist", "right_hip", "right_knee", "right_ankle", "left_hip",
    "left_knee", "left_ankle", "right_eye", "left_eye", "right_ear", "left_ear",
)  # fmt: skip

JOINT_SETS: dict[str, tuple[str, ...]] = {
    "coco17": COCO17,
    "shelf15": SHELF15,
    "panoptic19": PANOPTIC19,
    "body25": BODY25,
    "body25b": BODY25B,
    "halpe26": HALPE26,
    "openpose18": OPENPOSE18,
}
#: Joint sets whose first 17 joints are COCO-17 in its order.
COCO17_FIRST = ("coco17", "body25b", "halpe26")

#: Indices into COCO-17 of the paper's 13 evaluated joints (no eyes, no ears).
COCO13_INDICES = tuple(i for i, n in enumerate(COCO17) if not n.endswith(("_eye", "_ear")))
#: Indices into HALPE_26 of the paper's 13 joints and the six foot points: the correspondences a
#: calibration takes from detections with feet.
COCO13_FEET_INDICES = COCO13_INDICES + tuple(HALPE26.index(n) for n in FOOT_JOINTS)


def _swap_sides(name: str) -> str:
    return name.replace("left", "RIGHT").replace("right", "left").replace("RIGHT", "right")


#: ``x[..., COCO17_MIRROR, :]`` swaps left and right joints of COCO-17 arrays (a detector's flip).
COCO17_MIRROR = tuple(COCO17.index(_swap_sides(n)) for n in COCO17)


#: :func:`body_chirality` below this: the skeleton is mirrored.
MIRRORED_BELOW = -0.5


def body_chirality(X: np.ndarray) -> np.ndarray:
    """How surely COCO-17 skeletons (..., 17, 3) have their left side on their own left: in [-1, 1].

    The person faces where the nose is, seen from the shoulders' midpoint; up runs from the
    hips' midpoint to the shoulders'; left is ``up x forward``. The result is the smaller cosine
    of that left with the right-to-left shoulder line and with the hip line: near 1 for a
    normal body, near -1 for a mirrored one (any rigid motion keeps it, a mirror image negates
    it), small where the body is turned or bent too much to tell; 0 where a joint is missing.
    """
    X = np.asarray(X, float)
    nose, ls, rs, lh, rh = (X[..., COCO17.index(n), :] for n in
                            ("nose", "left_shoulder", "right_shoulder", "left_hip", "right_hip"))  # fmt: skip
    left = np.cross((ls + rs - lh - rh) / 2, nose - (ls + rs) / 2)

    def cos(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.einsum("...i,...i->...", a, b) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))

    c = np.stack([cos(left, ls - rs), cos(left, lh - rh)])
    c = np.where(np.abs(c[0]) < np.abs(c[1]), c[0], c[1]) * (np.sign(c[0]) == np.sign(c[1]))
    return np.where(np.isfinite(c), c, 0.0)


#: Typical distance in metres from each COCO-17 joint centre to the body surface a camera sees
#: (face keypoints lie on the surface). Depth measures the surface; adding this along the
#: viewing ray moves a depth point toward the joint centre. Rounded adult anthropometry.
SURFACE_TO_JOINT_M = (0.0, 0.0, 0.0, 0.0, 0.0, 0.06, 0.06, 0.04, 0.04, 0.03, 0.03, 0.09, 0.09, 0.05, 0.05, 0.04,
                      0.04)  # fmt: skip

Recipe = dict[str, float]  # joint name -> weight; the joint is the weighted sum

_MID_SHOULDER: Recipe = {"left_shoulder": 0.5, "right_shoulder": 0.5}
_MID_HIP: Recipe = {"left_hip": 0.5, "right_hip": 0.5}


def _head_from_coco() -> tuple[list[Recipe], list[Recipe]]:
    """Shelf's neck (bottom of head) and head top from COCO joints.

    head centre c = mean of the ears (else eyes, else the nose), mid-shoulder m;
    neck = (m + c) / 2, head top = c + (c - neck) = 1.5 c - 0.5 m.
    """
    centres = [("left_ear", "right_ear"), ("left_eye", "right_eye")]
    neck, top = [], []
    for a, b in centres:
        neck.append({"left_shoulder": 0.25, "right_shoulder": 0.25, a: 0.25, b: 0.25})
        top.append({"left_shoulder": -0.25, "right_shoulder": -0.25, a: 0.75, b: 0.75})
    neck.append({"left_shoulder": 0.25, "right_shoulder": 0.25, "nose": 0.5})
    top.append({"left_shoulder": -0.25, "right_shoulder": -0.25, "nose": 1.5})
    return neck, top


def _from_coco_recipes() -> dict[str, dict[str, list[Recipe]]]:
    neck, top = _head_from_coco()
    virtual = {"neck": [_MID_SHOULDER], "pelvis": [_MID_HIP]}
    shelf = {**virtual, "neck": neck, "head_top": top}
    wide = {**virtual, "head_top": top}
    return {
        "shelf15": shelf,
        "panoptic19": virtual,
        "body25": virtual,
        "openpose18": virtual,
        "body25b": wide,
        "halpe26": wide,
    }


_FROM_COCO = _from_coco_recipes()


def _recipes(src: str, dst: str) -> list[list[Recipe]]:
    """Per target joint, the alternatives (tried in order) in source joint names."""
    src_names, dst_names = joint_set(src), joint_set(dst)
    special = _FROM_COCO.get(dst, {}) if src == "coco17" else {}
    out = []
    for name in dst_names:
        if name in special:
            out.append(special[name])
        elif name in src_names:
            out.append([{name: 1.0}])
        else:
            out.append([])
    return out


def joint_set(name: str) -> tuple[str, ...]:
    """Joint names of a set ("coco17", "shelf15", "panoptic19", "body25", "body25b", "halpe26", "openpose18")."""
    try:
        return JOINT_SETS[name]
    except KeyError:
        raise InputError(f"unknown joint set {name!r}; known: {', '.join(JOINT_SETS)}") from None


def joint_names(joints) -> list[str]:
    """Names of joint indices (J,) into HALPE_26, which COCO-17 indices are too (it comes first)."""
    return [HALPE26[int(j)] for j in joints]


def mirror_indices(name: str) -> tuple[int, ...]:
    """``x[..., mirror_indices(name), :]`` swaps the left and right joints of arrays of joint set ``name``."""
    names = joint_set(name)
    return tuple(names.index(_swap_sides(n)) for n in names)


def combine(x: np.ndarray, names: tuple[str, ...], recipes: list[list[Recipe]]) -> np.ndarray:
    """Evaluate joint recipes on (..., J, D) arrays -> (..., len(recipes), D).

    A recipe whose source joints are not all finite is skipped for the next alternative;
    NaN when none applies.
    """
    index = {n: i for i, n in enumerate(names)}
    out = np.full(x.shape[:-2] + (len(recipes), x.shape[-1]), np.nan)
    for j, alternatives in enumerate(recipes):
        for recipe in alternatives:
            idx = [index[n] for n in recipe]
            val = np.tensordot(x[..., idx, :], np.array(list(recipe.values())), axes=([-2], [0]))
            todo = np.isnan(out[..., j, :]).any(axis=-1)
            out[..., j, :] = np.where(todo[..., None], val, out[..., j, :])
    return out


def convert(x: np.ndarray, src: str, dst: str) -> np.ndarray:
    """Convert joints (..., J_src, D) of set ``src`` to (..., J_dst, D) of set ``dst``.

    Conversions between two non-COCO sets go through COCO-17, except that joints of the same
    name are copied (BODY_25's feet become HALPE_26's). Extra channels (for instance a
    confidence in the last column) are combined with the same weights.
    """
    arr = np.asarray(x, dtype=np.float64)
    src_names = joint_set(src)
    joint_set(dst)
    if arr.ndim < 2 or arr.shape[-2] != len(src_names):
        raise InputError(f"{src} joints must be (..., {len(src_names)}, D), got {arr.shape}")
    if src == dst:
        return arr.copy()
    if src != "coco17" and dst != "coco17":
        out = convert(convert(arr, src, "coco17"), "coco17", dst)
        shared = [(i, src_names.index(n)) for i, n in enumerate(joint_set(dst)) if n in src_names]
        found = np.isfinite(arr[..., [j for _, j in shared], :]).all(axis=-1, keepdims=True)
        out[..., [i for i, _ in shared], :] = np.where(found, arr[..., [j for _, j in shared], :],
                                                       out[..., [i for i, _ in shared], :])  # fmt: skip
        return out
    return combine(arr, src_names, _recipes(src, dst))


def richest_skeleton(skeleton: str) -> str:
    """The joint set reconstruction carries for detections of ``skeleton``: HALPE_26 for a set
    with feet, else COCO-17."""
    return "halpe26" if set(FOOT_JOINTS) <= set(joint_set(skeleton)) else "coco17"


#: The eight limb segments (name, joint a, joint b), shared by bone tables and PCP.
LIMBS = (
    ("left_upper_arm", "left_shoulder", "left_elbow"),
    ("right_upper_arm", "right_shoulder", "right_elbow"),
    ("left_lower_arm", "left_elbow", "left_wrist"),
    ("right_lower_arm", "right_elbow", "right_wrist"),
    ("left_upper_leg", "left_hip", "left_knee"),
    ("right_upper_leg", "right_hip", "right_knee"),
    ("left_lower_leg", "left_knee", "left_ankle"),
    ("right_lower_leg", "right_knee", "right_ankle"),
)
#: Bones of COCO-17 used by body priors: (name, joint a, joint b).
COCO17_BONES = LIMBS + (
    ("left_flank", "left_shoulder", "left_hip"),
    ("right_flank", "right_shoulder", "right_hip"),
    ("shoulders", "left_shoulder", "right_shoulder"),
    ("hips", "left_hip", "right_hip"),
)
#: (B, 2) the joint indices (into COCO17) of each bone of :data:`COCO17_BONES`.
COCO17_BONE_ENDS = np.array([(COCO17.index(a), COCO17.index(b)) for _, a, b in COCO17_BONES])
#: Shoulder and hip widths over the torso length (shoulders' to hips' midpoint): medians of
#: CMU Panoptic people 0.74 and 0.52, of the simulated bodies 0.90 and 0.35.
TYPICAL_WIDTHS = (0.75, 0.45)
#: Typical length of each kind of bone of :data:`COCO17_BONES` over the flank (shoulder to hip of
#: one side), for a bone a recording never measures well: medians of CMU Panoptic people (upper /
#: lower arm 0.62 / 0.52, thigh / shank 0.92 / 0.90) and of the simulated bodies (0.57-0.65 /
#: 0.44-0.49, 0.82-0.98 / 0.82-0.98), rounded between them; the widths as :data:`TYPICAL_WIDTHS`.
TYPICAL_BONE_SHARES = {"upper_arm": 0.62, "lower_arm": 0.50, "upper_leg": 0.90, "lower_leg": 0.90, "flank": 1.0,
                       "shoulders": TYPICAL_WIDTHS[0], "hips": TYPICAL_WIDTHS[1]}  # fmt: skip
#: Left/right bone pairs that should have equal length.
COCO17_SYMMETRIC_BONES = tuple((b[0], b[0].replace("left", "right")) for b in COCO17_BONES if b[0].startswith("left"))


def bone_lengths(x: np.ndarray) -> np.ndarray:
    """COCO-17 joints (..., 17, 3) -> (..., len(COCO17_BONES)) bone lengths."""
    idx = {n: i for i, n in enumerate(COCO17)}
    a = np.array([idx[b[1]] for b in COCO17_BONES])
    b = np.array([idx[b[2]] for b in COCO17_BONES])
    return np.linalg.norm(x[..., a, :] - x[..., b, :], axis=-1)


@dataclass(frozen=True)
class PCPProtocol:
    """Body parts scored by PCP: each part is a segment between two (possibly virtual) joints.

    Attributes:
        name: protocol name.
        skeleton: the joint set the poses must be in.
        parts: (part name, endpoint recipe, endpoint recipe) per part.
    """

    name: str
    skeleton: str
    parts: tuple[tuple[str, Recipe, Recipe], ...]

    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(p[0] for p in self.parts)

    def endpoints(self, x: np.ndarray) -> np.ndarray:
        """Joints (..., J, 3) -> part endpoints (..., P, 2, 3)."""
        recipes = [[r] for _, a, b in self.parts for r in (a, b)]
        ends = combine(np.asarray(x, dtype=np.float64), joint_set(self.skeleton), recipes)
        return ends.reshape(ends.shape[:-2] + (len(self.parts), 2, 3))


def _limbs(pairs: list[tuple[str, str, str]]) -> tuple[tuple[str, Recipe, Recipe], ...]:
    return tuple((name, {a: 1.0}, {b: 1.0}) for name, a, b in pairs)


#: Shelf / Campus protocol: ten parts of SHELF15 (Belagiannis et al. 2014).
SHELF_PCP = PCPProtocol(
    "shelf10",
    "shelf15",
    _limbs([*LIMBS, ("head", "neck", "head_top"), ("torso", "neck", "pelvis")]),
)

#: The paper's protocol on its 13 COCO joints: eight limb segments, torso
#: (mid-shoulder to mid-hip) and head (nose to mid-shoulder).
COCO13_PCP = PCPProtocol(
    "coco13",
    "coco17",
    _limbs(list(LIMBS)) + (("head", {"nose": 1.0}, _MID_SHOULDER), ("torso", _MID_SHOULDER, _MID_HIP)),
)

PCP_PROTOCOLS = {p.name: p for p in (SHELF_PCP, COCO13_PCP)}
