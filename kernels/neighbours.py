"""Neighbours stage: K nearest roots per curve through a wp.HashGrid over groups of coincident roots."""

import warp as wp

from .device_groom import morton_code
from .registers import max_registers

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


# the density subset's threads keep their list of nearest roots as their own, for K up to
# NEAR_SLOTS (thread-local memory), not in their row of the scratch arrays, where every comparison
# and shift of an insertion was a round trip to the device's L2: 1.21 ms against 1.70 on an H100
# (512 threads; the insertion was then a function taking the lists and giving them back by value,
# a copy through local memory a call: it is now written out in the kernel). The queries keep
# theirs in the output rows: held by the threads (passed by value through a function) their first
# launch took 22.9 ms at 1M curves against 8.1
NEAR_SLOTS = 32
near_dist2_list = wp.types.vector(length=NEAR_SLOTS, dtype=wp.float32)
near_index_list = wp.types.vector(length=NEAR_SLOTS, dtype=wp.int32)


# ``found`` of a curve whose query met more candidates than its budget: it is asked again smaller
DENSE = wp.constant(-1)
# squared distance of an empty neighbour slot
FAR = wp.constant(3.0e38)


@wp.kernel
def sort_keys_by_axis(
    roots: wp.array(dtype=wp.vec3),
    order: wp.array(dtype=wp.int32),
    axis: int,
    # outputs
    keys: wp.array(dtype=wp.float32),
):
    """Key of each entry of ``order`` for a stable sort on one coordinate (``+ 0.0`` folds -0 into +0)."""
    t = wp.tid()
    keys[t] = roots[order[t]][axis] + 0.0


@wp.kernel
def morton_keys_by_order(
    roots: wp.array(dtype=wp.vec3),
    order: wp.array(dtype=wp.int32),
    cells_per_unit: float,
    # outputs
    keys: wp.array(dtype=wp.int32),
):
    """30-bit Morton code of each entry of ``order``'s root on a 1024^3 grid over the roots'
    bounding box (local roots start at its origin): coincident roots share one."""
    t = wp.tid()
    keys[t] = morton_code(roots[order[t]] * cells_per_unit)


@wp.kernel
def mark_position_starts(
    roots: wp.array(dtype=wp.vec3),
    order: wp.array(dtype=wp.int32),
    # outputs
    starts: wp.array(dtype=wp.int32),
):
    """1 where a root (in position order) differs from the one before it: the first of a group
    of coincident roots."""
    t = wp.tid()
    starts[t] = 1
    if t > 0:
        a = roots[order[t]]
        b = roots[order[t - 1]]
        if a[0] == b[0] and a[1] == b[1] and a[2] == b[2]:
            starts[t] = 0


@wp.kernel
def write_position_groups(
    roots: wp.array(dtype=wp.vec3),
    order: wp.array(dtype=wp.int32),
    starts: wp.array(dtype=wp.int32),
    group_number: wp.array(dtype=wp.int32),
    # outputs
    group_of_row: wp.array(dtype=wp.int32),
    place_of_row: wp.array(dtype=wp.int32),
    group_start: wp.array(dtype=wp.int32),
    group_position: wp.array(dtype=wp.vec3),
):
    """Groups of coincident roots: each row's group and place in ``order``, each group's first
    entry in ``order`` (and ``group_start[G] = C``), each group's position. ``group_number`` is
    the inclusive scan of ``starts``."""
    t = wp.tid()
    g = group_number[t] - 1
    group_of_row[order[t]] = g
    place_of_row[order[t]] = t
    if starts[t] == 1:
        group_start[g] = t
        group_position[g] = roots[order[t]]
    if t == order.shape[0] - 1:
        group_start[g + 1] = t + 1


@wp.func
def follow_own_place(
    members: wp.array(dtype=wp.int32),
    place_of_row: wp.array(dtype=wp.int32),
    neighbour_index: wp.array2d(dtype=wp.int32),
    neighbour_dist2: wp.array2d(dtype=wp.float32),
    c: int,
    first: int,
    size: int,
    start: int,
    stop: int,
    n: int,
) -> int:
    """Add to curve ``c``'s list the members of its own place (at distance 0) that follow it in
    row order, wrapping around, steps ``start`` to ``stop - 1``; returns the list's new length."""
    for step in range(start, stop):
        j = members[first + (place_of_row[c] - first + step) % size]
        n = insert_nearest(neighbour_index, neighbour_dist2, c, n, 0.0, j)
    return n


