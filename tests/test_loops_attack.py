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


def three_ways(groom, **kw):
    """The job captured, from the host, and with a progress callback (host rounds on the CPU)."""
    seen = []
    results = [extract_clumps(groom, capture=True, **kw), extract_clumps(groom, capture=False, **kw),
               extract_clumps(groom, progress=lambda stage, fraction: seen.append(stage), **kw)]
    for other in results[1:]:
        np.testing.assert_array_equal(other.clumpid, results[0].clumpid)
        np.testing.assert_array_equal(other.guideid, results[0].guideid)
        assert other.clump_count == results[0].clump_count
    assert "min size" in seen
    return results[0]


def outlier_groom(curves=60, outliers=7, seed=2):
    """A dense patch with a few curves far away: small clumps the root neighbours leave stranded."""
    rng = np.random.default_rng(seed)
    roots = rng.normal(size=(curves, 3)) * 0.05
    roots[:, 1] = 0.0
    roots[:outliers] += rng.normal(size=(outliers, 3)) * 100 + 50
    dirs = np.tile([0.0, 1.0, 0.0], (curves, 1)) + rng.normal(size=(curves, 3)) * 0.2
    return straight(roots, dirs, rng.uniform(0.5, 1.5, curves))


@pytest.mark.parametrize("min_size", [2, 5, 8])
@pytest.mark.parametrize("extra", [{}, {"neighbours": 1}, {"threshold": 1e6}, {"max_member_distance": 0.0}])
def test_stranded_outliers_settle_the_same_three_ways(min_size, extra):
    groom = outlier_groom()
    result = three_ways(groom, min_clump_size=min_size, **extra)
    assert_consistent(result, groom.curve_count, min_size)


@pytest.mark.parametrize("curves", [1, 2, 3, 4, 5, 6])
@pytest.mark.parametrize("layout", ["coincident", "identical", "two_points"])
def test_tiny_grooms_around_the_minimum_size(curves, layout):
    rng = np.random.default_rng(curves)
    roots = np.zeros((curves, 3)) if layout != "two_points" else rng.normal(size=(curves, 3)) * 0.1
    dirs = np.tile([0.0, 1.0, 0.0], (curves, 1))
    if layout != "identical":
        dirs = dirs + rng.normal(size=(curves, 3)) * 0.3
    groom = straight(roots, dirs, np.ones(curves), points=2 if layout == "two_points" else 6)
    for min_size in (1, 2, 5, 100):
        result = three_ways(groom, min_clump_size=min_size, neighbours=64)
        assert_consistent(result, curves, min_size)
        if curves < min_size:
            assert result.clump_count == 1


def test_lengths_over_seven_decades_settle_the_same_three_ways():
    rng = np.random.default_rng(4)
    roots = rng.normal(size=(40, 3)) * 0.1
    roots[:, 1] = 0.0
    groom = straight(roots, np.tile([0.0, 1.0, 0.0], (40, 1)), 10.0 ** rng.uniform(-4, 3, 40))
    for min_size in (2, 5):
        assert_consistent(three_ways(groom, min_clump_size=min_size), 40, min_size)


def test_pair_table_on_a_large_groom_is_deterministic_and_consistent():
    groom = synthetic.make_groom("partial_fur", 8000, seed=5).groom
    result = three_ways(groom, min_clump_size=2, neighbours=64)
    again = extract_clumps(groom, min_clump_size=2, neighbours=64)
    np.testing.assert_array_equal(again.clumpid, result.clumpid)
    assert_consistent(result, groom.curve_count, 2)


def test_huge_threshold_merges_far_tufts_past_the_key_cap_in_the_device_loop():
    # the threshold loop compares quantised costs with quantised rungs, so capped costs still merge
    # (the guard is lifted: with it, tufts this far apart rightly stay apart)
    groom = far_tufts(3)
    result = three_ways(groom, min_clump_size=3, threshold=1e6, max_member_distance=1e9)
    assert result.clump_count == 1
