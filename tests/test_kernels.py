"""Kernels against brute-force numpy oracles."""

import numpy as np
import pytest
import warp as wp
from oracles import relative_distance, resample_exact
from warp_clumps.kernels import neighbours as nk
from warp_clumps.kernels.reduce import keep_max_float, keep_min_float

from warp_clumps import Groom
from warp_clumps.clustering import nearest_roots, neighbour_distances, resample
from warp_clumps.device_groom import upload_groom
from warp_clumps.labels import MEMBER_CHUNK, clump_members, dense_labels
from warp_clumps.link import connected_components
from warp_clumps.params import ClumpParams


def random_groom(rng, curves=60, offset=(0.0, 0.0, 0.0)):
    counts = rng.integers(1, 12, curves)
    steps = rng.normal(0, 1, (counts.sum(), 3)) * rng.uniform(0.01, 0.3, (counts.sum(), 1))
    roots = rng.uniform(-1, 1, (curves, 3)) + np.asarray(offset)
    curve = np.repeat(np.arange(curves), counts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    steps[starts] = 0
    pts = roots[curve] + np.cumsum(steps, axis=0) - np.cumsum(steps, axis=0)[starts][curve]
    return Groom(pts.astype(np.float32), counts)


def test_resample_matches_exact_interpolation(device):
    rng = np.random.default_rng(1)
    groom = random_groom(rng)
    dg = upload_groom(groom, device)
    got = resample(dg, 9)
    want, length = resample_exact(groom.points.astype(np.float64) - dg.origin, groom.curve_vertex_counts, 9)
    # device rows hold the curves in root order
    order = dg.curve_order_host
    assert sorted(order.tolist()) == list(range(groom.curve_count))
    want, length = want[order], length[order]
    np.testing.assert_allclose(got.samples.numpy(), want, atol=2e-5)
    np.testing.assert_allclose(got.length.numpy(), length, rtol=1e-5, atol=1e-6)
    chord = np.linalg.norm(want[:, -1] - want[:, 0], axis=1)
    straight = np.where(length > 0, chord / np.where(length > 0, length, 1), 1.0)
    np.testing.assert_allclose(got.straightness.numpy(), np.minimum(straight, 1), atol=1e-5)


def test_resample_at_spacing_repeats_tip_and_counts_valid(device):
    groom = Groom(np.array([[0, 0, 0], [0, 0, 1], [0, 0, 2]], np.float32), [3])
    dg = upload_groom(groom, device)
    got = resample(dg, 6, wp.array([0.5], dtype=wp.float32, device=device))
    np.testing.assert_allclose(got.samples.numpy()[0, :, 2], [0, 0.5, 1.0, 1.5, 2.0, 2.0], atol=1e-6)
    assert got.valid.numpy()[0] == 5


@pytest.mark.parametrize("offset", [(0, 0, 0), (-5000.0, -3000.0, -200.0), (1e4, -2e4, 3e4)])
def test_nearest_roots_match_brute_force(device, offset):
    rng = np.random.default_rng(2)
    roots = rng.normal(0, 1, (500, 3)) * [3, 1, 0.2] + offset
    pts = np.repeat(roots, 2, axis=0)
    pts[1::2] += [0, 0, 0.1]
    groom = Groom(pts.astype(np.float32), np.full(500, 2))
    dg = upload_groom(groom, device)
    index = nearest_roots(dg, 12).index
    local = dg.roots_host.astype(np.float64)
    d2 = ((local[:, None] - local[None]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    want_d = np.sort(d2, axis=1)[:, :12]
    got = index.numpy()
    got_d = np.take_along_axis(d2, got, axis=1)
    # same distances (ties may pick different equal points), sorted ascending
    np.testing.assert_allclose(got_d, want_d, rtol=1e-4, atol=1e-9)
    assert (np.diff(got_d, axis=1) >= -1e-9).all()


@pytest.mark.parametrize("k", [1, 7, 16, 32, 33])  # up to NEAR_SLOTS the list is the thread's own
def test_subset_kth_distance_matches_brute_force(device, k):
    rng = np.random.default_rng(k)
    roots = rng.normal(0, 1, (300, 3)).astype(np.float32)
    roots[6] = roots[9]  # coincident roots count as neighbours at distance 0
    rows = np.arange(0, 300, 3, dtype=np.int32)
    kth = wp.empty(rows.size, dtype=wp.float32, device=device)
    wp.launch(nk.subset_kth_distance, dim=rows.size,
              inputs=[wp.array(roots, dtype=wp.vec3, device=device), wp.array(rows, device=device)],
              outputs=[wp.empty((rows.size, k), dtype=wp.int32, device=device),
                       wp.empty((rows.size, k), dtype=wp.float32, device=device), kth], device=device)
    subset = roots[rows].astype(np.float64)
    d2 = ((subset[:, None] - subset[None]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    np.testing.assert_allclose(kth.numpy(), np.sort(d2, axis=1)[:, k - 1], rtol=1e-5)


def test_nearest_roots_do_not_depend_on_how_far_dense_queries_fall_or_the_cell_size(device, monkeypatch):
    """A query that meets more groups than its budget is asked again some levels narrower
    (``_DENSE_JUMP``; how many groups it may meet: ``_BUDGET_PER_NEIGHBOUR``), and the hash cells
    may be finer than the radius (``_CELLS_PER_RADIUS``):
    that changes the launches, never the answers, on head hair with a third of
    its roots twice and a patch of 1,500 roots far denser than the rest; nor do lists held by
    the queries' threads (``HELD_LISTS``)."""
    from warp_clumps import neighbours as neighbour_stage
    from warp_clumps import synthetic

    groom = synthetic.head_hair(3000, seed=4).groom
    counts = groom.curve_vertex_counts
    points = np.split(groom.points, np.cumsum(counts)[:-1])
    patch = [p * np.float32(1e-4) + np.float32(0.5) for p in points[:1500]]
    dg = upload_groom(Groom(np.concatenate(points + points[:1000] + patch),
                            np.concatenate([counts, counts[:1000], counts[:1500]])), device)
    answers = []
    for jump, cells, budget, held in ((1, 1, 32, False), (2, 1, 32, False), (5, 1, 32, False), (2, 2, 32, False),
                                      (2, 3, 32, False), (2, 1, 2, False), (2, 1, 128, False), (2, 1, 32, True),
                                      (5, 1, 2, True), (2, 2, 32, True)):
        monkeypatch.setattr(neighbour_stage, "HELD_LISTS", held)
        monkeypatch.setattr(neighbour_stage, "_DENSE_JUMP", jump)
        monkeypatch.setattr(neighbour_stage, "_CELLS_PER_RADIUS", cells)
        monkeypatch.setattr(neighbour_stage, "_BUDGET_PER_NEIGHBOUR", budget)
        monkeypatch.setattr(neighbour_stage, "_BUDGET_FLOOR", 1)  # a budget of 32 groups at 2 a neighbour
        found = nearest_roots(dg, 16)
        answers.append((found.index.numpy(), found.dist2.numpy()))
    for index, dist2 in answers[1:]:
        np.testing.assert_array_equal(index, answers[0][0])
        np.testing.assert_array_equal(dist2, answers[0][1])


def nearest_by_float32_distance(roots, k):
    """Brute force: each row's k nearest other rows by (float32 squared distance, row), the sum
    taken as the kernel takes it ((x * x + y * y) + z * z, no fused multiply-add)."""
    gap = (roots[:, None] - roots[None]).astype(np.float32)
    with np.errstate(over="ignore"):
        d2 = (gap[..., 0] * gap[..., 0] + gap[..., 1] * gap[..., 1]) + gap[..., 2] * gap[..., 2]
    np.fill_diagonal(d2, np.inf)
    rows = np.arange(roots.shape[0])
    return np.stack([np.lexsort((rows, d2[r]))[:k] for r in rows])


@pytest.mark.parametrize("layout", ["box_edge", "box_edge_far_lattice"])
def test_nearest_roots_at_the_edge_of_a_query_box(device, monkeypatch, layout):
    """A root at a float32 hair's breadth inside a query's radius is found whatever radii the
    search takes and however fine its cells: the grid, which finds its cells in float32, is asked
    for a box a little wider than the radius (made by an outside review: at the radius the search
    starts with here, 0.79888, the box of the radius itself left out the root at distance
    0.7988843 and the list took a farther-ranked tie)."""
    from warp_clumps import neighbours as neighbour_stage

    f = np.float32
    if layout == "box_edge":
        r = f(0.7988842725753784)
        u = np.spacing(r)
        grid = np.stack(np.meshgrid(*[np.arange(11)] * 3, indexing="ij"), -1).reshape(-1, 3) * 0.86 + [10, 0, 0]
        roots = np.concatenate([[[u / 2, 0, 0], [r + u, 0, 0], [u / 2, r, 0], [0, 5, 5]], grid]).astype(f)
    else:
        grid = np.stack(np.meshgrid(*[np.arange(7)] * 3, indexing="ij"), -1).reshape(-1, 3) * 1.0 + [30, 0, 0]
        roots = np.concatenate([[[2.25, 0, 0], [0.75 - 2**-24, 0, 0], [2.25, 1.5, 0], [0, 20, 20]], grid]).astype(f)
    pts = np.repeat(roots, 2, axis=0)
    pts[1::2, 2] += f(0.5)
    dg = upload_groom(Groom(pts, np.full(len(roots), 2)), device)
    want = nearest_by_float32_distance(dg.roots_host, 1)
    for cells in (1, 2, 3):
        monkeypatch.setattr(neighbour_stage, "_CELLS_PER_RADIUS", cells)
        got = nearest_roots(dg, 1).index.numpy()
        np.testing.assert_array_equal(got, want, err_msg=f"{cells} cells a radius")


def test_nearest_roots_of_roots_far_apart_in_device_memory(device):
    """Roots handed over in device memory are not bounded as a Groom's are: squared distances
    past 3e38 (or infinite in float32) still fill the list (an outside review found the list's
    held last entry, started at the padding's 3e38, turning such roots away)."""
    roots = np.array([[0, 0, 0], [1.8e19, 0, 0], [0, 1, 0]], np.float32)
    dg = upload_groom(wp.array(np.repeat(roots, 2, axis=0), dtype=wp.vec3, device=device),
                      curve_vertex_counts=wp.array([2, 2, 2], dtype=wp.int32, device=device))
    index = nearest_roots(dg, 2).index.numpy()
    rows = dg.curve_order_host
    as_curves = rows[index]
    want = {0: [2, 1], 1: [0, 2], 2: [0, 1]}
    for row, curve in enumerate(rows):
        np.testing.assert_array_equal(as_curves[row], want[curve])


def test_nearest_roots_with_fewer_curves_than_k(device):
    groom = Groom(np.array([[0, 0, 0], [1, 0, 0], [5, 0, 0]], np.float32), [1, 1, 1])
    dg = upload_groom(groom, device)
    index = nearest_roots(dg, 4).index
    rows = dg.curve_order_host
    as_curves = np.where(index.numpy() >= 0, rows[np.maximum(index.numpy(), 0)], -1)
    want = {0: [1, 2, -1, -1], 1: [0, 2, -1, -1], 2: [1, 0, -1, -1]}
    for row, curve in enumerate(rows):
        np.testing.assert_array_equal(as_curves[row], want[curve])


def test_rows_follow_root_morton_order(device):
    rng = np.random.default_rng(9)
    roots = rng.uniform(-50, 50, (400, 3)).astype(np.float32)
    dg = upload_groom(Groom(roots, np.ones(400, int)), device)
    order = dg.curve_order_host
    np.testing.assert_array_equal(np.sort(order), np.arange(400))
    np.testing.assert_array_equal(dg.curve_rank.numpy()[order], np.arange(400))
    # consecutive rows are much closer than random pairs of roots
    step = np.linalg.norm(np.diff(roots[order], axis=0), axis=1).mean()
    assert step < 0.5 * np.linalg.norm(np.diff(roots, axis=0), axis=1).mean()


def test_pair_distances_match_numpy(device):
    rng = np.random.default_rng(3)
    groom = random_groom(rng, curves=40)
    params = ClumpParams(neighbours=6, samples=7, sample_start=0.3, search_window=0)
    dg = upload_groom(groom, device)
    pairs = neighbour_distances(dg, params, exact=True)
    resampled, index, dist = pairs.resampled, pairs.neighbours.index, pairs.distance
    s = resampled.samples.numpy().astype(np.float64)
    length = resampled.length.numpy()
    got, idx = dist.numpy(), index.numpy()
    first = params.first_compared_sample
    for c in range(0, 40, 3):
        for k in range(6):
            n = idx[c, k]
            want = relative_distance(s[c], s[n], length[c], length[n], first)
            assert got[c, k] == pytest.approx(want, rel=1e-4, abs=1e-6)


def components_from_edges(device, count, edges, k=3):
    index = np.full((count, k), -1, np.int32)
    dist = np.full((count, k), 1.0, np.float32)
    fill = np.zeros(count, int)
    for a, b in edges:
        index[a, fill[a]] = b
        dist[a, fill[a]] = 0.0
        fill[a] += 1
    labels = connected_components(wp.array(index, device=device), wp.array(dist, device=device), 0.5)
    return labels.numpy()


def test_union_find_on_hand_made_edges(device):
    # chain 9-8-...-4 given in reverse and a triangle 0-1-2, 3 alone, 10 joined from one side only
    edges = [(9, 8), (8, 7), (7, 6), (6, 5), (5, 4), (2, 0), (1, 2), (10, 3)]
    got = components_from_edges(device, 11, edges)
    np.testing.assert_array_equal(got, [0, 0, 0, 3, 4, 4, 4, 4, 4, 4, 3])
    dense, count = dense_labels(wp.array(got, dtype=wp.int32, device=device))
    assert count == 3
    np.testing.assert_array_equal(dense.numpy(), [0, 0, 0, 1, 2, 2, 2, 2, 2, 2, 1])


def test_union_find_long_random_chain(device):
    rng = np.random.default_rng(4)
    order = rng.permutation(300)
    edges = [(int(order[i]), int(order[i + 1])) for i in range(299)]
    got = components_from_edges(device, 300, edges)
    assert (got == 0).all()


def test_windowed_search_never_underestimates_and_keeps_links(device):
    from warp_clumps import synthetic

    dg = upload_groom(synthetic.curly_hair(1500, seed=4).groom, device)
    exact = neighbour_distances(dg, ClumpParams(search_window=0), exact=True).distance.numpy()
    windowed = neighbour_distances(dg, ClumpParams(search_window=3), exact=True).distance.numpy()
    assert (windowed >= exact - 1e-7).all()
    threshold = ClumpParams().threshold
    assert ((windowed < threshold) != (exact < threshold)).mean() < 1e-3


def test_early_stop_is_exact_under_the_threshold_and_bounded_above_it(device):
    from warp_clumps import synthetic

    dg = upload_groom(synthetic.head_hair(1500, seed=2).groom, device)
    params = ClumpParams()
    exact = neighbour_distances(dg, params, exact=True).distance.numpy()
    fast = neighbour_distances(dg, params).distance.numpy()
    under = exact < params.threshold
    np.testing.assert_array_equal(fast[under], exact[under])
    assert (fast[~under] >= params.threshold).all()


@pytest.mark.parametrize("offset", [(0, 0, 0), (-5000.0, 250.0, 1e4)])
def test_fixed_point_scale_bounds_every_local_coordinate(device, offset):
    # more points than the reduction has threads, so each thread folds several strided points
    rng = np.random.default_rng(7)
    counts = rng.integers(1, 9, 20000)
    pts = rng.normal(0, 1, (counts.sum(), 3)) * [2, 0.5, 7] + offset
    groom = Groom(pts.astype(np.float32), counts)
    dg = upload_groom(groom, device)
    local = groom.points - groom.roots.min(axis=0)  # float32, as the kernel computes it
    assert dg.inv_quantum == pytest.approx(2.0**31 / float(np.abs(local).max()), rel=1e-12)


def test_resample_with_known_lengths_matches_measuring_them(device):
    groom = random_groom(np.random.default_rng(11), curves=200)
    dg = upload_groom(groom, device)
    first = resample(dg, 8)
    spacing = wp.array(first.length.numpy() / 5.0, dtype=wp.float32, device=device)
    measured = resample(dg, 8, spacing)
    known = resample(dg, 8, spacing, known_length=first.length)
    np.testing.assert_array_equal(known.samples.numpy(), measured.samples.numpy())
    np.testing.assert_array_equal(known.valid.numpy(), measured.valid.numpy())
    assert np.all(measured.valid.numpy()[first.length.numpy() > 0] == 6)


def _graph_inputs(kind, seed, device):
    """A synthetic groom on the device with what a clump graph is built from: the defaults, the
    curves at arc fractions, their root neighbours and their slices at one arc step."""
    from warp_clumps import synthetic

    dg = upload_groom(synthetic.make_groom(kind, 1500, seed=seed).groom, device)
    params = ClumpParams()
    resampled = resample(dg, params.samples)
    neighbours = nearest_roots(dg, params.neighbours).index
    step = float(np.quantile(resampled.length.numpy(), 0.95)) / (params.samples - 1)
    sliced = resample(dg, params.samples, wp.full(dg.curve_count, step, dtype=wp.float32, device=device),
                      known_length=resampled.length)
    return dg, params, resampled, neighbours, sliced


@pytest.mark.parametrize("rounds", ["default", "cuda_shaped", "fold_in_relabel"])
@pytest.mark.parametrize("kind", ["head_hair", "partial_fur"])
def test_clump_sums_carried_through_merges_equal_recomputed_ones(device, kind, rounds, monkeypatch):
    # the agglomeration adds clumps' fixed-point sums as they merge; recomputed from the final
    # labels (the same core members) they must agree to the bit, centroids and reach too, with the
    # rounds shaped for CUDA and with their fold in the relabelling launch
    from warp_clumps import agglomerate
    from warp_clumps.agglomerate import ClumpGraph
    from warp_clumps.labels import iota

    if rounds != "default":
        monkeypatch.setattr(agglomerate, "CUDA_ROUNDS_ON_CPU", True)
        monkeypatch.setattr(agglomerate, "READ_EDGE_COUNTS_ON_CPU", False)
        monkeypatch.setattr(agglomerate, "FOLD_IN_RELABEL", rounds == "fold_in_relabel")

    dg, params, resampled, neighbours, sliced = _graph_inputs(kind, 5, device)
    graph = ClumpGraph(dg, iota(dg.curve_count, device), dg.curve_count, neighbours, sliced, resampled.length,
                       params.sample_start, params.search_window)
    graph.enforce_min_size(params.min_clump_size, attach_cost=0.03)
    graph.merge_rounds(0.06, 1.0, capture=True)
    final = graph.final_label().numpy()
    live, dense = np.unique(final, return_inverse=True)
    fresh = ClumpGraph(dg, wp.array(dense.astype(np.int32), device=device), live.size, neighbours, sliced,
                       resampled.length, params.sample_start, params.search_window, core=graph.core)
    assert 1 < live.size < dg.curve_count
    for name in ("slice_sum", "slice_hits", "size", "longest", "centroid", "reach"):
        np.testing.assert_array_equal(getattr(graph, name).numpy()[live], getattr(fresh, name).numpy(), err_msg=name)


@pytest.mark.parametrize("fold_in_relabel", [False, True])
def test_a_round_finishes_a_joined_clump_from_its_whole_fold(device, fold_in_relabel, monkeypatch):
    # one hand-made round: clump 6 hooks onto clump 2. The fold's (hooked clump, slice) items run in
    # threads 0.. of its launch, so thread 2 folds slice 2 of 6 into 2 while slices 3.. are still to
    # come (on the CPU, whose threads run in order, too): a finish of clump 2 in that launch would
    # read a half-folded clump and clear its dirty flag (the fold in the relabelling launch as it
    # first ran on CUDA). The centroids after the round are those of a graph made afresh.
    from warp_clumps import agglomerate
    from warp_clumps.agglomerate import ClumpGraph
    from warp_clumps.labels import iota

    monkeypatch.setattr(agglomerate, "CUDA_ROUNDS_ON_CPU", True)
    monkeypatch.setattr(agglomerate, "READ_EDGE_COUNTS_ON_CPU", False)
    monkeypatch.setattr(agglomerate, "FOLD_IN_RELABEL", fold_in_relabel)
    dg, params, resampled, neighbours, sliced = _graph_inputs("head_hair", 5, device)
    graph = ClumpGraph(dg, iota(dg.curve_count, device), dg.curve_count, neighbours, sliced, resampled.length,
                       params.sample_start, params.search_window)
    assert graph.slice_hits.shape[1] > 4
    graph._allocate_pair_table()
    graph._start_round()
    best = np.full(graph.count, np.iinfo(np.int64).max, np.int64)
    best[[2, 6]] = (np.int64(1000) << np.int64(32)) | np.int64(6 ^ 2)
    graph.best.assign(best)
    graph._hook_and_merge(1, fold=False)
    graph._fold_and_recost(1, propose=(1, 0, 3.4e38))
    label = np.arange(dg.curve_count)
    label[6] = 2
    live, dense = np.unique(label, return_inverse=True)
    fresh = ClumpGraph(dg, wp.array(dense.astype(np.int32), device=device), live.size, neighbours, sliced,
                       resampled.length, params.sample_start, params.search_window)
    assert graph.size.numpy()[2] == 2
    for name in ("slice_sum", "slice_hits", "centroid", "reach"):
        np.testing.assert_array_equal(getattr(graph, name).numpy()[live], getattr(fresh, name).numpy(), err_msg=name)


@pytest.mark.parametrize("contiguous", [0, 1])
def test_groom_bounds_partials_merge_to_the_exact_boxes(device, contiguous):
    # both read orders (grid stride, as on CUDA, and contiguous runs, as on the CPU) on every device
    from warp_clumps.kernels import device_groom as upload_kernels

    rng = np.random.default_rng(3)
    counts = rng.integers(1, 7, 5000)
    pts = (rng.normal(0, 1, (counts.sum(), 3)) * [3, 1, 0.5] + [100.0, -40.0, 7.0]).astype(np.float32)
    groom = Groom(pts, counts)
    points = wp.array(groom.points, dtype=wp.vec3, device=device)
    offsets = wp.array(groom.curve_offsets, dtype=wp.int32, device=device)
    for threads in (1, 7, 4096, 5000):
        partial = wp.empty((threads, 4), dtype=wp.vec3, device=device)
        wp.launch(upload_kernels.groom_bounds, dim=threads, inputs=[points, offsets, contiguous], outputs=[partial],
                  device=device)
        boxes = partial.numpy()
        np.testing.assert_array_equal(boxes[:, 0].min(0), groom.roots.min(0))
        np.testing.assert_array_equal(boxes[:, 1].max(0), groom.roots.max(0))
        np.testing.assert_array_equal(boxes[:, 2].min(0), pts.min(0))
        np.testing.assert_array_equal(boxes[:, 3].max(0), pts.max(0))


@pytest.mark.parametrize("held", [False, True], ids=["rows", "held lists"])
@pytest.mark.parametrize("k", [9, 16, 17])
@pytest.mark.parametrize("layout", ["lattice", "one_point", "duplicated", "dense_patch"])
def test_nearest_roots_with_coincident_roots_match_brute_force_exactly(device, layout, k, held, monkeypatch):
    """Roots on an integer lattice (exact squared distances, many ties), all at one point, every
    root twice, or a patch far denser than the rest: the K nearest by (distance, row), exactly,
    at most K // 8 of any one place (its first rows; of the curve's own, the rows that follow
    it in row order), so the list reaches 8 places however many copies roots have; where the
    places cannot fill it, more of the curve's own. The same with the queries' lists held by
    their threads (``HELD_LISTS``; K = 17 is past what they hold and runs the rows' kernel)."""
    from warp_clumps import neighbours as neighbour_stage

    monkeypatch.setattr(neighbour_stage, "HELD_LISTS", held)
    rng = np.random.default_rng(5)
    n = 600
    per = max(1, k // 8)
    if layout == "lattice":
        roots = rng.integers(0, 6, (n, 3)).astype(np.float64)
    elif layout == "one_point":
        roots = np.full((n, 3), 2.0)
    elif layout == "duplicated":
        roots = np.repeat(rng.integers(0, 40, (n // 2, 3)), 2, axis=0).astype(np.float64)
    else:  # a dense patch of distinct roots (1/1024 units apart) in a sparse lattice
        roots = np.concatenate([rng.integers(0, 64, (n // 2, 3)).astype(np.float64),
                                rng.integers(0, 8, (n - n // 2, 3)) / 1024.0 + 30.0])
    pts = np.repeat(roots, 2, axis=0)
    pts[1::2] += [0, 0, 1]
    dg = upload_groom(Groom(pts.astype(np.float32), np.full(n, 2)), device)
    neighbours = nearest_roots(dg, k)
    index, dist2 = neighbours.index, neighbours.dist2
    local = dg.roots_host.astype(np.float64)
    d2 = ((local[:, None] - local[None]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    # the order is by the float32 squared distance the kernel computes (ties in the dense patch)
    gap = (dg.roots_host[:, None] - dg.roots_host[None]).astype(np.float32)
    d2_32 = (gap[..., 0] * gap[..., 0] + gap[..., 1] * gap[..., 1]) + gap[..., 2] * gap[..., 2]
    np.fill_diagonal(d2_32, np.inf)
    rows = np.arange(n)
    want = np.empty((n, k), np.int64)
    for r in range(n):
        # coincident rows: those after r in row order, wrapping; then the rest by (distance, row)
        same = rows[(local == local[r]).all(axis=1)]
        ring = np.roll(same, -int(np.flatnonzero(same == r)[0]))[1:per + 1]
        taken: dict[tuple, int] = {}
        rest = []
        for j in np.lexsort((rows, d2_32[r])):
            place = tuple(local[j])
            if (local[j] == local[r]).all() or taken.get(place, 0) >= per:
                continue
            taken[place] = taken.get(place, 0) + 1
            rest.append(j)
        # a list the places cannot fill (the search then covers every root): more of its own
        more = np.roll(same, -int(np.flatnonzero(same == r)[0]))[per + 1:]
        want[r] = np.concatenate([ring, rest, more[:max(0, k - ring.size - len(rest))], np.full(k, -1)])[:k]
    got = index.numpy()
    # the list is sorted by (distance, row): coincident rows first, in row order; -1 past the
    # places there are (every root at one point: the curve's own place gives K // 8)
    ordered = []
    for r, w in enumerate(want):
        w = w[w >= 0]
        ordered.append(np.concatenate([w[np.lexsort((w, d2_32[r, w]))], np.full(k - w.size, -1)]))
    np.testing.assert_array_equal(got, np.array(ordered))
    # float32 squared distances (exact on the lattices, rounded in the dense patch)
    valid = got >= 0
    np.testing.assert_allclose(dist2.numpy()[valid], np.take_along_axis(d2, np.maximum(got, 0), axis=1)[valid],
                               rtol=1e-6)
    assert (dist2.numpy()[~valid] > 1e38).all()


@pytest.mark.parametrize("kind", ["head_hair", "partial_fur"])
def test_in_place_relabelling_keeps_each_clump_pair_once_with_exact_costs(device, kind):
    # the captured loops relabel edges in place and drop duplicates through a hash table over
    # pairs: the live edges must be exactly the clump pairs the root neighbours connect, each once,
    # and (merge rounds) their costs those of a graph built afresh from the final labels
    from warp_clumps.agglomerate import ClumpGraph
    from warp_clumps.labels import iota

    dg, params, resampled, neighbours, sliced = _graph_inputs(kind, 9, device)

    def pairs_of(graph):
        u, v = graph.edge_u.numpy()[: graph.edge_count], graph.edge_v.numpy()[: graph.edge_count]
        live = u >= 0
        return u[live], v[live], graph.cost.numpy()[: graph.edge_count][live]

    def expected_pairs(final):
        nb = neighbours.numpy()
        rows = np.repeat(np.arange(nb.shape[0]), nb.shape[1])
        cols = nb.reshape(-1)
        ok = cols >= 0
        a, b = final[rows[ok]], final[cols[ok]]
        keep = a != b
        return set(zip(np.minimum(a, b)[keep].tolist(), np.maximum(a, b)[keep].tolist()))

    first = ClumpGraph(dg, iota(dg.curve_count, device), dg.curve_count, neighbours, sliced, resampled.length,
                       params.sample_start, params.search_window, nearest_only=True)
    rounds = first.settle_min_size(params.min_clump_size, attach_cost=0.03, capture=True)
    assert rounds > 2
    u, v, _ = pairs_of(first)
    assert len(set(zip(u.tolist(), v.tolist()))) == u.size  # no pair twice
    assert set(zip(u.tolist(), v.tolist())) == expected_pairs(first.final_label().numpy())

    label, count = dense_labels(first.final_label())
    second = ClumpGraph(dg, label, count, neighbours, sliced, resampled.length, params.sample_start,
                        params.search_window, core=first.core)
    second.exact_spreads()
    # (0.2: enough rungs of the 2-an-octave ladder for several rounds, 13 on head hair, 7 on partial fur)
    merged, _ = second.merge_rounds(0.2, 1.0, capture=True)
    assert merged > 5
    u, v, cost = pairs_of(second)
    final = second.final_label().numpy()
    assert len(set(zip(u.tolist(), v.tolist()))) == u.size
    assert set(zip(u.tolist(), v.tolist())) == expected_pairs(final)
    live, dense = np.unique(final, return_inverse=True)
    fresh = ClumpGraph(dg, wp.array(dense.astype(np.int32), device=device), live.size, neighbours, sliced,
                       resampled.length, params.sample_start, params.search_window, core=second.core)
    fu, fv, fcost = pairs_of(fresh)
    fresh_cost = dict(zip(zip(live[fu].tolist(), live[fv].tolist()), fcost.tolist()))
    assert len(fresh_cost) == u.size
    for a, b, c in zip(u.tolist(), v.tolist(), cost.tolist()):
        assert fresh_cost[(a, b)] == c, (a, b)


@pytest.mark.parametrize("seed", range(4))
def test_groom_scales_are_numpys_median_and_quantile(device, seed):
    """The order statistics taken on the device are numpy's, to the bit: the median of the
    distance-to-4th-place (other than the curve's own) over length ratios (curves with no such
    place, no length, or shorter than a quarter of the length at the 95th percentile's lower
    sorted place left out) and the linear 95th-percentile length, with ties, zero lengths,
    coincident roots and missing neighbours."""
    from warp_clumps.neighbours import SPACING_SHORT_SHARE, groom_scales

    rng = np.random.default_rng(seed)
    for curves, columns in ((1, 1), (2, 4), (7, 0), (64, 2), (999, 8), (1000, 16)):
        dist2 = (rng.random((curves, max(columns, 1))) ** 3 * 10.0 ** rng.integers(-4, 3)).astype(np.float32)
        dist2[rng.random(dist2.shape) < 0.1] = 3.4e38
        dist2[rng.random(dist2.shape) < 0.1] = 0.0  # coincident roots
        repeat = rng.random(dist2.shape) < 0.2  # copies of one root: the same distance twice
        dist2[:, 1:][repeat[:, 1:]] = dist2[:, :-1][repeat[:, 1:]]
        dist2 = np.sort(dist2[:, :columns], axis=1)  # a neighbour list is sorted by distance
        length = (rng.random(curves) * 10.0 ** rng.integers(-1, 2)).astype(np.float32)
        if seed % 2:
            length = np.round(length, 1)  # many ties
        length[rng.random(curves) < 0.1] = 0.0
        spacing = 0.0
        if columns:
            # the column-th nearest other place: distinct positive distances in order
            column = min(3, columns - 1)
            places = [np.unique(row[row > 0]) for row in dist2]
            d2 = np.array([p[column] if p.size > column else 3.4e38 for p in places], dtype=np.float64)
            arc = length.astype(np.float64)
            long = np.float64(np.sort(length)[int(np.floor(0.95 * (curves - 1)))])
            ok = (d2 < 1e38) & (arc > 0.0) & (arc >= np.float64(np.float32(SPACING_SHORT_SHARE)) * long)
            if curves >= 2 and ok.any():
                spacing = float(np.median(np.sqrt(d2[ok]) / arc[ok]) * 0.5)
        expected = (spacing, float(np.quantile(length, 0.95)))
        got = groom_scales(wp.array(dist2, dtype=wp.float32, device=device),
                           wp.array(length, dtype=wp.float32, device=device), 0.95)
        assert got == expected, (curves, columns)


@pytest.mark.parametrize("clumps, curves", [(1, 1), (7, 500), (300, 300), (40, 5000)])
def test_clump_members_are_each_clumps_rows_in_order(device, clumps, curves):
    """Every clump's rows, in increasing order, against a stable numpy argsort; clumps with no
    member (labels drawn at random leave some) get empty ranges."""
    rng = np.random.default_rng(clumps)
    label = rng.integers(0, clumps, curves).astype(np.int32)
    members = clump_members(wp.array(label, dtype=wp.int32, device=device), clumps)
    rows, start = members.rows.numpy(), members.start.numpy()
    np.testing.assert_array_equal(rows, np.argsort(label, kind="stable"))
    np.testing.assert_array_equal(start, np.searchsorted(np.sort(label), np.arange(clumps + 1)))
    for k in range(clumps):
        assert (label[rows[start[k]:start[k + 1]]] == k).all()
    # the chunks cover every clump's members once, in order, at most MEMBER_CHUNK each
    total = int(members.chunk_total.numpy()[0])
    assert total <= members.chunk_bound
    first, owner = members.chunk_first.numpy()[:total], members.chunk_clump.numpy()[:total]
    want = [(k, m) for k in range(clumps) for m in range(start[k], start[k + 1], MEMBER_CHUNK)]
    assert list(zip(owner.tolist(), first.tolist())) == want


def test_window_loaded_at_once_is_the_loops_distance_to_the_bit(device):
    # the recosts' window of 1 to 3 segments either side, its points loaded at once: the same
    # minimum as the loop's segment by segment, so the same float, at every path length from two
    # points (one segment) and every slice, near the ends where the window is cut short included
    from warp_clumps.kernels import agglomerate as ak

    @wp.kernel
    def distances(p: wp.array(dtype=wp.vec3), path: wp.array2d(dtype=wp.vec3), count: wp.array(dtype=wp.int32),
                  loop: wp.array3d(dtype=wp.float32), at_once: wp.array3d(dtype=wp.float32)):
        row, j, w = wp.tid()
        n = count[row]
        if j < n:
            loop[row, j, w] = ak.distance_to_path(p[row * 64 + j], path, row, n, j, w + 1)
            at_once[row, j, w] = ak.distance_to_window(p[row * 64 + j], path, row, n, j, w + 1)

    rng = np.random.default_rng(3)
    rows, slices = 40, 64
    counts = np.concatenate([np.arange(2, 22), rng.integers(2, slices + 1, rows - 20)]).astype(np.int32)
    path = np.cumsum(rng.normal(0, 0.1, (rows, slices, 3)), axis=1).astype(np.float32)
    p = (path.reshape(-1, 3) + rng.normal(0, 0.05, (rows * slices, 3))).astype(np.float32)
    loop = wp.zeros((rows, slices, 3), dtype=wp.float32, device=device)
    at_once = wp.zeros((rows, slices, 3), dtype=wp.float32, device=device)
    wp.launch(distances, dim=(rows, slices, 3), inputs=[wp.array(p, dtype=wp.vec3, device=device),
              wp.array(path, dtype=wp.vec3, device=device), wp.array(counts, device=device), loop, at_once],
              device=device)
    loop, at_once = loop.numpy(), at_once.numpy()
    np.testing.assert_array_equal(at_once, loop)
    # and both are the distance to the nearest point of the window's segments (numpy, dense)
    for row in range(0, rows, 7):
        n = counts[row]
        for j in range(n):
            centre = min(j, n - 2)
            lo, hi = max(0, centre - 1), min(n - 2, centre + 1)
            a, b = path[row, lo:hi + 1].astype(np.float64), path[row, lo + 1:hi + 2].astype(np.float64)
            t = np.linspace(0, 1, 2001)[:, None, None]
            pts = a[None] + t * (b - a)[None]
            want = np.sqrt(((pts - p[row * slices + j]) ** 2).sum(-1)).min()
            assert abs(loop[row, j, 0] - want) < 1e-4


def test_terms_added_eight_at_a_time_are_the_loops_sum_to_the_bit(device):
    # the listed edges' terms, loaded eight at a time and added in order with 0.0 past the slices
    # compared: the loop's float32 sum, bit for bit, from every first slice to every end
    from warp_clumps.kernels import agglomerate as ak

    @wp.kernel
    def sums(terms: wp.array3d(dtype=wp.float32), loop: wp.array2d(dtype=wp.float32),
             at_once: wp.array2d(dtype=wp.float32)):
        first, n = wp.tid()
        if first >= n:
            return
        total = float(0.0)
        for j in range(first, n):
            total += terms[0, 0, j]
        loop[first, n] = total
        total = float(0.0)
        s = first
        while s < n:
            total = ak.add_eight_terms(total, terms, 0, 0, s, n)
            s += 8
        at_once[first, n] = total

    rng = np.random.default_rng(5)
    slices = 37
    terms = np.zeros((1, 2, slices), np.float32)
    terms[0, 0] = rng.exponential(1.0, slices) * 10.0 ** rng.integers(-4, 3, slices)
    terms[0, 1] = np.nan  # the other direction's row, never added
    loop = wp.zeros((slices + 1, slices + 1), dtype=wp.float32, device=device)
    at_once = wp.zeros((slices + 1, slices + 1), dtype=wp.float32, device=device)
    wp.launch(sums, dim=(slices + 1, slices + 1), inputs=[wp.array(terms, device=device), loop, at_once],
              device=device)
    np.testing.assert_array_equal(at_once.numpy(), loop.numpy())
    assert loop.numpy()[0, slices] == pytest.approx(float(terms[0, 0].astype(np.float64).sum()), rel=1e-5)


def test_centroids_finished_a_thread_a_slice_match_a_thread_a_clump(device):
    # merged clumps' centroids and reach finished a thread a (clump, slice) against a thread a
    # clump walking its slices: the same floats and reach, for clumps whose members reach every
    # number of slices (none included), and clean clumps left as they were
    from warp_clumps.kernels import agglomerate as ak

    @wp.kernel
    def by_clump(s: wp.array3d(dtype=wp.int64), h: wp.array2d(dtype=wp.int32), q: float,
                 dirty: wp.array(dtype=wp.int32), centroid: wp.array2d(dtype=wp.vec3), reach: wp.array(dtype=wp.int32)):
        ak.finish_clump_centroid_at(wp.tid(), s, h, q, dirty, centroid, reach)

    @wp.kernel
    def by_slice(s: wp.array3d(dtype=wp.int64), h: wp.array2d(dtype=wp.int32), q: float,
                 dirty: wp.array(dtype=wp.int32), centroid: wp.array2d(dtype=wp.vec3), reach: wp.array(dtype=wp.int32)):
        k, j = wp.tid()
        ak.finish_clump_slice_at(k, j, s, h, q, dirty, centroid, reach)

    rng = np.random.default_rng(2)
    clumps, slices = 200, 24
    extent = rng.integers(0, slices + 1, clumps)
    hits = (rng.integers(1, 9, (clumps, slices)) * (np.arange(slices)[None] < extent[:, None])).astype(np.int32)
    sums = (rng.integers(-2**40, 2**40, (clumps, slices, 3)) * (hits[..., None] > 0)).astype(np.int64)
    dirty = (rng.random(clumps) < 0.7).astype(np.int32)
    start = rng.normal(0, 1, (clumps, slices, 3)).astype(np.float32)
    start_reach = rng.integers(1, slices + 1, clumps).astype(np.int32)
    out = []
    for kernel, dim in ((by_clump, clumps), (by_slice, (clumps, slices))):
        centroid = wp.array(start, dtype=wp.vec3, device=device)
        reach = wp.array(start_reach, device=device)
        wp.launch(kernel, dim=dim, inputs=[wp.array(sums, device=device), wp.array(hits, device=device), 1.0e-9,
                  wp.array(dirty, device=device), centroid, reach], device=device)
        out.append((centroid.numpy(), reach.numpy()))
    np.testing.assert_array_equal(out[1][0], out[0][0])
    np.testing.assert_array_equal(out[1][1], out[0][1])
    np.testing.assert_array_equal(out[0][1][dirty == 1], np.maximum(extent, 1)[dirty == 1])
    np.testing.assert_array_equal(out[0][1][dirty == 0], start_reach[dirty == 0])


@pytest.mark.parametrize("chain", [0, 1, 2, 5])
def test_minimum_size_hooks_on_hand_made_proposals(device, chain):
    # clumps 0-6, clump 2 large (10 curves), the rest single curves; edges and costs:
    #   0-1 0.2, 1-2 0.1 (1's nearest is large 2; 0's is 1, which joins 2 this round)
    #   3-4 0.1 (a mutual pair: 4 onto 3), 4-5 0.3 (5's nearest is 4, which pairs up this round)
    #   6-0 0.25 (6's nearest is 0, whose nearest 1 joins 2)
    # chain 0: small clumps join a large nearest or pair up; 1: 0 goes with 1 to 2; 2: also 6, two
    # small clumps from 2; 5 never (its walk ends in a pair); in both hook and fold launches
    # (hook_and_merge), the same parents
    from warp_clumps.kernels import agglomerate as ak

    edges = np.array([(0, 1), (1, 2), (3, 4), (4, 5), (6, 0)], np.int32)
    costs = np.array([0.2, 0.1, 0.1, 0.3, 0.25], np.float32)
    size = np.array([1, 1, 10, 1, 1, 1, 1], np.int32)
    n = len(size)
    expected = np.arange(n)
    expected[1], expected[4] = 2, 3
    if chain >= 1:
        expected[0] = 2
    if chain >= 2:
        expected[6] = 2

    def array(values, dtype):
        return wp.array(np.asarray(values), dtype=dtype, device=device)

    best = array(np.full(n, np.iinfo(np.int64).max), wp.int64)
    wp.launch(ak.propose_merges, dim=len(edges),
              inputs=[array([len(edges)], wp.int32), len(edges), 1, array(edges[:, 0], wp.int32),
                      array(edges[:, 1], wp.int32), array(costs, wp.float32), array(size, wp.int32),
                      array(np.zeros(n), wp.float32), 0, 5, 0.0, 0.0],
              outputs=[best], device=device)
    parents = []
    for launch in ("hook_clumps", "hook_and_merge"):
        parent = array(np.arange(n), wp.int32)
        counts = array(np.zeros(5), wp.int32)
        hooked = array(np.full(n, -1), wp.int32)
        flags = [array(np.zeros(n), wp.int32) for _ in range(4)]
        hook_cost = array(np.full(n, -1.0), wp.float32)
        if launch == "hook_clumps":
            changed = flags[2]
            wp.launch(ak.hook_clumps, dim=n,
                      inputs=[best, array(size, wp.int32), array(np.zeros(n), wp.float32), 0, wp.int64(ak.NO_KEY),
                              5, chain],
                      outputs=[parent, array(np.zeros(n), wp.int64), counts, flags[0], array(size, wp.int32),
                               array(np.zeros(n), wp.float32), hooked, changed, hook_cost], device=device)
        else:
            slices = 2
            wp.launch(ak.hook_and_merge, dim=n,
                      inputs=[best, array(size, wp.int32), array(np.zeros(n), wp.float32), 0, 5, 5, 3.4e38, 0,
                              array([0], wp.int64), array([0], wp.int32), 0, 1, chain],
                      outputs=[parent, array(np.zeros(n), wp.int64), counts, flags[0],
                               array(np.zeros((n, slices, 3)), wp.int64), array(np.zeros((n, slices)), wp.int32),
                               array(size, wp.int32), array(np.zeros(n), wp.float32), flags[1], flags[2], flags[3],
                               array(np.zeros(n), wp.float32), hooked, hook_cost], device=device)
        parents.append(parent.numpy())
        moved = np.flatnonzero(expected != np.arange(n))
        assert counts.numpy()[0] == len(moved) and counts.numpy()[4] == len(moved)
        # the clumps hooked onto flagged joined (no other), each hooked clump's cost its proposal's
        np.testing.assert_array_equal(flags[2].numpy(), np.where(np.isin(np.arange(n), expected[moved]), ak.JOINED, 0))
        proposed = (best.numpy()[moved] >> 32).astype(np.float32) / np.float32(1.0e7)
        np.testing.assert_array_equal(hook_cost.numpy()[moved], proposed)
        # the hooked clumps listed once each, in any order
        np.testing.assert_array_equal(np.sort(hooked.numpy()[: len(moved)]), moved)
    np.testing.assert_array_equal(parents[0], expected)
    np.testing.assert_array_equal(parents[1], expected)


def test_clump_sizes_counted_by_runs_and_extremes_kept_match_numpy(device):
    # labels in runs of 1 to 100 rows (runs longer than a thread counts, clumps in many runs) and
    # single rows: the sizes are numpy's bincount; per-clump maxima and minima kept from every
    # row are numpy's
    from warp_clumps.kernels import labels as label_kernels

    rng = np.random.default_rng(11)
    runs = rng.integers(1, 100, 400)
    runs[::7] = 1
    label = np.repeat(rng.integers(0, 50, len(runs)), runs).astype(np.int32)
    value = rng.normal(0.0, 1.0, len(label)).astype(np.float32)
    size = wp.zeros(50, dtype=wp.int32, device=device)
    wp.launch(label_kernels.count_members, dim=len(label), inputs=[wp.array(label, device=device), size],
              device=device)
    np.testing.assert_array_equal(size.numpy(), np.bincount(label, minlength=50))
    high = wp.full(50, -np.inf, dtype=wp.float32, device=device)
    low = wp.full(50, np.inf, dtype=wp.float32, device=device)
    wp.launch(_keep_extremes, dim=len(label),
              inputs=[wp.array(label, device=device), wp.array(value, device=device), high, low], device=device)
    present = np.bincount(label, minlength=50) > 0
    expected_high = np.full(50, -np.inf, np.float32)
    expected_low = np.full(50, np.inf, np.float32)
    np.maximum.at(expected_high, label, value)
    np.minimum.at(expected_low, label, value)
    np.testing.assert_array_equal(high.numpy()[present], expected_high[present])
    np.testing.assert_array_equal(low.numpy()[present], expected_low[present])


@wp.kernel
def _keep_extremes(label: wp.array(dtype=wp.int32), values: wp.array(dtype=wp.float32),
                   high: wp.array(dtype=wp.float32), low: wp.array(dtype=wp.float32)):
    i = wp.tid()
    keep_max_float(high, label[i], values[i])
    keep_min_float(low, label[i], values[i])


def test_float_maxima_and_minima_of_many_threads_match_numpy(device):
    # the float forms are one integer atomic on CUDA, on the bits as signed (new value >= 0) or as
    # unsigned (negative) integers: values of both signs, zeros, ties, thousands a clump
    rng = np.random.default_rng(3)
    count = 200_000
    label = np.sort(rng.integers(0, 40, count)).astype(np.int32)
    values = (rng.standard_normal(count) * 10.0 ** rng.integers(-3, 4, count)).astype(np.float32)
    values[rng.random(count) < 0.05] = 0.0
    values[label == 7] = -np.abs(values[label == 7])  # a clump of negative values only
    values[label == 9] = 2.5  # a clump of ties
    start_high = np.full(40, -3.0e38, np.float32)
    start_low = np.full(40, 3.0e38, np.float32)
    start_high[3], start_low[3] = 1.0e6, -1.0e6  # held values no member reaches
    high = wp.array(start_high, dtype=wp.float32, device=device)
    low = wp.array(start_low, dtype=wp.float32, device=device)
    wp.launch(_keep_extremes, dim=count,
              inputs=[wp.array(label, dtype=wp.int32, device=device), wp.array(values, dtype=wp.float32, device=device),
                      high, low], device=device)
    expected_high, expected_low = start_high.copy(), start_low.copy()
    np.maximum.at(expected_high, label, values)
    np.minimum.at(expected_low, label, values)
    np.testing.assert_array_equal(high.numpy(), expected_high)
    np.testing.assert_array_equal(low.numpy(), expected_low)
