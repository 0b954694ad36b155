"""Guide selection, generation, width and radius against hand-built grooms with known answers."""

import warnings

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
        sizes = np.bincount(result.clumpid, minlength=k)[:, None]
        centroid = np.stack([np.bincount(result.clumpid, roots[:, i], k) for i in range(3)], 1) / sizes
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


# ---- selection scores: numpy oracle of the weighted centroid distance ----

def score_oracle(groom, straightness_bias, length_bias, min_length_ratio=0.5, slices=16):
    """Guide score of every curve of a one-clump groom, straight from the definition: mean distance
    to the centroid at ``slices`` arc slices of the longest curve (the tip standing in past a
    curve's end; the centroid averages the curves that reach a slice), relative to the longest,
    times ``1 + bias x penalty`` for straightness and length, the penalties normalised by their
    spread over eligible curves; +inf for curves that are not eligible."""
    offsets = groom.curve_offsets
    curves = [groom.points[offsets[c]:offsets[c + 1]].astype(np.float64) for c in range(groom.curve_count)]
    arcs = [np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]) for p in curves]
    length = np.array([a[-1] for a in arcs])
    longest = length.max()
    t = np.arange(slices) * (longest / (slices - 1))
    samples = np.stack([np.stack([np.interp(t, a, p[:, i]) for i in range(3)], 1) for a, p in zip(arcs, curves)])
    reached = t[None] <= length[:, None] * 1.000001
    reached[:, 0] = True
    centroid = (samples * reached[..., None]).sum(0) / reached.sum(0)[:, None]
    distance = np.linalg.norm(samples - centroid[None], axis=2).mean(1) / longest
    straightness = np.array([min(np.linalg.norm(p[-1] - p[0]) / a[-1], 1.0) for a, p in zip(arcs, curves)])
    ratio = length / longest
    eligible = ratio >= min_length_ratio
    bend, short = 1 - straightness, 1 - ratio

    def penalty(x):
        low, high = x[eligible].min(), x[eligible].max()
        return np.clip((x - low) / (high - low), 0, 1) if high > low else np.zeros_like(x)

    score = distance * (1 + straightness_bias * penalty(bend)) * (1 + length_bias * penalty(short))
    return np.where(eligible, score, np.inf), straightness, ratio


def varied_bundle(seed, count=12):
    """One clump of straight and wavy curves of different lengths and offsets along z."""
    rng = np.random.default_rng(seed)
    pts, counts = [], []
    for c in range(count):
        n = int(rng.integers(20, 40))
        length = rng.uniform(0.4, 1.0)
        t = np.linspace(0, length, n)
        offset = rng.normal(0, 0.03, 2)
        wave = rng.uniform(0, 0.01) * np.sin(t * rng.uniform(15, 40))
        pts.append(np.stack([offset[0] + wave, offset[1] + 0 * t, t], 1))
        counts.append(n)
    return Groom(np.concatenate(pts).astype(np.float32), counts)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("biases", [(0.0, 0.0), (0.5, 0.5), (3.0, 0.0), (0.0, 3.0), (40.0, 40.0)])
def test_selection_matches_the_score_oracle(seed, biases):
    groom = varied_bundle(seed)
    score, _, _ = score_oracle(groom, *biases)
    result = extract_clumps(groom, straightness_bias=biases[0], length_bias=biases[1], **ONE_CLUMP)
    chosen = int(np.flatnonzero(result.is_guide)[0])
    assert score[chosen] <= score.min() * (1 + 1e-4)


def test_bias_zero_picks_the_most_central_and_large_biases_the_straightest_or_longest():
    groom = varied_bundle(4)
    distance, straightness, ratio = score_oracle(groom, 0.0, 0.0)
    eligible = np.isfinite(distance)
    assert np.argmin(distance) != np.argmax(np.where(eligible, straightness, -1))
    assert np.argmin(distance) != np.argmax(ratio)
    picks = {}
    for name, sb, lb in (("central", 0.0, 0.0), ("straight", 1e4, 0.0), ("long", 0.0, 1e4)):
        result = extract_clumps(groom, straightness_bias=sb, length_bias=lb, **ONE_CLUMP)
        picks[name] = int(np.flatnonzero(result.is_guide)[0])
    assert picks["central"] == np.argmin(distance)
    assert picks["straight"] == np.argmax(np.where(eligible, straightness, -1))
    assert picks["long"] == np.argmax(ratio)


