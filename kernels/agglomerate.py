"""Agglomeration of clumps by centroid-trajectory distance: the clump graph, its edge costs,
proposals, hooking and merging of per-clump fixed-point sums.

Clumps are numbered ``0..K0-1`` once (the starting partition) and keep those ids; a merged clump
points at the clump it joined through ``parent``. Every decision compares integers: an edge's cost
is quantised into the high half of an int64 key whose low half is the edge's index, so both ends of
an edge see the same key and ties go to the lower index.

Kernels over edges take the edge count on the device (``edge_total``): on CUDA a fixed number of
threads walks it in a grid stride, so the host launches them without reading how many edges a graph
has; on the CPU (where a read waits for nothing, and a loop in a kernel costs more than a thread)
the host reads it and launches a thread per edge. The work of one edge is a function both share.
"""

import warp as wp

from .fixedpoint import add_slice_position, from_fixed, to_fixed
from .reduce import keep_max_float
from .registers import max_registers
from .trajectory import point_segment_dist2

# no fused multiply-add: CUDA would fuse where the CPU does not, and the two must agree to the bit
wp.set_module_options({"enable_backward": False, "fuse_fp": False})

# "no key" / "no edge": larger than any packed key
NO_KEY = wp.constant(wp.int64(9223372036854775807))
# quantum of edge costs in keys: relative distances are compared to 1e-7 of a curve length
COST_SCALE = wp.constant(1.0e7)
LARGEST_COST_Q = wp.constant(wp.int64(2147483647))
# where a round's counts note that a small clump proposed: 160 bytes past the counts that the
# round's atomics add to, so the many edges that read it do not read the cache line those
# atomics hold
SMALL_PROPOSED = wp.constant(40)
COUNTS_SIZE = 48
# a clump's ``changed`` flag: RECOST_EDGES (bit 0), its edges are costed again; JOINED (bits 0
# and 1), a clump joined this round as well, whose edges may have become duplicates and claim
# pair slots. A new graph's clumps and the first graph's inexact first costs are RECOST_EDGES
# alone: the edges of two clumps that no hook joined are still one a pair, and claiming a slot
# for each of them (every edge of the first minimum-size round) filled the table for nothing
RECOST_EDGES = wp.constant(1)
JOINED = wp.constant(3)


@wp.func
def quantize_cost(cost: float) -> wp.int64:
    """An edge cost as an integer multiple of ``1 / COST_SCALE`` (capped)."""
    q = wp.int64(LARGEST_COST_Q)
    if cost * COST_SCALE < 2147483647.0:
        q = wp.int64(cost * COST_SCALE)
    return q


@wp.func
def pack_edge_key(cost: float, edge: int) -> wp.int64:
    return (quantize_cost(cost) << wp.int64(32)) | wp.int64(edge)


@wp.func
def key_edge(key: wp.int64) -> int:
    return int(key & wp.int64(4294967295))


@wp.func
def pack_partner_key(cost: float, owner: int, partner: int) -> wp.int64:
    """Clump ``owner``'s proposal to ``partner``: the quantised cost, then ``owner XOR partner``.
    Equal costs go whatever the order the edges are stored in, and to the partner nearest in the
    bits of the ids: the tie rule is the same seen from both ends of an edge, so among equal costs
    (duplicated curves) ids 2m and 2m + 1 pair up, then 4m and 4m + 2, and so on, in log2 rounds;
    "the lower partner" made chains in which one mutual pair formed per round (C/32 rounds over
    coincident identical curves)."""
    return (quantize_cost(cost) << wp.int64(32)) | wp.int64(owner ^ partner)


@wp.func
def key_partner(key: wp.int64, owner: int) -> int:
    """The partner of ``owner``'s proposal ``key``."""
    return int(key & wp.int64(4294967295)) ^ owner


@wp.func
def key_cost(key: wp.int64) -> float:
    """The cost a proposal was made at (to ``1 / COST_SCALE``)."""
    return float(key >> wp.int64(32)) / COST_SCALE


@wp.func
def pair_key(a: int, b: int) -> wp.int64:
    lo = wp.min(a, b)
    hi = wp.max(a, b)
    return (wp.int64(lo) << wp.int64(32)) | wp.int64(hi)


@wp.kernel(cuda_max_registers=max_registers("accumulate_members"))
def accumulate_members(
    label: wp.array(dtype=wp.int32),
    slice_samples: wp.array2d(dtype=wp.vec3),
    valid_samples: wp.array(dtype=wp.int32),
    curve_length: wp.array(dtype=wp.float32),
    core: wp.array(dtype=wp.int32),
    inv_quantum: float,
    # outputs
    slice_sum: wp.array3d(dtype=wp.int64),
    slice_hits: wp.array2d(dtype=wp.int32),
    size: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
):
    """Per clump: members, and over its core members (those not attached only to reach the minimum
    size) the fixed-point sums of their slice positions, members per slice and the longest."""
    c, j = wp.tid()
    k = label[c]
    if j == 0:
        wp.atomic_add(size, k, 1)
    if core[c] == 0:
        return
    if j == 0:
        keep_max_float(longest, k, curve_length[c])
    if j >= valid_samples[c]:
        return
    add_slice_position(slice_sum, slice_hits, k, j, slice_samples[c, j], inv_quantum)