@wp.kernel(cuda_max_registers=max_registers("nearest_grouped_roots"))
def nearest_grouped_roots(
    grid: wp.uint64,
    group_position: wp.array(dtype=wp.vec3),
    group_start: wp.array(dtype=wp.int32),
    members: wp.array(dtype=wp.int32),
    group_of_row: wp.array(dtype=wp.int32),
    place_of_row: wp.array(dtype=wp.int32),
    roots: wp.array(dtype=wp.vec3),
    query_curves: wp.array(dtype=wp.int32),
    radius: float,
    query_radius: float,
    budget: int,
    per_group: int,
    covers_all: int,
    # outputs
    neighbour_index: wp.array2d(dtype=wp.int32),
    neighbour_dist2: wp.array2d(dtype=wp.float32),
    found: wp.array(dtype=wp.int32),
):
    """Keeps the K nearest other roots within ``radius``, sorted by (distance, index).

    The grid is asked for the box of ``query_radius``, a little wider than ``radius``: the grid
    finds its cells in float32, and a box of ``radius`` itself can leave out a group whose
    float32 squared distance is within ``radius ** 2`` (the answer would then depend on the radii
    a curve was asked at). The squared distance decides.

    The grid holds one point per group of coincident roots, and a group's members are listed in
    index order; a group adds at most its first ``per_group`` members, so the list reaches
    ``K / per_group`` places even where every root has copies (with four copies of every curve,
    the 16 nearest were the curve's copies and those of two or three other roots), and a root
    shared by a million curves costs K, not a million. The curve's own group (distance 0) gives
    the ``per_group`` members that follow it in index order, wrapping around, so curves sharing
    a root link along their group instead of all to its first members; at a radius that covers
    every root (``covers_all``), it fills what room is left with the members that follow those.
    A query that meets more than ``budget`` groups stops and reports ``DENSE`` (asked again at a
    smaller radius)."""
    t = wp.tid()
    c = query_curves[t]
    k = neighbour_index.shape[1]
    p = roots[c]
    own = group_of_row[c]
    first = group_start[own]
    size = group_start[own + 1] - first
    n = follow_own_place(members, place_of_row, neighbour_index, neighbour_dist2, c, first, size, 1,
                         wp.min(size, per_group + 1), 0)
    r2 = radius * radius
    # the list's last entry once it is full, held by the thread: a group farther than it is passed
    # over without reading its members or the list
    worst_d2 = float(0.0)
    worst_j = int(-1)
    if n == k:
        worst_d2 = neighbour_dist2[c, k - 1]
        worst_j = neighbour_index[c, k - 1]
    met = int(0)
    query = wp.hash_grid_query(grid, p, query_radius)
    g = int(0)
    while wp.hash_grid_query_next(query, g):
        if g == own:
            continue
        met += 1
        if met > budget:
            found[c] = DENSE
            return
        d2 = wp.length_sq(group_position[g] - p)
        if d2 > r2 or (n == k and d2 > worst_d2):
            continue
        first_member = group_start[g]
        for m in range(first_member, wp.min(group_start[g + 1], first_member + per_group)):
            j = members[m]
            if n == k:
                if not precedes(d2, j, worst_d2, worst_j):
                    break  # the group's later members have larger indices: none enters
            n = insert_nearest(neighbour_index, neighbour_dist2, c, n, d2, j)
            if n == k:
                worst_d2 = neighbour_dist2[c, k - 1]
                worst_j = neighbour_index[c, k - 1]
    if covers_all != 0:
        # the radius covers every root and the list is not full: the curve's own place gives more,
        # as they follow in row order (a million curves at one root each take the 16 that follow)
        n = follow_own_place(members, place_of_row, neighbour_index, neighbour_dist2, c, first, size, per_group + 1,
                             wp.min(size, per_group + 1 + k - n), n)
    for m in range(n, k):
        neighbour_index[c, m] = -1
        neighbour_dist2[c, m] = FAR
    found[c] = n


# the queries' lists held by the threads for K up to HELD_SLOTS (nearest_grouped_roots_held): a
# thread's insertions then stay in its own (local, L1-cached) memory instead of its row of the
# output arrays, which it writes once at the end
HELD_SLOTS = 16
held_dist2_list = wp.types.vector(length=HELD_SLOTS, dtype=wp.float32)
held_index_list = wp.types.vector(length=HELD_SLOTS, dtype=wp.int32)


