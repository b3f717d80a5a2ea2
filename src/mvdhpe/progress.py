"""Progress bars over frames and images (tqdm), shown only when the command line asks for them."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")
_enabled = False


def enable_progress(on: bool) -> None:
    """Show bars (the CLI turns them on for a terminal unless ``--quiet``; the library default is off)."""
    global _enabled
    _enabled = on


def progress(items: Iterable[T], desc: str, total: int | None = None) -> Iterator[T]:
    """``items``, with a bar on stderr named ``desc`` when bars are on."""
    if not _enabled:
        yield from items
        return
    from tqdm import tqdm

    yield from tqdm(items, desc=f"{desc:13s}", total=total, leave=False)
