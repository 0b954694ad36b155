"""K nearest roots per curve through a wp.HashGrid."""

import warp as wp

# no fused multiply-add: CUDA would fuse where the CPU does not, and the two must agree to the bit
wp.set_module_options({"enable_backward": False, "fuse_fp": False})


@wp.func
def precedes(d2_a: float, index_a: int, d2_b: float, index_b: int) -> bool:
    """Strict order on (squared distance, index): ties go to the lower index."""
    return d2_a < d2_b or (d2_a == d2_b and index_a < index_b)


@wp.func
def insert_nearest(
    neighbour_index: wp.array2d(dtype=wp.int32),
    neighbour_dist2: wp.array2d(dtype=wp.float32),
    row: int,
    held: int,
    d2: float,
    j: int,
) -> int:
    """Inserts ``(d2, j)`` into the first ``held`` entries of ``row``, kept sorted by
    (distance, index) and at most as many as the row is wide; returns how many it holds now."""
    k = neighbour_index.shape[1]
    pos = held
    count = held
    if held < k:
        count = held + 1
    else:
        if not precedes(d2, j, neighbour_dist2[row, k - 1], neighbour_index[row, k - 1]):
            return count
        pos = k - 1
    while pos > 0 and precedes(d2, j, neighbour_dist2[row, pos - 1], neighbour_index[row, pos - 1]):
        neighbour_dist2[row, pos] = neighbour_dist2[row, pos - 1]
        neighbour_index[row, pos] = neighbour_index[row, pos - 1]
        pos -= 1
    neighbour_dist2[row, pos] = d2
    neighbour_index[row, pos] = j
    return count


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
        n = insert_nearest(neighbour_index, neighbour_dist2, c, n, d2, j)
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
    # outputs
    nearest_index: wp.array2d(dtype=wp.int32),
    nearest_dist2: wp.array2d(dtype=wp.float32),
    kth_dist2: wp.array(dtype=wp.float32),
):
    """Squared distance from each root of a subset to its k-th nearest other subset root, k
    being the width of the ``[subset, k]`` scratch arrays (brute force)."""
    t = wp.tid()
    p = roots[rows[t]]
    n = int(0)
    for other in range(rows.shape[0]):
        if other != t:
            n = insert_nearest(nearest_index, nearest_dist2, t, n, wp.length_sq(roots[rows[other]] - p), other)
    kth_dist2[t] = nearest_dist2[t, nearest_dist2.shape[1] - 1]