def test_raising_the_straightness_bias_never_picks_a_less_straight_curve():
    groom = varied_bundle(5)
    _, straightness, _ = score_oracle(groom, 0.0, 0.0)
    chosen = [int(np.flatnonzero(extract_clumps(groom, straightness_bias=b, length_bias=0.0, **ONE_CLUMP).is_guide)[0])
              for b in (0.0, 0.5, 2.0, 10.0, 100.0, 1e4)]
    assert np.all(np.diff(straightness[chosen]) >= 0)


def test_defaults_keep_a_central_curve_a_little_short_and_wavy():
    # the case: the central curve is 92 % of the longest and slightly wavy; the others are
    # long and straight but 0.02 off the centre. Additive penalties (0.5 x 0.08 = 0.04) chose an outer one.
    t = np.linspace(0, 1, 81)
    ring = [np.stack([0 * t + 0.02 * np.cos(a), 0 * t + 0.02 * np.sin(a), t], 1) for a in np.arange(8) * np.pi / 4]
    tc = t * 0.92
    centre = np.stack([0.002 * np.sin(tc * 40), 0 * tc, tc], 1)
    groom = Groom(np.concatenate(ring + [centre]).astype(np.float32), [81] * 9)
    result = extract_clumps(groom, **ONE_CLUMP)
    assert result.is_guide[8]


def test_equal_scores_go_to_the_lower_curve_index(device):
    offsets = [[0.05, 0, 0], [-0.05, 0, 0], [0, 0, 0], [0, 0.05, 0], [0, -0.05, 0], [0, 0, 0]]
    pts, counts = parallel_bundle(offsets)
    result = extract_clumps(Groom(pts, counts), device=device, **ONE_CLUMP)
    np.testing.assert_array_equal(np.flatnonzero(result.is_guide), [2])


# ---- generation binned by arc length ----

def hook_bundle(offsets_y=(-0.04, -0.02, 0.02, 0.04), points=60):
    """Curves that rise over a half circle and fall back past their roots (like hair over the
    scalp), offset across the bend's plane, so at equal arc length their mean is the centre path."""
    s = np.linspace(0, 1, points)
    angle = np.clip(s / 0.5, 0, 1) * np.pi
    radius = 0.3
    arc_left = np.clip(s - 0.5, 0, None)
    centre = np.stack([radius - radius * np.cos(angle), 0 * s, radius * np.sin(angle) - arc_left * 1.5], 1)
    curves = [centre + np.array([0.0, y, 0.0]) for y in offsets_y]
    return Groom(np.concatenate(curves).astype(np.float32), [points] * len(offsets_y)), centre


def nearest_distance(p, line):
    from oracles import point_polyline_distance

    return np.array([point_polyline_distance(q, line) for q in p])


def test_arc_binning_follows_a_bent_clump_where_planes_do_not(device):
    groom, centre = hook_bundle()
    fine = np.repeat(centre, 1, axis=0)
    arc = extract_clumps(groom, device=device, mode="generate", smoothing_iterations=0, **ONE_CLUMP)
    planes = extract_clumps(groom, device=device, mode="generate", generate_binning="planes", smoothing_iterations=0,
                            **ONE_CLUMP)
    arc_distance = nearest_distance(arc.guides.points, fine)
    planes_distance = nearest_distance(planes.guides.points, fine)
    assert arc_distance.max() < 1e-4
    assert planes_distance.mean() > 100 * max(arc_distance.mean(), 1e-6)
    np.testing.assert_allclose(arc.guides.points[0], centre[0], atol=1e-5)
    np.testing.assert_allclose(arc.guides.points[-1], centre[-1], atol=1e-4)


