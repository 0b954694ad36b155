"""Chaining guard, second half: centroid-linkage merging of clumps under a spread bound, and the
dissolution of small clumps into the nearest larger clump by distance to its centroid trajectory.

Decisions are made on integers (quantised distances packed with clump ids) or by exact float
comparisons, so they do not depend on thread order.
"""

import warp as wp

from .centroid import relative_distance_to_clump
from .trajectory import INFINITE_DISTANCE, length_ratio, mean_distance_to_polyline

# no fused multiply-add: CUDA would fuse where the CPU does not, and the two must agree to the bit
wp.set_module_options({"enable_backward": False, "fuse_fp": False})

NO_PROPOSAL = wp.constant(wp.int64(9223372036854775807))
# distances are quantised to this many steps per unit of the spread bound before packing
QUANTA_PER_BOUND = wp.constant(16777216.0)


@wp.func
def centroid_distance(
    centroid: wp.array2d(dtype=wp.vec3), clump_length: wp.array(dtype=wp.float32), a: int, b: int, first_slice: int,
    window: int,
) -> float:
    """Mean distance from clump ``a``'s centroid slices (from ``first_slice``) to clump ``b``'s
    centroid polyline (``window`` as in the pair distance)."""
    ratio = length_ratio(clump_length[a], clump_length[b])
    return mean_distance_to_polyline(centroid, a, centroid, b, ratio, first_slice, window, INFINITE_DISTANCE)


@wp.func
def relative_centroid_distance(
    centroid: wp.array2d(dtype=wp.vec3), clump_length: wp.array(dtype=wp.float32), a: int, b: int, first_slice: int,
    window: int,
) -> float:
    d = wp.min(centroid_distance(centroid, clump_length, a, b, first_slice, window),
               centroid_distance(centroid, clump_length, b, a, first_slice, window))
    denom = wp.max(clump_length[a], clump_length[b])
    if denom > 0.0:
        return d / denom
    return wp.where(d == 0.0, 0.0, 3.0e38)


@wp.kernel
def collect_cross_links(
    label: wp.array(dtype=wp.int32),
    neighbour_index: wp.array2d(dtype=wp.int32),
    pair_distance: wp.array2d(dtype=wp.float32),
    threshold: float,
    store: int,
    # outputs
    link_from: wp.array(dtype=wp.int32),
    link_to: wp.array(dtype=wp.int32),
    link_count: wp.array(dtype=wp.int32),
):
    """Links (pairs under ``threshold``) between two different clumps. Clumps only ever merge, so
    a link inside a clump stays inside one: later rounds look at these links alone. Their order
    in the list does not matter, as every use of them is an order-independent minimum. Without
    ``store`` the links are only counted (so the lists can be allocated to size)."""
    c, k = wp.tid()
    n = neighbour_index[c, k]
    if n < 0 or not (pair_distance[c, k] < threshold):
        return
    if label[c] == label[n]:
        return
    slot = wp.atomic_add(link_count, 0, 1)
    if store != 0:
        link_from[slot] = c
        link_to[slot] = n


@wp.kernel
def propose_merges(
    label: wp.array(dtype=wp.int32),
    link_from: wp.array(dtype=wp.int32),
    link_to: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    clump_length: wp.array(dtype=wp.float32),
    clump_spread: wp.array(dtype=wp.float32),
    clump_size: wp.array(dtype=wp.int32),
    first_slice: int,
    window: int,
    bound: float,
    # outputs
    best: wp.array(dtype=wp.int64),
):
    """Every link between two clumps proposes merging them, if the merged clump is estimated to
    keep its members within ``bound`` of the merged centroid: a member is taken to move by the
    shift of its centroid, ``other size / merged size x centroid distance``. Each clump keeps its cheapest
    proposal, packed as (quantised centroid distance, other clump)."""
    i = wp.tid()
    a = label[link_from[i]]
    b = label[link_to[i]]
    if a == b:
        return
    d = relative_centroid_distance(centroid, clump_length, a, b, first_slice, window)
    size_a = float(clump_size[a])
    size_b = float(clump_size[b])
    total = size_a + size_b
    if clump_spread[a] + size_b / total * d > bound or clump_spread[b] + size_a / total * d > bound:
        return
    q = wp.int64(wp.min(d / bound, 64.0) * QUANTA_PER_BOUND)
    wp.atomic_min(best, a, q * wp.int64(4294967296) + wp.int64(b))


@wp.func
def proposal_target(key: wp.int64) -> int:
    return int(key % wp.int64(4294967296))


@wp.func
def proposal_distance(key: wp.int64, bound: float) -> float:
    return float(key / wp.int64(4294967296)) / QUANTA_PER_BOUND * bound


@wp.func
def gives_to(a: int, b: int, clump_size: wp.array(dtype=wp.int32)) -> bool:
    """The smaller clump (by size, then id) is the one that moves."""
    return clump_size[a] < clump_size[b] or (clump_size[a] == clump_size[b] and a > b)


@wp.func
def giver_target(a: int, best: wp.array(dtype=wp.int64), clump_size: wp.array(dtype=wp.int32),
                 receives: wp.array(dtype=wp.int32)) -> int:
    """The clump ``a`` gives itself to this round, or -1: it must have a proposal, be the smaller
    of the pair, and receive nobody."""
    if best[a] == NO_PROPOSAL or receives[a] != 0:
        return -1
    b = proposal_target(best[a])
    if not gives_to(a, b, clump_size):
        return -1
    return b


