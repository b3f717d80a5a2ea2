"""Scene presets that mirror the MVD-HPE paper's recordings, and camera rigs for them."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..camera import Camera, Intrinsics
from ..errors import InputError
from .procedural import KINECT_COLOR, KINECT_DEPTH, KINECT_DEPTH_TO_COLOR, look_at
from .scene import Box, Room

DESK = (0.55, 0.42, 0.30)
CABINET = (0.40, 0.42, 0.48)
SHELF = (0.60, 0.55, 0.45)


@dataclass(frozen=True)
class Preset:
    """A scene recipe.

    Attributes:
        name: preset name.
        room: room and furniture.
        n_cameras: RGBD cameras around the room (2-8).
        n_people: walking people (for group presets: people in groups).
        mannequin: add a static person-shaped object (detected like a person, not in the GT).
        twins: dress the first two people alike.
        groups: sizes of chatting groups standing in place (empty: everyone walks).
    """

    name: str
    room: Room
    n_cameras: int
    n_people: int
    mannequin: bool = False
    twins: bool = False
    groups: tuple[int, ...] = ()


PRESETS = {
    "office": Preset(
        "office",
        Room(
            6.0,
            5.0,
            2.8,
            (
                Box((-3.0, -2.5, 0), (-1.8, -1.7, 0.75), DESK),
                Box((1.9, -2.5, 0), (3.0, -1.6, 0.75), DESK),
                Box((-3.0, 1.9, 0), (-2.4, 2.5, 1.9), CABINET),
                Box((2.2, 1.5, 0), (3.0, 2.5, 1.1), SHELF),
                Box((-0.4, -0.3, 0), (0.4, 0.3, 0.75), DESK),
            ),
            walk_margin=1.0,
        ),  # fmt: skip
        4,
        4,
    ),
    "garage": Preset(
        "garage",
        Room(8.0, 7.0, 3.0, (Box((-4.0, 2.3, 0), (-1.0, 3.5, 1.4), (0.3, 0.32, 0.36)),), walk_margin=1.6),
        4,
        4,
        mannequin=True,
        twins=True,
    ),
    "classroom": Preset(
        "classroom",
        Room(
            9.0,
            7.0,
            3.0,
            tuple(Box((x, y, 0), (x + 1.2, y + 0.5, 0.75), DESK) for x in (-3.5, 2.3) for y in (-2.0, 0.0, 2.0)),
            walk_margin=1.5,
        ),  # fmt: skip
        6,
        5,
    ),
    "classroom-v2": Preset(
        "classroom-v2",
        Room(
            9.0,
            7.0,
            3.0,
            (Box((-4.5, -3.5, 0), (-3.3, -3.0, 0.75), DESK), Box((3.3, 3.0, 0), (4.5, 3.5, 0.75), DESK)),
            walk_margin=1.5,
        ),  # fmt: skip
        8,
        7,
        groups=(3, 2, 2),
    ),
}

SIZES = {"default": 1.0, "small": 0.25}


def get_preset(name: str, n_cameras: int | None = None, n_people: int | None = None) -> Preset:
    """A preset by name, optionally with another camera or person count."""
    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    preset = PRESETS[name]
    if n_cameras is not None:
        if not 2 <= n_cameras <= 8:
            raise InputError(f"a rig needs 2 to 8 cameras, got {n_cameras}")
        preset = replace(preset, n_cameras=n_cameras)
    if n_people is not None:
        if n_people < 1 or (preset.groups and n_people != sum(preset.groups)):
            raise InputError(f"preset {name} needs {sum(preset.groups) or 'at least 1'} people, got {n_people}")
        preset = replace(preset, n_people=n_people)
    return preset


def scaled(intr: Intrinsics, factor: float) -> Intrinsics:
    """Intrinsics of the same lens for an image resized by ``factor``."""
    K = intr.K.copy()
    K[:2, :2] *= factor
    K[:2, 2] = (K[:2, 2] + 0.5) * factor - 0.5
    return Intrinsics(K, round(intr.width * factor), round(intr.height * factor), intr.dist, intr.fisheye)


#: Mild Brown-Conrady distortion of a wide colour lens (k1 k2 p1 p2 k3).
COLOR_DISTORTION = np.array([0.08, -0.06, 0.0005, -0.0003, 0.01])


def rig(preset: Preset, size: str, rng: np.random.Generator, distortion: bool = False) -> list[Camera]:
    """Kinect-like RGBD cameras near the walls, 1.0-2.5 m high, looking at the walk area."""
    if size not in SIZES:
        raise InputError(f"unknown size {size!r}; choose one of {', '.join(SIZES)}")
    color, depth = scaled(KINECT_COLOR, SIZES[size]), scaled(KINECT_DEPTH, SIZES[size])
    if distortion:
        color = Intrinsics(color.K, color.width, color.height, COLOR_DISTORTION)
    room = preset.room
    cams = []
    for i in range(preset.n_cameras):
        angle = 2 * np.pi * (i + 0.5) / preset.n_cameras + rng.uniform(-0.15, 0.15)
        c = np.array([0.45 * room.width * np.cos(angle), 0.45 * room.depth * np.sin(angle), rng.uniform(1.0, 2.5)])
        target = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), 1.0])
        cams.append(Camera(f"kinect_{i}", color, look_at(c, target), depth, KINECT_DEPTH_TO_COLOR))
    return cams
