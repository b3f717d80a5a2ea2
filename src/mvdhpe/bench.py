"""``mvdhpe bench``: benchmarks that print figures (not unit tests)."""

from __future__ import annotations

import tempfile
from pathlib import Path

from .association.session import METHODS, associate, score
from .io.session import load_session
from .synth.generate import synthesize
from .synth.presets import get_preset


def bench_association(
    preset: str = "office",
    frames: int = 200,
    size: str = "default",
    seed: int = 0,
    mocap: str | None = None,
    session: str | None = None,
) -> dict:
    """Association scores of the 3D descriptor (top-level keys) and the RGB baseline (``rgb.*``).

    Simulates ``preset`` into a temporary folder unless an existing ``session`` is given.
    """
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(session) if session else Path(tmp) / preset
        if not session:
            synthesize(get_preset(preset), root, frames, seed, size=size, mocap=mocap)
        s = load_session(root)
        out: dict = {"preset": preset if not session else str(root), "frames": len(s.frames), "cameras": len(s.cameras)}
        for method in METHODS:
            scores = score(s, associate(s, method, seed=seed))
            prefix = "" if method == "3d" else f"{method}."
            out.update({prefix + k: v for k, v in scores.items()})
    return out
