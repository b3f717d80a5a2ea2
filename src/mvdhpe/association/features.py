"""Descriptor vectors made of weighted blocks, and the distance between them.

A descriptor is a vector (D,) split into blocks (a body part's colour, a body length, a
histogram), with a weight (B,) per block that says how much of it was seen (0: not seen).
Two descriptors are compared block by block over the blocks both have seen; the block
distances are averaged with the smaller of the two weights. Cluster centres are
weighted means of their members, block by block (equation 2 of the MVD-HPE paper).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..errors import InputError


@dataclass(frozen=True)
class Block:
    """One block of a descriptor.

    Attributes:
        name: what it describes.
        start, stop: its slice of the vector.
        kind: "euclidean" (distance / scale), "absolute" (|a - b| / scale, for lengths) or
            "hellinger" (histograms).
        scale: the distance that counts as 1.
        importance: relative weight of the block in the average.
    """

    name: str
    start: int
    stop: int
    kind: str
    scale: float = 1.0
    importance: float = 1.0


@dataclass(frozen=True)
class Layout:
    """The blocks of a descriptor type."""

    blocks: tuple[Block, ...]

    @property
    def size(self) -> int:
        return self.blocks[-1].stop if self.blocks else 0


@dataclass
class Features:
    """Descriptors of N detections.

    Attributes:
        layout: block layout.
        values: (N, D) vectors.
        weights: (N, B) per-block visibility in [0, 1].
    """

    layout: Layout
    values: np.ndarray
    weights: np.ndarray

    def __post_init__(self) -> None:
        self.values = np.asarray(self.values, dtype=np.float64).reshape(-1, self.layout.size)
        self.weights = np.asarray(self.weights, dtype=np.float64).reshape(-1, len(self.layout.blocks))
        if len(self.values) != len(self.weights):
            raise InputError(f"{len(self.values)} descriptor vectors but {len(self.weights)} weight rows")

    def __len__(self) -> int:
        return len(self.values)

    def take(self, index) -> Features:
        return Features(self.layout, self.values[index], self.weights[index])

    @classmethod
    def concat(cls, parts: list[Features], layout: Layout) -> Features:
        if not parts:
            return cls(layout, np.zeros((0, layout.size)), np.zeros((0, len(layout.blocks))))
        return cls(layout, np.concatenate([p.values for p in parts]), np.concatenate([p.weights for p in parts]))


def _group_distance(kind: str, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(Na, G, d) and (Nb, G, d) values of G blocks of one kind -> (Na, Nb, G) unscaled distances."""
    if kind == "hellinger":
        bc = np.einsum("igk,jgk->ijg", np.sqrt(np.clip(a, 0, None)), np.sqrt(np.clip(b, 0, None)))
        return np.sqrt(np.clip(1.0 - bc, 0.0, 1.0))
    if kind == "absolute":
        return np.abs(a[:, None, :, 0] - b[None, :, :, 0])
    diff = a[:, None] - b[None, :]
    return np.sqrt(np.einsum("ijgk,ijgk->ijg", diff, diff))


@functools.lru_cache(maxsize=16)
def _groups(layout: Layout):
    """Blocks grouped by (kind, width): (kind, block indices, column index (G, d), scales, importances)."""
    groups: dict[tuple[str, int], list[int]] = {}
    for k, block in enumerate(layout.blocks):
        groups.setdefault((block.kind, block.stop - block.start), []).append(k)
    out = []
    for (kind, _), ks in groups.items():
        cols = np.array([np.arange(layout.blocks[k].start, layout.blocks[k].stop) for k in ks])
        scale = np.array([layout.blocks[k].scale for k in ks])
        importance = np.array([layout.blocks[k].importance for k in ks])
        out.append((kind, np.array(ks), cols, scale, importance))
    return out


def distance_matrix(fa: Features, fb: Features, clip: float = 3.0) -> np.ndarray:
    """(Na, Nb) descriptor distances; ``inf`` where no block was seen by both."""
    total = np.zeros((len(fa), len(fb)))
    weight = np.zeros((len(fa), len(fb)))
    for kind, ks, cols, scale, importance in _groups(fa.layout):
        w = np.minimum(fa.weights[:, None, ks], fb.weights[None, :, ks]) * importance  # (Na, Nb, G)
        d = np.minimum(_group_distance(kind, fa.values[:, cols], fb.values[:, cols]) / scale, clip)
        total += np.einsum("ijg,ijg->ij", w, d)
        weight += w.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(weight > 0, total / np.maximum(weight, 1e-12), np.inf)


@functools.lru_cache(maxsize=16)
def _block_of(layout: Layout) -> np.ndarray:
    """(D,) block index of every vector entry."""
    return np.concatenate([np.full(b.stop - b.start, k) for k, b in enumerate(layout.blocks)])


def weighted_centres(features: Features, labels: np.ndarray, n_clusters: int) -> Features:
    """Per cluster the block-wise weighted mean of its members (clusters without members: weight 0)."""
    layout = features.layout
    member = (labels[None, :] == np.arange(n_clusters)[:, None]).astype(np.float64)  # (K, N)
    wd = features.weights[:, _block_of(layout)]  # (N, D)
    num, den = member @ (wd * features.values), member @ wd
    values = np.where(den > 0, num / np.maximum(den, 1e-12), 0.0)
    weights = (
        (member[:, :, None] * features.weights[None]).max(axis=1)
        if len(features)
        else np.zeros((n_clusters, len(layout.blocks)))
    )
    return Features(layout, values, weights)