def test_arc_smoothing_moves_points_no_further_than_the_centroids_standard_error():
    offsets_y = (-0.04, -0.02, 0.02, 0.04)
    groom, centre = hook_bundle(offsets_y)
    result = extract_clumps(groom, mode="generate", smoothing_iterations=50, smoothing_strength=1.0, **ONE_CLUMP)
    unsmoothed = extract_clumps(groom, mode="generate", smoothing_iterations=0, **ONE_CLUMP)
    moved = np.linalg.norm(result.guides.points - unsmoothed.guides.points, axis=1)
    spread = np.sqrt(np.mean(np.square(offsets_y)))  # every slice: the members' RMS distance to the centroid
    bound = spread / np.sqrt(3) / np.sqrt(len(offsets_y))
    assert moved.max() <= bound * (1 + 1e-4) + 1e-6
    assert moved.max() >= bound * 0.5  # it did smooth: the half circle pulls the points inward
    assert moved[0] == 0 and moved[-1] == 0


def test_planes_smoothing_keeps_a_wave():
    """An outside trial: planes binning's smoothing, unbounded, flattened a wave of amplitude 0.12
    to 0.02 (50 passes at full strength); each point now moves no further than its bin mean's
    standard error, as in arc binning."""
    z = np.linspace(0.0, 1.0, 201)
    curves = [np.stack([0.12 * np.sin(4 * np.pi * z), np.full_like(z, y), z], 1) for y in (-0.04, -0.02, 0, 0.02, 0.04)]
    groom = Groom(np.concatenate(curves).astype(np.float32), [201] * 5)
    runs = [extract_clumps(groom, mode="generate", generate_binning="planes", guide_points=32, smoothing_iterations=it,
                           smoothing_strength=1.0, **ONE_CLUMP).guides.points for it in (0, 50)]
    unsmoothed, smoothed = (np.abs(p[:, 0]).max() for p in runs)
    assert unsmoothed > 0.11
    assert smoothed > 0.95 * unsmoothed
    # a bin holds about 31 points (5 curves x 201 / 32), each within 0.06 of the bin's mean (0.04
    # across, the wave's slope over a bin), so the bound sqrt(sum d^2 / 3) / n is under
    # 0.06 / sqrt(3 x 25)
    moved = np.linalg.norm(runs[1] - runs[0], axis=1)
    assert 0.0 < moved.max() < 0.06 / np.sqrt(75)


def test_arc_guide_runs_to_the_longest_members_tip_not_past_it(device):
    lengths = [1.0, 0.9, 0.7, 0.5, 0.45]
    offsets = [[0.004, 0.0], [0.03, 0.0], [-0.03, 0.0], [0.0, 0.03], [0.0, -0.03]]
    pts, counts = [], []
    for (x, y), length in zip(offsets, lengths):
        t = np.linspace(0, length, 30)
        pts.append(np.stack([x + 0 * t, y + 0 * t, t], 1))
        counts.append(30)
    groom = Groom(np.concatenate(pts).astype(np.float32), counts)
    result = extract_clumps(groom, device=device, mode="generate", **ONE_CLUMP)
    guide = result.guides.points
    np.testing.assert_allclose(guide[-1], [0.004, 0.0, 1.0], atol=1e-5)  # the longest member's tip
    np.testing.assert_allclose(guide[0], np.mean(np.asarray(offsets), 0).tolist() + [0.0], atol=1e-5)
    assert guide[:, 2].max() <= 1.0 + 1e-5
    assert np.all(np.diff(guide[:, 2]) > 0)


def turn_degrees(points):
    """Largest angle between consecutive segments of a polyline, in degrees."""
    d = np.diff(points.astype(np.float64), axis=0)
    d = d[np.linalg.norm(d, axis=1) > 0]
    d /= np.linalg.norm(d, axis=1)[:, None]
    return float(np.degrees(np.arccos(np.clip((d[:-1] * d[1:]).sum(1), -1, 1))).max())


