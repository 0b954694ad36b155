"""Properties the clustering promises on any groom: minimum size kept, a threshold that only
merges as it grows, and a guide budget met exactly."""

import os

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from warp_clumps import extract_clumps, synthetic

KINDS = ["head_hair", "flat_fur", "curly_hair", "partial_fur", "sparse_guides"]
# WARP_CLUMPS_EXAMPLES=N runs more examples (12 in CI)
PROPERTY = settings(max_examples=int(os.environ.get("WARP_CLUMPS_EXAMPLES", "12")), deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def groom_of(kind, curves, seed):
    return synthetic.make_groom(kind, curves, seed=seed).groom


@PROPERTY
@given(kind=st.sampled_from(KINDS), curves=st.integers(12, 400), seed=st.integers(0, 10_000),
       min_size=st.integers(1, 12), threshold=st.floats(0.001, 0.3), guard=st.sampled_from([0.0, 0.02, 0.035, 0.1]))
def test_no_clump_under_min_clump_size(kind, curves, seed, min_size, threshold, guard):
    groom = groom_of(kind, curves, seed)
    result = extract_clumps(groom, min_clump_size=min_size, threshold=threshold, max_member_distance=guard)
    sizes = np.bincount(result.clumpid)
    assert sizes.sum() == groom.curve_count
    # the count comes from the rounds' hook counts, not from the labels: both must agree
    assert sizes.size == result.clump_count and sizes.min() > 0
    if groom.curve_count >= min_size:
        assert sizes.min() >= min_size
        assert result.stats["clumps_under_min_size"] == 0
    else:
        assert result.clump_count == 1


@PROPERTY
@given(kind=st.sampled_from(KINDS), curves=st.integers(30, 400), seed=st.integers(0, 10_000),
       thresholds=st.lists(st.floats(0.0, 0.4), min_size=2, max_size=4), min_size=st.integers(1, 8))
def test_clump_count_never_grows_with_threshold(kind, curves, seed, thresholds, min_size):
    groom = groom_of(kind, curves, seed)
    counts = [extract_clumps(groom, threshold=t, min_clump_size=min_size).clump_count for t in sorted(thresholds)]
    assert all(a >= b for a, b in zip(counts, counts[1:])), (sorted(thresholds), counts)


@PROPERTY
@given(kind=st.sampled_from(KINDS), curves=st.integers(40, 400), seed=st.integers(0, 10_000),
       per_clump=st.integers(10, 60), min_size=st.integers(1, 5))
def test_clump_count_budget_is_met(kind, curves, seed, per_clump, min_size):
    groom = groom_of(kind, curves, seed)
    target = max(1, groom.curve_count // per_clump)
    result = extract_clumps(groom, clump_count=target, min_clump_size=min_size)
    assert result.clump_count == target
    assert np.bincount(result.clumpid).size == target
    assert np.bincount(result.clumpid).min() >= min_size
    by_ratio = extract_clumps(groom, curves_per_guide=per_clump, min_clump_size=min_size)
    assert by_ratio.clump_count == max(1, int(round(groom.curve_count / per_clump)))
