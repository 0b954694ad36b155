"""Chaining guard: splits over-spread clumps around seed curves (a parallel greedy cover).

A curve is a seed when no undecided curve linked to it has a higher priority;
a curve linked to a seed is covered and joins its nearest linked seed.
Priorities are integers (link count, then a hash of the index), so the cover
is the same on every device and in every thread order.
"""

import warp as wp

# no fused multiply-add: CUDA would fuse where the CPU does not, and the two must agree to the bit
wp.set_module_options({"enable_backward": False, "fuse_fp": False})

UNDECIDED = wp.constant(0)
SEED = wp.constant(1)
COVERED = wp.constant(2)
UNTOUCHED = wp.constant(3)


@wp.func
def index_hash(i: int) -> wp.int64:
    x = wp.uint32(i)
    x = x ^ (x >> wp.uint32(16))
    x = x * wp.uint32(0x5BD1E995)
    x = x ^ (x >> wp.uint32(15))
    x = x * wp.uint32(0x27D4EB2F)
    x = x ^ (x >> wp.uint32(16))
    return wp.int64(x)


@wp.func
def is_link(
    c: int,
    k: int,
    neighbour_index: wp.array2d(dtype=wp.int32),
    pair_distance: wp.array2d(dtype=wp.float32),
    label: wp.array(dtype=wp.int32),
    radius: float,
) -> bool:
    n = neighbour_index[c, k]
    if n < 0:
        return False
    return pair_distance[c, k] < radius and label[n] == label[c]


@wp.kernel
def prepare_split(
    label: wp.array(dtype=wp.int32),
    clump_spread: wp.array(dtype=wp.float32),
    max_spread: float,
    neighbour_index: wp.array2d(dtype=wp.int32),
    pair_distance: wp.array2d(dtype=wp.float32),
    radius: float,
    # outputs
    state: wp.array(dtype=wp.int32),
    priority: wp.array(dtype=wp.int64),
    split_count: wp.array(dtype=wp.int32),
):
    c = wp.tid()
    if not (clump_spread[label[c]] > max_spread):
        state[c] = UNTOUCHED
        priority[c] = wp.int64(0)
        return
    state[c] = UNDECIDED
    wp.atomic_add(split_count, 0, 1)
    links = int(0)
    for k in range(neighbour_index.shape[1]):
        if is_link(c, k, neighbour_index, pair_distance, label, radius):
            links += 1
    priority[c] = wp.int64(links) * wp.int64(4294967296) + index_hash(c)


@wp.kernel
def seed_round(
    label: wp.array(dtype=wp.int32),
    neighbour_index: wp.array2d(dtype=wp.int32),
    pair_distance: wp.array2d(dtype=wp.float32),
    radius: float,
    priority: wp.array(dtype=wp.int64),
    state_in: wp.array(dtype=wp.int32),
    force_seeds: int,
    # outputs
    state_out: wp.array(dtype=wp.int32),
    undecided: wp.array(dtype=wp.int32),
):
    c = wp.tid()
    s = state_in[c]
    state_out[c] = s
    if s != UNDECIDED:
        return
    for k in range(neighbour_index.shape[1]):
        if is_link(c, k, neighbour_index, pair_distance, label, radius):
            if state_in[neighbour_index[c, k]] == SEED:
                state_out[c] = COVERED
                return
    if force_seeds == 0:
        for k in range(neighbour_index.shape[1]):
            if is_link(c, k, neighbour_index, pair_distance, label, radius):
                n = neighbour_index[c, k]
                if state_in[n] == UNDECIDED and priority[n] > priority[c]:
                    undecided[0] = 1
                    return
    state_out[c] = SEED


@wp.kernel
def join_nearest_seed(
    label: wp.array(dtype=wp.int32),
    representative: wp.array(dtype=wp.int32),
    neighbour_index: wp.array2d(dtype=wp.int32),
    pair_distance: wp.array2d(dtype=wp.float32),
    radius: float,
    state: wp.array(dtype=wp.int32),
    # outputs
    new_label: wp.array(dtype=wp.int32),
):
    """New labels are curve indices: a seed's own, or an untouched clump's smallest member."""
    c = wp.tid()
    s = state[c]
    if s == UNTOUCHED:
        new_label[c] = representative[label[c]]
        return
    if s == SEED:
        new_label[c] = c
        return
    best = float(3.4e38)
    best_seed = int(c)
    for k in range(neighbour_index.shape[1]):
        if is_link(c, k, neighbour_index, pair_distance, label, radius):
            n = neighbour_index[c, k]
            if state[n] == SEED:
                d = pair_distance[c, k]
                if d < best or (d == best and n < best_seed):
                    best = d
                    best_seed = n
    new_label[c] = best_seed


@wp.kernel
def mark_touched(state: wp.array(dtype=wp.int32), dirty: wp.array(dtype=wp.int32)):
    """Curves whose clump was split this round (the others keep their clump and its spread)."""
    c = wp.tid()
    dirty[c] = wp.where(state[c] != UNTOUCHED, 1, 0)
