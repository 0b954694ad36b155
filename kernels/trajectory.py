"""Trajectory distance helpers shared by the link, agglomerate and centroid kernels: point to
segment, the arc-length search window, the mean distance of a curve's samples to a polyline."""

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