def test_arc_guide_does_not_jump_where_shorter_members_end(device):
    """Straight members: six short ones on one side, two long ones on the other, 0.4 apart. The
    centroid of those reaching a slice jumps sideways where the short ones end (a turn of about 75
    degrees at once; on ponytail_side such jumps folded guides back by up to 174 degrees); the
    guide closes in on the long members over the next slices instead (half a step a slice), and
    ends near their tips."""
    pts, counts = [], []
    for i in range(8):
        short = i < 6
        x, y = (0.2, 0.01 * i) if short else (-0.2, 0.01 * (i - 6))
        t = np.linspace(0, 0.5 if short else 1.0, 30)
        pts.append(np.stack([x + 0 * t, y + 0 * t, t], 1))
        counts.append(30)
    groom = Groom(np.concatenate(pts).astype(np.float32), counts)
    guide = extract_clumps(groom, device=device, mode="generate", smoothing_iterations=0, **ONE_CLUMP).guides.points
    assert turn_degrees(guide) < 60.0
    assert abs(guide[-1, 2] - 1.0) < 1e-5 and np.linalg.norm(guide[-1, :2] - [-0.2, 0.005]) < 0.05
    assert np.all(np.diff(guide[7:, 0]) < 0)  # closing in, slice by slice
    np.testing.assert_allclose(guide[0], [0.1, np.mean([0.01 * i for i in range(6)] + [0.0, 0.01]), 0.0], atol=1e-5)
    # before the short members end, the guide is their centroid
    np.testing.assert_allclose(guide[:7, 0], 0.1, atol=1e-5)


def test_arc_bins_that_no_point_reaches_are_interpolated():
    pts = np.array([[0.01, 0, 0], [0.01, 0, 0.45], [0.01, 0, 1.0], [-0.01, 0, 0], [-0.01, 0, 0.45], [-0.01, 0, 1.0]],
                   np.float32)
    groom = Groom(pts, [3, 3], {"width": pts[:, 2].copy()})
    result = extract_clumps(groom, mode="generate", guide_points=16, smoothing_iterations=0, **ONE_CLUMP)
    np.testing.assert_allclose(result.guides.points[:, 2], np.arange(16) / 15, atol=1e-6)
    # filled bins 0 (z 0), 7 (z 0.45, nearest guide point 6.75) and 15 (z 1); the rest blend linearly
    b = np.arange(16)
    want = np.where(b <= 7, 0.45 * b / 7, 0.45 + 0.55 * (b - 7) / 8)
    np.testing.assert_allclose(result.guides.point_attributes["width"], want, atol=1e-5)


def member_slab_distance(member, centre, tangent, half):
    """A member's distance to a guide point from the definition: the nearest, measured in the
    slab's plane, of its points inside the slab and of the points where its segments cross the
    slab's middle plane; None if it has neither."""
    rel = member - centre
    along = rel @ tangent
    inside = np.abs(along) <= half
    candidates = list(np.linalg.norm(rel[inside] - along[inside, None] * tangent, axis=1))
    for i in np.flatnonzero(along[:-1] * along[1:] < 0):
        cross = rel[i] + along[i] / (along[i] - along[i + 1]) * (rel[i + 1] - rel[i])
        candidates.append(np.linalg.norm(cross - (cross @ tangent) * tangent))
    return min(candidates) if candidates else None


