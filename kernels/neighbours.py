"""K nearest roots per curve through a wp.HashGrid."""

import warp as wp

# no fused multiply-add: CUDA would fuse where the CPU does not, and the two must agree to the bit
wp.set_module_options({"enable_backward": False, "fuse_fp": False})


@wp.func
def precedes(d2_a: float, index_a: int, d2_b: float, index_b: int) -> bool:
    """Strict order on (squared distance, index): ties go to the lower index."""
    return d2_a < d2_b or (d2_a == d2_b and index_a < index_b)


@wp.kernel
def nearest_roots(
    grid: wp.uint64,
    roots: wp.array(dtype=wp.vec3),
    query_curves: wp.array(dtype=wp.int32),
    radius: float,
    # outputs
    neighbour_index: wp.array2d(dtype=wp.int32),
    neighbour_dist2: wp.array2d(dtype=wp.float32),
    found: wp.array(dtype=wp.int32),
):
    """Keeps the K nearest other roots within ``radius``, sorted by (distance, index)."""
    t = wp.tid()
    c = query_curves[t]
    k = neighbour_index.shape[1]
    p = roots[c]
    r2 = radius * radius
    n = int(0)
    query = wp.hash_grid_query(grid, p, radius)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if j == c:
            continue
        d2 = wp.length_sq(roots[j] - p)
        if d2 > r2:
            continue
        pos = n
        if n < k:
            n += 1
        else:
            if not precedes(d2, j, neighbour_dist2[c, k - 1], neighbour_index[c, k - 1]):
                continue
            pos = k - 1
        while pos > 0 and precedes(d2, j, neighbour_dist2[c, pos - 1], neighbour_index[c, pos - 1]):
            neighbour_dist2[c, pos] = neighbour_dist2[c, pos - 1]
            neighbour_index[c, pos] = neighbour_index[c, pos - 1]
            pos -= 1
        neighbour_dist2[c, pos] = d2
        neighbour_index[c, pos] = j
    for m in range(n, k):
        neighbour_index[c, m] = -1
        neighbour_dist2[c, m] = 3.0e38
    found[c] = n


@wp.kernel
def collect_short(
    query_curves: wp.array(dtype=wp.int32),
    found: wp.array(dtype=wp.int32),
    wanted: int,
    # outputs
    short_curves: wp.array(dtype=wp.int32),
    short_count: wp.array(dtype=wp.int32),
):
    """Curves of this query that found fewer than ``wanted`` roots; the list's order does not
    matter, as each curve's answer depends on its own query alone."""
    t = wp.tid()
    c = query_curves[t]
    if found[c] < wanted:
        short_curves[wp.atomic_add(short_count, 0, 1)] = c


@wp.kernel
def subset_kth_distance(
    roots: wp.array(dtype=wp.vec3),
    rows: wp.array(dtype=wp.int32),
    k: int,
    # outputs
    nearest_dist2: wp.array2d(dtype=wp.float32),
    kth_dist2: wp.array(dtype=wp.float32),
):
    """Squared distance from each root of a subset to its ``k``-th nearest other subset root
    (brute force; ``nearest_dist2`` is ``[subset, k]`` scratch, kept sorted)."""
    t = wp.tid()
    p = roots[rows[t]]
    n = int(0)
    for other in range(rows.shape[0]):
        if other == t:
            continue
        d2 = wp.length_sq(roots[rows[other]] - p)
        pos = n
        if n < k:
            n += 1
        else:
            if not (d2 < nearest_dist2[t, k - 1]):
                continue
            pos = k - 1
        while pos > 0 and d2 < nearest_dist2[t, pos - 1]:
            nearest_dist2[t, pos] = nearest_dist2[t, pos - 1]
            pos -= 1
        nearest_dist2[t, pos] = d2
    kth_dist2[t] = nearest_dist2[t, k - 1]
