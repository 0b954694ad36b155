"""The guide budget's count is exact whenever the groom has ``clump_count x min_clump_size`` curves,
also where the minimum-size rounds alone leave fewer clumps (issue 11)."""

import numpy as np
import pytest
import warp as wp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from warp_clumps import Groom, extract_clumps, synthetic
from warp_clumps.agglomerate import split_clumps
from warp_clumps.clustering import resample
from warp_clumps.device_groom import upload_groom
from warp_clumps.metrics import adjusted_rand_index
from warp_clumps.neighbours import nearest_roots


def splayed_bundles(sizes, points=12, length=10.0, gap=30.0):
    """Bundles ``gap`` apart; in each, curves whose roots lie on one short line and whose tips splay
    alternately to +x and -x (two trajectories per bundle, roots interleaved). Returns the groom and
    per curve its bundle and side (``2 * bundle + side``)."""
    pts, counts, truth = [], [], []
    t = np.linspace(0.0, 1.0, points)
    for b, n in enumerate(sizes):
        for i in range(n):
            side = 1.0 if i % 2 == 0 else -1.0
            x = gap * b + 0.05 * i + side * 3.0 * t**2
            y = 0.02 * (i % 3) + 0.01 * i * t
            pts.append(np.stack([x, y, length * t], axis=1))
            counts.append(points)
            truth.append(2 * b + (0 if side > 0 else 1))
    return Groom(np.concatenate(pts).astype(np.float32), np.array(counts, dtype=np.int32)), np.array(truth)


def test_sparse_guides_at_true_k_gives_exactly_k():
    # the minimum-size rounds leave 51 clumps of this groom's 53 (before the splits: "budget not met")
    sg = synthetic.make_groom("sparse_guides", 300, seed=0)
    k = int(np.unique(sg.truth_labels()).size)
    result = extract_clumps(sg.groom, clump_count=k)
    sizes = np.bincount(result.clumpid)
    assert result.clump_count == k == sizes.size
    assert sizes.min() >= 5
    assert not any("budget not met" in w for w in result.stats["warnings"])


@pytest.mark.parametrize("sizes, target", [([7] * 5, 7), ([12] * 4, 9), ([6] * 10, 12), ([13] * 3, 7)])
def test_budget_met_where_min_size_rounds_overshoot(sizes, target):
    # every bundle ends the minimum-size rounds as one clump (or a few of 6 to 9): fewer than the
    # target, with no clump of twice the minimum in some cases, so members must come from neighbours
    groom, _ = splayed_bundles(sizes)
    assert groom.curve_count >= 5 * target
    result = extract_clumps(groom, clump_count=target, min_clump_size=5)
    sizes_out = np.bincount(result.clumpid)
    assert result.clump_count == target == sizes_out.size
    assert sizes_out.min() >= 5
    assert not any("budget not met" in w for w in result.stats["warnings"])


def wp_labels(values, device):
    return wp.array(np.asarray(values, dtype=np.int32), device=device)


def _split_inputs(groom, device="cpu"):
    dg = upload_groom(groom, device)
    fractions = resample(dg, 16)
    neighbour_index = nearest_roots(dg, 16).index
    return dg, fractions, neighbour_index


