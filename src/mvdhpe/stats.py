"""Small robust statistics shared by the geometric steps."""

from __future__ import annotations

import numpy as np


def masked_median(values: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Median over the last axis of ``values`` (..., N) where ``ok`` (..., N), and how many (...).

    Where nothing is ok the median is inf. (A sort: many times faster than ``np.nanmedian``
    on short rows.)
    """
    n = ok.sum(axis=-1, keepdims=True)
    srt = np.sort(np.where(ok, values, np.inf), axis=-1)  # usable values first
    both = np.take_along_axis(srt, np.maximum(np.concatenate([(n - 1) // 2, n // 2], axis=-1), 0), axis=-1)
    return (both[..., 0] + both[..., 1]) / 2, n[..., 0]


def nanmedian(values: np.ndarray, axis: int) -> np.ndarray:
    """``np.nanmedian(values, axis)`` (NaN where a row has no number) by :func:`masked_median`."""
    v = np.moveaxis(np.asarray(values, float), axis, -1)
    med, n = masked_median(v, np.isfinite(v))
    return np.where(n > 0, med, np.nan)
