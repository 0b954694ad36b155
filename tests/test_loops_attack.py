"""Attacks on the device loops (settle_min_size, merge_rounds, in-place relabelling, pair table)
and the budget rounds: adversarial grooms through the public API."""

import numpy as np
import pytest

from warp_clumps import Groom, extract_clumps, synthetic


def straight(roots, directions, lengths, points=6):
    roots = np.asarray(roots, np.float64)
    d = np.asarray(directions, np.float64)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    t = np.linspace(0.0, 1.0, points)
    pts = roots[:, None] + t[None, :, None] * (d * np.asarray(lengths, np.float64)[:, None])[:, None]
    return Groom(pts.reshape(-1, 3).astype(np.float32), np.full(len(roots), points))


def far_tufts(groups=2, per=6, gap=1000.0, length=0.1, seed=0):
    """Tight tufts of short curves whose centroids lie thousands of curve lengths apart."""
    rng = np.random.default_rng(seed)
    roots = np.concatenate([rng.normal(size=(per, 3)) * 0.01 + [g * gap, 0.0, 0.0] for g in range(groups)])
    roots[:, 1] = 0.0
    dirs = np.tile([0.0, 1.0, 0.0], (len(roots), 1)) + rng.normal(size=(len(roots), 3)) * 0.1
    return straight(roots, dirs, np.full(len(roots), length))


def assert_consistent(result, curves, min_size):
    ids = np.unique(result.clumpid)
    assert result.clump_count == len(ids)
    np.testing.assert_array_equal(ids, np.arange(result.clump_count))
    if curves >= min_size:
        assert np.bincount(result.clumpid).min() >= min_size


@pytest.mark.parametrize("groups, budget", [(2, 1), (3, 2), (4, 1)])
def test_budget_below_the_far_tufts_is_met_in_few_rounds(groups, budget):
    # relative costs past the key's cap (214.7 curve lengths): the level read from the capped key
    # stayed under every cost, so the budget's rounds merged nothing until the round limit
    # (100000 rounds, ~40 s) and the budget was missed
    groom = far_tufts(groups)
    result = extract_clumps(groom, min_clump_size=3, clump_count=budget)
    assert result.clump_count == budget
    assert result.stats["rounds"]["merge"] < 100
    assert_consistent(result, groom.curve_count, 3)