def test_split_follows_trajectories():
    # one clump per bundle of 10; each must be cut into its two splayed halves, not by root position
    groom, truth = splayed_bundles([10] * 4)
    dg, fractions, neighbour_index = _split_inputs(groom)
    order = dg.curve_order.numpy()
    start = wp_labels(truth[order] // 2, dg.device)
    label, count, rounds = split_clumps(dg, start, 4, neighbour_index, fractions, fractions.length, 8, 5)
    got = label.numpy()
    assert count == 8 and rounds == 1
    assert np.bincount(got).tolist() == [5] * 8
    assert adjusted_rand_index(truth[order], got) == 1.0


def test_split_tops_up_from_spare_members():
    # clumps of 7 cannot be cut into two of 5: the new clump takes spare members of other clumps,
    # and no clump falls under the minimum
    groom, truth = splayed_bundles([7] * 5)
    dg, fractions, neighbour_index = _split_inputs(groom)
    order = dg.curve_order.numpy()
    start = wp_labels(truth[order] // 2, dg.device)
    label, count, _ = split_clumps(dg, start, 5, neighbour_index, fractions, fractions.length, 7, 5)
    sizes = np.bincount(label.numpy())
    assert count == 7 and sizes.size == 7 and sizes.min() >= 5


def test_split_stops_when_no_clump_can_give():
    groom, truth = splayed_bundles([5] * 4)
    dg, fractions, neighbour_index = _split_inputs(groom)
    order = dg.curve_order.numpy()
    start = wp_labels(truth[order] // 2, dg.device)
    label, count, _ = split_clumps(dg, start, 4, neighbour_index, fractions, fractions.length, 6, 5)
    assert count == 4
    np.testing.assert_array_equal(label.numpy(), truth[order] // 2)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(["head_hair", "flat_fur", "curly_hair", "partial_fur", "sparse_guides"]),
       curves=st.integers(30, 400), seed=st.integers(0, 10_000), min_size=st.integers(2, 8),
       share=st.floats(0.34, 1.0))
def test_budget_exact_near_the_minimum_size(kind, curves, seed, min_size, share):
    # budgets from a third of C / min_size up to C / min_size itself, where the minimum-size rounds
    # most often leave fewer clumps than asked for
    groom = synthetic.make_groom(kind, curves, seed=seed).groom
    target = max(1, int(share * (groom.curve_count // min_size)))
    result = extract_clumps(groom, clump_count=target, min_clump_size=min_size)
    sizes = np.bincount(result.clumpid)
    assert result.clump_count == target == sizes.size
    assert sizes.min() >= min_size


def test_warnings_name_the_request_and_the_parameter_to_change():
    """Issue 11 item 6: a budget that cannot be met names what was asked (and the cap at the curve
    count), and the small-clumps advice points the right way: fewer clumps for a budget (whose
    clumps are as asked, so clumping is not said to have done little), the threshold and the
    spread guard without one."""
    g = synthetic.head_hair(200, seed=1).groom
    capped = extract_clumps(g, clump_count=100000).stats["warnings"]
    assert any("asked for clump_count=100000 (capped at the groom's 200 curves), got 40 clumps" in w for w in capped)
    # a budget over the curve count is said to be unmet even where every curve is its own clump
    three = Groom(g.points[:g.curve_offsets[3]], g.curve_vertex_counts[:3])
    assert "guide budget not met: asked for clump_count=5 (capped at the groom's 3 curves), got 3 clumps: a clump " \
           "holds at least one curve" in extract_clumps(three, clump_count=5, min_clump_size=1).stats["warnings"]
    one = Groom(g.points[:g.curve_offsets[1]], g.curve_vertex_counts[:1])
    assert any("capped at the groom's 1 curve), got 1 clump:" in w
               for w in extract_clumps(one, clump_count=5).stats["warnings"])
    small = extract_clumps(g, curves_per_guide=6).stats["warnings"]
    assert any("clumps are small" in w and "as the budget asks" in w and "raise curves_per_guide or lower clump_count"
               in w for w in small)
    assert not any("did little" in w for w in small)
    tight = extract_clumps(g, threshold=1e-4, max_member_distance=1e-4, min_clump_size=6)
    assert tight.stats["mean_clump_size"] < 12
    assert any("did little" in w and "--max-member-distance" in w and "--threshold" in w
               for w in tight.stats["warnings"])


def test_curves_per_guide_rounds_down_where_rounding_up_cannot_be_filled():
    """``round(C / M)`` clumps, but ``C // M`` where the rounding up would need more curves than
    clumps of ``min_clump_size`` hold (3000 curves, 7 a guide, at least 7 a clump: 428, not 429),
    so a natural request is met; a budget finer than the minimum size still warns."""
    from warp_clumps import ClumpParams

    assert ClumpParams(curves_per_guide=7, min_clump_size=5).target_clump_count(3000) == 429
    assert ClumpParams(curves_per_guide=7, min_clump_size=7).target_clump_count(3000) == 428
    assert ClumpParams(curves_per_guide=7, min_clump_size=7).target_clump_count(3) == 1
    g = synthetic.head_hair(3000, seed=0).groom
    result = extract_clumps(g, curves_per_guide=7, min_clump_size=7)
    assert result.clump_count == 428 and not any("budget not met" in w for w in result.stats["warnings"])
    result = extract_clumps(g, curves_per_guide=5, min_clump_size=7)
    assert any("budget not met" in w for w in result.stats["warnings"])


def test_loose_clumps_strays_and_given_clumps_are_each_said_once():
    """Issue 15's outside trial: on ct2hair's Curly_100 every clump came from minimum-size joins
    (no merge round), members 0.33 of a strand from their centroid, and nothing was said; a curve
    1000 units from a 65-unit ponytail was joined to a clump in silence; clumps given as ids were
    told to raise the threshold, which does not run for them."""
    from pathlib import Path

    from warp_clumps import read_groom

    data = Path(__file__).parent / "data"
    curly = extract_clumps(read_groom(data / "ct2hair_samples" / "Curly_100.ply")).stats["warnings"]
    assert sum("clumps are loose" in w and "lower min_clump_size" in w for w in curly) == 1
    ponytail = read_groom(data / "tressfx" / "ponytail_side.tfx")
    plain = extract_clumps(ponytail)
    assert plain.stats["warnings"] == []
    stray = ponytail.points[:16] + np.float32([1000.0, 0.0, 0.0])
    far = Groom(np.concatenate([ponytail.points, stray]), np.r_[ponytail.curve_vertex_counts, 16])
    joined = extract_clumps(far)
    assert joined.member_distance[-1] > 10
    assert sum("stray curve joined" in w for w in joined.stats["warnings"]) == 1
    tiny = extract_clumps(ponytail, clump_ids=np.arange(ponytail.curve_count) // 2)
    assert tiny.clump_count == ponytail.curve_count // 2 and tiny.stats["warnings"] == []


def _fur_of_random_directions(curves: int, seed: int = 0) -> Groom:
    """Fur on a sphere of radius 10, each strand 1 unit long in a random direction off its normal:
    no two neighbours alike."""
    rng = np.random.default_rng(seed)
    normal = rng.normal(size=(curves, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    way = rng.normal(size=(curves, 3))
    way = way / np.linalg.norm(way, axis=1, keepdims=True) + normal
    way /= np.linalg.norm(way, axis=1, keepdims=True)
    s = np.linspace(0.0, 1.0, 8)
    points = 10.0 * normal[:, None] + way[:, None] * s[None, :, None]
    return Groom(points.reshape(-1, 3).astype(np.float32), np.full(curves, 8, np.int32))


def test_a_budget_of_unlike_curves_is_said_to_be_loose():
    """An outside trial: a budget of 20 curves a guide on fur whose strands go every way made clumps
    whose members lie half a strand from their centroid, and nothing was said; a budget on hair whose
    clumps are real says nothing of the kind."""
    fur = extract_clumps(_fur_of_random_directions(3000), curves_per_guide=20)
    assert fur.stats["mean_member_distance"] > 0.25
    assert sum("clumps are loose" in w and "raise clump_count or lower curves_per_guide" in w
               for w in fur.stats["warnings"]) == 1
    hair = extract_clumps(synthetic.head_hair(3000, seed=0).groom, curves_per_guide=20)
    assert hair.stats["mean_member_distance"] < 0.1
    assert not any("loose" in w for w in hair.stats["warnings"])


def test_a_layered_cut_is_not_split_by_length():
    """An outside trial: head hair whose members are cut to 35-100 % of their clump's path (a
    layered haircut) lost ARI to a budget at the true count against the defaults (here 0.95,
    0.93 and 0.91 against 0.99, 0.99 and 0.98), the short members made clumps of their own; the
    budget's costs now compare clumps over the slices both reach, as the threshold's do."""
    scores = []
    for curves, clumps in ((2000, 40), (3000, 60), (4000, 80)):
        sg = synthetic.head_hair(curves, clumps=clumps, seed=0, length_spread=0.65)
        budget = extract_clumps(sg.groom, clump_count=clumps)
        assert budget.clump_count == clumps
        scores.append(adjusted_rand_index(sg.truth_labels(), budget.clumpid))
    assert np.mean(scores) > 0.95, scores


def _bangs_and_back_hair(curves: int = 4000, seed: int = 0) -> tuple[Groom, np.ndarray]:
    """A 10 x 10 scalp patch: roots past x = 8 grow bangs 9 units long combed forward (+x), the
    others hair 25 long combed back; every curve rises from the skin first."""
    rng = np.random.default_rng(seed)
    root = np.c_[rng.uniform(0, 10, curves), rng.uniform(0, 10, curves), np.zeros(curves)]
    bang = root[:, 0] > 8.0
    s = np.linspace(0.0, 1.0, 12)[None, :, None]
    comb = np.where(bang[:, None], [1.0, 0.0, -0.3], [-0.6, 0.0, -1.0])
    comb /= np.linalg.norm(comb, axis=1, keepdims=True)
    length = (np.where(bang, 9.0, 25.0) * rng.uniform(0.85, 1.0, curves))[:, None, None]
    rise = np.array([0.0, 0.0, 0.3]) * (1 - np.exp(-5 * s))
    path = root[:, None] + length * (rise + comb[:, None] * s) + rng.normal(0, 0.02, (curves, 12, 3))
    return Groom(path.reshape(-1, 3).astype(np.float32), np.full(curves, 12, np.int32)), bang


def test_a_coarse_budget_keeps_bangs_from_the_hair_behind_them():
    """An outside trial: once a budget compared clumps over the slices both reach, relative to the
    longer clump, short bangs combed forward looked near the long hair combed back behind them, and
    a coarse budget put hundreds of bangs in back-hair clumps (61 here at 10 clumps); the distance
    is now relative to the length compared."""
    groom, bang = _bangs_and_back_hair()
    for count, most in ((10, 0), (20, 1), (40, 1)):
        result = extract_clumps(groom, clump_count=count)
        bangs = np.bincount(result.clumpid, bang, minlength=count)
        total = np.bincount(result.clumpid, minlength=count)
        assert np.minimum(bangs, total - bangs).sum() <= most, count


def test_a_few_loose_clumps_are_counted_where_the_groom_mean_hides_them():
    """An outside trial: Sintel's hair at 50 curves a guide has a clump of 58 strands whose members
    lie over a quarter of a strand from their centroid, while the groom's mean (0.22) stays under
    the level, and nothing was said. The loose clumps are counted on the device (integer sums, the
    same on every run) and named; a budget on clumps that hold stays silent."""
    from pathlib import Path

    from warp_clumps import read_groom

    sintel = read_groom(Path(__file__).parent / "data" / "tressfx" / "sintel_hair.tfx")
    result = extract_clumps(sintel, curves_per_guide=50)
    sizes = np.bincount(result.clumpid)
    clump_mean = np.bincount(result.clumpid, result.member_distance) / sizes
    loose = clump_mean > 0.25
    assert result.stats["mean_member_distance"] < 0.25 and loose.sum() >= 1
    assert (result.stats["loose_clumps"], result.stats["loose_clump_curves"]) == (loose.sum(), sizes[loose].sum())
    assert result.stats["loosest_clump"] == pytest.approx(clump_mean.max(), abs=1e-4)
    said = [w for w in result.stats["warnings"] if "loose" in w]
    assert len(said) == 1 and said[0].startswith(f"{loose.sum()} of {result.clump_count} clumps ({sizes[loose].sum()} "
                                                 f"curves)")
    ponytail = read_groom(Path(__file__).parent / "data" / "tressfx" / "ponytail_side.tfx")
    held = extract_clumps(ponytail, curves_per_guide=20)
    assert held.stats["loose_clumps"] == 0 and not any("loose" in w for w in held.stats["warnings"])


def _hair_with_stubble(long_curves: int = 3000, stubble: int = 1500, seed: int = 0) -> tuple[Groom, np.ndarray]:
    """Head hair (25 units long) with 3-point stubble 0.4 long rooted among it; the hair's clumps."""
    sg = synthetic.head_hair(long_curves, seed=seed)
    rng = np.random.default_rng(seed)
    roots = sg.groom.points[sg.groom.curve_offsets[:-1]][rng.integers(0, long_curves, stubble)]
    normal = roots / np.linalg.norm(roots, axis=1, keepdims=True)
    roots = roots + rng.normal(0, 0.3, roots.shape)
    s = np.array([0.0, 0.5, 1.0])[None, :, None]
    points = roots[:, None] + normal[:, None] * 0.4 * s + rng.normal(0, 0.01, (stubble, 3, 3))
    groom = Groom(np.concatenate([sg.groom.points, points.reshape(-1, 3).astype(np.float32)]),
                  np.r_[sg.groom.curve_vertex_counts, np.full(stubble, 3)])
    return groom, sg.truth_labels()


def test_stubble_does_not_take_the_budget():
    """An outside trial: with a budget's distances relative to the shorter clump alone, patches of
    stubble 0.4 long were each far from the next and took 42 of 43 clumps, leaving the hair in one
    (its ARI 0.0); relative to no less than a quarter of the groom's long length, no clump is
    stubble alone and the hair keeps its clumps."""
    groom, hair_truth = _hair_with_stubble()
    result = extract_clumps(groom, clump_count=43)
    hair = hair_truth.size
    stubble = np.arange(groom.curve_count) >= hair
    only_stubble = np.bincount(result.clumpid, stubble, minlength=43) == np.bincount(result.clumpid, minlength=43)
    assert only_stubble.sum() <= 2
    assert adjusted_rand_index(hair_truth, result.clumpid[:hair]) > 0.7
