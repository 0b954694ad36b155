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
