"""Guide selection, generation, width and radius against hand-built grooms with known answers."""

import numpy as np
import pytest

from warp_clumps import Groom, GroomError, extract_clumps, synthetic

ONE_CLUMP = dict(min_clump_size=1, max_member_distance=0.0, threshold=10.0)


def parallel_bundle(offsets, points=11, length=1.0):
    t = np.linspace(0, length, points)
    pts = np.asarray(offsets, float)[:, None, :] + np.stack([0 * t, 0 * t, t], 1)[None]
    return pts.reshape(-1, 3).astype(np.float32), [points] * len(offsets)


def test_select_picks_centre_most_and_generate_makes_centre_line():
    offsets = [[0.05, 0, 0], [-0.05, 0, 0], [0, 0.05, 0], [0, -0.05, 0], [0.001, 0.001, 0]]
    pts, counts = parallel_bundle(offsets)
    groom = Groom(pts, counts)
    sel = extract_clumps(groom, **ONE_CLUMP)
    assert sel.clump_count == 1
    np.testing.assert_array_equal(sel.is_guide, [False, False, False, False, True])
    assert (sel.guideid == 4).all()
    gen = extract_clumps(groom, mode="generate", guide_points=8, **ONE_CLUMP)
    centre = gen.guides.points
    np.testing.assert_allclose(centre[:, :2], 0.0002, atol=1e-3)
    assert centre[0, 2] == pytest.approx(0.05, abs=0.08) and centre[-1, 2] == pytest.approx(0.95, abs=0.08)
    assert (gen.guideid == 0).all() and not gen.is_guide.any()


def test_straightness_bias_prefers_straight_over_wavy():
    t = np.linspace(0, 1, 81)
    outer = [np.stack([0 * t + x, 0 * t + y, t], 1) for x, y in ((0.05, 0), (-0.05, 0), (0, 0.05), (0, -0.05))]
    wavy = np.stack([0 * t, 0.003 * np.sin(t * 30), t], 1)  # the most central, but wavy
    straight = np.stack([0 * t + 0.008, 0 * t, t], 1)
    groom = Groom(np.concatenate([wavy, straight] + outer).astype(np.float32), [81] * 6)
    no_bias = extract_clumps(groom, straightness_bias=0.0, length_bias=0.0, **ONE_CLUMP)
    assert no_bias.is_guide[0]
    biased = extract_clumps(groom, straightness_bias=20.0, length_bias=0.0, **ONE_CLUMP)
    assert biased.is_guide[1]


def test_curve_under_min_length_ratio_is_never_selected():
    centre_short = parallel_bundle([[0, 0, 0]], length=0.3)
    rest = parallel_bundle([[0.05, 0, 0], [-0.05, 0, 0]])
    groom = Groom(np.concatenate([centre_short[0], rest[0]]), centre_short[1] + rest[1])
    for ratio in (0.5, 0.9):
        result = extract_clumps(groom, min_length_ratio=ratio, length_bias=0.0, straightness_bias=0.0, **ONE_CLUMP)
        assert not result.is_guide[0]
    assert extract_clumps(groom, min_length_ratio=0.0, length_bias=0.0, **ONE_CLUMP).is_guide.sum() == 1


def test_cylinder_width_and_radius():
    rng = np.random.default_rng(0)
    radius = 0.2
    n = 4000
    r = radius * np.sqrt(rng.random(n))  # uniformly filled disc
    a = rng.uniform(0, 2 * np.pi, n)
    offsets = np.stack([r * np.cos(a), r * np.sin(a), np.zeros(n)], 1)
    pts, counts = parallel_bundle(np.concatenate([[[0, 0, 0]], offsets]), points=41, length=4.0)
    groom = Groom(pts, counts)
    result = extract_clumps(groom, slab_fraction=0.05, **ONE_CLUMP)
    assert np.linalg.norm(result.guides.roots[0, :2]) < 0.01
    # mean distance to the axis of a uniform disc is 2R/3; within 3% along the whole length
    np.testing.assert_allclose(result.clump_width, 2 * radius / 3, rtol=0.03)
    assert result.clump_radius[0] == pytest.approx(radius, rel=0.03)
    np.testing.assert_array_equal(result.guides.point_attributes["clumpwidth"], result.clump_width)


