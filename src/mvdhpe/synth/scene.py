"""What a simulated scene holds: a furnished room and people with body shape and clothing.

A person's body surface is a set of primitives around the COCO-17 skeleton: capsules for
limbs, neck, shoulders, pelvis and feet, spheres for hands and ellipsoids for the torso and
head. Each primitive has a part label that picks its clothing colour.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..skeleton import COCO17

J = {n: i for i, n in enumerate(COCO17)}

# part labels
HEAD, TORSO, NECK, UPPER_ARM, FOREARM, HAND, PELVIS, THIGH, SHANK, FOOT = range(10)
PART_NAMES = ("head", "torso", "neck", "upper_arm", "forearm", "hand", "pelvis", "thigh", "shank", "foot")


@dataclass(frozen=True)
class Box:
    """An axis-aligned piece of furniture: corners lo (3,) and hi (3,) in metres, RGB colour 0-1."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    color: tuple[float, float, float]


@dataclass(frozen=True)
class Room:
    """A box-shaped room centred on the origin, floor at z = 0.

    Attributes:
        width, depth, height: extent along x, y and z in metres.
        furniture: boxes standing in the room.
        walk_margin: distance people keep from the walls.
    """

    width: float
    depth: float
    height: float = 2.8
    furniture: tuple[Box, ...] = ()
    walk_margin: float = 1.2

    def obstacles(self, clearance: float = 0.35) -> list[tuple[np.ndarray, np.ndarray]]:
        """Floor rectangles (lo (2,), hi (2,)) of the furniture, grown by ``clearance``."""
        return [(np.array(b.lo[:2]) - clearance, np.array(b.hi[:2]) + clearance) for b in self.furniture]

    @property
    def walk_area(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1) where pelvis paths may go."""
        m = self.walk_margin
        return (-self.width / 2 + m, self.width / 2 - m, -self.depth / 2 + m, self.depth / 2 - m)


@dataclass(frozen=True)
class Appearance:
    """Body shape and clothing of one person.

    Attributes:
        height: stature in metres; girth: radius scale (1 = average build).
        skin, hair, shirt, trousers, shoes: RGB colours in [0, 1].
        stripes: stripe period on the shirt in metres (0 = plain).
        long_sleeves: whether the shirt covers the forearms.
    """

    height: float
    girth: float
    skin: tuple[float, float, float]
    hair: tuple[float, float, float]
    shirt: tuple[float, float, float]
    trousers: tuple[float, float, float]
    shoes: tuple[float, float, float] = (0.1, 0.1, 0.1)
    stripes: float = 0.0
    long_sleeves: bool = True

    def part_color(self, part: int) -> tuple[float, float, float]:
        """Base colour of a body part (the head's hair is chosen per pixel)."""
        if part in (TORSO, UPPER_ARM) or (part == FOREARM and self.long_sleeves):
            return self.shirt
        if part in (PELVIS, THIGH, SHANK):
            return self.trousers
        if part == FOOT:
            return self.shoes
        return self.skin


SKIN_TONES = ((0.96, 0.80, 0.69), (0.87, 0.67, 0.53), (0.71, 0.51, 0.37), (0.45, 0.31, 0.22), (0.30, 0.20, 0.14))
HAIR = ((0.08, 0.06, 0.05), (0.30, 0.20, 0.10), (0.60, 0.45, 0.25), (0.55, 0.55, 0.55), (0.15, 0.10, 0.08))
CLOTHES = (
    (0.75, 0.10, 0.10), (0.10, 0.30, 0.70), (0.15, 0.55, 0.20), (0.90, 0.80, 0.20), (0.90, 0.90, 0.90),
    (0.05, 0.05, 0.06), (0.50, 0.25, 0.55), (0.95, 0.50, 0.10), (0.35, 0.35, 0.40), (0.20, 0.60, 0.65),
)  # fmt: skip
TROUSERS = ((0.10, 0.12, 0.25), (0.04, 0.04, 0.04), (0.45, 0.38, 0.28), (0.30, 0.30, 0.32), (0.20, 0.25, 0.45))


def random_appearance(rng: np.random.Generator, height: float | None = None) -> Appearance:
    """A person of stature 1.50-1.95 m with random build and clothing (some very dark)."""
    pick = lambda table: tuple(table[int(rng.integers(len(table)))])  # noqa: E731
    return Appearance(
        height=float(height if height is not None else rng.uniform(1.50, 1.95)),
        girth=float(rng.uniform(0.85, 1.2)),
        skin=pick(SKIN_TONES),
        hair=pick(HAIR),
        shirt=pick(CLOTHES),
        trousers=pick(TROUSERS),
        stripes=float(rng.choice([0.0, 0.0, 0.08, 0.12])),
        long_sleeves=bool(rng.random() < 0.6),
    )


#: Distance from joint centre to the body surface, as a fraction of stature (average build).
JOINT_RADIUS = np.array([0.035, 0.04, 0.04, 0.05, 0.05, 0.033, 0.033, 0.025, 0.025, 0.022, 0.022,
                         0.05, 0.05, 0.035, 0.035, 0.031, 0.031])  # fmt: skip


#: The same for HALPE_26's head top, neck, pelvis and feet (toe and heel points lie on the shoe).
EXTRA_RADIUS = np.array([0.0, 0.03, 0.06, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01])


def joint_radii(look: Appearance, skeleton: str = "coco17") -> np.ndarray:
    """(J,) metres from each joint centre to the body surface around it (J = 17 or HALPE_26's 26)."""
    radius = JOINT_RADIUS if skeleton == "coco17" else np.concatenate([JOINT_RADIUS, EXTRA_RADIUS])
    return radius * look.height * look.girth


@dataclass
class Primitives:
    """Body surfaces of all people in one frame.

    Capsules: segment ends ``a``, ``b`` (C, 3) and ``radius`` (C,). Ellipsoids: ``centre``
    (E, 3), ``axes`` (E, 3, 3) with the semi-axis directions as rows, ``radii`` (E, 3).
    ``*_person`` and ``*_part`` label each primitive.
    """

    a: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    b: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    radius: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cap_person: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    cap_part: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    centre: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    axes: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    radii: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ell_person: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    ell_part: np.ndarray = field(default_factory=lambda: np.zeros(0, int))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def _body_frame(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward, left and up unit vectors (3,) of a COCO-17 pose (17, 3)."""
    left = _unit(x[J["left_shoulder"]] - x[J["right_shoulder"]] + x[J["left_hip"]] - x[J["right_hip"]])
    up = _unit((x[J["left_shoulder"]] + x[J["right_shoulder"]] - x[J["left_hip"]] - x[J["right_hip"]]) / 2)
    fwd = _unit(np.cross(left, up))
    return fwd, _unit(np.cross(up, fwd)), up


#: Capsule radii as fractions of stature (Drillis & Contini proportions, average build).
_CAPSULES = (
    ("left_shoulder", "left_elbow", 0.027, UPPER_ARM), ("right_shoulder", "right_elbow", 0.027, UPPER_ARM),
    ("left_elbow", "left_wrist", 0.022, FOREARM), ("right_elbow", "right_wrist", 0.022, FOREARM),
    ("left_hip", "left_knee", 0.043, THIGH), ("right_hip", "right_knee", 0.043, THIGH),
    ("left_knee", "left_ankle", 0.031, SHANK), ("right_knee", "right_ankle", 0.031, SHANK),
    ("left_hip", "right_hip", 0.055, PELVIS), ("left_shoulder", "right_shoulder", 0.033, TORSO),
)  # fmt: skip


def body_primitives(poses: np.ndarray, looks: list[Appearance]) -> Primitives:
    """Primitives of K people (K, 17, 3) with their appearances."""
    caps = {k: [] for k in ("a", "b", "radius", "cap_person", "cap_part")}
    ells = {k: [] for k in ("centre", "axes", "radii", "ell_person", "ell_part")}

    def cap(a, b, r, person, part):
        for key, val in zip(caps, (a, b, r, person, part), strict=True):
            caps[key].append(val)

    def ell(c, ax, r, person, part):
        for key, val in zip(ells, (c, ax, r, person, part), strict=True):
            ells[key].append(val)

    for k, (x, look) in enumerate(zip(poses, looks, strict=True)):
        if not np.isfinite(x).all():
            continue
        h, g = look.height, look.girth
        for ja, jb, r, part in _CAPSULES:
            cap(x[J[ja]], x[J[jb]], r * h * g, k, part)
        fwd, left, up = _body_frame(x)
        sho = (x[J["left_shoulder"]] + x[J["right_shoulder"]]) / 2
        hip = (x[J["left_hip"]] + x[J["right_hip"]]) / 2
        torso_up = _unit(sho - hip)
        torso_fwd = _unit(np.cross(left, torso_up))
        half_len = np.linalg.norm(sho - hip) / 2
        width = np.linalg.norm(x[J["left_shoulder"]] - x[J["right_shoulder"]]) / 2
        ell((sho + hip) / 2 + 0.02 * h * torso_up, np.stack([torso_fwd, np.cross(torso_up, torso_fwd), torso_up]),
            np.array([0.065 * h * g, 0.9 * width + 0.01, half_len + 0.03 * h]), k, TORSO)  # fmt: skip
        ears = (x[J["left_ear"]] + x[J["right_ear"]]) / 2
        head_up = _unit(ears - sho)
        head_fwd = _unit(np.cross(_unit(x[J["left_ear"]] - x[J["right_ear"]]), head_up))
        head_c = ears + 0.02 * h * head_up
        ell(head_c, np.stack([head_fwd, np.cross(head_up, head_fwd), head_up]),
            np.array([0.058, 0.05, 0.07]) * h, k, HEAD)  # fmt: skip
        cap(sho, head_c - 0.05 * h * head_up, 0.03 * h * g, k, NECK)
        for side in ("left", "right"):
            wrist, elbow = x[J[f"{side}_wrist"]], x[J[f"{side}_elbow"]]
            hand = wrist + 0.04 * h * _unit(wrist - elbow)
            cap(hand, hand, 0.025 * h, k, HAND)
            ankle = x[J[f"{side}_ankle"]]
            toe = ankle + 0.11 * h * fwd - np.array([0.0, 0.0, 0.7 * max(ankle[2] - 0.03, 0.0)])
            cap(ankle - 0.02 * h * fwd, toe, 0.025 * h, k, FOOT)
    out = Primitives()
    for key, vals in {**caps, **ells}.items():
        if vals:
            setattr(out, key, np.array(vals))
    return out
