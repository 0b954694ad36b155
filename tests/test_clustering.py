"""Clustering behaviour on hand-built grooms with known answers."""

import numpy as np
import pytest
import warp as wp

import warp_clumps as wc
from warp_clumps import Groom, GroomError, extract_clumps, synthetic
from warp_clumps.metrics import adjusted_rand_index


def bundle(roots, path, points=12):
    """Curves from ``roots`` that follow ``path(t)`` (a [T, 3] offset from the root)."""
    t = np.linspace(0, 1, points)
    offsets = path(t)
    pts = np.asarray(roots)[:, None, :] + offsets[None]
    return pts.reshape(-1, 3), [points] * len(roots)


def diverging_pair(rng):
    """Two groups of 10 curves sharing one root patch; their paths split after half their length."""
    roots = rng.normal(0, 0.002, (20, 3)) * [1, 1, 0]
    t = np.linspace(0, 1, 21)
    sep = np.clip((t - 0.5) / 0.5, 0, 1) * 0.05
    a = np.stack([sep, np.zeros_like(t), t], 1)
    b = np.stack([-sep, np.zeros_like(t), t], 1)
    pts = np.concatenate([roots[:10, None] + a, roots[10:, None] + b]).reshape(-1, 3)
    return Groom(pts.astype(np.float32), [21] * 20)


def test_sample_start_splits_shared_base_that_diverges():
    groom = diverging_pair(np.random.default_rng(0))
    split = extract_clumps(groom, sample_start=0.75, min_clump_size=1)
    assert split.clump_count == 2
    np.testing.assert_array_equal(split.clumpid, [0] * 10 + [1] * 10)
    merged = extract_clumps(groom, sample_start=0.0, min_clump_size=1)
    assert merged.clump_count == 1


def spread_root_clumps(rng, per_clump=15):
    """Three clumps whose root discs (radius 0.3) overlap across 0.4 gaps, converging on paths
    that head apart."""
    centres = np.array([[0, 0, 0], [0.4, 0, 0], [0.2, 0.35, 0]])
    directions = np.array([[1, 0, 1], [-1, 0, 1], [0, 1, 1]], float)
    pts, counts, truth = [], [], []
    t = np.linspace(0, 1, 16)
    for k in range(3):
        r = np.sqrt(rng.random(per_clump)) * 0.3
        a = rng.uniform(0, 2 * np.pi, per_clump)
        roots = centres[k] + np.stack([r * np.cos(a), r * np.sin(a), np.zeros(per_clump)], 1)
        converge = np.clip(1 - t / 0.2, 0, 1)[None, :, None]
        path = centres[k] + t[None, :, None] * directions[k] * 3
        curves = path + (roots[:, None] - centres[k]) * converge
        pts.append(curves.reshape(-1, 3))
        counts += [16] * per_clump
        truth += [k] * per_clump
    return Groom(np.concatenate(pts).astype(np.float32), counts), np.array(truth)


def test_clump_with_spread_roots_travelling_together_stays_one():
    groom, truth = spread_root_clumps(np.random.default_rng(1))
    result = extract_clumps(groom, sample_start=0.25)
    assert result.clump_count == 3
    assert adjusted_rand_index(truth, result.clumpid) == 1.0


def test_small_clump_joins_nearest_larger_clump():
    rng = np.random.default_rng(2)
    big_a = rng.normal(0, 0.01, (20, 3)) * [1, 1, 0]
    big_b = big_a + [2.0, 0, 0]
    small = np.array([[0.3, 0, 0], [0.31, 0.01, 0]])  # nearer to clump a than to b
    roots = np.concatenate([big_a, big_b, small])
    pts, counts = bundle(roots, lambda t: np.stack([0 * t, 0 * t, t], 1))
    groom = Groom(pts.astype(np.float32), counts)
    kept = extract_clumps(groom, min_clump_size=1, neighbours=8)
    assert kept.clump_count == 3
    # min_clump_size is kept whatever the distance: the pair 0.3 lengths away joins clump a,
    # with the guard on (the default) and with the spec's plain union-find alike
    for guard in (0.05, 0.0):
        result = extract_clumps(groom, min_clump_size=5, neighbours=8, max_member_distance=guard)
        assert result.clump_count == 2
        assert (result.clumpid[40:] == result.clumpid[0]).all()
        assert result.stats["clumps_under_min_size"] == 0