def width_oracle(groom, clumpid, guides, slab_fraction, skip=None):
    """Clump width at every guide point and radius per clump, in float64, from the definition: at
    each guide point the members' distances (:func:`member_slab_distance`), their mean the width,
    sqrt(2) x their RMS averaged along the guide the radius."""
    width, radius = [], []
    offsets = guides.curve_offsets
    skip = set() if skip is None else set(np.asarray(skip).tolist())
    points = groom.points.astype(np.float64)
    for k in range(guides.curve_count):
        g = guides.points[offsets[k]:offsets[k + 1]].astype(np.float64)
        arc = np.linalg.norm(np.diff(g, axis=0), axis=1).sum()
        members = [points[groom.curve_offsets[c]:groom.curve_offsets[c + 1]]
                   for c in np.flatnonzero(clumpid == k) if c not in skip]
        rms = []
        for i in range(len(g)):
            low, high = max(i - 1, 0), min(i + 1, len(g) - 1)
            while np.linalg.norm(g[high] - g[low]) == 0 and (low > 0 or high < len(g) - 1):
                low, high = max(low - 1, 0), min(high + 1, len(g) - 1)  # repeated points
            d = g[high] - g[low]
            tangent = d / np.linalg.norm(d) if np.linalg.norm(d) > 0 else np.array([0, 0, 1.0])
            found = [member_slab_distance(m, g[i], tangent, 0.5 * slab_fraction * arc) for m in members]
            r = np.array([x for x in found if x is not None])
            width.append(r.mean() if r.size else 0.0)
            if r.size:
                rms.append(np.sqrt(2) * np.sqrt(np.mean(r * r)))
        radius.append(np.mean(rms) if rms else 0.0)
    return np.array(width), np.array(radius)


