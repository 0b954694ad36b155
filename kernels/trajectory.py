"""Trajectory distance between neighbouring curves."""

import warp as wp

# no fused multiply-add: CUDA would fuse where the CPU does not, and the two must agree to the bit
wp.set_module_options({"enable_backward": False, "fuse_fp": False})

INFINITE_DISTANCE = wp.constant(3.0e38)


@wp.func
def point_segment_dist2(p: wp.vec3, a: wp.vec3, b: wp.vec3) -> float:
    ab = b - a
    denom = wp.dot(ab, ab)
    u = float(0.0)
    if denom > 0.0:
        u = wp.clamp(wp.dot(p - a, ab) / denom, 0.0, 1.0)
    return wp.length_sq(p - (a + u * ab))


@wp.func
def window_bounds(j: int, ratio: float, window: int, last_segment: int):
    """Segments ``lo..hi`` to search for sample ``j``: with ``window`` > 0, those within ``window``
    of the segment at the same arc length from the root (``j * ratio``, ``ratio`` being this
    curve's length over the other's); with 0, all."""
    lo = int(0)
    hi = last_segment
    if window > 0:
        centre = int(wp.min(float(j) * ratio, float(last_segment)))
        lo = wp.max(0, centre - window)
        hi = wp.min(last_segment, centre + window)
    return lo, hi


@wp.func
def length_ratio(length_a: float, length_b: float) -> float:
    if length_b > 0.0:
        return length_a / length_b
    return 1.0


@wp.func
def mean_distance_to_polyline(
    points: wp.array2d(dtype=wp.vec3),
    row: int,
    polylines: wp.array2d(dtype=wp.vec3),
    k: int,
    ratio: float,
    first_sample: int,
    window: int,
    limit: float,
) -> float:
    """Mean over ``points[row, first_sample:]`` of the distance to the polyline ``polylines[k]``.

    ``window`` and ``ratio`` as in :func:`window_bounds` (curves that travel
    together are nearest at the same arc length). The walk stops once the
    mean can no longer fall under ``limit`` (an absolute distance), returning
    a value at or above it.
    """
    sample_count = points.shape[1]
    last_segment = polylines.shape[1] - 2
    total = float(0.0)
    budget = limit * float(sample_count - first_sample)
    for j in range(first_sample, sample_count):
        if total >= budget:
            break
        p = points[row, j]
        lo, hi = window_bounds(j, ratio, window, last_segment)
        best = float(INFINITE_DISTANCE)
        for s in range(lo, hi + 1):
            best = wp.min(best, point_segment_dist2(p, polylines[k, s], polylines[k, s + 1]))
        total += wp.sqrt(best)
    return total / float(sample_count - first_sample)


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
