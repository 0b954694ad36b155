"""Link stage: relative trajectory distance of every (curve, root neighbour) pair, and union-find
over the pairs closer than the threshold (hooking and path compression as data-parallel passes).

Every union-find decision is made on integers, so the components do not depend on thread order.
"""

import warp as wp

from .trajectory import INFINITE_DISTANCE, length_ratio, mean_distance_to_polyline

# no fused multiply-add: CUDA would fuse where the CPU does not, and the two must agree to the bit
wp.set_module_options({"enable_backward": False, "fuse_fp": False})


@wp.func
def relative_trajectory_distance(
    samples: wp.array2d(dtype=wp.vec3),
    curve_length: wp.array(dtype=wp.float32),
    a: int,
    b: int,
    first_sample: int,
    window: int,
    cutoff: float,
) -> float:
    """Symmetric distance: the smaller of the two directed means, over the longer curve's length.

    Taking the smaller direction lets a member cut short join its clump: all
    of its samples lie near the long curves even though their tips do not lie
    near it. Dividing by the longer length makes the measure scale-free.
    Distances at or above ``cutoff`` are only known to be there: the
    search stops early, and a value at or above ``cutoff`` is returned.
    """
    denom = wp.max(curve_length[a], curve_length[b])
    limit = float(INFINITE_DISTANCE)
    if cutoff < 1.0e30 and denom > 0.0:
        limit = cutoff * denom
    ratio = length_ratio(curve_length[a], curve_length[b])
    d_ab = mean_distance_to_polyline(samples, a, samples, b, ratio, first_sample, window, limit)
    d_ba = mean_distance_to_polyline(samples, b, samples, a, length_ratio(curve_length[b], curve_length[a]),
                                     first_sample, window, wp.min(limit, d_ab))
    d = wp.min(d_ab, d_ba)
    if denom > 0.0:
        return d / denom
    if d == 0.0:
        return 0.0
    return INFINITE_DISTANCE


@wp.func
def position_in_row(neighbour_index: wp.array2d(dtype=wp.int32), row: int, value: int) -> int:
    for k in range(neighbour_index.shape[1]):
        if neighbour_index[row, k] == value:
            return k
    return -1


@wp.kernel
def pair_distances(
    samples: wp.array2d(dtype=wp.vec3),
    curve_length: wp.array(dtype=wp.float32),
    neighbour_index: wp.array2d(dtype=wp.int32),
    first_sample: int,
    window: int,
    cutoff: float,
    # outputs
    pair_distance: wp.array2d(dtype=wp.float32),
):
    """Relative trajectory distance for every (curve, neighbour) pair; infinite for padding;
    exact under ``cutoff``, a value at or above it otherwise.

    The measure is symmetric, so a pair listed both ways is computed once, by the lower curve
    index; :func:`copy_mirrored_distances` fills in the other side.
    """
    c, k = wp.tid()
    n = neighbour_index[c, k]
    if n < 0:
        pair_distance[c, k] = INFINITE_DISTANCE
        return
    if n < c and position_in_row(neighbour_index, n, c) >= 0:
        return
    pair_distance[c, k] = relative_trajectory_distance(samples, curve_length, c, n, first_sample, window, cutoff)


@wp.kernel
def copy_mirrored_distances(
    neighbour_index: wp.array2d(dtype=wp.int32),
    # outputs
    pair_distance: wp.array2d(dtype=wp.float32),
):
    c, k = wp.tid()
    n = neighbour_index[c, k]
    if n < 0 or n > c:
        return
    mirror = position_in_row(neighbour_index, n, c)
    if mirror >= 0:
        pair_distance[c, k] = pair_distance[n, mirror]


@wp.func
def find_root(parent: wp.array(dtype=wp.int32), i: int) -> int:
    # parent[i] <= i always holds, so the walk ends
    while parent[i] != i:
        i = parent[i]
    return i


@wp.kernel
def hook_edges(
    neighbour_index: wp.array2d(dtype=wp.int32),
    pair_distance: wp.array2d(dtype=wp.float32),
    threshold: float,
    # outputs
    parent: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
):
    """Links the roots of both ends of every edge under ``threshold``, the larger root under the smaller."""
    c, k = wp.tid()
    n = neighbour_index[c, k]
    if n < 0 or not (pair_distance[c, k] < threshold):
        return
    rc = find_root(parent, c)
    rn = find_root(parent, n)
    if rc == rn:
        return
    wp.atomic_min(parent, wp.max(rc, rn), wp.min(rc, rn))
    changed[0] = 1


@wp.kernel
def compress_paths(parent: wp.array(dtype=wp.int32)):
    i = wp.tid()
    parent[i] = find_root(parent, i)