def test_small_clumps_isolated_from_the_rest_still_join():
    # two groups of three curves 5 lengths apart: no root neighbour links them (neighbours=2),
    # yet each group is under min_clump_size, so they end in one clump
    roots = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [5, 0, 0], [5.01, 0, 0], [5, 0.01, 0]])
    pts, counts = bundle(roots, lambda t: np.stack([0 * t, 0 * t, t], 1))
    groom = Groom(pts.astype(np.float32), counts)
    result = extract_clumps(groom, min_clump_size=3, neighbours=2, threshold=0.01)
    np.testing.assert_array_equal(result.clumpid, [0, 0, 0, 1, 1, 1])
    joined = extract_clumps(groom, min_clump_size=4, neighbours=2, threshold=0.01)
    np.testing.assert_array_equal(joined.clumpid, [0] * 6)
    # a groom smaller than the minimum is one clump
    assert extract_clumps(groom, min_clump_size=10).clump_count == 1


def same_partition(a, b):
    return adjusted_rand_index(a, b) == 1.0


def test_partition_invariant_to_order_translation_and_scale():
    groom = synthetic.head_hair(3000, seed=5).groom
    base = extract_clumps(groom).clumpid
    order = np.random.default_rng(0).permutation(groom.curve_count)
    shuffled = extract_clumps(groom.subset(order)).clumpid
    unshuffled = np.empty_like(shuffled)
    unshuffled[order] = shuffled
    assert same_partition(base, unshuffled)
    moved = Groom(groom.points + np.float32([1024.0, -2048.0, 512.0]), groom.curve_vertex_counts)
    assert same_partition(base, extract_clumps(moved).clumpid)
    scaled = Groom(groom.points * np.float32(4.0), groom.curve_vertex_counts)
    assert same_partition(base, extract_clumps(scaled).clumpid)


@pytest.mark.parametrize("kind", ["head_hair", "flat_fur", "curly_hair"])
def test_synthetic_grooms_recover_known_clumps(kind):
    sg = synthetic.make_groom(kind, 4000, seed=1)
    result = extract_clumps(sg.groom)
    assert adjusted_rand_index(sg.truth_labels(), result.clumpid) > 0.85