@wp.kernel(cuda_max_registers=max_registers("nearest_grouped_roots"))
def nearest_grouped_roots_held(
    grid: wp.uint64,
    group_position: wp.array(dtype=wp.vec3),
    group_start: wp.array(dtype=wp.int32),
    members: wp.array(dtype=wp.int32),
    group_of_row: wp.array(dtype=wp.int32),
    place_of_row: wp.array(dtype=wp.int32),
    roots: wp.array(dtype=wp.vec3),
    query_curves: wp.array(dtype=wp.int32),
    radius: float,
    query_radius: float,
    budget: int,
    per_group: int,
    covers_all: int,
    # outputs
    neighbour_index: wp.array2d(dtype=wp.int32),
    neighbour_dist2: wp.array2d(dtype=wp.float32),
    found: wp.array(dtype=wp.int32),
):
    """:func:`nearest_grouped_roots` with the list held by the thread (K at most ``HELD_SLOTS``):
    the same candidates in the same order and the same insertions, so the same rows; a ``DENSE``
    curve's row is left as it was (its next query writes it)."""
    t = wp.tid()
    c = query_curves[t]
    k = neighbour_index.shape[1]
    p = roots[c]
    own = group_of_row[c]
    first = group_start[own]
    size = group_start[own + 1] - first
    dist2 = held_dist2_list()
    index = held_index_list()
    n = int(0)
    r2 = radius * radius
    # the own place's members that follow the curve (steps 1 to per_group before the query; where
    # the radius covers every root, those after them once it is done), at distance 0
    step_from = int(1)
    step_to = wp.min(size, per_group + 1)
    for phase in range(2):
        for step in range(step_from, step_to):
            j = members[first + (place_of_row[c] - first + step) % size]
            # insert_nearest on the thread's list, written out (a function would copy the lists)
            pos = n
            if n < k:
                n += 1
            elif precedes(0.0, j, dist2[k - 1], index[k - 1]):
                pos = k - 1
            else:
                continue
            while pos > 0 and precedes(0.0, j, dist2[pos - 1], index[pos - 1]):
                dist2[pos] = dist2[pos - 1]
                index[pos] = index[pos - 1]
                pos -= 1
            dist2[pos] = 0.0
            index[pos] = j
        if phase == 1:
            break
        met = int(0)
        query = wp.hash_grid_query(grid, p, query_radius)
        g = int(0)
        while wp.hash_grid_query_next(query, g):
            if g == own:
                continue
            met += 1
            if met > budget:
                found[c] = DENSE
                return
            d2 = wp.length_sq(group_position[g] - p)
            if d2 > r2 or (n == k and d2 > dist2[k - 1]):
                continue
            first_member = group_start[g]
            for m in range(first_member, wp.min(group_start[g + 1], first_member + per_group)):
                j = members[m]
                pos = n
                if n < k:
                    n += 1
                elif precedes(d2, j, dist2[k - 1], index[k - 1]):
                    pos = k - 1
                else:
                    break  # the group's later members have larger indices: none enters
                while pos > 0 and precedes(d2, j, dist2[pos - 1], index[pos - 1]):
                    dist2[pos] = dist2[pos - 1]
                    index[pos] = index[pos - 1]
                    pos -= 1
                dist2[pos] = d2
                index[pos] = j
        if covers_all == 0:
            break
        step_from = per_group + 1
        step_to = wp.min(size, per_group + 1 + k - n)
    for m in range(k):
        if m < n:
            neighbour_index[c, m] = index[m]
            neighbour_dist2[c, m] = dist2[m]
        else:
            neighbour_index[c, m] = -1
            neighbour_dist2[c, m] = FAR
    found[c] = n


