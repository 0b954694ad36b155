"""Clustering quality: adjusted Rand index and clump distortion."""

from __future__ import annotations

import numpy as np

__all__ = ["adjusted_rand_index"]


def _pairs(counts: np.ndarray) -> float:
    counts = counts.astype(np.float64)
    return float((counts * (counts - 1) / 2).sum())


def adjusted_rand_index(truth: np.ndarray, predicted: np.ndarray) -> float:
    """Adjusted Rand index of two labelings of the same items (1 = identical partitions)."""
    truth = np.asarray(truth)
    predicted = np.asarray(predicted)
    n = truth.size
    if n != predicted.size:
        raise ValueError("labelings differ in length")
    _, t = np.unique(truth, return_inverse=True)
    _, p = np.unique(predicted, return_inverse=True)
    joint = t.astype(np.int64) * (p.max() + 1) + p
    sum_joint = _pairs(np.unique(joint, return_counts=True)[1])
    sum_t = _pairs(np.bincount(t))
    sum_p = _pairs(np.bincount(p))
    total = n * (n - 1) / 2
    expected = sum_t * sum_p / total if total else 0.0
    maximum = (sum_t + sum_p) / 2
    if maximum == expected:
        return 1.0
    return float((sum_joint - expected) / (maximum - expected))