@pytest.mark.parametrize("binning", ["arc", "planes"])
def test_generate_averages_point_attributes_per_bin(binning):
    pts, counts = parallel_bundle([[0.01, 0, 0], [-0.01, 0, 0]], points=101)
    z = pts[:, 2]
    ramp = np.stack([z, 2 * z, np.ones_like(z)], 1).astype(np.float32)
    groom = Groom(pts, counts, {"width": z.astype(np.float32) * 3, "Cd": ramp, "tag": np.repeat([3, 7], 101)},
                  {"density": np.array([1.0, 3.0], np.float32), "group": np.array([5, 5])})
    result = extract_clumps(groom, mode="generate", guide_points=10, smoothing_iterations=0,
                            generate_binning=binning, **ONE_CLUMP)
    if binning == "planes":  # points at the bin centres along the clump, attributes the bin means
        bin_centre = (np.arange(10) + 0.5) / 10
        np.testing.assert_allclose(result.guides.points[:, 2], bin_centre, atol=0.02)
        want_width, want_cd = 3 * bin_centre, 2 * bin_centre
    else:  # points at regular arc slices from root to tip; each bin gathers the points nearest its guide point
        np.testing.assert_allclose(result.guides.points[:, 2], np.arange(10) / 9, atol=1e-6)
        spacing = 1 / 9
        low = np.clip((np.arange(10) - 0.5) * spacing, 0, 1)
        high = np.clip((np.arange(10) + 0.5) * spacing, 0, 1)
        want_width, want_cd = 3 * (low + high) / 2, 2 * (low + high) / 2  # half bins at the two ends
    np.testing.assert_allclose(result.guides.point_attributes["width"], want_width, atol=0.02)
    np.testing.assert_allclose(result.guides.point_attributes["Cd"][:, 1], want_cd, atol=0.02)
    np.testing.assert_allclose(result.guides.curve_attributes["density"], [2.0], atol=1e-5)
    assert result.guides.curve_attributes["group"].tolist() == [5]
    assert result.guides.point_attributes["tag"].tolist() == [3] * 10  # a tie goes to the smaller value


def test_external_ids_give_exactly_those_clumps():
    sg = synthetic.head_hair(2000, seed=3)
    ids = np.where(sg.truth >= 0, sg.truth * 7 + 1000, -5)
    groom = Groom(sg.groom.points, sg.groom.curve_vertex_counts, curve_attributes={"clumpid": ids})
    result = extract_clumps(groom, clump_ids=True)
    strays = ids < 0
    assert result.clump_count == len(np.unique(ids[~strays])) + strays.sum()
    _, first = np.unique(ids[~strays], return_index=True)
    for a, b in ((result.clumpid[~strays], ids[~strays]),):
        pairs = np.unique(np.stack([a, b], 1), axis=0)
        assert len(pairs) == len(np.unique(a)) == len(np.unique(b))
    assert len(np.unique(result.clumpid[strays])) == strays.sum()
    with pytest.raises(GroomError, match="nosuch"):
        extract_clumps(groom, clump_ids="nosuch")
    with pytest.raises(GroomError, match="one id per curve"):
        extract_clumps(groom, clump_ids=np.zeros(5, int))


@pytest.mark.parametrize("mode", ["select", "generate"])
def test_guide_invariants_on_synthetic(mode):
    sg = synthetic.make_groom("curly_hair", 3000, seed=2)
    result = extract_clumps(sg.groom, mode=mode)
    k = result.clump_count
    assert result.guides.curve_count == k
    if mode == "select":
        assert result.is_guide.sum() == k
        np.testing.assert_array_equal(result.clumpid[result.guideid], result.clumpid)
        assert result.is_guide[result.guideid].all()
    else:
        np.testing.assert_array_equal(result.guideid, result.clumpid)
        # generated roots lie near the root centroid of their clump
        roots = sg.groom.roots
        centroid = np.stack([np.bincount(result.clumpid, roots[:, i], k) for i in range(3)], 1) / np.bincount(result.clumpid, minlength=k)[:, None]
        g_roots = result.guides.roots
        assert np.median(np.linalg.norm(g_roots - centroid, axis=1)) < 1.0
    assert np.isfinite(result.clump_width).all() and (result.clump_width >= 0).all()
    assert (result.clump_width > 0).mean() > 0.9
    assert np.isfinite(result.clump_radius).all() and (result.clump_radius > 0).all()
    assert result.clump_color.shape == (k, 3) and (result.clump_color >= 0).all() and (result.clump_color <= 1).all()


def test_selected_guides_are_the_groom_curves_with_their_attributes(device):
    sg = synthetic.head_hair(800, seed=6)
    g = sg.groom
    rng = np.random.default_rng(0)
    groom = Groom(g.points + np.float32(1234.5), g.curve_vertex_counts,
                  {"width": rng.uniform(size=g.point_count).astype(np.float32)},
                  {"strand": np.arange(g.curve_count) * 3})
    result = extract_clumps(groom, device=device)
    chosen = np.flatnonzero(result.is_guide)
    # one guide per clump, in clump order: guide k is the guide of clump k
    order = np.argsort(result.clumpid[chosen], kind="stable")
    want = groom.subset(chosen[order])
    np.testing.assert_array_equal(result.guides.points, want.points)
    np.testing.assert_array_equal(result.guides.curve_vertex_counts, want.curve_vertex_counts)
    np.testing.assert_array_equal(result.guides.point_attributes["width"], want.point_attributes["width"])
    np.testing.assert_array_equal(result.guides.curve_attributes["strand"], want.curve_attributes["strand"])
    np.testing.assert_array_equal(result.guideid, chosen[order][result.clumpid])