@wp.kernel
def reset_graph_state(
    label: wp.array(dtype=wp.int32),
    clear_buffers: int,
    # outputs
    slice_sum: wp.array3d(dtype=wp.int64),
    slice_hits: wp.array2d(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    size: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    spread: wp.array(dtype=wp.float32),
    merged_now: wp.array(dtype=wp.int32),
    has_edge: wp.array(dtype=wp.int32),
    attached: wp.array(dtype=wp.int32),
    reach: wp.array(dtype=wp.int32),
    dirty: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
    parent: wp.array(dtype=wp.int32),
    own_core: wp.array(dtype=wp.int32),
    current: wp.array(dtype=wp.int32),
    key_values: wp.array(dtype=wp.int32),
    edge_source: wp.array(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
    status: wp.array(dtype=wp.int64),
    lowest: wp.array(dtype=wp.int64),
    edge_total: wp.array(dtype=wp.int32),
):
    """A clump graph's state made afresh in its buffers, one launch of at least the largest
    buffer's threads (it was 21 fills and copies: as many graph nodes a call): every clump its own
    parent, the curves' clumps ``label``, and with ``clear_buffers`` (buffers used before) the sums,
    counts and flags as a new graph's."""
    t = wp.tid()
    k0 = parent.shape[0]
    if t < k0:
        parent[t] = t
    if t < current.shape[0]:
        current[t] = label[t]
    if clear_buffers == 0:
        return
    slices = slice_hits.shape[1]
    if t < k0 * slices * 3:
        slice_sum[t / (slices * 3), (t / 3) % slices, t % 3] = wp.int64(0)
    if t < k0 * slices:
        slice_hits[t / slices, t % slices] = 0
        centroid[t / slices, t % slices] = wp.vec3(0.0)
    if t < k0:
        size[t] = 0
        longest[t] = 0.0
        spread[t] = 0.0
        merged_now[t] = 0
        has_edge[t] = 0
        attached[t] = 0
        reach[t] = 1
        dirty[t] = 1
        changed[t] = RECOST_EDGES
    if t < own_core.shape[0]:
        own_core[t] = 1
    if t < key_values.shape[0]:
        key_values[t] = 0
    if t < edge_source.shape[0]:
        edge_source[t] = 0
    if t < counts.shape[0]:
        counts[t] = 0
    if t < status.shape[0]:
        status[t] = wp.int64(0)
    if t == 0:
        lowest[0] = wp.int64(0)
        edge_total[0] = 0


@wp.kernel
def finish_clump_centroids(
    slice_sum: wp.array3d(dtype=wp.int64),
    slice_hits: wp.array2d(dtype=wp.int32),
    inv_quantum: float,
    dirty: wp.array(dtype=wp.int32),
    # outputs
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
):
    """Mean position per (clump, slice) of the flagged clumps, and how many slices any member reaches."""
    finish_clump_centroid_at(wp.tid(), slice_sum, slice_hits, inv_quantum, dirty, centroid, reach)


@wp.kernel
def finish_clump_slices(
    slice_sum: wp.array3d(dtype=wp.int64),
    slice_hits: wp.array2d(dtype=wp.int32),
    inv_quantum: float,
    dirty: wp.array(dtype=wp.int32),
    # outputs
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
):
    """:func:`finish_clump_centroids` a thread a (clump, slice) (:func:`finish_clump_slice_at`); the
    caller clears ``dirty`` after it."""
    k, j = wp.tid()
    finish_clump_slice_at(k, j, slice_sum, slice_hits, inv_quantum, dirty, centroid, reach)


@wp.func
def slice_centroid(slice_sum: wp.array3d(dtype=wp.int64), k: int, j: int, hits: int, inv_quantum: float) -> wp.vec3:
    """Clump ``k``'s mean position at slice ``j`` from its fixed-point sums over ``hits`` members."""
    return wp.vec3(
        from_fixed(slice_sum[k, j, 0], hits, inv_quantum),
        from_fixed(slice_sum[k, j, 1], hits, inv_quantum),
        from_fixed(slice_sum[k, j, 2], hits, inv_quantum),
    )


@wp.func
def finish_clump_centroid_at(
    k: int,
    slice_sum: wp.array3d(dtype=wp.int64),
    slice_hits: wp.array2d(dtype=wp.int32),
    inv_quantum: float,
    dirty: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
):
    if dirty[k] == 0:
        return
    n = int(0)
    for j in range(centroid.shape[1]):
        h = slice_hits[k, j]
        if h > 0:
            centroid[k, j] = slice_centroid(slice_sum, k, j, h, inv_quantum)
            n = j + 1
    reach[k] = wp.max(n, 1)
    dirty[k] = 0


@wp.func
def finish_clump_slice_at(
    k: int,
    j: int,
    slice_sum: wp.array3d(dtype=wp.int64),
    slice_hits: wp.array2d(dtype=wp.int32),
    inv_quantum: float,
    dirty: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
):
    """Slice ``j`` of :func:`finish_clump_centroid_at`, a thread a (clump, slice), so a clump is
    not one thread's 32 slices in a row. Every member adds a prefix of the slices, so a clump's
    hits are a prefix too and its reach is set by the one thread at the prefix's end (slice 0 of
    a clump with none). ``dirty`` is left set: the round's end clears it (:func:`round_tail`)."""
    if dirty[k] == 0:
        return
    h = slice_hits[k, j]
    if h > 0:
        centroid[k, j] = slice_centroid(slice_sum, k, j, h, inv_quantum)
        # (two tests, not one with ``or``: slice j + 1 is read only where it exists)
        if j + 1 == slice_hits.shape[1]:
            reach[k] = j + 1
        elif slice_hits[k, j + 1] == 0:
            reach[k] = j + 1
    elif j == 0:
        reach[k] = 1


@wp.func
def finish_listed_slices(
    t: int,
    counts: wp.array(dtype=wp.int32),
    hooked: wp.array(dtype=wp.int32),
    slices: int,
    threads: int,
    parent: wp.array(dtype=wp.int32),
    slice_sum: wp.array3d(dtype=wp.int64),
    slice_hits: wp.array2d(dtype=wp.int32),
    inv_quantum: float,
    dirty: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
):
    """Thread ``t`` of ``threads``' share of finishing the clumps this round's hooked clumps joined
    (``hooked``, ``counts[4]`` of them), a (clump, slice) at a time (:func:`finish_clump_slice_at`)."""
    for i in range(t, counts[4] * slices, threads):
        finish_clump_slice_at(parent[hooked[i / slices]], i % slices, slice_sum, slice_hits, inv_quantum, dirty,
                              centroid, reach)


@wp.func
def distance_to_path(p: wp.vec3, path: wp.array2d(dtype=wp.vec3), row: int, count: int, j: int, window: int) -> float:
    """Distance from ``p`` to the polyline ``path[row, :count]``, searching the segments within
    ``window`` of index ``j`` (0: all), so paths that wind or stretch a little still match."""
    best = float(3.4e38)
    if count == 1:
        best = wp.length_sq(p - path[row, 0])
    else:
        lo = int(0)
        hi = count - 2
        if window > 0:
            centre = wp.min(j, count - 2)
            lo = wp.max(0, centre - window)
            hi = wp.min(count - 2, centre + window)
        # each segment's far end is the next one's near end: one load a segment
        start = path[row, lo]
        for s in range(lo, hi + 1):
            end = path[row, s + 1]
            best = wp.min(best, point_segment_dist2(p, start, end))
            start = end
    return wp.sqrt(best)


@wp.func
def masked_segment_dist2(p: wp.vec3, a: wp.vec3, b: wp.vec3, searched: bool) -> float:
    """:func:`point_segment_dist2` for a segment the window searches, the largest float for one
    past its end (a minimum over the searched segments, in any order, is theirs)."""
    d = point_segment_dist2(p, a, b)
    if not searched:
        d = 3.4e38
    return d


@wp.func
def distance_to_window(p: wp.vec3, path: wp.array2d(dtype=wp.vec3), row: int, count: int, j: int,
                       window: int) -> float:
    """:func:`distance_to_path` for a ``window`` of 1 to 3 on a path of two points or more, the
    window's up to eight points loaded at once (the loop loads one a segment, one after another:
    the latency of 8 loads in a row bounds a launch of few threads). The same minimum, so the
    same float."""
    centre = wp.min(j, count - 2)
    lo = wp.max(0, centre - window)
    hi = wp.min(count - 2, centre + window)
    last = hi + 1
    p0 = path[row, lo]
    p1 = path[row, wp.min(lo + 1, last)]
    p2 = path[row, wp.min(lo + 2, last)]
    p3 = path[row, wp.min(lo + 3, last)]
    p4 = path[row, wp.min(lo + 4, last)]
    p5 = path[row, wp.min(lo + 5, last)]
    p6 = path[row, wp.min(lo + 6, last)]
    p7 = path[row, wp.min(lo + 7, last)]
    best = point_segment_dist2(p, p0, p1)
    best = wp.min(best, masked_segment_dist2(p, p1, p2, lo + 1 <= hi))
    best = wp.min(best, masked_segment_dist2(p, p2, p3, lo + 2 <= hi))
    best = wp.min(best, masked_segment_dist2(p, p3, p4, lo + 3 <= hi))
    best = wp.min(best, masked_segment_dist2(p, p4, p5, lo + 4 <= hi))
    best = wp.min(best, masked_segment_dist2(p, p5, p6, lo + 5 <= hi))
    best = wp.min(best, masked_segment_dist2(p, p6, p7, lo + 6 <= hi))
    return wp.sqrt(best)


@wp.func
def first_compared_slice(n: int, sample_start: float) -> int:
    """The first of ``n`` slices at or past ``sample_start`` of their extent."""
    return wp.clamp(int(wp.ceil(sample_start * float(n - 1) - 1.0e-6)), 0, n - 1)


@wp.func
def pair_scale(longest: wp.array(dtype=wp.float32), a: int, b: int, ward: int, scale_floor: float) -> float:
    """The length two clumps' centroid distance is relative to: the longer clump's longest member,
    or in a budget (``ward``) the shorter's, the length the two are compared over (relative to the
    longer, a short clump that goes another way, bangs beside the long hair behind them, looked
    near it), but no less than ``scale_floor`` (a share of the groom's long length: relative to
    their own length, patches of stubble were all far from each other and took the budget)."""
    if ward != 0:
        return wp.max(wp.max(wp.min(longest[a], longest[b]), scale_floor), 1.0e-30)
    return wp.max(wp.max(longest[a], longest[b]), 1.0e-30)


@wp.func
def centroid_distance(
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    a: int,
    b: int,
    sample_start: float,
    window: int,
    ward: int,
    scale_floor: float,
) -> float:
    """Distance between two clumps' centroid trajectories: the mean of the two directions' mean
    nearest distance, relative to :func:`pair_scale`, over the slices both reach (so a clump of
    members cut short is compared along the part it shares with a long one)."""
    n = wp.min(reach[a], reach[b])
    scale = pair_scale(longest, a, b, ward, scale_floor)
    first = first_compared_slice(n, sample_start)
    total = float(0.0)
    for direction in range(2):
        p_clump = a
        q_clump = b
        if direction == 1:
            p_clump = b
            q_clump = a
        for j in range(first, n):
            total += distance_to_path(centroid[p_clump, j], centroid, q_clump, reach[q_clump], j, window)
    return total / (2.0 * float(n - first) * scale)


@wp.func
def same_slice_distance(
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    a: int,
    b: int,
    sample_start: float,
) -> float:
    """An upper bound of :func:`centroid_distance`: slice j to slice j (an end of a segment that
    the windowed search looks at)."""
    n = wp.min(reach[a], reach[b])
    first = first_compared_slice(n, sample_start)
    total = float(0.0)
    for j in range(first, n):
        total += wp.length(centroid[a, j] - centroid[b, j])
    return total / (float(n - first) * wp.max(wp.max(longest[a], longest[b]), 1.0e-30))


@wp.func
def same_slice_costs_at(
    e: int,
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    sample_start: float,
    cost: wp.array(dtype=wp.float32),
):
    cost[e] = same_slice_distance(centroid, reach, longest, edge_u[e], edge_v[e], sample_start)


@wp.kernel(cuda_max_registers=max_registers("same_slice_costs"))
def same_slice_costs(
    edge_total: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    sample_start: float,
    # outputs
    cost: wp.array(dtype=wp.float32),
):
    """Edge costs judged slice to slice (the first round over single curves)."""
    t = wp.tid()
    if contiguous != 0:
        # the CPU: a thread per edge (its threads run one after another; a loop costs more)
        if t < edge_total[0]:
            same_slice_costs_at(t, edge_u, edge_v, centroid, reach, longest, sample_start, cost)
        return
    for e in range(t, edge_total[0], threads):
        same_slice_costs_at(e, edge_u, edge_v, centroid, reach, longest, sample_start, cost)


@wp.kernel
def curve_edge_keys(
    label: wp.array(dtype=wp.int32),
    neighbour_index: wp.array2d(dtype=wp.int32),
    # outputs
    keys: wp.array(dtype=wp.int64),
):
    """One key per (curve, neighbour) slot: the pair of clumps it joins, or NO_KEY inside a clump."""
    c, n = wp.tid()
    slot = c * neighbour_index.shape[1] + n
    o = neighbour_index[c, n]
    keys[slot] = NO_KEY
    if o >= 0:
        a = label[c]
        b = label[o]
        if a != b:
            keys[slot] = pair_key(a, b)


@wp.kernel
def relabel_edge_keys(
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    edge_count: int,
    parent: wp.array(dtype=wp.int32),
    # outputs
    keys: wp.array(dtype=wp.int64),
    source: wp.array(dtype=wp.int32),
):
    """The clump pairs of the current edges after a round's merges (NO_KEY where the ends merged),
    each tagged with the edge it came from."""
    e = wp.tid()
    keys[e] = NO_KEY
    source[e] = e
    if e >= edge_count or edge_u[e] < 0:
        return
    a = parent[edge_u[e]]
    b = parent[edge_v[e]]
    if a != b:
        keys[e] = pair_key(a, b)


@wp.kernel
def edge_total_from_scan(head_scan: wp.array(dtype=wp.int32), key_count: int, edge_total: wp.array(dtype=wp.int32)):
    """The edge count, kept on the device: the inclusive scan's last value (0 for no keys)."""
    edge_total[0] = 0
    if key_count > 0:
        edge_total[0] = head_scan[key_count - 1]


@wp.kernel
def flag_unique_keys(keys: wp.array(dtype=wp.int64), count: int, head: wp.array(dtype=wp.int32)):
    i = wp.tid()
    head[i] = 0
    if i < count and keys[i] != NO_KEY:
        if i == 0 or keys[i - 1] != keys[i]:
            head[i] = 1


@wp.kernel
def scatter_unique_keys(
    keys: wp.array(dtype=wp.int64),
    source: wp.array(dtype=wp.int32),
    head: wp.array(dtype=wp.int32),
    head_scan: wp.array(dtype=wp.int32),
    # outputs
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    edge_source: wp.array(dtype=wp.int32),
):
    """The sorted, distinct clump pairs as edges, each with the slot it came from (the previous edge
    for a rebuilt graph, so an edge whose clumps did not change keeps its cost)."""
    i = wp.tid()
    if head[i] == 0:
        return
    e = head_scan[i] - 1
    edge_u[e] = int(keys[i] >> wp.int64(32))
    edge_v[e] = int(keys[i] & wp.int64(4294967295))
    edge_source[e] = source[i]


@wp.kernel
def nearest_clump_by_root(
    parent: wp.array(dtype=wp.int32),
    size: wp.array(dtype=wp.int32),
    has_edge: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    min_size: int,
    all_live: int,
    # outputs
    keys: wp.array(dtype=wp.int64),
    key_offset: int,
):
    """For a live clump with no edge left (small ones only unless ``all_live``), an edge to the live
    clump whose root centroid is nearest (ties to the lower id): brute force over clumps, used only
    for the few clumps the root-neighbour graph leaves isolated."""
    k = wp.tid()
    keys[key_offset + k] = NO_KEY
    if parent[k] != k or has_edge[k] != 0:
        return
    if all_live == 0 and size[k] >= min_size:
        return
    best = float(3.4e38)
    best_k = int(-1)
    p = centroid[k, 0]
    for o in range(parent.shape[0]):
        if o != k and parent[o] == o:
            d = wp.length_sq(centroid[o, 0] - p)
            if d < best:
                best = d
                best_k = o
    if best_k >= 0:
        keys[key_offset + k] = pair_key(k, best_k)


@wp.kernel
def mark_edge_ends(edge_u: wp.array(dtype=wp.int32), edge_v: wp.array(dtype=wp.int32),
                   has_edge: wp.array(dtype=wp.int32)):
    e = wp.tid()
    if edge_u[e] >= 0:
        has_edge[edge_u[e]] = 1
        has_edge[edge_v[e]] = 1


@wp.func
def carry_costs_at(
    e: int,
    edge_source: wp.array(dtype=wp.int32),
    previous_cost: wp.array(dtype=wp.float32),
    cost: wp.array(dtype=wp.float32),
):
    cost[e] = previous_cost[edge_source[e]]


@wp.kernel
def carry_costs(
    edge_total: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    edge_source: wp.array(dtype=wp.int32),
    previous_cost: wp.array(dtype=wp.float32),
    cost: wp.array(dtype=wp.float32),
):
    """After a sorted rebuild: each edge starts from the cost of the edge it came from."""
    t = wp.tid()
    if contiguous != 0:
        # the CPU: a thread per edge (its threads run one after another; a loop costs more)
        if t < edge_total[0]:
            carry_costs_at(t, edge_source, previous_cost, cost)
        return
    for e in range(t, edge_total[0], threads):
        carry_costs_at(e, edge_source, previous_cost, cost)


@wp.func
def clump_pair_cost(
    a: int,
    b: int,
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    sample_start: float,
    window: int,
    size: wp.array(dtype=wp.int32),
    ward: int,
    scale_floor: float,
) -> float:
    """The cost of an edge between clumps ``a`` and ``b`` (see :func:`edge_costs`)."""
    return ward_weighted(centroid_distance(centroid, reach, longest, a, b, sample_start, window, ward, scale_floor),
                         a, b, size, ward)


@wp.func
def ward_weighted(d: float, a: int, b: int, size: wp.array(dtype=wp.int32), ward: int) -> float:
    """Distance ``d`` between clumps ``a`` and ``b``, Ward-weighted by their sizes when ``ward``."""
    if ward != 0:
        na = float(size[a])
        nb = float(size[b])
        return d * wp.sqrt(2.0 * na * nb / wp.max(na + nb, 1.0))
    return d


@wp.func
def keep_lowest_key(d: float, e: int, lowest: wp.array(dtype=wp.int64)):
    """Fold edge ``e`` of cost ``d`` into the cheapest key. An edge whose key is not under the
    value read cannot be the least (the value only falls, and a stale read is larger): most edges
    skip the atomic that all would queue on."""
    key = pack_edge_key(d, e)
    if key < lowest[0]:
        wp.atomic_min(lowest, 0, key)


@wp.func
def edge_costs_at(
    e: int,
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    sample_start: float,
    window: int,
    changed: wp.array(dtype=wp.int32),
    all_changed: int,
    size: wp.array(dtype=wp.int32),
    ward: int,
    scale_floor: float,
    small_below: int,
    cost: wp.array(dtype=wp.float32),
    lowest: wp.array(dtype=wp.int64),
):
    a = edge_u[e]
    if a < 0:
        return
    b = edge_v[e]
    if small_below > 0 and size[a] >= small_below and size[b] >= small_below:
        return
    if all_changed != 0 or changed[a] != 0 or changed[b] != 0:
        cost[e] = clump_pair_cost(a, b, centroid, reach, longest, sample_start, window, size, ward, scale_floor)
    # minimum-size rounds do not read the cheapest edge: every edge of the first graph would
    # contend for this one atomic in each of them
    if small_below == 0:
        keep_lowest_key(cost[e], e, lowest)


@wp.kernel(cuda_max_registers=max_registers("edge_costs"))
def edge_costs(
    edge_total: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    sample_start: float,
    window: int,
    changed: wp.array(dtype=wp.int32),
    all_changed: int,
    size: wp.array(dtype=wp.int32),
    ward: int,
    scale_floor: float,
    small_below: int,
    # outputs
    cost: wp.array(dtype=wp.float32),
    lowest: wp.array(dtype=wp.int64),
):
    """Centroid-trajectory distance of every live clump pair (kept where neither clump changed since
    it was computed), and the smallest packed key of all. With ``ward``, the distance is weighted
    by ``sqrt(2 na nb / (na + nb))`` (Ward's criterion in distance units: the same for two single
    curves, larger for two large clumps), so a budget merges small clumps first and ends with
    clumps of even spread, as k-means does. With ``small_below`` > 0 (minimum-size rounds, where
    only clumps under that size propose), edges between two clumps of that size or more are not
    costed (no round reads them before the graph is rebuilt), and the smallest key is not kept (no
    minimum-size round reads it)."""
    t = wp.tid()
    if contiguous != 0:
        # the CPU: a thread per edge (its threads run one after another; a loop costs more)
        if t < edge_total[0]:
            edge_costs_at(t, edge_u, edge_v, centroid, reach, longest, sample_start, window, changed, all_changed,
                          size, ward, scale_floor, small_below, cost, lowest)
        return
    for e in range(t, edge_total[0], threads):
        edge_costs_at(e, edge_u, edge_v, centroid, reach, longest, sample_start, window, changed, all_changed, size,
                      ward, scale_floor, small_below, cost, lowest)


@wp.func
def merged_spread(na: float, sa: float, nb: float, sb: float, d: float) -> float:
    """Upper bound of the mean member distance to the centroid of two merged clumps (the triangle
    inequality through each old centroid, which moves by the other's share of ``d``)."""
    n = na + nb
    return (na * (sa + d * nb / n) + nb * (sb + d * na / n)) / n


@wp.func
def propose_within_guard(a: int, b: int, d: float, size: wp.array(dtype=wp.int32),
                         spread: wp.array(dtype=wp.float32), spread_bound: float, best: wp.array(dtype=wp.int64)):
    """Both ends of an eligible edge propose it, unless the merged clump's spread bound breaks the guard."""
    if not (merged_spread(float(size[a]), spread[a], float(size[b]), spread[b], d) > spread_bound):
        wp.atomic_min(best, a, pack_partner_key(d, a, b))
        wp.atomic_min(best, b, pack_partner_key(d, b, a))


@wp.func
def propose_from_small_ends(a: int, b: int, d: float, min_size: int, size: wp.array(dtype=wp.int32),
                            best: wp.array(dtype=wp.int64)):
    """Each end of edge ``(a, b)`` under ``min_size`` proposes it (minimum-size rounds)."""
    if size[a] < min_size:
        wp.atomic_min(best, a, pack_partner_key(d, a, b))
    if size[b] < min_size:
        wp.atomic_min(best, b, pack_partner_key(d, b, a))


@wp.func
def propose_merges_at(
    e: int,
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    cost: wp.array(dtype=wp.float32),
    size: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
    mode: int,
    min_size: int,
    level: float,
    spread_bound: float,
    best: wp.array(dtype=wp.int64),
):
    a = edge_u[e]
    if a < 0:
        return
    b = edge_v[e]
    d = cost[e]
    if mode == 0:
        propose_from_small_ends(a, b, d, min_size, size, best)
        return
    if mode == 2:
        if size[a] < min_size and size[b] < min_size:
            wp.atomic_min(best, a, pack_partner_key(d, a, b))
            wp.atomic_min(best, b, pack_partner_key(d, b, a))
        return
    if not (d > level):
        propose_within_guard(a, b, d, size, spread, spread_bound, best)


@wp.kernel
def propose_merges(
    edge_total: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    cost: wp.array(dtype=wp.float32),
    size: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
    mode: int,
    min_size: int,
    level: float,
    spread_bound: float,
    # outputs
    best: wp.array(dtype=wp.int64),
):
    """Every clump's cheapest eligible edge. Mode 0 (minimum size): a clump under ``min_size``
    proposes along any edge. Mode 2 (minimum size, pairing first): along edges between two clumps
    under ``min_size`` only. Mode 1 (agglomeration): both ends propose along edges costing at most
    ``level`` whose merged clump keeps its spread bound within ``spread_bound``."""
    t = wp.tid()
    if contiguous != 0:
        # the CPU: a thread per edge (its threads run one after another; a loop costs more)
        if t < edge_total[0]:
            propose_merges_at(t, edge_u, edge_v, cost, size, spread, mode, min_size, level, spread_bound, best)
        return
    for e in range(t, edge_total[0], threads):
        propose_merges_at(e, edge_u, edge_v, cost, size, spread, mode, min_size, level, spread_bound, best)


@wp.func
def min_size_target(k: int, key: wp.int64, best: wp.array(dtype=wp.int64), size_start: wp.array(dtype=wp.int32),
                    min_size: int, chain: int) -> int:
    """Where small clump ``k``, proposing ``key``, hooks in a minimum-size round (-1: it does not
    hook this round): onto its nearest clump if that one is large; in a mutual pair of small
    clumps, the higher id onto the lower. With ``chain`` > 0, a small clump whose nearest is a
    small clump that hooks onto a large one this round (through at most ``chain - 1`` more small
    clumps, each the last one's nearest) goes with it to that large clump: what the next rounds
    would do from the joined clumps' centroids, rounds early. Nearest clumps along such a walk
    propose at falling costs, so it ends in a large clump, a mutual pair (no large end: it does
    not hook) or no proposal. Every target hooks onto nothing this round (large clumps do not
    propose), so each clump that hooks points at its root."""
    partner = key_partner(key, k)
    back = best[partner]
    if size_start[partner] >= min_size:
        return partner
    # the partner proposes back at the same cost: its key is this one (the tie bits are symmetric)
    if back == key:
        if k > partner:
            return partner
        return -1
    target = int(-1)
    here = partner
    here_key = back
    hops = int(0)
    while hops < chain and here_key != NO_KEY:
        onward = key_partner(here_key, here)
        onward_key = best[onward]
        if size_start[onward] >= min_size:
            target = onward
            hops = chain
        elif onward_key == here_key:
            # here and onward pair up: the walk has no large end
            hops = chain
        else:
            here = onward
            here_key = onward_key
            hops += 1
    return target


@wp.func
def note_hooked(k: int, counts: wp.array(dtype=wp.int32), hooked: wp.array(dtype=wp.int32)):
    """List clump ``k`` among the round's hooked clumps (``counts[4]`` of them): the fold and the
    centroids' finish walk the list, not every clump and slice of the graph. The list's order
    varies between runs; what is done for each listed clump does not depend on it."""
    hooked[wp.atomic_add(counts, 4, 1)] = k


@wp.func
def hook_clump(
    k: int,
    best: wp.array(dtype=wp.int64),
    size: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
    mode: int,
    key_cutoff: wp.int64,
    min_size: int,
    chain: int,
    parent: wp.array(dtype=wp.int32),
    mutual_key: wp.array(dtype=wp.int64),
    counts: wp.array(dtype=wp.int32),
    merged_now: wp.array(dtype=wp.int32),
    size_before: wp.array(dtype=wp.int32),
    spread_before: wp.array(dtype=wp.float32),
    hooked: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
    hook_cost: wp.array(dtype=wp.float32),
):
    """Hook clumps onto their proposal. Mode 0 (minimum size): a small clump hooks onto a large
    partner, or, in a mutual pair of small clumps, the higher id onto the lower (no cycle forms).
    Mode 1: only mutual pairs
    merge, the higher id into the lower, and only those whose key is at most ``key_cutoff``.
    ``mutual_key`` gets each mutual pair's key at its lower id (the higher's proposal, which the
    cutoff is compared with; for a budget's last round);
    ``counts[0]`` counts hooks, ``counts[1]`` mutual pairs, ``counts[2]`` live clumps under
    ``min_size`` with no proposal (no edge left); the clumps that hook are listed in ``hooked``
    (``counts[4]`` of them, in any order: :func:`note_hooked`), each with the cost it hooked at
    (``hook_cost``, which the fold reads: the proposals may be cleared before it), and the clump it
    hooked onto is flagged ``JOINED`` in ``changed`` (as the fold flags it: set before the fold, so
    a launch that folds beside the edges' relabelling reads the flags final).

    It also readies the fold: ``merged_now`` flags the clumps that hooked, and sizes and spread
    bounds are kept as they were. A clump hooks only onto one that
    does not hook this round (a large clump, or the lower id of a mutual pair), so every clump
    live before the round points at its root once the hooks are done."""
    mutual_key[k] = NO_KEY
    merged_now[k] = 0
    size_before[k] = size[k]
    spread_before[k] = spread[k]
    key = best[k]
    if key == NO_KEY:
        if parent[k] == k and size[k] < min_size:
            wp.atomic_add(counts, 2, 1)
        return
    partner = key_partner(key, k)
    back = best[partner]
    # the partner proposes back at the same cost: its key is this one (the tie bits are symmetric)
    mutual = back == key
    if mutual and k < partner:
        mutual_key[k] = back
        wp.atomic_add(counts, 1, 1)
    if mode == 0:
        # a small clump joins its nearest clump if that one is large; two small clumps join only
        # as a mutual pair (the higher id into the lower), so small clumps pair up into clumps
        # near the minimum size rather than growing into long chains (min_size_target)
        target = min_size_target(k, key, best, size, min_size, chain)
        if target >= 0:
            parent[k] = target
            merged_now[k] = 1
            changed[target] = JOINED
            hook_cost[k] = key_cost(key)
            wp.atomic_add(counts, 0, 1)
            note_hooked(k, counts, hooked)
        return
    if mutual and k > partner and key <= key_cutoff:
        parent[k] = partner
        merged_now[k] = 1
        changed[partner] = JOINED
        hook_cost[k] = key_cost(key)
        wp.atomic_add(counts, 0, 1)
        note_hooked(k, counts, hooked)


@wp.kernel
def hook_clumps(
    best: wp.array(dtype=wp.int64),
    size: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
    mode: int,
    key_cutoff: wp.int64,
    min_size: int,
    chain: int,
    # outputs
    parent: wp.array(dtype=wp.int32),
    mutual_key: wp.array(dtype=wp.int64),
    counts: wp.array(dtype=wp.int32),
    merged_now: wp.array(dtype=wp.int32),
    size_before: wp.array(dtype=wp.int32),
    spread_before: wp.array(dtype=wp.float32),
    hooked: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
    hook_cost: wp.array(dtype=wp.float32),
):
    """Hook clumps onto their proposals (see :func:`hook_clump`)."""
    hook_clump(wp.tid(), best, size, spread, mode, key_cutoff, min_size, chain, parent, mutual_key, counts,
               merged_now, size_before, spread_before, hooked, changed, hook_cost)


@wp.kernel
def hook_mutual_pairs_up_to(
    best: wp.array(dtype=wp.int64),
    size: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
    key_cutoff: wp.array(dtype=wp.int64),
    # outputs
    parent: wp.array(dtype=wp.int32),
    mutual_key: wp.array(dtype=wp.int64),
    counts: wp.array(dtype=wp.int32),
    merged_now: wp.array(dtype=wp.int32),
    size_before: wp.array(dtype=wp.int32),
    spread_before: wp.array(dtype=wp.float32),
    hooked: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
    hook_cost: wp.array(dtype=wp.float32),
):
    """Mode 1 of :func:`hook_clump` with the cutoff read on the device (a budget's device loop)."""
    hook_clump(wp.tid(), best, size, spread, 1, key_cutoff[0], 0, 0, parent, mutual_key, counts, merged_now,
               size_before, spread_before, hooked, changed, hook_cost)


@wp.func
def fold_into(
    k: int,
    r: int,
    j: int,
    size_k: int,
    size_start: wp.array(dtype=wp.int32),
    cost: float,
    attach_min_size: int,
    attach_cost: float,
    update_spread: int,
    spread_before: wp.array(dtype=wp.float32),
    slice_sum: wp.array3d(dtype=wp.int64),
    slice_hits: wp.array2d(dtype=wp.int32),
    size: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    dirty: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
    attached: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
):
    """Clump ``k`` (``size_k`` members), hooked at ``cost`` onto ``r``, adds its slice ``j`` sums to
    ``r``'s (and, for slice 0, its size, longest curve, flags and, with ``update_spread``, the
    merged spread bound, from the sizes the round started with), or is attached (see
    :func:`merge_listed_into_parents`)."""
    if attach_min_size > 0 and size_start[r] >= attach_min_size and cost > attach_cost:
        if j == 0:
            wp.atomic_add(size, r, size_k)
            attached[k] = 1
            # its centroid is unchanged, but the attached clump's edges now end at it: recost them
            changed[r] = JOINED
        return
    wp.atomic_add(slice_sum, r, j, 0, slice_sum[k, j, 0])
    wp.atomic_add(slice_sum, r, j, 1, slice_sum[k, j, 1])
    wp.atomic_add(slice_sum, r, j, 2, slice_sum[k, j, 2])
    wp.atomic_add(slice_hits, r, j, slice_hits[k, j])
    if j == 0:
        wp.atomic_add(size, r, size_k)
        keep_max_float(longest, r, longest[k])
        dirty[r] = 1
        changed[r] = JOINED
        if update_spread != 0:
            spread[r] = merged_spread(float(size_start[r]), spread_before[r], float(size_start[k]), spread_before[k],
                                      cost)


@wp.func
def fold_listed(
    t: int,
    counts: wp.array(dtype=wp.int32),
    hooked: wp.array(dtype=wp.int32),
    threads: int,
    parent: wp.array(dtype=wp.int32),
    size_start: wp.array(dtype=wp.int32),
    attach_min_size: int,
    hook_cost: wp.array(dtype=wp.float32),
    attach_cost: float,
    spread_before: wp.array(dtype=wp.float32),
    update_spread: int,
    slice_sum: wp.array3d(dtype=wp.int64),
    slice_hits: wp.array2d(dtype=wp.int32),
    size: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    dirty: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
    attached: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
):
    """Thread ``t``'s share of :func:`merge_listed_into_parents`."""
    slices = slice_hits.shape[1]
    for i in range(t, counts[4] * slices, threads):
        k = hooked[i / slices]
        fold_into(k, parent[k], i % slices, size[k], size_start, hook_cost[k], attach_min_size, attach_cost,
                  update_spread, spread_before, slice_sum, slice_hits, size, longest, dirty, changed, attached,
                  spread)


@wp.kernel(cuda_max_registers=max_registers("merge_listed_into_parents"))
def merge_listed_into_parents(
    counts: wp.array(dtype=wp.int32),
    hooked: wp.array(dtype=wp.int32),
    threads: int,
    parent: wp.array(dtype=wp.int32),
    size_start: wp.array(dtype=wp.int32),
    attach_min_size: int,
    hook_cost: wp.array(dtype=wp.float32),
    attach_cost: float,
    spread_before: wp.array(dtype=wp.float32),
    update_spread: int,
    # outputs
    slice_sum: wp.array3d(dtype=wp.int64),
    slice_hits: wp.array2d(dtype=wp.int32),
    size: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    dirty: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
    attached: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
):
    """Add the sums of every clump that hooked this round (``hooked``, ``counts[4]`` of them) into
    the clump it now belongs to (integer atomics: the same totals in any order), ``threads``
    threads taking every ``threads``-th (hooked clump, slice), so a late round's few hooks do not
    take a thread for every clump and slice of the graph; with ``update_spread`` (merge rounds: one
    giver per receiver), the receiver's spread bound becomes the merged pair's. A small clump that
    hooked, further than ``attach_cost``, onto a clump already of ``attach_min_size`` or more
    (minimum-size rounds) is attached: it adds its members to the size but not to the centroid,
    so strays brought in to reach the minimum do not pull the centroid that later merges are
    judged by."""
    fold_listed(wp.tid(), counts, hooked, threads, parent, size_start, attach_min_size, hook_cost, attach_cost,
                spread_before, update_spread, slice_sum, slice_hits, size, longest, dirty, changed, attached, spread)


@wp.kernel(cuda_max_registers=max_registers("hook_and_merge"))
def hook_and_merge(
    best: wp.array(dtype=wp.int64),
    size_before: wp.array(dtype=wp.int32),
    spread_before: wp.array(dtype=wp.float32),
    mode: int,
    min_size: int,
    attach_min_size: int,
    attach_cost: float,
    update_spread: int,
    rung_q: wp.array(dtype=wp.int64),
    level: wp.array(dtype=wp.int32),
    use_level: int,
    fold: int,
    chain: int,
    # outputs
    parent: wp.array(dtype=wp.int32),
    mutual_key: wp.array(dtype=wp.int64),
    counts: wp.array(dtype=wp.int32),
    merged_now: wp.array(dtype=wp.int32),
    slice_sum: wp.array3d(dtype=wp.int64),
    slice_hits: wp.array2d(dtype=wp.int32),
    size: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    dirty: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
    attached: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
    hooked: wp.array(dtype=wp.int32),
    hook_cost: wp.array(dtype=wp.float32),
):
    """:func:`hook_clumps` (``key_cutoff`` NO_KEY) and :func:`merge_listed_into_parents` in one launch of a
    device loop's round: a thread a clump decides its hook from the proposals and the sizes and
    spread bounds the round started with (``size_before``, ``spread_before``, kept by the last
    round's end), which no thread of this launch writes, and folds its slices in turn; a clump that
    hooks is never hooked onto, so its own sums are not being added to while they are read. (A
    thread a (clump, slice) made every round launch 16 threads a clump of the graph, most of them
    deciding again what a clump that does not hook had decided.)"""
    k = wp.tid()
    key = best[k]
    cut = NO_KEY
    if use_level != 0:
        # proposals made at no level (the last round's recost launches): a clump's least key over
        # edges within the guard is its least within the rung too when its cost is at most the
        # rung's, else no edge within the rung is left to it (keys order by cost first)
        cut = rung_q[level[0]]
        if key != NO_KEY and (key >> wp.int64(32)) > cut:
            key = NO_KEY
    hooks = int(0)
    partner = int(-1)
    mutual = False
    if key != NO_KEY:
        partner = key_partner(key, k)
        mutual = best[partner] == key
        if mode == 0:
            target = min_size_target(k, key, best, size_before, min_size, chain)
            if target >= 0:
                hooks = 1
                partner = target
        elif mutual and k > partner:
            hooks = 1
    mutual_key[k] = NO_KEY
    merged_now[k] = hooks
    if key == NO_KEY:
        if parent[k] == k and size_before[k] < min_size:
            wp.atomic_add(counts, 2, 1)
    else:
        if mutual and k < partner:
            mutual_key[k] = key
            wp.atomic_add(counts, 1, 1)
        if hooks != 0:
            parent[k] = partner
            changed[partner] = JOINED
            hook_cost[k] = key_cost(key)
            wp.atomic_add(counts, 0, 1)
            note_hooked(k, counts, hooked)
    if hooks == 0 or fold == 0:
        # (with ``fold`` 0 the hooks only: merge_listed_into_parents folds, a thread a (hooked clump, slice))
        return
    cost = key_cost(key)
    for j in range(slice_hits.shape[1]):
        fold_into(k, partner, j, size_before[k], size_before, cost, attach_min_size, attach_cost, update_spread,
                  spread_before, slice_sum, slice_hits, size, longest, dirty, changed, attached, spread)


@wp.func
def root_of(parent: wp.array(dtype=wp.int32), k: int) -> int:
    """Clump ``k``'s root: parents followed until one points at itself (hooks form no cycles; a
    round's hooks leave chains at most two long, the loop's bound only guards against bugs). Safe
    while other threads point their clumps at their roots: every pointer on the way stays an
    ancestor, and a root keeps pointing at itself."""
    r = parent[k]
    for _ in range(64):
        up = parent[r]
        if up == r:
            break
        r = up
    return r


@wp.kernel
def settle_hooked(parent: wp.array(dtype=wp.int32)):
    """After a round's hooks, in a round the host drives: every clump points at its root (the hook
    launch has flagged the clumps that hooked and kept the sizes and spread bounds)."""
    k = wp.tid()
    parent[k] = root_of(parent, k)


@wp.kernel(cuda_max_registers=max_registers("start_round"))
def start_round(
    size: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
    # outputs
    best: wp.array(dtype=wp.int64),
    size_before: wp.array(dtype=wp.int32),
    spread_before: wp.array(dtype=wp.float32),
    counts: wp.array(dtype=wp.int32),
    lowest: wp.array(dtype=wp.int64),
):
    """A device loop's round starts: no proposals, parents kept, counts zero and no cheapest edge
    yet (the last round's was read when it ended)."""
    k = wp.tid()
    start_next_round(k, best.shape[0], best, size, spread, size_before, spread_before, counts, 0)
    if k == 0:
        counts[3] = 0
        lowest[0] = NO_KEY


@wp.kernel
def member_spread_sums(
    label: wp.array(dtype=wp.int32),
    parent: wp.array(dtype=wp.int32),
    slice_samples: wp.array2d(dtype=wp.vec3),
    valid_samples: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    longest: wp.array(dtype=wp.float32),
    sample_start: float,
    inv_quantum: float,
    # outputs
    spread_sum: wp.array(dtype=wp.int64),
):
    """Each curve's mean distance to its clump's centroid over its slices (relative to the clump's
    longest member), summed per clump in fixed point."""
    c = wp.tid()
    k = parent[label[c]]
    n = valid_samples[c]
    first = first_compared_slice(n, sample_start)
    total = float(0.0)
    for j in range(first, n):
        total += wp.length(slice_samples[c, j] - centroid[k, j])
    d = total / (float(n - first) * wp.max(longest[k], 1.0e-30))
    wp.atomic_add(spread_sum, k, to_fixed(wp.min(d, 1.0e3), inv_quantum))


@wp.kernel
def finish_spreads(spread_sum: wp.array(dtype=wp.int64), size: wp.array(dtype=wp.int32),
                   parent: wp.array(dtype=wp.int32),
                   inv_quantum: float, spread: wp.array(dtype=wp.float32)):
    k = wp.tid()
    if parent[k] == k and size[k] > 0:
        spread[k] = from_fixed(spread_sum[k], size[k], inv_quantum)


@wp.kernel
def resolve_labels(label: wp.array(dtype=wp.int32), parent: wp.array(dtype=wp.int32), out: wp.array(dtype=wp.int32)):
    """Curve labels after agglomeration: the clump each curve's starting clump ended in."""
    c = wp.tid()
    out[c] = parent[label[c]]


@wp.kernel
def pair_key_copy(edge_u: wp.array(dtype=wp.int32), edge_v: wp.array(dtype=wp.int32), keys: wp.array(dtype=wp.int64)):
    e = wp.tid()
    keys[e] = NO_KEY
    if edge_u[e] >= 0:
        keys[e] = pair_key(edge_u[e], edge_v[e])


@wp.kernel
def follow_curves(
    merged_now: wp.array(dtype=wp.int32),
    attached: wp.array(dtype=wp.int32),
    parent: wp.array(dtype=wp.int32),
    # outputs
    current: wp.array(dtype=wp.int32),
    core: wp.array(dtype=wp.int32),
):
    """Each curve's clump after a round, and whether it still counts in its clump's centroid."""
    follow_curve_at(wp.tid(), merged_now, attached, parent, current, core)


@wp.func
def follow_curve_at(
    c: int,
    merged_now: wp.array(dtype=wp.int32),
    attached: wp.array(dtype=wp.int32),
    parent: wp.array(dtype=wp.int32),
    current: wp.array(dtype=wp.int32),
    core: wp.array(dtype=wp.int32),
):
    k = current[c]
    if merged_now[k] != 0:
        if attached[k] != 0:
            core[c] = 0
        current[c] = parent[k]


@wp.func
def member_distance_to_clump(
    slice_samples: wp.array2d(dtype=wp.vec3),
    valid_samples: wp.array(dtype=wp.int32),
    c: int,
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    k: int,
    sample_start: float,
    window: int,
) -> float:
    """Mean distance of curve ``c``'s slices (from ``sample_start`` of its extent on) to clump
    ``k``'s centroid path (nearest segment within ``window`` slices), over the clump's longest."""
    n = valid_samples[c]
    nq = reach[k]
    first = first_compared_slice(n, sample_start)
    total = float(0.0)
    for j in range(first, n):
        total += distance_to_path(slice_samples[c, j], centroid, k, nq, j, window)
    return total / float(n - first) / wp.max(longest[k], 1.0e-30)


@wp.kernel
def propose_reassignment(
    assigned: wp.array(dtype=wp.int32),
    core: wp.array(dtype=wp.int32),
    neighbour_index: wp.array2d(dtype=wp.int32),
    slice_samples: wp.array2d(dtype=wp.vec3),
    valid_samples: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    sample_start: float,
    window: int,
    # outputs
    proposal: wp.array(dtype=wp.int32),
    leaving: wp.array(dtype=wp.int32),
):
    """Each core curve's nearest clump among its own and its root neighbours' (ties stay, then go
    to the lower id); counts the curves that want to leave each clump."""
    c = wp.tid()
    own = assigned[c]
    proposal[c] = own
    if core[c] == 0:
        return
    best_k = own
    best = member_distance_to_clump(slice_samples, valid_samples, c, centroid, reach, longest, own, sample_start,
                                    window)
    for n in range(neighbour_index.shape[1]):
        o = neighbour_index[c, n]
        if o < 0:
            continue
        k = assigned[o]
        if k == own or k == best_k:
            continue
        d = member_distance_to_clump(slice_samples, valid_samples, c, centroid, reach, longest, k, sample_start,
                                     window)
        if d < best or (d == best and k < best_k and best_k != own):
            best = d
            best_k = k
    if best_k != own:
        proposal[c] = best_k
        wp.atomic_add(leaving, own, 1)


@wp.kernel
def apply_reassignment(
    proposal: wp.array(dtype=wp.int32),
    size: wp.array(dtype=wp.int32),
    leaving: wp.array(dtype=wp.int32),
    min_size: int,
    # outputs
    assigned: wp.array(dtype=wp.int32),
    moved: wp.array(dtype=wp.int32),
):
    """Move the curves whose clump keeps at least ``min_size`` members when all that want to leave
    it do (else none of them moves this pass): no clump empties or falls under the minimum."""
    c = wp.tid()
    own = assigned[c]
    target = proposal[c]
    if target != own and size[own] - leaving[own] >= min_size:
        assigned[c] = target
        wp.atomic_add(moved, 0, 1)


@wp.kernel
def round_status(counts: wp.array(dtype=wp.int32), lowest: wp.array(dtype=wp.int64),
                 status: wp.array(dtype=wp.int64)):
    """A round's hook counts and the next round's cheapest edge key in one buffer, so the host
    reads them in one transfer."""
    status[0] = wp.int64(counts[0])
    status[1] = wp.int64(counts[1])
    status[2] = wp.int64(counts[2])
    status[3] = lowest[0]


# -- the merge rounds as one device loop (wp.capture_while): every decision read on the device --


@wp.kernel
def fill_int32(values: wp.array(dtype=wp.int32), value: int):
    values[wp.tid()] = value


@wp.func
def propose_merges_at_rung_at(
    e: int,
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    cost: wp.array(dtype=wp.float32),
    size: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
    rung_q: wp.array(dtype=wp.int64),
    level: wp.array(dtype=wp.int32),
    spread_bound: float,
    best: wp.array(dtype=wp.int64),
):
    a = edge_u[e]
    if a < 0:
        return
    b = edge_v[e]
    d = cost[e]
    if not (quantize_cost(d) > rung_q[level[0]]):
        propose_within_guard(a, b, d, size, spread, spread_bound, best)


@wp.kernel
def propose_merges_at_rung(
    edge_total: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    cost: wp.array(dtype=wp.float32),
    size: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
    rung_q: wp.array(dtype=wp.int64),
    level: wp.array(dtype=wp.int32),
    spread_bound: float,
    # outputs
    best: wp.array(dtype=wp.int64),
):
    """Mode 1 of :func:`propose_merges` with the level read on the device: an edge is eligible when
    its quantised cost is at most the current rung's."""
    t = wp.tid()
    if contiguous != 0:
        # the CPU: a thread per edge (its threads run one after another; a loop costs more)
        if t < edge_total[0]:
            propose_merges_at_rung_at(t, edge_u, edge_v, cost, size, spread, rung_q, level, spread_bound, best)
        return
    for e in range(t, edge_total[0], threads):
        propose_merges_at_rung_at(e, edge_u, edge_v, cost, size, spread, rung_q, level, spread_bound, best)


@wp.kernel
def flag_hooks(counts: wp.array(dtype=wp.int32), hooked: wp.array(dtype=wp.int32)):
    """Whether the round's hooks so far hooked any clump (a device condition for ``wp.capture_if``)."""
    hooked[0] = 1 if counts[0] > 0 else 0


@wp.func
def round_tail(t: int, edge_total: int, threads: int, contiguous: int, edge_slot: wp.array(dtype=wp.int32),
               table_key: wp.array(dtype=wp.int64), table_owner: wp.array(dtype=wp.int32),
               changed: wp.array(dtype=wp.int32), dirty: wp.array(dtype=wp.int32), clumps: int, clear_share: int,
               counts: wp.array(dtype=wp.int32)):
    """A device loop round's last work, thread ``t`` of at least ``max(threads, clumps)``: the pair
    slots its edges claimed emptied (as :func:`release_pair_slots`) and clump ``t``'s changed flag
    cleared (the round's recosting has read them), and its dirty flag (the centroids finished a
    thread a slice leave it). Where the round listed more edges (``counts[3]``, which no thread of
    the launch writes) than ``1 / clear_share`` of the table's slots (0: never), every slot is
    emptied in order and every edge's slot forgotten, the same clean table as releasing the claimed
    slots one by one, which scatters two writes a claim over the table (the first minimum-size
    round claims a slot for every edge)."""
    if t < clumps:
        changed[t] = 0
        dirty[t] = 0
    if contiguous != 0:
        if t < edge_total:
            release_pair_slots_at(t, edge_slot, table_key, table_owner)
        return
    if t < threads:
        slots = table_key.shape[0]
        if clear_share > 0 and counts[3] > slots / clear_share:
            for s in range(t, slots, threads):
                table_key[s] = NO_KEY
                table_owner[s] = 2147483647
            for e in range(t, edge_total, threads):
                edge_slot[e] = -1
        else:
            for e in range(t, edge_total, threads):
                release_pair_slots_at(e, edge_slot, table_key, table_owner)


@wp.func
def start_next_round(t: int, clumps: int, best: wp.array(dtype=wp.int64), size: wp.array(dtype=wp.int32),
                     spread: wp.array(dtype=wp.float32), size_before: wp.array(dtype=wp.int32),
                     spread_before: wp.array(dtype=wp.float32), counts: wp.array(dtype=wp.int32),
                     keep_best: int):
    """Thread ``t``'s share of the next round's start (as :func:`start_round`; thread 0 zeroes the
    counts once it has read them, but for the listed edges' count, which the round tail beside it
    reads and the next round's relabelling launch zeroes; a merge round's end resets the cheapest
    edge)."""
    if t == 0:
        counts[0] = 0
        counts[1] = 0
        counts[2] = 0
        counts[4] = 0
        counts[SMALL_PROPOSED] = 0
    if t < clumps:
        if keep_best == 0:
            best[t] = NO_KEY
        # the round's sizes and spread bounds as they start (what hook_and_merge decides by)
        size_before[t] = size[t]
        spread_before[t] = spread[t]


@wp.func
def finish_min_size_round_at(
    counts: wp.array(dtype=wp.int32),
    live: wp.array(dtype=wp.int32),
    rounds: wp.array(dtype=wp.int32),
    max_rounds: int,
    go: wp.array(dtype=wp.int32),
    status: wp.array(dtype=wp.int32),
    compact_round: int,
    compact: wp.array(dtype=wp.int32),
    proposed: int,
):
    """Count a minimum-size round's hooks; go on while it hooked any and more than one clump is
    left. ``status`` gets (live clumps, rounds, stranded small clumps) for the one read at the end.
    With ``proposed`` (the round's recost launches made the next round's proposals), the loop also
    stops where no small clump proposed (``counts[SMALL_PROPOSED]`` 0: the next round would hook nothing);
    every live small clump is stranded then, ``status[2]`` -1 until :func:`count_stranded` counts
    them after the loop. After round ``compact_round`` (0: never) the loop pauses, with ``compact``
    1 if it would have gone on (the caller compacts the edges and resumes)."""
    hooks = counts[0]
    live[0] = live[0] - hooks
    if hooks > 0:
        rounds[0] = rounds[0] + 1
    go[0] = 0
    none_proposed = proposed != 0 and counts[SMALL_PROPOSED] == 0
    if hooks > 0 and live[0] > 1 and rounds[0] < max_rounds and not none_proposed:
        go[0] = 1
    if go[0] == 1 and hooks > 0 and rounds[0] == compact_round:
        go[0] = 0
        compact[0] = 1
    status[0] = live[0]
    status[1] = rounds[0]
    status[2] = counts[2]
    if hooks > 0 and none_proposed:
        status[2] = -1


@wp.kernel(cuda_max_registers=max_registers("finish_min_size_round"))
def finish_min_size_round(
    edge_total: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    edge_slot: wp.array(dtype=wp.int32),
    table_key: wp.array(dtype=wp.int64),
    table_owner: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
    dirty: wp.array(dtype=wp.int32),
    clumps: int,
    clear_share: int,
    counts: wp.array(dtype=wp.int32),
    live: wp.array(dtype=wp.int32),
    rounds: wp.array(dtype=wp.int32),
    max_rounds: int,
    go: wp.array(dtype=wp.int32),
    status: wp.array(dtype=wp.int32),
    best: wp.array(dtype=wp.int64),
    size: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
    size_before: wp.array(dtype=wp.int32),
    spread_before: wp.array(dtype=wp.float32),
    keep_best: int,
    compact_round: int,
    compact: wp.array(dtype=wp.int32),
    stop_early: int,
):
    """:func:`finish_min_size_round_at` in thread 0 (``stop_early`` its ``proposed``); every
    thread also ends the round's relabelling (:func:`round_tail`) and starts the next round
    (:func:`start_next_round`), one launch for all."""
    t = wp.tid()
    if t == 0:
        finish_min_size_round_at(counts, live, rounds, max_rounds, go, status, compact_round, compact, stop_early)
    round_tail(t, edge_total[0], threads, contiguous, edge_slot, table_key, table_owner, changed, dirty, clumps,
               clear_share, counts)
    start_next_round(t, clumps, best, size, spread, size_before, spread_before, counts, keep_best)


@wp.kernel
def count_stranded(parent: wp.array(dtype=wp.int32), size: wp.array(dtype=wp.int32), min_size: int,
                   status: wp.array(dtype=wp.int32), stranded: wp.array(dtype=wp.int32)):
    """Where the minimum-size loop stopped for want of proposals (``status[2]`` -1): the live
    clumps under ``min_size``, counted into ``stranded`` (zeroed first; :func:`set_stranded`)."""
    k = wp.tid()
    if status[2] < 0 and parent[k] == k and size[k] < min_size:
        wp.atomic_add(stranded, 0, 1)


@wp.kernel
def set_stranded(status: wp.array(dtype=wp.int32), stranded: wp.array(dtype=wp.int32)):
    """``status[2]`` from :func:`count_stranded`'s count where the loop left it -1."""
    if status[2] < 0:
        status[2] = stranded[0]


@wp.kernel
def flag_live_edges(edge_total: wp.array(dtype=wp.int32), edge_u: wp.array(dtype=wp.int32),
                    flags: wp.array(dtype=wp.int32)):
    """1 for a live edge of the list (an edge under the count whose ends did not merge), else 0,
    over every key slot."""
    e = wp.tid()
    flags[e] = 0
    if e < edge_total[0]:
        if edge_u[e] >= 0:
            flags[e] = 1


@wp.kernel
def gather_live_edges(
    flags: wp.array(dtype=wp.int32),
    scan: wp.array(dtype=wp.int32),
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    cost: wp.array(dtype=wp.float32),
    # outputs
    moved_u: wp.array(dtype=wp.int32),
    moved_v: wp.array(dtype=wp.int32),
    moved_cost: wp.array(dtype=wp.float32),
):
    """Each live edge copied to its place among the live ones (its inclusive scan, less one)."""
    e = wp.tid()
    if flags[e] != 0:
        i = scan[e] - 1
        moved_u[i] = edge_u[e]
        moved_v[i] = edge_v[e]
        moved_cost[i] = cost[e]


@wp.kernel
def take_live_edges(
    scan: wp.array(dtype=wp.int32),
    moved_u: wp.array(dtype=wp.int32),
    moved_v: wp.array(dtype=wp.int32),
    moved_cost: wp.array(dtype=wp.float32),
    # outputs
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    cost: wp.array(dtype=wp.float32),
    edge_total: wp.array(dtype=wp.int32),
):
    """The gathered live edges back into the list, and its count theirs."""
    i = wp.tid()
    live = scan[scan.shape[0] - 1]
    if i < live:
        edge_u[i] = moved_u[i]
        edge_v[i] = moved_v[i]
        cost[i] = moved_cost[i]
    if i == 0:
        edge_total[0] = live


@wp.func
def pair_slot(key: wp.int64, mask: int) -> int:
    """A clump pair's home slot in the pair table (Fibonacci hashing of its key)."""
    h = wp.uint64(key) * wp.uint64(11400714819323198485)
    return int(h >> wp.uint64(32)) & mask


@wp.func
def relabel_and_claim_pairs_at(
    e: int,
    parent: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    table_key: wp.array(dtype=wp.int64),
    table_owner: wp.array(dtype=wp.int32),
    edge_slot: wp.array(dtype=wp.int32),
):
    u0 = edge_u[e]
    if u0 < 0:
        # a dead edge's slot is already -1 (released and cleared by release_pair_slots_at)
        return
    edge_slot[e] = -1
    a = parent[u0]
    b = parent[edge_v[e]]
    if a == b:
        edge_u[e] = -1
        edge_v[e] = -1
        return
    u = wp.min(a, b)
    v = wp.max(a, b)
    edge_u[e] = u
    edge_v[e] = v
    if ((changed[u] | changed[v]) & 2) == 0:
        # neither end was joined this round: the pair is still this edge's alone
        return
    key = pair_key(u, v)
    mask = table_key.shape[0] - 1
    slot = pair_slot(key, mask)
    for _ in range(table_key.shape[0]):
        old = wp.atomic_cas(table_key, slot, NO_KEY, key)
        if old == NO_KEY or old == key:
            wp.atomic_min(table_owner, slot, e)
            edge_slot[e] = slot
            return
        slot = (slot + 1) & mask


@wp.kernel
def relabel_and_claim_pairs(
    edge_total: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    parent: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    table_key: wp.array(dtype=wp.int64),
    table_owner: wp.array(dtype=wp.int32),
    edge_slot: wp.array(dtype=wp.int32),
):
    """Edges after a round's merges, in place: an edge whose ends merged is dead (-1). Every live
    edge with an end joined this round (``JOINED``: a hooked clump's edges end at the clump it
    joined, so only those can have become duplicates) finds its
    pair's slot in the open-addressed pair table, and the lowest such edge owns it. The table
    holds at least twice the edges, so probing ends."""
    t = wp.tid()
    if contiguous != 0:
        # the CPU: a thread per edge (its threads run one after another; a loop costs more)
        if t < edge_total[0]:
            relabel_and_claim_pairs_at(t, parent, changed, edge_u, edge_v, table_key, table_owner, edge_slot)
        return
    for e in range(t, edge_total[0], threads):
        relabel_and_claim_pairs_at(e, parent, changed, edge_u, edge_v, table_key, table_owner, edge_slot)


@wp.kernel(cuda_max_registers=max_registers("relabel_and_finish_clumps"))
def relabel_and_finish_clumps(
    edge_total: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    parent: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    table_key: wp.array(dtype=wp.int64),
    table_owner: wp.array(dtype=wp.int32),
    edge_slot: wp.array(dtype=wp.int32),
    clumps: int,
    slice_sum: wp.array3d(dtype=wp.int64),
    slice_hits: wp.array2d(dtype=wp.int32),
    inv_quantum: float,
    dirty: wp.array(dtype=wp.int32),
    curves: int,
    merged_now: wp.array(dtype=wp.int32),
    attached: wp.array(dtype=wp.int32),
    reset_best: int,
    flat_slices: int,
    counts: wp.array(dtype=wp.int32),
    hooked: wp.array(dtype=wp.int32),
    list_threads: int,
    fold: int,
    size_start: wp.array(dtype=wp.int32),
    attach_min_size: int,
    hook_cost: wp.array(dtype=wp.float32),
    attach_cost: float,
    spread_before: wp.array(dtype=wp.float32),
    update_spread: int,
    # outputs
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    current: wp.array(dtype=wp.int32),
    core: wp.array(dtype=wp.int32),
    best: wp.array(dtype=wp.int64),
    size: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    spread: wp.array(dtype=wp.float32),
):
    """A device loop round's work after the fold, in one launch of at least
    ``max(threads, clumps, curves)`` threads: :func:`relabel_and_claim_pairs` over the edges,
    :func:`finish_clump_centroids` over the clumps and, with ``curves`` (minimum-size rounds; 0
    for none), :func:`follow_curves` over the curves; and the clumps merged in earlier rounds
    point at their root again (one step: their old root was live this round and points at its
    root; the others read only the parents of clumps live before the round, which this leaves as
    they are). None of these reads what another writes. With ``flat_slices`` (the slices), the
    centroids are finished a thread a (clump, slice) of the clumps the round's hooked clumps
    joined (``hooked``, ``counts[4]`` of them; only those are dirty), the first ``list_threads``
    threads taking every ``list_threads``-th (:func:`finish_clump_slice_at`: a clump joined by
    many is finished as often, to the same floats; the round's end clears ``dirty``). A hooked
    clump's parent is its root from the hooks on, which the pointer jumps here leave as it is.

    With ``fold``, the first ``list_threads`` threads also fold the round's hooked clumps into
    their roots (:func:`merge_listed_into_parents`, one launch fewer a round; the centroids'
    finish, of either kind, and the curves' follow, which read what the fold writes, are then left
    to the listing launch: ``curves`` 0). The relabelling reads the ``changed`` flags that
    the fold sets, which the hooks set before it, and no proposal (the fold reads the hooks'
    costs), so none of this reads what another part writes."""
    t = wp.tid()
    if t == 0:
        # the count of edges this round lists to cost again (the last round's tail read it)
        counts[3] = 0
    if fold != 0 and t < list_threads:
        fold_listed(t, counts, hooked, list_threads, parent, size_start, attach_min_size, hook_cost, attach_cost,
                    spread_before, update_spread, slice_sum, slice_hits, size, longest, dirty, changed, attached,
                    spread)
    if flat_slices != 0 and t < list_threads:
        finish_listed_slices(t, counts, hooked, flat_slices, list_threads, parent, slice_sum, slice_hits,
                             inv_quantum, dirty, centroid, reach)
    if t < clumps:
        parent[t] = parent[parent[t]]
        if flat_slices == 0 and fold == 0:
            # (with the fold here, its sums are not final: the listing launch finishes them)
            finish_clump_centroid_at(t, slice_sum, slice_hits, inv_quantum, dirty, centroid, reach)
        if reset_best != 0:
            # the hooks have read the proposals: the recost launches make the next round's
            best[t] = NO_KEY
    if t < curves:
        follow_curve_at(t, merged_now, attached, parent, current, core)
    if contiguous != 0:
        if t < edge_total[0]:
            relabel_and_claim_pairs_at(t, parent, changed, edge_u, edge_v, table_key, table_owner, edge_slot)
        return
    if t < threads:
        for e in range(t, edge_total[0], threads):
            relabel_and_claim_pairs_at(e, parent, changed, edge_u, edge_v, table_key, table_owner, edge_slot)


@wp.func
def drop_duplicate_edges_at(
    e: int,
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    table_owner: wp.array(dtype=wp.int32),
    edge_slot: wp.array(dtype=wp.int32),
):
    if edge_u[e] < 0:
        return
    slot = edge_slot[e]
    if slot >= 0 and table_owner[slot] != e:
        edge_u[e] = -1
        edge_v[e] = -1


@wp.kernel
def drop_duplicate_edges(
    edge_total: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    table_owner: wp.array(dtype=wp.int32),
    edge_slot: wp.array(dtype=wp.int32),
):
    """Of the edges of one clump pair, all but the lowest die (they carry the same cost, so this
    changes no decision: the lowest is the one every proposal along the pair would pick)."""
    t = wp.tid()
    if contiguous != 0:
        # the CPU: a thread per edge (its threads run one after another; a loop costs more)
        if t < edge_total[0]:
            drop_duplicate_edges_at(t, edge_u, edge_v, table_owner, edge_slot)
        return
    for e in range(t, edge_total[0], threads):
        drop_duplicate_edges_at(e, edge_u, edge_v, table_owner, edge_slot)


@wp.func
def propose_next(a: int, b: int, d: float, mode: int, min_size: int, size: wp.array(dtype=wp.int32),
                 spread: wp.array(dtype=wp.float32), spread_bound: float, best: wp.array(dtype=wp.int64),
                 counts: wp.array(dtype=wp.int32)):
    """The next round's proposal along live edge ``(a, b)`` of cost ``d``, at no level (see
    :func:`hook_and_merge`): mode 0 as :func:`propose_merges` mode 0, mode 1 its mode 1 with every
    cost eligible, -1 none. Mode 0 sets ``counts[SMALL_PROPOSED]`` where a small clump proposes (read
    first: most edges find it set and write nothing): a round after
    one that set none would hook nothing (a small clump's proposals lead, at falling costs, to a
    large clump or a mutual pair, and one of them hooks), so the loop stops there
    (:func:`finish_min_size_round_at`)."""
    if mode == 0:
        propose_from_small_ends(a, b, d, min_size, size, best)
        if (size[a] < min_size or size[b] < min_size) and counts[SMALL_PROPOSED] == 0:
            counts[SMALL_PROPOSED] = 1
    elif mode == 1:
        propose_within_guard(a, b, d, size, spread, spread_bound, best)


@wp.kernel
def drop_duplicates_and_cost(
    edge_total: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    table_owner: wp.array(dtype=wp.int32),
    edge_slot: wp.array(dtype=wp.int32),
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    sample_start: float,
    window: int,
    changed: wp.array(dtype=wp.int32),
    size: wp.array(dtype=wp.int32),
    ward: int,
    scale_floor: float,
    small_below: int,
    mode: int,
    min_size: int,
    spread: wp.array(dtype=wp.float32),
    spread_bound: float,
    # outputs
    cost: wp.array(dtype=wp.float32),
    lowest: wp.array(dtype=wp.int64),
    best: wp.array(dtype=wp.int64),
    counts: wp.array(dtype=wp.int32),
):
    """:func:`drop_duplicate_edges` then :func:`edge_costs` (with ``all_changed`` 0) on each edge, in
    one launch of a device loop's round: an edge reads only its own pair slot, which no thread
    empties before :func:`release_pair_slots` runs after this."""
    t = wp.tid()
    if contiguous != 0:
        if t < edge_total[0]:
            drop_duplicate_edges_at(t, edge_u, edge_v, table_owner, edge_slot)
            edge_costs_at(t, edge_u, edge_v, centroid, reach, longest, sample_start, window, changed, 0, size, ward,
                          scale_floor, small_below, cost, lowest)
            if mode >= 0 and edge_u[t] >= 0:
                propose_next(edge_u[t], edge_v[t], cost[t], mode, min_size, size, spread, spread_bound, best,
                             counts)
        return
    for e in range(t, edge_total[0], threads):
        drop_duplicate_edges_at(e, edge_u, edge_v, table_owner, edge_slot)
        edge_costs_at(e, edge_u, edge_v, centroid, reach, longest, sample_start, window, changed, 0, size, ward,
                      scale_floor, small_below, cost, lowest)
        if mode >= 0 and edge_u[e] >= 0:
            propose_next(edge_u[e], edge_v[e], cost[e], mode, min_size, size, spread, spread_bound, best, counts)


@wp.func
def needs_recost(
    a: int,
    b: int,
    changed: wp.array(dtype=wp.int32),
    size: wp.array(dtype=wp.int32),
    small_below: int,
) -> bool:
    """Whether :func:`edge_costs_at` (``all_changed`` 0) computes the cost of live edge ``(a, b)``."""
    if small_below > 0 and size[a] >= small_below and size[b] >= small_below:
        return False
    return changed[a] != 0 or changed[b] != 0


@wp.func
def drop_duplicates_and_list_at(
    e: int,
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    table_owner: wp.array(dtype=wp.int32),
    edge_slot: wp.array(dtype=wp.int32),
    cost: wp.array(dtype=wp.float32),
    changed: wp.array(dtype=wp.int32),
    size: wp.array(dtype=wp.int32),
    small_below: int,
    mode: int,
    min_size: int,
    spread: wp.array(dtype=wp.float32),
    spread_bound: float,
    counts: wp.array(dtype=wp.int32),
    recost_list: wp.array(dtype=wp.int32),
    lowest: wp.array(dtype=wp.int64),
    best: wp.array(dtype=wp.int64),
):
    drop_duplicate_edges_at(e, edge_u, edge_v, table_owner, edge_slot)
    a = edge_u[e]
    if a < 0:
        return
    b = edge_v[e]
    if needs_recost(a, b, changed, size, small_below):
        recost_list[wp.atomic_add(counts, 3, 1)] = e
        return
    d = cost[e]
    if small_below == 0:
        # the edges costed in the list launch add their own keys there
        keep_lowest_key(d, e, lowest)
    if mode >= 0:
        propose_next(a, b, d, mode, min_size, size, spread, spread_bound, best, counts)


@wp.kernel(cuda_max_registers=max_registers("drop_duplicates_and_list"))
def drop_duplicates_and_list(
    edge_total: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    table_owner: wp.array(dtype=wp.int32),
    edge_slot: wp.array(dtype=wp.int32),
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    cost: wp.array(dtype=wp.float32),
    changed: wp.array(dtype=wp.int32),
    size: wp.array(dtype=wp.int32),
    small_below: int,
    mode: int,
    min_size: int,
    spread: wp.array(dtype=wp.float32),
    spread_bound: float,
    flat_slices: int,
    list_threads: int,
    hooked: wp.array(dtype=wp.int32),
    parent: wp.array(dtype=wp.int32),
    slice_sum: wp.array3d(dtype=wp.int64),
    slice_hits: wp.array2d(dtype=wp.int32),
    inv_quantum: float,
    dirty: wp.array(dtype=wp.int32),
    curves: int,
    merged_now: wp.array(dtype=wp.int32),
    attached: wp.array(dtype=wp.int32),
    # outputs
    counts: wp.array(dtype=wp.int32),
    recost_list: wp.array(dtype=wp.int32),
    lowest: wp.array(dtype=wp.int64),
    best: wp.array(dtype=wp.int64),
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    current: wp.array(dtype=wp.int32),
    core: wp.array(dtype=wp.int32),
):
    """:func:`drop_duplicate_edges` on each edge, then the live edges whose cost must be made
    again (an end changed) listed for :func:`cost_listed_edges` or :func:`sum_listed_slice_costs`
    (``counts[3]`` counts them; their order in the list varies, what each costs does not), and
    the cheapest key of the others; with ``mode`` 0 or more, the next round's proposals along the
    edges not listed (:func:`propose_next`; the listed ones propose once costed). Costs made in a
    second launch over a dense list keep a warp's threads on edges that need the work: inline,
    one edge of 32 to recost holds its warp as long as 32 would.

    Where the relabelling launch folded the round's hooks (its ``fold``), this launch finishes the
    centroids of the clumps they joined (``flat_slices``, the first ``list_threads`` threads, as
    :func:`relabel_and_finish_clumps` would) and moves the curves (``curves``; 0 for none): none of
    that reads what the edges' part writes, nor the other way."""
    t = wp.tid()
    if flat_slices != 0 and t < list_threads:
        finish_listed_slices(t, counts, hooked, flat_slices, list_threads, parent, slice_sum, slice_hits,
                             inv_quantum, dirty, centroid, reach)
    if t < curves:
        follow_curve_at(t, merged_now, attached, parent, current, core)
    if contiguous != 0:
        if t < edge_total[0]:
            drop_duplicates_and_list_at(t, edge_u, edge_v, table_owner, edge_slot, cost, changed, size, small_below,
                                        mode, min_size, spread, spread_bound, counts, recost_list, lowest, best)
        return
    if t < threads:
        for e in range(t, edge_total[0], threads):
            drop_duplicates_and_list_at(e, edge_u, edge_v, table_owner, edge_slot, cost, changed, size,
                                        small_below, mode, min_size, spread, spread_bound, counts, recost_list,
                                        lowest, best)


@wp.func
def cost_listed_edge(
    e: int,
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    sample_start: float,
    window: int,
    size: wp.array(dtype=wp.int32),
    ward: int,
    scale_floor: float,
    small_below: int,
    cost: wp.array(dtype=wp.float32),
    lowest: wp.array(dtype=wp.int64),
):
    d = clump_pair_cost(edge_u[e], edge_v[e], centroid, reach, longest, sample_start, window, size, ward, scale_floor)
    cost[e] = d
    if small_below == 0:
        keep_lowest_key(d, e, lowest)


@wp.kernel
def cost_listed_edges(
    counts: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    recost_list: wp.array(dtype=wp.int32),
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    sample_start: float,
    window: int,
    size: wp.array(dtype=wp.int32),
    ward: int,
    scale_floor: float,
    small_below: int,
    # outputs
    cost: wp.array(dtype=wp.float32),
    lowest: wp.array(dtype=wp.int64),
):
    """The costs of the edges :func:`drop_duplicates_and_list` listed (``counts[3]`` of them), as
    :func:`edge_costs_at` makes them, and their keys into the cheapest."""
    t = wp.tid()
    listed = counts[3]
    if contiguous != 0:
        if t < listed:
            cost_listed_edge(recost_list[t], edge_u, edge_v, centroid, reach, longest, sample_start, window, size,
                             ward, scale_floor, small_below, cost, lowest)
        return
    for i in range(t, listed, threads):
        cost_listed_edge(recost_list[i], edge_u, edge_v, centroid, reach, longest, sample_start, window, size, ward,
                         scale_floor, small_below, cost, lowest)


@wp.func
def listed_slice_distance(
    i: int,
    d: int,
    j: int,
    recost_list: wp.array(dtype=wp.int32),
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    sample_start: float,
    window: int,
    loads_at_once: int,
    slice_dist: wp.array3d(dtype=wp.float32),
):
    """Term (direction ``d``, slice ``j``) of listed edge ``i``'s :func:`centroid_distance`; with
    ``loads_at_once``, a window of 1 to 3 as :func:`distance_to_window` searches it."""
    e = recost_list[i]
    a = edge_u[e]
    b = edge_v[e]
    p_clump = a
    q_clump = b
    if d == 1:
        p_clump = b
        q_clump = a
    n = wp.min(reach[a], reach[b])
    first = first_compared_slice(n, sample_start)
    if j >= first and j < n:
        count = reach[q_clump]
        if loads_at_once != 0 and window > 0 and window <= 3 and count >= 2:
            slice_dist[i, d, j] = distance_to_window(centroid[p_clump, j], centroid, q_clump, count, j, window)
        else:
            slice_dist[i, d, j] = distance_to_path(centroid[p_clump, j], centroid, q_clump, count, j, window)


@wp.kernel(cuda_max_registers=max_registers("listed_slice_distances"))
def listed_slice_distances(
    counts: wp.array(dtype=wp.int32),
    recost_list: wp.array(dtype=wp.int32),
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    sample_start: float,
    window: int,
    thread_rows: int,
    loads_at_once: int,
    # outputs
    slice_dist: wp.array3d(dtype=wp.float32),
):
    """For the first ``slice_dist.shape[0]`` listed edges, each term of :func:`centroid_distance`
    (direction ``d``, slice ``j``) in its own thread, so that one edge's cost is not one thread's
    ``2 x slices x (2 window + 1)`` segment tests in a row; :func:`sum_listed_slice_costs` adds them
    in the order :func:`centroid_distance` does (the same float32 sum). Thread row ``r`` of
    ``thread_rows`` takes the listed edges ``r``, ``r + thread_rows``, ..."""
    r, d, j = wp.tid()
    listed = wp.min(counts[3], slice_dist.shape[0])
    for i in range(r, listed, thread_rows):
        listed_slice_distance(i, d, j, recost_list, edge_u, edge_v, centroid, reach, sample_start, window,
                              loads_at_once, slice_dist)


@wp.func
def sum_listed_slice_cost(
    i: int,
    e: int,
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    reach: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    sample_start: float,
    size: wp.array(dtype=wp.int32),
    ward: int,
    scale_floor: float,
    slice_dist: wp.array3d(dtype=wp.float32),
    loads_at_once: int,
) -> float:
    """:func:`clump_pair_cost` of edge ``e`` from its terms in ``slice_dist[i]``; with
    ``loads_at_once``, eight terms loaded at a time (:func:`add_eight_terms`)."""
    a = edge_u[e]
    b = edge_v[e]
    n = wp.min(reach[a], reach[b])
    scale = pair_scale(longest, a, b, ward, scale_floor)
    first = first_compared_slice(n, sample_start)
    total = float(0.0)
    for direction in range(2):
        if loads_at_once != 0:
            s = first
            while s < n:
                total = add_eight_terms(total, slice_dist, i, direction, s, n)
                s += 8
        else:
            for j in range(first, n):
                total += slice_dist[i, direction, j]
    return ward_weighted(total / (2.0 * float(n - first) * scale), a, b, size, ward)


@wp.func
def term_or_zero(slice_dist: wp.array3d(dtype=wp.float32), i: int, d: int, j: int, n: int) -> float:
    """Term ``j`` of row ``i``, direction ``d``, or 0 from slice ``n`` on (loaded from within the
    row either way, so the load need not wait for the test)."""
    v = slice_dist[i, d, wp.min(j, slice_dist.shape[2] - 1)]
    if j >= n:
        v = 0.0
    return v


@wp.func
def add_eight_terms(total: float, slice_dist: wp.array3d(dtype=wp.float32), i: int, d: int, j: int,
                    n: int) -> float:
    """``total`` plus terms ``j..j+7`` (those under ``n``) of row ``i``, direction ``d``, added in
    order: all eight loaded before the first add, where a loop waits for each load in turn. Adding
    0.0 to the non-negative total changes no bit, so the sum is the loop's."""
    t0 = term_or_zero(slice_dist, i, d, j, n)
    t1 = term_or_zero(slice_dist, i, d, j + 1, n)
    t2 = term_or_zero(slice_dist, i, d, j + 2, n)
    t3 = term_or_zero(slice_dist, i, d, j + 3, n)
    t4 = term_or_zero(slice_dist, i, d, j + 4, n)
    t5 = term_or_zero(slice_dist, i, d, j + 5, n)
    t6 = term_or_zero(slice_dist, i, d, j + 6, n)
    t7 = term_or_zero(slice_dist, i, d, j + 7, n)
    total += t0
    total += t1
    total += t2
    total += t3
    total += t4
    total += t5
    total += t6
    total += t7
    return total


@wp.kernel(cuda_max_registers=max_registers("sum_listed_slice_costs"))
def sum_listed_slice_costs(
    counts: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    recost_list: wp.array(dtype=wp.int32),
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    reach: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    sample_start: float,
    window: int,
    size: wp.array(dtype=wp.int32),
    ward: int,
    scale_floor: float,
    small_below: int,
    slice_dist: wp.array3d(dtype=wp.float32),
    mode: int,
    min_size: int,
    spread: wp.array(dtype=wp.float32),
    spread_bound: float,
    loads_at_once: int,
    # outputs
    cost: wp.array(dtype=wp.float32),
    lowest: wp.array(dtype=wp.int64),
    best: wp.array(dtype=wp.int64),
):
    """:func:`cost_listed_edges`, the first ``slice_dist.shape[0]`` listed edges from the terms
    :func:`listed_slice_distances` made (the others as :func:`cost_listed_edge` does)."""
    t = wp.tid()
    listed = counts[3]
    rows = slice_dist.shape[0]
    start = t
    stride = threads
    if contiguous != 0:
        stride = listed + 1
    for i in range(start, listed, stride):
        e = recost_list[i]
        if i < rows:
            d = sum_listed_slice_cost(i, e, edge_u, edge_v, reach, longest, sample_start, size, ward,
                                      scale_floor, slice_dist, loads_at_once)
            cost[e] = d
            if small_below == 0:
                keep_lowest_key(d, e, lowest)
        else:
            cost_listed_edge(e, edge_u, edge_v, centroid, reach, longest, sample_start, window, size, ward, scale_floor,
                             small_below, cost, lowest)
        if mode >= 0:
            propose_next(edge_u[e], edge_v[e], cost[e], mode, min_size, size, spread, spread_bound, best, counts)


@wp.func
def release_pair_slots_at(
    e: int,
    edge_slot: wp.array(dtype=wp.int32),
    table_key: wp.array(dtype=wp.int64),
    table_owner: wp.array(dtype=wp.int32),
):
    slot = edge_slot[e]
    if slot >= 0:
        table_key[slot] = NO_KEY
        table_owner[slot] = 2147483647
        edge_slot[e] = -1


@wp.kernel
def release_pair_slots(
    edge_total: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    edge_slot: wp.array(dtype=wp.int32),
    table_key: wp.array(dtype=wp.int64),
    table_owner: wp.array(dtype=wp.int32),
):
    """Empty the slots this round used (every edge of a pair writes the same values), so the table
    is clean for the next round without a pass over all of it."""
    t = wp.tid()
    if contiguous != 0:
        # the CPU: a thread per edge (its threads run one after another; a loop costs more)
        if t < edge_total[0]:
            release_pair_slots_at(t, edge_slot, table_key, table_owner)
        return
    for e in range(t, edge_total[0], threads):
        release_pair_slots_at(e, edge_slot, table_key, table_owner)


@wp.kernel
def gather_loop_status(live: wp.array(dtype=wp.int32), rounds: wp.array(dtype=wp.int32),
                       level: wp.array(dtype=wp.int32), status: wp.array(dtype=wp.int32)):
    """The merge loop's live clumps, rounds and last rung in one buffer, for one read."""
    status[0] = live[0]
    status[1] = rounds[0]
    status[2] = level[0]


@wp.func
def propose_budget_merges_at(
    e: int,
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    cost: wp.array(dtype=wp.float32),
    size: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
    rung: wp.array(dtype=wp.float32),
    level: wp.array(dtype=wp.int32),
    best: wp.array(dtype=wp.int64),
):
    a = edge_u[e]
    if a < 0:
        return
    d = cost[e]
    if not (d > rung[level[0]]):
        propose_within_guard(a, edge_v[e], d, size, spread, 3.4e38, best)


@wp.kernel
def propose_budget_merges(
    edge_total: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    edge_u: wp.array(dtype=wp.int32),
    edge_v: wp.array(dtype=wp.int32),
    cost: wp.array(dtype=wp.float32),
    size: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
    rung: wp.array(dtype=wp.float32),
    level: wp.array(dtype=wp.int32),
    # outputs
    best: wp.array(dtype=wp.int64),
):
    """Mode 1 of :func:`propose_merges` with no guard and the level read on the device: both ends
    propose along edges costing at most the current rung."""
    t = wp.tid()
    if contiguous != 0:
        # the CPU: a thread per edge (its threads run one after another; a loop costs more)
        if t < edge_total[0]:
            propose_budget_merges_at(t, edge_u, edge_v, cost, size, spread, rung, level, best)
        return
    for e in range(t, edge_total[0], threads):
        propose_budget_merges_at(e, edge_u, edge_v, cost, size, spread, rung, level, best)


@wp.func
def budget_rung(lowest: wp.array(dtype=wp.int64), rung_q: wp.array(dtype=wp.int64), level: wp.array(dtype=wp.int32)):
    """Raise the level to the first rung at or above the cheapest edge's next quantum (a key's cost
    is truncated: the rung must not fall just under the cheapest edge)."""
    need = (lowest[0] >> wp.int64(32)) + wp.int64(1)
    k = level[0]
    n = rung_q.shape[0]
    while k < n - 1 and rung_q[k] < need:
        k += 1
    level[0] = k


@wp.func
def write_budget_status(live: wp.array(dtype=wp.int32), rounds: wp.array(dtype=wp.int32),
                        level: wp.array(dtype=wp.int32), last: wp.array(dtype=wp.int32),
                        lowest: wp.array(dtype=wp.int64), status: wp.array(dtype=wp.int64)):
    """(live clumps, rounds, level, last round pending, cheapest edge key) into ``status``."""
    status[0] = wp.int64(live[0])
    status[1] = wp.int64(rounds[0])
    status[2] = wp.int64(level[0])
    status[3] = wp.int64(last[0])
    status[4] = lowest[0]


@wp.kernel
def start_budget_rounds(lowest: wp.array(dtype=wp.int64), rung_q: wp.array(dtype=wp.int64),
                        live: wp.array(dtype=wp.int32), target: int, level: wp.array(dtype=wp.int32),
                        go: wp.array(dtype=wp.int32)):
    """The first budget round's rung, and whether there is a round to run."""
    go[0] = 0
    if lowest[0] == NO_KEY or live[0] <= target:
        return
    budget_rung(lowest, rung_q, level)
    go[0] = 1


@wp.kernel
def check_budget_round(counts: wp.array(dtype=wp.int32), live: wp.array(dtype=wp.int32), target: int,
                       cutoff: wp.array(dtype=wp.int64), last: wp.array(dtype=wp.int32)):
    """After a round's proposals were counted: if merging every mutual pair would pass the target,
    this is the last round, which the host runs (it merges only the cheapest pairs that land on
    the target), so none hooks now; else every mutual pair does."""
    cutoff[0] = NO_KEY
    if live[0] - counts[1] < target:
        cutoff[0] = wp.int64(-1)
        last[0] = 1
    counts[0] = 0
    counts[1] = 0
    counts[2] = 0


@wp.func
def end_budget_round_at(
    counts: wp.array(dtype=wp.int32),
    lowest: wp.array(dtype=wp.int64),
    rung_q: wp.array(dtype=wp.int64),
    target: int,
    max_rounds: int,
    last: wp.array(dtype=wp.int32),
    live: wp.array(dtype=wp.int32),
    rounds: wp.array(dtype=wp.int32),
    level: wp.array(dtype=wp.int32),
    go: wp.array(dtype=wp.int32),
    status: wp.array(dtype=wp.int64),
):
    """Count a budget round's merges and choose the next round's rung; stop at the target, before
    the last round, with no edge left, or at the round limit. ``status`` gets (live clumps,
    rounds, level, last round pending, cheapest edge key) for the one read at the end."""
    go[0] = 0
    if last[0] == 0:
        live[0] = live[0] - counts[0]
        rounds[0] = rounds[0] + 1
        if live[0] > target and lowest[0] != NO_KEY and rounds[0] < max_rounds:
            budget_rung(lowest, rung_q, level)
            go[0] = 1
    write_budget_status(live, rounds, level, last, lowest, status)


@wp.kernel
def end_budget_round(
    edge_total: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    edge_slot: wp.array(dtype=wp.int32),
    table_key: wp.array(dtype=wp.int64),
    table_owner: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
    dirty: wp.array(dtype=wp.int32),
    clumps: int,
    clear_share: int,
    counts: wp.array(dtype=wp.int32),
    lowest: wp.array(dtype=wp.int64),
    rung_q: wp.array(dtype=wp.int64),
    target: int,
    max_rounds: int,
    last: wp.array(dtype=wp.int32),
    live: wp.array(dtype=wp.int32),
    rounds: wp.array(dtype=wp.int32),
    level: wp.array(dtype=wp.int32),
    go: wp.array(dtype=wp.int32),
    status: wp.array(dtype=wp.int64),
):
    """:func:`end_budget_round_at` in thread 0; every thread also ends the round's relabelling
    (:func:`round_tail`), one launch for both."""
    t = wp.tid()
    if t == 0:
        end_budget_round_at(counts, lowest, rung_q, target, max_rounds, last, live, rounds, level, go, status)
    round_tail(t, edge_total[0], threads, contiguous, edge_slot, table_key, table_owner, changed, dirty, clumps,
               clear_share, counts)


@wp.kernel
def gather_budget_status(live: wp.array(dtype=wp.int32), rounds: wp.array(dtype=wp.int32),
                         level: wp.array(dtype=wp.int32), last: wp.array(dtype=wp.int32),
                         lowest: wp.array(dtype=wp.int64), status: wp.array(dtype=wp.int64)):
    """The budget loop's state in one buffer (also when the loop ran no round), for one read."""
    write_budget_status(live, rounds, level, last, lowest, status)


@wp.func
def next_rung(
    lowest: wp.array(dtype=wp.int64),
    rung_q: wp.array(dtype=wp.int64),
    live: wp.array(dtype=wp.int32),
    rounds: wp.array(dtype=wp.int32),
    max_rounds: int,
    level: wp.array(dtype=wp.int32),
    go: wp.array(dtype=wp.int32),
):
    """The next round's rung: the first, from the current one up, at or above the cheapest edge; no
    next round when no edge is left, one clump is left, or the rung passes the threshold (the table
    ends at the threshold's rung)."""
    go[0] = 0
    if lowest[0] == NO_KEY or live[0] <= 1 or rounds[0] >= max_rounds:
        return
    q = lowest[0] >> wp.int64(32)
    k = level[0]
    n = rung_q.shape[0]
    while k < n and rung_q[k] < q:
        k += 1
    level[0] = k
    if k < n:
        go[0] = 1


@wp.kernel
def choose_rung(
    lowest: wp.array(dtype=wp.int64),
    rung_q: wp.array(dtype=wp.int64),
    live: wp.array(dtype=wp.int32),
    rounds: wp.array(dtype=wp.int32),
    max_rounds: int,
    # outputs
    level: wp.array(dtype=wp.int32),
    go: wp.array(dtype=wp.int32),
):
    """The first round's rung (see :func:`next_rung`)."""
    next_rung(lowest, rung_q, live, rounds, max_rounds, level, go)


@wp.func
def end_merge_round_at(
    counts: wp.array(dtype=wp.int32),
    lowest: wp.array(dtype=wp.int64),
    rung_q: wp.array(dtype=wp.int64),
    max_rounds: int,
    rung_rounds: int,
    live: wp.array(dtype=wp.int32),
    rounds: wp.array(dtype=wp.int32),
    level: wp.array(dtype=wp.int32),
    go: wp.array(dtype=wp.int32),
):
    """Count the round's merges and choose the next round's rung. A rung gets at most
    ``rung_rounds`` rounds (0: no cap; ``rounds[1]`` counts them): the few pairs a rung's later
    rounds would merge are left to the next rung's first round. The table's last rung (the
    threshold's, or the one past the largest quantised cost, which admits every edge) has no rung
    above it to leave pairs to: it runs until no pair is left. A round with no merge (every
    eligible pair broke the guard) also goes up a rung."""
    live[0] = live[0] - counts[0]
    rounds[0] = rounds[0] + 1
    rounds[1] = rounds[1] + 1
    rung = level[0]
    capped = rung_rounds > 0 and rung < rung_q.shape[0] - 1
    if counts[0] == 0 or (capped and rounds[1] >= rung_rounds):
        level[0] = rung + 1
    next_rung(lowest, rung_q, live, rounds, max_rounds, level, go)
    if level[0] != rung:
        rounds[1] = 0


@wp.kernel(cuda_max_registers=max_registers("end_merge_round"))
def end_merge_round(
    edge_total: wp.array(dtype=wp.int32),
    threads: int,
    contiguous: int,
    edge_slot: wp.array(dtype=wp.int32),
    table_key: wp.array(dtype=wp.int64),
    table_owner: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
    dirty: wp.array(dtype=wp.int32),
    clumps: int,
    clear_share: int,
    counts: wp.array(dtype=wp.int32),
    lowest: wp.array(dtype=wp.int64),
    rung_q: wp.array(dtype=wp.int64),
    max_rounds: int,
    rung_rounds: int,
    live: wp.array(dtype=wp.int32),
    rounds: wp.array(dtype=wp.int32),
    level: wp.array(dtype=wp.int32),
    go: wp.array(dtype=wp.int32),
    best: wp.array(dtype=wp.int64),
    size: wp.array(dtype=wp.int32),
    spread: wp.array(dtype=wp.float32),
    size_before: wp.array(dtype=wp.int32),
    spread_before: wp.array(dtype=wp.float32),
    keep_best: int,
):
    """:func:`end_merge_round_at` in thread 0; every thread also ends the round's relabelling
    (:func:`round_tail`) and starts the next round (:func:`start_next_round`), one launch for all."""
    t = wp.tid()
    if t == 0:
        end_merge_round_at(counts, lowest, rung_q, max_rounds, rung_rounds, live, rounds, level, go)
        lowest[0] = NO_KEY
    round_tail(t, edge_total[0], threads, contiguous, edge_slot, table_key, table_owner, changed, dirty, clumps,
               clear_share, counts)
    start_next_round(t, clumps, best, size, spread, size_before, spread_before, counts, keep_best)


# -- a budget's splits: when the minimum-size rounds leave fewer clumps than asked for, the largest
# clumps are cut in two along their trajectories (a 2-means on their members' slices) --


@wp.kernel
def split_candidate_keys(
    size: wp.array(dtype=wp.int32),
    min_size: int,
    # outputs
    keys: wp.array(dtype=wp.int64),
    values: wp.array(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
):
    """A clump with more than ``min_size`` members (one that can give members to a new clump) gets a
    key ordering it largest first, ties to the lower id; the rest NO_KEY. ``counts[0]`` counts them."""
    k = wp.tid()
    values[k] = k
    keys[k] = NO_KEY
    if size[k] > wp.max(min_size, 1):
        keys[k] = ((wp.int64(2147483647) - wp.int64(size[k])) << wp.int64(32)) | wp.int64(k)
        wp.atomic_add(counts, 0, 1)


@wp.kernel
def mark_split_slots(keys: wp.array(dtype=wp.int64), slot: wp.array(dtype=wp.int32)):
    """The first ``take`` sorted candidates (one thread each) get split slots 0..take-1."""
    i = wp.tid()
    slot[key_edge(keys[i])] = i


@wp.kernel
def split_longest(label: wp.array(dtype=wp.int32), slot: wp.array(dtype=wp.int32),
                  curve_length: wp.array(dtype=wp.float32), longest: wp.array(dtype=wp.float32)):
    c = wp.tid()
    s = slot[label[c]]
    if s >= 0:
        keep_max_float(longest, s, curve_length[c])


@wp.kernel
def split_half_sums(
    label: wp.array(dtype=wp.int32),
    slot: wp.array(dtype=wp.int32),
    slice_samples: wp.array2d(dtype=wp.vec3),
    valid_samples: wp.array(dtype=wp.int32),
    half: wp.array(dtype=wp.int32),
    inv_quantum: float,
    # outputs
    half_sum: wp.array3d(dtype=wp.int64),
    half_hits: wp.array2d(dtype=wp.int32),
    half_size: wp.array(dtype=wp.int32),
):
    """Fixed-point sums of the slices of each half (row ``2 slot + half``) of the clumps being cut."""
    c, j = wp.tid()
    s = slot[label[c]]
    if s < 0:
        return
    row = 2 * s + half[c]
    if j == 0:
        wp.atomic_add(half_size, row, 1)
    if j >= valid_samples[c]:
        return
    add_slice_position(half_sum, half_hits, row, j, slice_samples[c, j], inv_quantum)


@wp.kernel
def finish_half_centres(half_sum: wp.array3d(dtype=wp.int64), half_hits: wp.array2d(dtype=wp.int32),
                        inv_quantum: float, centre: wp.array2d(dtype=wp.vec3)):
    """Mean slice positions of each half (a slice no member of the half reaches keeps its centre)."""
    r, j = wp.tid()
    h = half_hits[r, j]
    if h > 0:
        centre[r, j] = wp.vec3(from_fixed(half_sum[r, j, 0], h, inv_quantum),
                               from_fixed(half_sum[r, j, 1], h, inv_quantum),
                               from_fixed(half_sum[r, j, 2], h, inv_quantum))


@wp.func
def slice_gap(slice_samples: wp.array2d(dtype=wp.vec3), valid_samples: wp.array(dtype=wp.int32), c: int,
              centre: wp.array2d(dtype=wp.vec3), row: int) -> float:
    """Mean distance of curve ``c``'s slices to a centre path, slice j to slice j."""
    n = valid_samples[c]
    total = float(0.0)
    for j in range(n):
        total += wp.length(slice_samples[c, j] - centre[row, j])
    return total / float(wp.max(n, 1))


@wp.kernel
def farthest_member(
    label: wp.array(dtype=wp.int32),
    slot: wp.array(dtype=wp.int32),
    slice_samples: wp.array2d(dtype=wp.vec3),
    valid_samples: wp.array(dtype=wp.int32),
    centre: wp.array2d(dtype=wp.vec3),
    which: int,
    longest: wp.array(dtype=wp.float32),
    # outputs
    farthest: wp.array(dtype=wp.int64),
):
    """Per clump being cut, the member farthest from centre row ``2 slot + which`` (its distance
    quantised relative to the clump's longest member; ties to the lower curve index)."""
    c = wp.tid()
    s = slot[label[c]]
    if s < 0:
        return
    d = slice_gap(slice_samples, valid_samples, c, centre, 2 * s + which) / wp.max(longest[s], 1.0e-30)
    wp.atomic_max(farthest, s, (quantize_cost(d) << wp.int64(32)) | (wp.int64(2147483647) - wp.int64(c)))


@wp.kernel
def seed_centre(
    farthest: wp.array(dtype=wp.int64),
    slice_samples: wp.array2d(dtype=wp.vec3),
    which: int,
    # outputs
    centre: wp.array2d(dtype=wp.vec3),
):
    """Centre row ``2 slot + which`` becomes the slices of the slot's farthest member."""
    s, j = wp.tid()
    c = int(wp.int64(2147483647) - (farthest[s] & wp.int64(4294967295)))
    centre[2 * s + which, j] = slice_samples[c, j]


@wp.kernel
def assign_halves(
    label: wp.array(dtype=wp.int32),
    slot: wp.array(dtype=wp.int32),
    slice_samples: wp.array2d(dtype=wp.vec3),
    valid_samples: wp.array(dtype=wp.int32),
    centre: wp.array2d(dtype=wp.vec3),
    longest: wp.array(dtype=wp.float32),
    # outputs
    half: wp.array(dtype=wp.int32),
    lean: wp.array(dtype=wp.int64),
):
    """Each member of a clump being cut joins the nearer of its two centres (ties to the first);
    ``lean`` orders the members from the first centre's side to the second's (quantised
    ``d0 - d1`` relative to the longest member, the slot in the high half, NO_KEY elsewhere)."""
    c = wp.tid()
    lean[c] = NO_KEY
    half[c] = 0
    s = slot[label[c]]
    if s < 0:
        return
    d0 = slice_gap(slice_samples, valid_samples, c, centre, 2 * s)
    d1 = slice_gap(slice_samples, valid_samples, c, centre, 2 * s + 1)
    if d1 < d0:
        half[c] = 1
    rel = wp.clamp((d0 - d1) / wp.max(longest[s], 1.0e-30), -60.0, 60.0)
    q = wp.int64(rel * 16777216.0) + wp.int64(1073741824)
    lean[c] = (wp.int64(s) << wp.int64(32)) | q


@wp.kernel
def segment_starts(keys: wp.array(dtype=wp.int64), count: int, start: wp.array(dtype=wp.int32)):
    """First position of each slot in the sorted ``lean`` keys."""
    i = wp.tid()
    if i >= count or keys[i] == NO_KEY:
        return
    wp.atomic_min(start, int(keys[i] >> wp.int64(32)), i)


@wp.kernel
def balance_halves(
    keys: wp.array(dtype=wp.int64),
    order: wp.array(dtype=wp.int32),
    count: int,
    start: wp.array(dtype=wp.int32),
    half_size: wp.array(dtype=wp.int32),
    min_size: int,
    # outputs
    half: wp.array(dtype=wp.int32),
):
    """Where the 2-means left a half under ``min_size``, the halves are taken by rank along the lean
    instead: the first ``max(min, min(n0, n - min))`` members stay (a clump of fewer than twice the
    minimum keeps the minimum, and its second half is topped up from its neighbours)."""
    i = wp.tid()
    if i >= count or keys[i] == NO_KEY:
        return
    s = int(keys[i] >> wp.int64(32))
    n0 = half_size[2 * s]
    n = n0 + half_size[2 * s + 1]
    m = wp.max(min_size, 1)
    if n0 >= m and n - n0 >= m:
        return
    keep = wp.max(m, wp.min(n0, n - m))
    c = order[i]
    half[c] = 0
    if i - start[s] >= keep:
        half[c] = 1


@wp.kernel
def apply_split(
    label: wp.array(dtype=wp.int32),
    slot: wp.array(dtype=wp.int32),
    half: wp.array(dtype=wp.int32),
    first_new: int,
    # outputs
    out: wp.array(dtype=wp.int32),
):
    """The second half of each cut clump becomes clump ``first_new + slot``."""
    c = wp.tid()
    k = label[c]
    out[c] = k
    s = slot[k]
    if s >= 0 and half[c] == 1:
        out[c] = first_new + s


@wp.kernel
def slot_of_clumps(keys: wp.array(dtype=wp.int64), chosen: wp.array(dtype=wp.int32), first_new: int,
                   slot_of: wp.array(dtype=wp.int32)):
    """Both the clump being cut and its new clump ``first_new + slot`` map to the slot."""
    i = wp.tid()
    if chosen[i] != 0:
        slot_of[key_edge(keys[i])] = i
        slot_of[first_new + i] = i


@wp.kernel
def fill_offers(
    label: wp.array(dtype=wp.int32),
    slot_of: wp.array(dtype=wp.int32),
    size: wp.array(dtype=wp.int32),
    missing: wp.array(dtype=wp.int32),
    min_size: int,
    neighbour_index: wp.array2d(dtype=wp.int32),
    slice_samples: wp.array2d(dtype=wp.vec3),
    valid_samples: wp.array(dtype=wp.int32),
    centre: wp.array2d(dtype=wp.vec3),
    longest: wp.array(dtype=wp.float32),
    anywhere: int,
    # outputs
    offer_slot: wp.array(dtype=wp.int32),
    keys: wp.array(dtype=wp.int64),
):
    """A curve of a clump with members to spare (not one being cut) offers itself to the nearest new
    clump still short of the minimum among its root neighbours' clumps, or with ``anywhere`` among
    all of them (ties to the lower slot); ``keys`` orders the offers within each giving clump,
    nearest first."""
    c = wp.tid()
    offer_slot[c] = -1
    keys[c] = NO_KEY
    d_clump = label[c]
    if slot_of[d_clump] >= 0 or size[d_clump] <= min_size:
        return
    best = float(3.4e38)
    best_s = int(-1)
    tries = neighbour_index.shape[1]
    if anywhere != 0:
        tries = missing.shape[0]
    for n in range(tries):
        s = int(n)
        if anywhere == 0:
            o = neighbour_index[c, n]
            if o < 0:
                continue
            s = slot_of[label[o]]
        if s < 0 or missing[s] <= 0:
            continue
        d = slice_gap(slice_samples, valid_samples, c, centre, 2 * s + 1) / wp.max(longest[s], 1.0e-30)
        if d < best or (d == best and s < best_s):
            best = d
            best_s = s
    if best_s < 0:
        return
    offer_slot[c] = best_s
    keys[c] = (wp.int64(d_clump) << wp.int64(32)) | quantize_cost(best)


@wp.kernel
def spare_offers(
    keys: wp.array(dtype=wp.int64),
    order: wp.array(dtype=wp.int32),
    count: int,
    start: wp.array(dtype=wp.int32),
    size: wp.array(dtype=wp.int32),
    min_size: int,
    offer_slot: wp.array(dtype=wp.int32),
    # outputs
    slot_keys: wp.array(dtype=wp.int64),
    slot_order: wp.array(dtype=wp.int32),
):
    """Offers a giving clump can spare (its nearest ``size - min_size``), keyed by slot then distance."""
    i = wp.tid()
    slot_keys[i] = NO_KEY
    slot_order[i] = -1
    if i >= count or keys[i] == NO_KEY:
        return
    d_clump = int(keys[i] >> wp.int64(32))
    c = order[i]
    slot_order[i] = c
    if i - start[d_clump] < size[d_clump] - min_size:
        slot_keys[i] = (wp.int64(offer_slot[c]) << wp.int64(32)) | (keys[i] & wp.int64(4294967295))


@wp.kernel
def take_offers(
    keys: wp.array(dtype=wp.int64),
    order: wp.array(dtype=wp.int32),
    count: int,
    start: wp.array(dtype=wp.int32),
    missing: wp.array(dtype=wp.int32),
    first_new: int,
    # outputs
    label: wp.array(dtype=wp.int32),
):
    """Each short new clump takes the nearest offers it still needs."""
    i = wp.tid()
    if i >= count or keys[i] == NO_KEY:
        return
    s = int(keys[i] >> wp.int64(32))
    if i - start[s] < missing[s]:
        label[order[i]] = first_new + s


@wp.kernel
def shortfall(size: wp.array(dtype=wp.int32), first_new: int, min_size: int, chosen: wp.array(dtype=wp.int32),
              missing: wp.array(dtype=wp.int32), counts: wp.array(dtype=wp.int32)):
    """Members each new clump still needs; ``counts[0]`` counts the short ones."""
    s = wp.tid()
    missing[s] = 0
    if chosen[s] != 0:
        missing[s] = wp.max(0, min_size - size[first_new + s])
    if missing[s] > 0:
        wp.atomic_add(counts, 0, 1)


@wp.kernel
def undo_short(label: wp.array(dtype=wp.int32), keys: wp.array(dtype=wp.int64), missing: wp.array(dtype=wp.int32),
               first_new: int):
    """A new clump left short of the minimum goes back into the clump it was cut from."""
    c = wp.tid()
    s = label[c] - first_new
    if s >= 0 and missing[s] > 0:
        label[c] = key_edge(keys[s])


@wp.kernel
def split_gain_sums(
    label: wp.array(dtype=wp.int32),
    slot: wp.array(dtype=wp.int32),
    slice_samples: wp.array2d(dtype=wp.vec3),
    valid_samples: wp.array(dtype=wp.int32),
    mean: wp.array2d(dtype=wp.vec3),
    centre: wp.array2d(dtype=wp.vec3),
    half: wp.array(dtype=wp.int32),
    longest: wp.array(dtype=wp.float32),
    inv_quantum: float,
    # outputs
    gain: wp.array(dtype=wp.int64),
):
    """Per clump that could be cut: how much nearer its members lie to their half's centre than to
    the clump's mean (relative to the longest member), summed in fixed point."""
    c = wp.tid()
    s = slot[label[c]]
    if s < 0:
        return
    scale = wp.max(longest[s], 1.0e-30)
    before = slice_gap(slice_samples, valid_samples, c, mean, s) / scale
    after = slice_gap(slice_samples, valid_samples, c, centre, 2 * s + half[c]) / scale
    wp.atomic_add(gain, s, to_fixed(wp.clamp(before - after, -1.0e3, 1.0e3), inv_quantum))


@wp.kernel
def split_choice_keys(gain: wp.array(dtype=wp.int64), inv_quantum: float, keys: wp.array(dtype=wp.int64),
                      values: wp.array(dtype=wp.int32)):
    """Candidates ordered by their cut's gain, largest first, ties to the lower slot."""
    s = wp.tid()
    g = float(wp.float64(gain[s]) / wp.float64(inv_quantum))
    q = wp.max(quantize_cost(wp.max(g, 0.0)), wp.int64(0))
    keys[s] = ((wp.int64(2147483647) - q) << wp.int64(32)) | wp.int64(s)
    values[s] = s


@wp.kernel
def keep_chosen(choice_keys: wp.array(dtype=wp.int64), take: int, chosen: wp.array(dtype=wp.int32)):
    """The first ``take`` candidates by gain are cut; ``chosen`` per slot."""
    i = wp.tid()
    s = key_edge(choice_keys[i])
    chosen[s] = 0
    if i < take:
        chosen[s] = 1


@wp.kernel
def drop_unchosen(keys: wp.array(dtype=wp.int64), chosen: wp.array(dtype=wp.int32), slot: wp.array(dtype=wp.int32)):
    s = wp.tid()
    if chosen[s] == 0:
        slot[key_edge(keys[s])] = -1


@wp.kernel
def copy_mean(centre: wp.array2d(dtype=wp.vec3), mean: wp.array2d(dtype=wp.vec3)):
    s, j = wp.tid()
    mean[s, j] = centre[2 * s, j]
