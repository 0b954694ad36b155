"""Trajectory distance between neighbouring curves."""

import warp as wp

wp.set_module_options({"enable_backward": False})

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
def mean_distance_to_polyline(
    samples: wp.array2d(dtype=wp.vec3), from_curve: int, to_curve: int, first_sample: int, window: int
) -> float:
    """Mean over ``from_curve``'s samples ``first_sample..S-1`` of the distance to ``to_curve``'s sampled polyline.

    ``window`` > 0 limits the search to segments within ``window`` of the
    sample's own index (both curves are sampled at the same arc fractions);
    0 searches every segment.
    """
    sample_count = samples.shape[1]
    total = float(0.0)
    for j in range(first_sample, sample_count):
        p = samples[from_curve, j]
        lo = int(0)
        hi = sample_count - 1
        if window > 0:
            lo = wp.max(0, j - window)
            hi = wp.min(sample_count - 1, j + window)
        best = float(INFINITE_DISTANCE)
        if lo == hi:
            best = wp.length_sq(p - samples[to_curve, lo])
        for s in range(lo, hi):
            best = wp.min(best, point_segment_dist2(p, samples[to_curve, s], samples[to_curve, s + 1]))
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
) -> float:
    """Symmetric distance: the smaller of the two directed means, over the longer curve's length.

    Taking the smaller direction lets a member cut short join its clump: all
    of its samples lie near the long curves even though their tips do not lie
    near it. Dividing by the longer length makes the measure scale-free.
    """
    d_ab = mean_distance_to_polyline(samples, a, b, first_sample, window)
    d_ba = mean_distance_to_polyline(samples, b, a, first_sample, window)
    d = wp.min(d_ab, d_ba)
    denom = wp.max(curve_length[a], curve_length[b])
    if denom > 0.0:
        return d / denom
    if d == 0.0:
        return 0.0
    return INFINITE_DISTANCE


@wp.kernel
def pair_distances(
    samples: wp.array2d(dtype=wp.vec3),
    curve_length: wp.array(dtype=wp.float32),
    neighbour_index: wp.array2d(dtype=wp.int32),
    first_sample: int,
    window: int,
    # outputs
    pair_distance: wp.array2d(dtype=wp.float32),
):
    """Relative trajectory distance for every (curve, neighbour) pair; infinite for padding."""
    c, k = wp.tid()
    n = neighbour_index[c, k]
    if n < 0:
        pair_distance[c, k] = INFINITE_DISTANCE
        return
    pair_distance[c, k] = relative_trajectory_distance(samples, curve_length, c, n, first_sample, window)
