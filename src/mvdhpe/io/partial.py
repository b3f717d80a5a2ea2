"""Finished chunks of a stage that works through a recording in parts, kept so that an interrupted
run resumes from the last finished chunk instead of from the start.

A stage keeps chunk ``i`` in ``folder/chunk_<i>.<suffix>``, each file written atomically (so one
that exists is whole). The folder is named by the digest of everything the stage reads (see
:mod:`mvdhpe.pipeline`): chunks of other inputs are never read back.
"""

from __future__ import annotations

from pathlib import Path

from .atomic import remove


class PartialResults:
    """The chunk files of one stage run (a folder; made when the first chunk is written)."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def path(self, index: int, suffix: str) -> Path:
        """Where chunk ``index`` is (or will be) kept; ``suffix`` e.g. ``".json"``."""
        return self.folder / f"chunk_{index:05d}{suffix}"

    def done(self, index: int, suffix: str) -> bool:
        """Whether chunk ``index`` was finished by an earlier (interrupted) run."""
        return self.path(index, suffix).is_file()

    def finished(self, suffix: str) -> int:
        """How many chunks from the first on are finished (the resume point)."""
        n = 0
        while self.done(n, suffix):
            n += 1
        return n

    def clear(self) -> None:
        """Remove every chunk."""
        remove(self.folder)


def chunk_spans(count: int, size: int) -> list[slice]:
    """``range(count)`` in consecutive slices of ``size`` items (the last one shorter)."""
    return [slice(start, min(start + size, count)) for start in range(0, count, max(1, size))]