def helix_tube(turns=6.0, members=12, offset=0.1, points=200):
    """A coil (radius 1, 0.6 a turn) and ``members`` curves ``offset`` from it in its normal plane."""
    t = np.linspace(0, 2 * np.pi * turns, points)
    axis = np.stack([np.cos(t), t / (2 * np.pi) * 0.6, np.sin(t)], 1)
    tangent = np.gradient(axis, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.stack([np.cos(t), np.zeros_like(t), np.sin(t)], 1)
    binormal = np.cross(tangent, normal)
    curves = []
    for a in np.linspace(0, 2 * np.pi, members, endpoint=False):
        curves.append(axis + offset * (np.cos(a) * normal + np.sin(a) * binormal))
    return Groom(np.concatenate(curves).astype(np.float32), [points] * members)


@pytest.mark.parametrize("mode", ["select", "generate"])
def test_a_coils_width_is_its_tubes_not_its_turns(mode):
    """Members 0.1 around a coil of 6 turns: the other turns cross every slab's plane too, about 2
    away; each member counts at its nearest place in the slab, so the selected guide (a member)
    measures the tube: the others lie 2 x 0.1 x sin(angle / 2) from it, 0.13 on average (the
    turns counted, the median width was 1.68). Both modes match the oracle."""
    groom = helix_tube()
    result = extract_clumps(groom, mode=mode, guide_points=64, **ONE_CLUMP)
    assert result.clump_count == 1
    skip = np.flatnonzero(result.is_guide) if mode == "select" else None
    width, radius = width_oracle(groom, result.clumpid, result.guides, 0.05, skip)
    np.testing.assert_allclose(result.clump_width, width, rtol=2e-3, atol=1e-4)
    np.testing.assert_allclose(result.clump_radius, radius, rtol=2e-3, atol=1e-4)
    if mode == "select":
        inner = result.clump_width[2:-2]  # the ends' tangents lean: their slabs cut the tube aslant
        assert 0.11 < np.median(inner) < 0.15 and inner.max() < 0.2
        assert result.clump_radius[0] < 0.25


def test_members_whose_points_step_over_a_thin_slab_still_count():
    """Four curves of 11 points 0.3 from a straight guide's line and four short ones: the slabs
    (0.5 thick) past the short ones' ends hold no point of the long ones at some guide points, but
    the long ones cross every slab's plane."""
    long = [np.stack([np.full(11, x), np.full(11, y), np.linspace(0, 10, 11)], 1)
            for x, y in ((0.3, 0), (-0.3, 0), (0, 0.3), (0, -0.3))]
    short = [np.stack([np.full(6, x), np.full(6, y), np.linspace(0, 5, 6)], 1)
             for x, y in ((0.3, 0), (-0.3, 0), (0, 0.3), (0, -0.3))]
    groom = Groom(np.concatenate(long + short).astype(np.float32), [11] * 4 + [6] * 4)
    result = extract_clumps(groom, mode="generate", guide_points=21, slab_fraction=0.05, **ONE_CLUMP)
    assert np.all(result.clump_width[1:-1] > 0.29), result.clump_width
    np.testing.assert_allclose(result.clump_width[1:-1], 0.3, atol=0.02)


@pytest.mark.parametrize("mode,binning", [("select", "arc"), ("generate", "arc"), ("generate", "planes")])
def test_width_and_radius_match_the_oracle_around_each_kind_of_guide(mode, binning):
    groom = synthetic.make_groom("curly_hair", 700, seed=4).groom
    result = extract_clumps(groom, mode=mode, generate_binning=binning, slab_fraction=0.08)
    skip = np.flatnonzero(result.is_guide) if mode == "select" else None
    width, radius = width_oracle(groom, result.clumpid, result.guides, 0.08, skip)
    np.testing.assert_allclose(result.clump_width, width, rtol=2e-3, atol=1e-4)
    np.testing.assert_allclose(result.clump_radius, radius, rtol=2e-3, atol=1e-4)


@pytest.mark.parametrize("parts", [None, 3, 32])
@pytest.mark.parametrize("clumps", [1, 3, 90])
@pytest.mark.parametrize("mode", ["select", "generate"])
def test_width_and_radius_match_the_oracle_for_clumps_of_any_size(mode, clumps, parts, monkeypatch):
    """Given clumps (one of all 700 curves, a few of hundreds, many small ones): each clump's sums
    are added by many threads, a chunk of its members each (shared among ``parts`` threads, as
    CUDA does for a small groom), so a clump of any size is summed whole, once; the fixed-point
    sums give the same widths to the bit however the members are shared."""
    from warp_clumps import width

    groom = synthetic.make_groom("curly_hair", 700, seed=2).groom
    ids = np.random.default_rng(clumps).permutation(np.arange(700) % clumps)
    monkeypatch.setattr(width, "SLAB_PARTS", parts)
    result = extract_clumps(groom, mode=mode, clump_ids=ids, slab_fraction=0.08)
    if parts is not None:
        monkeypatch.setattr(width, "SLAB_PARTS", None)
        whole = extract_clumps(groom, mode=mode, clump_ids=ids, slab_fraction=0.08)
        np.testing.assert_array_equal(result.clump_width, whole.clump_width)
        np.testing.assert_array_equal(result.clump_radius, whole.clump_radius)
    assert result.clump_count == clumps
    skip = np.flatnonzero(result.is_guide) if mode == "select" else None
    width, radius = width_oracle(groom, result.clumpid, result.guides, 0.08, skip)
    np.testing.assert_allclose(result.clump_width, width, rtol=2e-3, atol=1e-4)
    np.testing.assert_allclose(result.clump_radius, radius, rtol=2e-3, atol=1e-4)


@pytest.mark.parametrize("points", [(2, 2), (3, 9), (8, 8), (9, 17), (32, 32)])
def test_slab_sums_give_the_same_widths_eight_points_at_a_time(points, device, monkeypatch):
    """A member's points loaded eight at a time (its last group partly past its end, or a member
    shorter than eight), and the groups that cannot reach a slab passed over, give the widths and
    radii of one point at a time, to the bit."""
    from warp_clumps import width

    groom = synthetic.head_hair(300, seed=4, points_per_curve=points).groom
    runs = _slab_variant_runs(groom, device, monkeypatch)
    for run in runs[1:]:
        np.testing.assert_array_equal(run.clump_width, runs[0].clump_width)
        np.testing.assert_array_equal(run.clump_radius, runs[0].clump_radius)
    assert np.count_nonzero(runs[0].clump_width) > 0
    assert width.SLAB_SKIP_FAR and width.SLAB_LOADS_AT_ONCE


@pytest.mark.parametrize("kind", ["curly_hair", "coil", "far_from_origin"])
@pytest.mark.parametrize("mode", ["select", "generate"])
def test_slab_sums_passing_over_far_groups_change_no_width(kind, mode, device, monkeypatch):
    """Coils (whose turns leave a slab and come back to it, crossing it many times), curves of
    hundreds of points and a groom far from the origin (where a float's rounding is largest
    against the slab's thickness): passing over the groups of eight points that cannot reach a
    slab changes no width or radius, to the bit, from one point at a time."""
    if kind == "curly_hair":
        groom = synthetic.curly_hair(400, seed=3).groom
    elif kind == "coil":
        # 40 coils of 6 turns, 300 points each, in clumps of 8 around each other
        t = np.linspace(0.0, 12.0 * np.pi, 300)
        rng = np.random.default_rng(2)
        curves = []
        for c in range(40):
            centre = np.array([c // 8 * 3.0, 0.0, 0.0]) + rng.normal(0.0, 0.05, 3)
            curves.append(np.stack([centre[0] + 0.3 * np.cos(t), centre[1] + 0.3 * np.sin(t),
                                    centre[2] + t / (12.0 * np.pi) * 2.0], axis=1))
        groom = Groom(np.concatenate(curves).astype(np.float32), np.full(40, 300))
    else:
        made = synthetic.head_hair(300, seed=6).groom
        groom = Groom((made.points.astype(np.float64) + 4.0e4).astype(np.float32), made.curve_vertex_counts)
    runs = _slab_variant_runs(groom, device, monkeypatch, mode=mode)
    for run in runs[1:]:
        np.testing.assert_array_equal(run.clump_width, runs[0].clump_width)
        np.testing.assert_array_equal(run.clump_radius, runs[0].clump_radius)
    assert np.count_nonzero(runs[0].clump_width) > 0


def _slab_variant_runs(groom, device, monkeypatch, mode="select"):
    """The same clumps' widths one point at a time, eight at a time, and eight at a time with the
    far groups passed over."""
    from warp_clumps import width

    ids = np.arange(groom.curve_count) % 7 if groom.curve_count > 40 else np.arange(groom.curve_count) // 8
    runs = []
    for eight, skip in ((False, False), (True, False), (True, True)):
        monkeypatch.setattr(width, "SLAB_LOADS_AT_ONCE", eight)
        monkeypatch.setattr(width, "SLAB_SKIP_FAR", skip)
        runs.append(extract_clumps(groom, device=device, clump_ids=ids, slab_fraction=0.08, mode=mode))
    monkeypatch.undo()
    return runs


def test_generation_is_deterministic_and_binning_is_validated(device):
    groom = synthetic.make_groom("head_hair", 1500, seed=5).groom
    runs = [extract_clumps(groom, device=device, mode="generate", generate_binning=b) for b in ("arc", "arc", "planes")]
    np.testing.assert_array_equal(runs[0].guides.points, runs[1].guides.points)
    np.testing.assert_array_equal(runs[0].clump_width, runs[1].clump_width)
    assert not np.array_equal(runs[0].guides.points, runs[2].guides.points)
    with pytest.raises(GroomError, match="generate_binning"):
        extract_clumps(groom, mode="generate", generate_binning="spiral")


def test_cli_takes_generate_binning():
    from warp_clumps.cli import _params, _parser

    args = _parser().parse_args(["demo", "--mode", "generate", "--generate-binning", "planes"])
    args.clump_attribute = "clumpid"
    assert _params(args).generate_binning == "planes"
    with pytest.raises(SystemExit):
        _parser().parse_args(["demo", "--generate-binning", "spiral"])


@pytest.mark.parametrize("kind, curves, options", [("sparse_guides", 300, {}),
                                                    ("sparse_guides", 300, {"smoothing_iterations": 0}),
                                                    ("partial_fur", 800, {"samples": 4})])
def test_arc_guides_are_barely_longer_than_their_longest_member(kind, curves, options):
    """Where shorter members end, the plain centroid jumped, and its path ran up to 56% longer than
    any member of the clump; the pulled path's steps are at most 1.5 members' steps, and on these
    grooms it stays within 7% (keeping every step at the members' length was tried: it left the
    guide behind the centroid for good, the centre ratio of flat fur 0.09 -> 0.61)."""
    groom = synthetic.make_groom(kind, curves, seed=1).groom
    result = extract_clumps(groom, mode="generate", **options)

    def lengths(g):
        d = np.linalg.norm(np.diff(g.points.astype(np.float64), axis=0), axis=1)
        same = g.curve_index_per_point[:-1] == g.curve_index_per_point[1:]
        return np.bincount(g.curve_index_per_point[:-1][same], d[same], minlength=g.curve_count)

    longest = np.zeros(result.clump_count)
    np.maximum.at(longest, result.clumpid, lengths(groom))
    assert (lengths(result.guides) <= longest * 1.07).all()


@pytest.mark.parametrize("value", [1e-31, 0.0, 1e-20])
def test_generated_attributes_keep_tiny_and_zero_values(value):
    """A float point attribute below about 6e-30 averaged to 0 (its fixed-point scale overflowed
    float32), and an all-zero one warned of an overflow."""
    g = synthetic.head_hair(200, seed=1).groom
    groom = Groom(g.points, g.curve_vertex_counts, {"w": np.full(g.point_count, value, np.float32)})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = extract_clumps(groom, mode="generate")
    np.testing.assert_allclose(result.guides.point_attributes["w"], value, rtol=1e-5, atol=0)


@pytest.mark.parametrize("mode", ["select", "generate"])
def test_radius_holds_in_a_groom_far_wider_than_its_clumps(mode):
    """A clump 0.3 wide and one curve 1e5 away: the squares of member distances were summed in
    fixed point scaled to the groom's extent, so every square under (extent / 13,000)^2 became 0,
    and the clump's radius with it (widths, summed unsquared, stayed right)."""
    groom = synthetic.make_groom("head_hair", 200, seed=2).groom
    ids = np.zeros(groom.curve_count, dtype=np.int64)
    alone = extract_clumps(groom, mode=mode, clump_ids=ids)
    far = np.concatenate([groom.points, groom.points[:groom.curve_vertex_counts[0]] + np.float32([1e5, 0, 0])])
    wide = Groom(far, np.r_[groom.curve_vertex_counts, groom.curve_vertex_counts[0]])
    result = extract_clumps(wide, mode=mode, clump_ids=np.r_[ids, 1])
    assert alone.clump_radius[0] > 0
    np.testing.assert_allclose(result.clump_radius[0], alone.clump_radius[0], rtol=1e-3)
    np.testing.assert_allclose(result.clump_width[:alone.clump_width.size], alone.clump_width, rtol=1e-3, atol=1e-6)


def test_a_guide_with_repeated_points_measures_along_itself():
    """Five straight curves rising gently along x, each with its middle point written three
    times: at the guide's repeated point the central difference was zero, the slab was cut
    across +z instead, and it met two members near their roots and tips, 0.5 away (27.6 in a
    clump 2 wide on ponytail_side). The nearest distinct points either side now give the
    tangent."""
    x = np.linspace(0, 1, 11)
    curves = [np.stack([x, np.full(11, y), 0.2 * x + w], 1) for y, w in ((0, 0), (0.1, 0), (-0.1, 0), (0, 0.1),
                                                                       (0, -0.1))]
    curves = [np.insert(c, [5, 5], c[[5, 5]], axis=0) for c in curves]
    groom = Groom(np.concatenate(curves).astype(np.float32), [13] * 5)
    result = extract_clumps(groom, slab_fraction=0.05, **ONE_CLUMP)
    skip = np.flatnonzero(result.is_guide)
    width, radius = width_oracle(groom, result.clumpid, result.guides, 0.05, skip)
    np.testing.assert_allclose(result.clump_width, width, rtol=2e-3, atol=1e-4)
    middle = result.clump_width[4:9]
    assert np.ptp(middle) < 0.02 and middle.max() < 0.2, middle