@wp.kernel
def mark_receivers(
    best: wp.array(dtype=wp.int64),
    clump_size: wp.array(dtype=wp.int32),
    # outputs
    receives: wp.array(dtype=wp.int32),
):
    a = wp.tid()
    if best[a] == NO_PROPOSAL:
        return
    b = proposal_target(best[a])
    if gives_to(a, b, clump_size):
        receives[b] = 1


@wp.kernel
def gather_givers(
    best: wp.array(dtype=wp.int64),
    clump_size: wp.array(dtype=wp.int32),
    receives: wp.array(dtype=wp.int32),
    bound: float,
    inv_quantum: float,
    # outputs
    inflow: wp.array(dtype=wp.int64),
    best_giver: wp.array(dtype=wp.int64),
):
    """A clump that receives nobody gives itself to its cheapest target, if it is the smaller one.
    The target sums size x centroid distance over its givers (fixed point, order-independent)."""
    a = wp.tid()
    b = giver_target(a, best, clump_size, receives)
    if b < 0:
        return
    d = proposal_distance(best[a], bound)
    wp.atomic_add(inflow, b, wp.int64(wp.round(float(clump_size[a]) * d * inv_quantum)))
    wp.atomic_min(best_giver, b, (best[a] / wp.int64(4294967296)) * wp.int64(4294967296) + wp.int64(a))


@wp.kernel
def accept_givers(
    best: wp.array(dtype=wp.int64),
    clump_size: wp.array(dtype=wp.int32),
    clump_spread: wp.array(dtype=wp.float32),
    receives: wp.array(dtype=wp.int32),
    inflow: wp.array(dtype=wp.int64),
    best_giver: wp.array(dtype=wp.int64),
    bound: float,
    inv_quantum: float,
    # outputs
    merge_into: wp.array(dtype=wp.int32),
    merges: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
):
    """Every giver joins its target when the target's centroid, moved by at most
    ``sum(size x distance) / target size`` over all its givers, keeps both clumps' members within
    ``bound``; otherwise only the target's cheapest giver joins (that pair alone was checked
    when it was proposed)."""
    a = wp.tid()
    merge_into[a] = a
    b = giver_target(a, best, clump_size, receives)
    if b < 0:
        return
    d = proposal_distance(best[a], bound)
    shift = float(inflow[b]) / inv_quantum / float(clump_size[b])
    together = clump_spread[b] + shift <= bound and clump_spread[a] + d + shift <= bound
    cheapest = proposal_target(best_giver[b]) == a
    if together or cheapest:
        merge_into[a] = b
        wp.atomic_add(merges, 0, 1)
        changed[a] = 1
        changed[b] = 1


@wp.kernel
def apply_merges(
    label: wp.array(dtype=wp.int32),
    merge_into: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
    # outputs
    new_label: wp.array(dtype=wp.int32),
    dirty: wp.array(dtype=wp.int32),
):
    """Relabel merged curves; a curve is dirty when its clump gave or received members."""
    c = wp.tid()
    new_label[c] = merge_into[label[c]]
    dirty[c] = changed[label[c]]


@wp.kernel
def absorb_small_clumps(
    label: wp.array(dtype=wp.int32),
    clump_size: wp.array(dtype=wp.int32),
    neighbour_index: wp.array2d(dtype=wp.int32),
    samples: wp.array2d(dtype=wp.vec3),
    curve_length: wp.array(dtype=wp.float32),
    centroid: wp.array2d(dtype=wp.vec3),
    clump_length: wp.array(dtype=wp.float32),
    first_sample: int,
    window: int,
    min_size: int,
    bound: float,
    clump_rank: wp.array(dtype=wp.int32),
    # outputs
    new_label: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
):
    """A curve of a clump under ``min_size`` joins the nearest larger clump among its neighbours'
    clumps, nearest by the mean distance of its samples to that clump's centroid trajectory
    (relative to the clump's longest curve; ``window`` as in the pair distance), if that distance
    is within ``bound``; ties go to the clump whose smallest member (``clump_rank``) comes first,
    which is the lower id once ids are made dense. With none, it stays."""
    c = wp.tid()
    own = label[c]
    new_label[c] = own
    if clump_size[own] >= min_size:
        return
    best = float(3.4e38)
    best_clump = int(-1)
    for k in range(neighbour_index.shape[1]):
        n = neighbour_index[c, k]
        if n < 0:
            continue
        m = label[n]
        if clump_size[m] < min_size:
            continue
        if m == best_clump:
            continue
        d = relative_distance_to_clump(samples, c, curve_length, centroid, clump_length, m, first_sample, window)
        if not (d <= bound):
            continue
        if d < best or (d == best and best_clump >= 0 and clump_rank[m] < clump_rank[best_clump]):
            best = d
            best_clump = m
    if best_clump >= 0:
        new_label[c] = best_clump
        changed[0] = 1


@wp.kernel
def mark_moved(old_label: wp.array(dtype=wp.int32), new_label: wp.array(dtype=wp.int32),
               dirty_clump: wp.array(dtype=wp.int32)):
    """Flags the clumps a curve left and joined (every writer stores the same 1)."""
    c = wp.tid()
    if old_label[c] != new_label[c]:
        dirty_clump[old_label[c]] = 1
        dirty_clump[new_label[c]] = 1