def with_fuzz(groom, count, rng):
    """The groom with ``count`` short curves (3 points, 2 % of the median length) at its roots, as
    an undercoat or vellus would sit among long hair."""
    offsets = groom.curve_offsets
    lengths = np.array([np.linalg.norm(np.diff(groom.points[offsets[c]:offsets[c + 1]], axis=0), axis=1).sum()
                        for c in range(groom.curve_count)])
    short = 0.02 * np.median(lengths)
    roots = groom.points[offsets[rng.integers(0, groom.curve_count, count)]].astype(np.float64)
    roots += rng.normal(0, 0.2 * short, roots.shape)
    direction = rng.normal(0, 1, (count, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    fuzz = roots[:, None] + np.linspace(0, short, 3)[None, :, None] * direction[:, None]
    points = np.concatenate([groom.points, fuzz.reshape(-1, 3).astype(np.float32)])
    return Groom(points, np.concatenate([groom.curve_vertex_counts, np.full(count, 3)]))


@pytest.mark.parametrize("share", [0.4, 0.55, 0.8])
def test_short_curves_among_long_ones_leave_the_long_ones_clumps(share):
    """Fuzz under long hair: once the short curves were the most, the root spacing was theirs (a
    median of root gap over length), the threshold floor 14 times higher, and the long hair fell
    into a few clumps (7 for 57, ARI 0.14). Short curves now leave the spacing to the long ones."""
    long = synthetic.make_groom("head_hair", 1500, seed=5).groom
    alone = extract_clumps(long)
    count = int(round(share / (1 - share) * long.curve_count))
    mixed = extract_clumps(with_fuzz(long, count, np.random.default_rng(1)))
    # (the short curves' roots sit among the long ones': the gaps, and so the floor, only shrink)
    assert mixed.stats["threshold_used"] <= alone.stats["threshold_used"]
    assert adjusted_rand_index(alone.clumpid, mixed.clumpid[:long.curve_count]) > 0.9


def test_chaining_guard_bounds_member_distance():
    # a smooth comb with no gaps: plain union-find chains it into one clump; centroid linkage with
    # the guard keeps clumps whose members stay near their centroid
    rng = np.random.default_rng(3)
    roots = np.stack([rng.uniform(0, 0.6, 600), rng.uniform(0, 0.6, 600), np.zeros(600)], 1)
    pts, counts = bundle(roots, lambda t: np.stack([0.3 * t, 0 * t, t], 1))
    groom = Groom(pts.astype(np.float32), counts)
    plain = extract_clumps(groom, max_member_distance=0.0)
    guarded = extract_clumps(groom)
    assert plain.clump_count == 1
    assert plain.stats["max_member_distance"] > 0.15
    assert guarded.clump_count > 10
    # the guard bounds each clump's mean member distance (0.035); clumps brought to the minimum
    # size by curves from further away may exceed it a little
    per_clump = np.bincount(guarded.clumpid, guarded.member_distance) / np.bincount(guarded.clumpid)
    assert per_clump.max() <= 0.06
    assert guarded.stats["max_member_distance"] <= 0.1
    assert np.bincount(guarded.clumpid).min() >= 5


def test_sparse_grooms_get_clumps_of_the_minimum_size():
    # roots far apart relative to the curves (a guide-like set): the threshold floor and the
    # minimum size still give clumps, not a groom of single curves
    sg = synthetic.make_groom("sparse_guides", 400, seed=2)
    result = extract_clumps(sg.groom)
    sizes = np.bincount(result.clumpid)
    assert sizes.min() >= 5
    assert result.stats["threshold_used"] > 0.03


def test_bad_parameters_raise_groom_error():
    groom = synthetic.head_hair(50).groom
    for bad in ({"threshold": -1.0}, {"neighbours": 0}, {"samples": 1}, {"sample_start": 1.0},
                {"min_length_ratio": 2.0}, {"mode": "pick"}, {"slab_fraction": 0.0}, {"bogus": 1}):
        with pytest.raises(GroomError, match=next(iter(bad))):
            extract_clumps(groom, **bad)


def test_uploaded_groom_reused_gives_same_result_as_host_groom(device):
    groom = synthetic.head_hair(1500, seed=3).groom
    resident = wc.upload_groom(groom, device)
    first = wc.extract_clumps(groom, device=device)
    for threshold in (0.03, 0.03, 0.05):
        again = wc.extract_clumps(resident, threshold=threshold)
        want = first if threshold == 0.03 else wc.extract_clumps(groom, device=device, threshold=threshold)
        np.testing.assert_array_equal(again.clumpid, want.clumpid)
        np.testing.assert_array_equal(again.guideid, want.guideid)
        np.testing.assert_array_equal(again.clump_width, want.clump_width)
    assert again.device == str(wp.get_device(device))
    generated = wc.extract_clumps(resident, mode="generate")
    want = wc.extract_clumps(groom, device=device, mode="generate")
    np.testing.assert_array_equal(generated.guides.points, want.guides.points)
    np.testing.assert_array_equal(generated.clump_width, want.clump_width)


def test_uploaded_groom_on_another_device_is_refused():
    resident = wc.upload_groom(synthetic.head_hair(50, seed=1).groom, "cpu")
    other = "cuda:0" if wp.get_cuda_device_count() > 0 else "cuda:7"
    with pytest.raises(wc.GroomError, match="lives on cpu" if other == "cuda:0" else "not available"):
        wc.extract_clumps(resident, device=other)
    with pytest.raises(wc.GroomError, match="expects a warp_clumps.Groom"):
        wc.upload_groom(np.zeros((4, 3)))


@pytest.mark.parametrize("kind", ["head_hair", "partial_fur", "curly_hair"])
def test_captured_merge_rounds_replay_the_host_loop_exactly(device, kind):
    # the threshold mode's minimum-size rounds and merge rounds, each recorded into one graph
    # (capture_while on a device flag) and replayed, give the decisions of the same rounds run
    # from the host, on every device
    from warp_clumps.instrument import count_device_work

    groom = synthetic.make_groom(kind, 2500, seed=11).groom
    looped = extract_clumps(groom, device=device, capture=False)
    with count_device_work() as work:
        captured = extract_clumps(groom, device=device, capture=True)
    np.testing.assert_array_equal(looped.clumpid, captured.clumpid)
    np.testing.assert_array_equal(looped.guideid, captured.guideid)
    np.testing.assert_array_equal(looped.member_distance, captured.member_distance)
    assert looped.stats["rounds"] == captured.stats["rounds"]
    assert captured.stats["rounds"]["merge"] > 3 and captured.stats["rounds"]["min_size"] > 2
    # each loop ran as one graph launch: the host issued none of their kernels (run from the host,
    # Warp's capture_while reads the flag each round and launches every round's kernels)
    assert work.graph_launches == 2
    with count_device_work() as host_loop:
        extract_clumps(groom, device=device, capture=False)
    assert host_loop.graph_launches == 0
    rounds = captured.stats["rounds"]["merge"] + captured.stats["rounds"]["min_size"]
    # a round launches 5 kernels on a small graph (rounds that the host runs for stranded small
    # clumps count in both)
    assert host_loop.launches - work.launches >= 4 * rounds


def test_progress_sees_every_round_on_the_cpu_with_the_same_decisions():
    # a progress callback makes the CPU run the captured loops from the host, reporting each
    # round; the clumps are those of the replayed graphs
    groom = synthetic.make_groom("head_hair", 3000, seed=4).groom
    seen = []
    watched = extract_clumps(groom, device="cpu", progress=lambda stage, fraction: seen.append((stage, fraction)))
    quiet = extract_clumps(groom, device="cpu")
    np.testing.assert_array_equal(watched.clumpid, quiet.clumpid)
    np.testing.assert_array_equal(watched.guideid, quiet.guideid)
    for stage, rounds in (("min size", watched.stats["rounds"]["min_size"]),
                          ("merge", watched.stats["rounds"]["merge"])):
        fractions = [f for s, f in seen if s == stage]
        assert len(fractions) >= rounds, stage
        assert fractions[-1] == 1.0 and all(0.0 <= f <= 1.0 for f in fractions)
        assert fractions[:-1] == sorted(fractions[:-1]), stage


@pytest.mark.parametrize("kind", ["head_hair", "sparse_guides"])
def test_captured_budget_rounds_replay_the_host_loop_exactly(device, kind):
    # a budget's minimum-size rounds (small clumps pairing first) and its merge rounds run as
    # device loops too: recorded and replayed, they give the decisions of the same rounds run from
    # the host, and the host issues none of their kernels
    from warp_clumps.instrument import count_device_work

    sg = synthetic.make_groom(kind, 2500 if kind == "head_hair" else 300, seed=3)
    target = 60 if kind == "head_hair" else 53
    looped = extract_clumps(sg.groom, device=device, clump_count=target, capture=False)
    with count_device_work() as captured_work:
        captured = extract_clumps(sg.groom, device=device, clump_count=target, capture=True)
    with count_device_work() as host_work:
        extract_clumps(sg.groom, device=device, clump_count=target, capture=False)
    assert captured.clump_count == looped.clump_count == target
    np.testing.assert_array_equal(looped.clumpid, captured.clumpid)
    np.testing.assert_array_equal(looped.guideid, captured.guideid)
    assert looped.stats["rounds"] == captured.stats["rounds"]
    rounds = captured.stats["rounds"]["merge"] + captured.stats["rounds"]["min_size"]
    assert captured_work.graph_launches >= 2 and host_work.graph_launches == 0
    # a budget round launches 9 kernels, a minimum-size round 7 or more (the last round, which
    # the host runs, counts in both)
    assert host_work.launches - captured_work.launches >= 6 * rounds


def test_thresholds_past_the_largest_cost_decide_alike():
    """A threshold past the largest cost an edge key holds (214.7 curve lengths) admits every edge:
    1e12 and 3e38 decide as 300 does (1e12 overflowed the rung table once)."""
    g = synthetic.head_hair(300, seed=1).groom
    want = wc.extract_clumps(g, threshold=300.0).clumpid
    for threshold in (1e12, 3e38):
        np.testing.assert_array_equal(wc.extract_clumps(g, threshold=threshold).clumpid, want)


def chain_of_strands(count, spacing, growth):
    """Straight strands on a line, each gap ``growth`` wider than the last: every rung of the
    ladder finds about one mutual pair at a time, the worst case for rounds capped at a rung."""
    gaps = spacing * (1.0 + growth) ** np.arange(count)
    x = np.concatenate([[0.0], np.cumsum(gaps)[:-1]])
    t = np.linspace(0.0, 1.0, 12)
    pts = np.stack([x[:, None] + 0.0 * t, 0.0 * x[:, None] + 0.0 * t, 0.0 * x[:, None] + t], -1)
    return Groom(pts.reshape(-1, 3).astype(np.float32), [12] * count)


@pytest.mark.parametrize("kind, options", [("head_hair", {}), ("curly_hair", {}), ("flat_fur", {}),
                                           ("head_hair", {"threshold": 0.01, "min_clump_size": 1}),
                                           ("chain", {"threshold": 0.3, "min_clump_size": 1,
                                                      "max_member_distance": 0.1})])
def test_one_merge_round_a_rung_leaves_no_pair_under_the_threshold(monkeypatch, kind, options):
    """The threshold's rounds take one round a rung of the level ladder below the threshold's own
    (what a rung's later rounds would merge waits for the next rung), and the threshold's rung
    runs until no pair is left there: far fewer rounds and, on these grooms, the clumps (or at
    least the count) of rounds run at every rung until no pair is left, or clumps as near the
    known ones (with 2 rungs an octave, curly hair's differ a little: ARI 0.9955 between the two,
    0.9558 and 0.9527 against the known clumps). Before the threshold's rung ran to the end, the
    cap left 1891 clumps where the full rounds left 554 (head hair, 20k curves, threshold 0.01,
    minimum size 1) and a chain of strands ten times the clumps."""
    from warp_clumps import agglomerate

    made = None if kind == "chain" else synthetic.make_groom(kind, 4000, seed=2)
    groom = chain_of_strands(600, 0.004, 0.002) if kind == "chain" else made.groom
    capped = extract_clumps(groom, **options)
    monkeypatch.setattr(agglomerate, "ROUNDS_PER_RUNG", 0)
    uncapped = extract_clumps(groom, **options)
    if not options:
        if kind == "curly_hair":
            assert adjusted_rand_index(capped.clumpid, uncapped.clumpid) > 0.99
            truth = made.truth_labels()
            assert (adjusted_rand_index(truth, capped.clumpid)
                    >= adjusted_rand_index(truth, uncapped.clumpid) - 0.002)
        else:
            np.testing.assert_array_equal(capped.clumpid, uncapped.clumpid)
    assert abs(capped.clump_count - uncapped.clump_count) <= 0.02 * uncapped.clump_count
    assert capped.clump_count < 0.5 * groom.curve_count
    assert capped.stats["rounds"]["merge"] <= uncapped.stats["rounds"]["merge"]
    if kind != "chain":
        assert 5 < capped.stats["rounds"]["merge"] < 0.7 * uncapped.stats["rounds"]["merge"]
