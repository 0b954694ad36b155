"""Guides per clump, by stage: selection (:mod:`~warp_clumps.select`), generation
(:mod:`~warp_clumps.generate`), width and radius (:mod:`~warp_clumps.width`), re-exported here;
and the clump colours."""

from __future__ import annotations

import functools

import numpy as np

from .generate import GeneratedGuides, generate_guides
from .select import SelectedGuides, select_guides, selected_guides
from .width import ClumpWidths, measure_widths

__all__ = ["select_guides", "selected_guides", "SelectedGuides", "generate_guides", "GeneratedGuides",
           "measure_widths", "ClumpWidths", "clump_colors"]


def clump_colors(clump_count: int) -> np.ndarray:
    """float32 ``[K, 3]`` RGB in [0, 1]: hues spread by the golden ratio over a hashed clump order,
    so neighbouring ids (which are usually neighbouring clumps) get unlike colours."""
    return _clump_colors(int(clump_count)).copy()


@functools.lru_cache(maxsize=16)
def _clump_colors(clump_count: int) -> np.ndarray:
    """:func:`clump_colors`, kept by count (a warm call of a small groom spent a tenth of its host
    time making them)."""
    k = np.arange(clump_count, dtype=np.uint64)
    mixed = (k * np.uint64(0x9E3779B1)) % np.uint64(2**32)
    hue = (k.astype(np.float64) * 0.6180339887498949) % 1.0
    saturation = 0.55 + 0.35 * ((mixed >> np.uint64(8)) % np.uint64(3)).astype(np.float64) / 2.0
    value = 0.95 - 0.2 * ((mixed >> np.uint64(12)) % np.uint64(2)).astype(np.float64)
    h6 = hue * 6.0
    i = np.floor(h6).astype(np.int64) % 6
    f = h6 - np.floor(h6)
    p = value * (1 - saturation)
    q = value * (1 - saturation * f)
    t = value * (1 - saturation * (1 - f))
    table = np.stack([
        np.stack([value, t, p], 1), np.stack([q, value, p], 1), np.stack([p, value, t], 1),
        np.stack([p, q, value], 1), np.stack([t, p, value], 1), np.stack([value, p, q], 1),
    ])
    return table[i, np.arange(clump_count)].astype(np.float32)
