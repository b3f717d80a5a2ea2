"""A minimal EBML (Matroska) element walker: just enough to see whether a recording is complete.

PyAV demuxes the frames; what it does not say is whether the file ends early. Matroska
elements carry their own sizes, so walking the Segment's top-level elements (seeking past
each, reading nothing else) shows an element that runs past the end of the file.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from ..errors import DataError

EBML_HEADER = 0x1A45DFA3
SEGMENT = 0x18538067
CLUSTER = 0x1F43B675
NAMES = {
    0x114D9B74: "SeekHead",
    0x1549A966: "Info",
    0x1654AE6B: "Tracks",
    CLUSTER: "Cluster",
    0x1C53BB6B: "Cues",
    0x1941A469: "Attachments",
    0x1254C367: "Tags",
    0x1043A770: "Chapters",
    0xEC: "Void",
}


@dataclass(frozen=True)
class Element:
    """One EBML element: ``id``, where it starts (``offset``), where its data starts, and its data size
    (None when the writer left it unknown)."""

    id: int
    offset: int
    data_offset: int
    size: int | None

    @property
    def end(self) -> int | None:
        return None if self.size is None else self.data_offset + self.size

    @property
    def name(self) -> str:
        return NAMES.get(self.id, f"0x{self.id:X}")


def _vint(f: BinaryIO, keep_marker: bool) -> tuple[int, int] | None:
    """(value, length in bytes) of the variable-length integer at the file position; None at the end."""
    first = f.read(1)
    if not first:
        return None
    b = first[0]
    length = next((i + 1 for i in range(8) if b & (0x80 >> i)), 0)
    if length == 0:
        raise ValueError("invalid EBML length byte 0x00")
    rest = f.read(length - 1)
    if len(rest) < length - 1:
        return None
    value = b if keep_marker else b & (0xFF >> length)
    for c in rest:
        value = (value << 8) | c
    return value, length


def read_element(f: BinaryIO) -> Element | None:
    """The element header at the file position (the file is left at its data); None at the end of the file."""
    offset = f.tell()
    eid = _vint(f, keep_marker=True)
    size = _vint(f, keep_marker=False) if eid else None
    if eid is None or size is None:
        return None
    unknown = size[0] == (1 << (7 * size[1])) - 1
    return Element(eid[0], offset, f.tell(), None if unknown else size[0])


def children(f: BinaryIO, start: int, end: int) -> Iterator[Element]:
    """The elements between byte ``start`` and ``end`` (one level; stops at an element of unknown size)."""
    pos = start
    while pos < end:
        f.seek(pos)
        el = read_element(f)
        if el is None:
            return
        yield el
        if el.end is None:
            return
        pos = el.end


def truncation(path: str | Path) -> str | None:
    """What is cut off when the Matroska file at ``path`` ends early (None when it is complete).

    Raises:
        DataError: the file is not EBML / Matroska at all.
    """
    path = Path(path)
    size = path.stat().st_size
    with path.open("rb") as f:
        try:
            head = read_element(f)
            if head is None or head.id != EBML_HEADER or head.end is None:
                raise DataError(f"{path} is not a Matroska (.mkv) file")
            f.seek(head.end)
            segment = read_element(f)
            if segment is None or segment.id != SEGMENT:
                raise DataError(f"{path} is not a Matroska (.mkv) file: no Segment after the EBML header")
            last = None
            for last in children(f, segment.data_offset, segment.end or size):
                if last.end is not None and last.end > size:
                    return f"its last {last.name} (at byte {last.offset}) is cut off at byte {size} of {last.end}"
        except ValueError as exc:
            raise DataError(f"{path} is not valid Matroska: {exc}") from None
    if segment.end is not None and segment.end > size:
        return f"it ends at byte {size} but its Segment says {segment.end}"
    return None
