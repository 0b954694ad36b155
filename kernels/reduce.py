"""Per-clump minima and maxima from many threads: each thread reads the value held before its
atomic, and skips the atomic when it cannot change it (maxima only grow, minima only fall, so the
result is the atomics' in any order). Thousands of a large clump's curves contending for one
address made float atomics, a compare-and-swap loop on CUDA, the cost of their launches."""

from typing import Any

import warp as wp


@wp.func
def keep_max(values: wp.array(dtype=Any), k: int, value: Any):
    """``values[k] = max(values[k], value)``, atomically, where it can change it."""
    if value > values[k]:
        wp.atomic_max(values, k, value)


@wp.func
def keep_min(values: wp.array(dtype=Any), k: int, value: Any):
    """``values[k] = min(values[k], value)``, atomically, where it can change it."""
    if value < values[k]:
        wp.atomic_min(values, k, value)