@wp.kernel
def route_queries(
    query_curves: wp.array(dtype=wp.int32),
    found: wp.array(dtype=wp.int32),
    wanted: int,
    level: int,
    lowest_level: int,
    top: int,
    # outputs
    short_at: wp.array(dtype=wp.int32),
    dense_at: wp.array(dtype=wp.int32),
    next_curves: wp.array2d(dtype=wp.int32),
    next_count: wp.array(dtype=wp.int32),
):
    """Where each curve of a query goes next, in row ``r`` of ``next_curves``: 0, one level wider
    (it found fewer than ``wanted``); 1, one level wider without a budget (that level is known
    to be dense); 2, some levels narrower (``DENSE``);
    3, this level again without a budget (``DENSE``, but short one level down, or at the lowest
    level). A curve that found ``wanted`` is done. Levels only rise one at a time and fall only
    from levels never found short, so every curve ends. Each curve's answer depends on its own
    query alone, so the lists' order does not matter."""
    t = wp.tid()
    c = query_curves[t]
    f = found[c]
    route = int(-1)
    if f == DENSE:
        dense_at[c] = level
        if level == lowest_level or short_at[c] == level - 1:
            route = 3
        else:
            route = 2
    elif f < wanted and top == 0:
        short_at[c] = level
        route = 0
        if dense_at[c] == level + 1:
            route = 1
    if route >= 0:
        next_curves[route, wp.atomic_add(next_count, route, 1)] = c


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
    being the width of the ``[subset, k]`` scratch arrays (brute force; for k up to ``NEAR_SLOTS``
    the list is the thread's own and the scratch arrays are not used)."""
    t = wp.tid()
    p = roots[rows[t]]
    k = nearest_dist2.shape[1]
    n = int(0)
    if k <= NEAR_SLOTS:
        # the list held by the thread (see NEAR_SLOTS), its k-th entry read at the end
        dist2 = near_dist2_list()
        index = near_index_list()
        for other in range(rows.shape[0]):
            if other == t:
                continue
            d2 = wp.length_sq(roots[rows[other]] - p)
            # insert_nearest on the thread's own list, written out (see NEAR_SLOTS)
            pos = n
            if n < k:
                n += 1
            elif precedes(d2, other, dist2[k - 1], index[k - 1]):
                pos = k - 1
            else:
                continue
            while pos > 0 and precedes(d2, other, dist2[pos - 1], index[pos - 1]):
                dist2[pos] = dist2[pos - 1]
                index[pos] = index[pos - 1]
                pos -= 1
            dist2[pos] = d2
            index[pos] = other
        kth_dist2[t] = FAR
        if n == k:
            kth_dist2[t] = dist2[k - 1]
        return
    for other in range(rows.shape[0]):
        if other != t:
            n = insert_nearest(nearest_index, nearest_dist2, t, n, wp.length_sq(roots[rows[other]] - p), other)
    kth_dist2[t] = nearest_dist2[t, k - 1]


@wp.kernel
def length_sort_keys(
    curve_length: wp.array(dtype=wp.float32),
    # outputs
    length_keys: wp.array(dtype=wp.float32),
    length_values: wp.array(dtype=wp.int32),
):
    """Every curve's length as a float32 sort key."""
    c = wp.tid()
    length_keys[c] = curve_length[c]
    length_values[c] = c


@wp.kernel
def spacing_sort_keys(
    neighbour_dist2: wp.array2d(dtype=wp.float32),
    curve_length: wp.array(dtype=wp.float32),
    column: int,
    sorted_lengths: wp.array(dtype=wp.float32),
    long_place: int,
    short_share: float,
    # outputs
    ratio_keys: wp.array(dtype=wp.int64),
    ratio_values: wp.array(dtype=wp.int32),
    ratio_count: wp.array(dtype=wp.int32),
):
    """Per curve, in float64 as the host would compute it: the distance to the ``column``-th
    nearest place (other than its own) that roots are at, over its length, as sort keys (the
    bits of a non-negative float64 sort as its value). No ratio (the largest key, not counted in
    ``ratio_count``) where there is no such place, the curve has no length, or it is shorter
    than ``short_share`` of the length at sorted place ``long_place``: short curves among long
    ones (an undercoat, vellus, fuzz) have large ratios, and once they are the most curves the
    median would be theirs."""
    c = wp.tid()
    # the column-th nearest other place a root is at: coincident roots (duplicated curves, hairs
    # sharing a follicle) are not the gap to the neighbouring roots (with four copies of every
    # curve the spacing was 0); the list is sorted by distance, so the copies of one root sit
    # together at one distance
    d2 = wp.float64(3.4e38)
    seen = int(0)
    last = float(0.0)
    for m in range(neighbour_dist2.shape[1]):
        if neighbour_dist2[c, m] > last and d2 > wp.float64(1.0e38):
            if seen == column:
                d2 = wp.float64(neighbour_dist2[c, m])
            seen += 1
            last = neighbour_dist2[c, m]
    length = wp.float64(curve_length[c])
    key = wp.int64(9223372036854775807)
    if d2 < wp.float64(1.0e38) and length > wp.float64(0.0):
        if length >= wp.float64(short_share) * wp.float64(sorted_lengths[long_place]):
            key = wp.cast(wp.sqrt(d2) / length, wp.int64)
            wp.atomic_add(ratio_count, 0, 1)
    ratio_keys[c] = key
    ratio_values[c] = c


@wp.kernel
def pick_order_statistics(
    ratio_keys: wp.array(dtype=wp.int64),
    ratio_count: wp.array(dtype=wp.int32),
    length_keys: wp.array(dtype=wp.float32),
    length_below: int,
    length_above: int,
    # outputs
    picked: wp.array(dtype=wp.float64),
):
    """From the sorted keys: the two middle ratios (the same one twice for an odd count), the
    lengths at sorted places ``length_below`` and ``length_above``, and the ratio count."""
    m = ratio_count[0]
    picked[4] = wp.float64(m)
    if m > 0:
        picked[0] = wp.cast(ratio_keys[(m - 1) // 2], wp.float64)
        picked[1] = wp.cast(ratio_keys[m // 2], wp.float64)
    picked[2] = wp.float64(length_keys[length_below])
    picked[3] = wp.float64(length_keys[length_above])
