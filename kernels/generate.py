"""Generate stage: guides made per clump: bin each clump by arc length (or by planes along its
direction), average positions and attributes per bin, smooth."""

import warp as wp

from .fixedpoint import add_slice_position, from_fixed, square_from_fixed, squared_length_to_fixed, to_fixed
from .reduce import keep_max_float
from .resample import local_point

# no fused multiply-add: CUDA would fuse where the CPU does not, and the two must agree to the bit
wp.set_module_options({"enable_backward": False, "fuse_fp": False})


@wp.kernel
def clump_axes(
    centroid: wp.array2d(dtype=wp.vec3),
    # outputs
    axis_origin: wp.array(dtype=wp.vec3),
    axis_direction: wp.array(dtype=wp.vec3),
):
    """A clump's overall direction: from its root centroid to its tip centroid."""
    k = wp.tid()
    last = centroid.shape[1] - 1
    origin = centroid[k, 0]
    d = centroid[k, last] - origin
    if wp.length(d) <= 0.0:
        d = wp.vec3(0.0, 0.0, 1.0)
    axis_origin[k] = origin
    axis_direction[k] = wp.normalize(d)


@wp.kernel
def project_points(
    points: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    point_curve: wp.array(dtype=wp.int32),
    label: wp.array(dtype=wp.int32),
    axis_origin: wp.array(dtype=wp.vec3),
    axis_direction: wp.array(dtype=wp.vec3),
    # outputs
    projection: wp.array(dtype=wp.float32),
    clump_extent: wp.array(dtype=wp.float32),
):
    i = wp.tid()
    k = label[point_curve[i]]
    t = wp.max(wp.dot(local_point(points, i, origin) - axis_origin[k], axis_direction[k]), 0.0)
    projection[i] = t
    keep_max_float(clump_extent, k, t)


@wp.kernel
def accumulate_bins(
    points: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    point_curve: wp.array(dtype=wp.int32),
    label: wp.array(dtype=wp.int32),
    projection: wp.array(dtype=wp.float32),
    clump_extent: wp.array(dtype=wp.float32),
    attributes: wp.array2d(dtype=wp.float32),
    attribute_inv_quantum: wp.array(dtype=wp.float32),
    inv_quantum: float,
    # outputs
    bin_sum: wp.array3d(dtype=wp.int64),
    bin_attribute_sum: wp.array3d(dtype=wp.int64),
    bin_count: wp.array2d(dtype=wp.int32),
    point_bin: wp.array(dtype=wp.int32),
):
    """Each member point adds its position and its float attributes to the bin its projection on
    the clump direction falls in (bins split ``[0, extent]`` evenly); ``point_bin`` records the
    bin, so the host can take per-bin modes of the attributes that have no mean."""
    i = wp.tid()
    k = label[point_curve[i]]
    bins = bin_count.shape[1]
    b = int(0)
    if clump_extent[k] > 0.0:
        b = wp.clamp(int(projection[i] / clump_extent[k] * float(bins)), 0, bins - 1)
    point_bin[i] = b
    p = local_point(points, i, origin)
    wp.atomic_add(bin_sum, k, b, 0, to_fixed(p[0], inv_quantum))
    wp.atomic_add(bin_sum, k, b, 1, to_fixed(p[1], inv_quantum))
    wp.atomic_add(bin_sum, k, b, 2, to_fixed(p[2], inv_quantum))
    for a in range(attributes.shape[1]):
        wp.atomic_add(bin_attribute_sum, k, b, a, to_fixed(attributes[i, a], attribute_inv_quantum[a]))
    wp.atomic_add(bin_count, k, b, 1)


@wp.kernel
def accumulate_arc_bins(
    points: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    curve_offsets: wp.array(dtype=wp.int32),
    curve_order: wp.array(dtype=wp.int32),
    label: wp.array(dtype=wp.int32),
    clump_length: wp.array(dtype=wp.float32),
    attributes: wp.array2d(dtype=wp.float32),
    attribute_inv_quantum: wp.array(dtype=wp.float32),
    # outputs
    bin_attribute_sum: wp.array3d(dtype=wp.int64),
    bin_count: wp.array2d(dtype=wp.int32),
    point_bin: wp.array(dtype=wp.int32),
):
    """Arc binning, one thread per curve (row ``c`` holds curve ``curve_order[c]``): each point
    goes to the bin of the guide point nearest its arc length from the root, guide point ``b``
    lying at ``b / (bins - 1)`` of the clump's longest curve, and adds its float attributes to
    that bin; ``point_bin`` records the bin for the per-bin modes taken on the host."""
    c = wp.tid()
    k = label[c]
    source = curve_order[c]
    start = curve_offsets[source]
    end = curve_offsets[source + 1]
    bins = bin_count.shape[1]
    spacing = clump_length[k] / float(bins - 1)
    arc = float(0.0)
    for i in range(start, end):
        if i > start:
            arc += wp.length(local_point(points, i, origin) - local_point(points, i - 1, origin))
        b = int(0)
        if spacing > 0.0:
            b = wp.clamp(int(arc / spacing + 0.5), 0, bins - 1)
        point_bin[i] = b
        for a in range(attributes.shape[1]):
            wp.atomic_add(bin_attribute_sum, k, b, a, to_fixed(attributes[i, a], attribute_inv_quantum[a]))
        wp.atomic_add(bin_count, k, b, 1)


@wp.func
def bin_value(bin_sum: wp.array3d(dtype=wp.int64), bin_count: wp.array2d(dtype=wp.int32), k: int, b: int,
              inv_quantum: float) -> wp.vec3:
    n = bin_count[k, b]
    return wp.vec3(
        from_fixed(bin_sum[k, b, 0], n, inv_quantum),
        from_fixed(bin_sum[k, b, 1], n, inv_quantum),
        from_fixed(bin_sum[k, b, 2], n, inv_quantum),
    )


@wp.func
def filled_above(bin_count: wp.array2d(dtype=wp.int32), k: int, b: int) -> int:
    """The nearest filled bin above ``b`` (or -1 when there is none)."""
    bins = bin_count.shape[1]
    hi = b + 1
    while hi < bins and bin_count[k, hi] == 0:
        hi += 1
    if hi < bins:
        return hi
    return -1


@wp.func
def filled_below(bin_count: wp.array2d(dtype=wp.int32), k: int, b: int) -> int:
    """The nearest filled bin below ``b`` (or above it when there is none below)."""
    lo = b - 1
    while lo >= 0 and bin_count[k, lo] == 0:
        lo -= 1
    if lo >= 0:
        return lo
    return filled_above(bin_count, k, b)


@wp.func
def blend_weight(low: int, high: int, b: int) -> float:
    if low != high:
        return float(b - low) / float(high - low)
    return 0.0


@wp.kernel
def finish_position_bins(
    bin_sum: wp.array3d(dtype=wp.int64),
    bin_count: wp.array2d(dtype=wp.int32),
    inv_quantum: float,
    # outputs
    guide_points: wp.array2d(dtype=wp.vec3),
):
    """Planes binning: bin means; an empty bin takes the linear blend of the nearest filled bins on
    either side (or the nearest one at an end)."""
    k = wp.tid()
    for b in range(bin_count.shape[1]):
        if bin_count[k, b] > 0:
            guide_points[k, b] = bin_value(bin_sum, bin_count, k, b, inv_quantum)
            continue
        low = filled_below(bin_count, k, b)
        high = filled_above(bin_count, k, b)
        if high < 0:
            high = low
        if low < 0:
            guide_points[k, b] = wp.vec3(0.0, 0.0, 0.0)
            continue
        guide_points[k, b] = wp.lerp(bin_value(bin_sum, bin_count, k, low, inv_quantum),
                                     bin_value(bin_sum, bin_count, k, high, inv_quantum), blend_weight(low, high, b))


@wp.kernel
def finish_attribute_bins(
    bin_attribute_sum: wp.array3d(dtype=wp.int64),
    bin_count: wp.array2d(dtype=wp.int32),
    attribute_inv_quantum: wp.array(dtype=wp.float32),
    # outputs
    guide_attributes: wp.array3d(dtype=wp.float32),
):
    """Per-bin attribute means; an empty bin (no member point falls in it) takes the linear blend
    of the nearest filled bins on either side (or the nearest one at an end); 0 if all are empty."""
    k = wp.tid()
    for b in range(bin_count.shape[1]):
        n = bin_count[k, b]
        if n > 0:
            for a in range(guide_attributes.shape[2]):
                guide_attributes[k, b, a] = from_fixed(bin_attribute_sum[k, b, a], n, attribute_inv_quantum[a])
            continue
        low = filled_below(bin_count, k, b)
        high = filled_above(bin_count, k, b)
        if high < 0:
            high = low
        for a in range(guide_attributes.shape[2]):
            if low < 0:
                guide_attributes[k, b, a] = 0.0
                continue
            va = from_fixed(bin_attribute_sum[k, low, a], bin_count[k, low], attribute_inv_quantum[a])
            vb = from_fixed(bin_attribute_sum[k, high, a], bin_count[k, high], attribute_inv_quantum[a])
            guide_attributes[k, b, a] = va + (vb - va) * blend_weight(low, high, b)


@wp.kernel
def accumulate_slice_steps(
    label: wp.array(dtype=wp.int32),
    slice_samples: wp.array2d(dtype=wp.vec3),
    valid_samples: wp.array(dtype=wp.int32),
    inv_quantum: float,
    # outputs
    step_sum: wp.array3d(dtype=wp.int64),
    step_hits: wp.array2d(dtype=wp.int32),
):
    """Sum over the members reaching each (clump, slice j > 0) of their step from slice j - 1, in
    order-independent fixed point."""
    c, j = wp.tid()
    if j == 0 or j >= valid_samples[c]:
        return
    add_slice_position(step_sum, step_hits, label[c], j, slice_samples[c, j] - slice_samples[c, j - 1], inv_quantum)


@wp.kernel
def integrate_slice_steps(
    centroid: wp.array2d(dtype=wp.vec3),
    step_sum: wp.array3d(dtype=wp.int64),
    step_hits: wp.array2d(dtype=wp.int32),
    inv_quantum: float,
    pull: float,
    # outputs
    path: wp.array2d(dtype=wp.vec3),
):
    """A clump's guide path: the centroid of the members reaching each slice, reached from the
    previous point by the members' mean step there and a pull towards that centroid of at most
    ``pull`` times the step. Where the members that reach a slice are those of the slice before
    (or the centroid lies within the pull), the path is the centroid itself; where shorter members
    end and the centroid of the rest jumps (to one side, or behind when they bend away), the path
    goes on the way they go and closes in on them over the next slices instead."""
    k = wp.tid()
    p = centroid[k, 0]
    path[k, 0] = p
    for j in range(1, centroid.shape[1]):
        n = step_hits[k, j]
        target = centroid[k, j]
        if n > 0:
            step = wp.vec3(from_fixed(step_sum[k, j, 0], n, inv_quantum), from_fixed(step_sum[k, j, 1], n, inv_quantum),
                           from_fixed(step_sum[k, j, 2], n, inv_quantum))
            q = p + step
            gap = target - q
            limit = pull * wp.length(step)
            if wp.length(gap) <= limit:
                p = target
            else:
                p = q + gap * (limit / wp.length(gap))
        else:
            p = target
        path[k, j] = p


@wp.kernel
def accumulate_slice_spread(
    label: wp.array(dtype=wp.int32),
    slice_samples: wp.array2d(dtype=wp.vec3),
    valid_samples: wp.array(dtype=wp.int32),
    centroid: wp.array2d(dtype=wp.vec3),
    root_inv_quantum_sq: float,
    # outputs
    spread_sum: wp.array2d(dtype=wp.int64),
):
    """Sum over the members reaching each (clump, slice) of their squared distance to the centroid
    there, in order-independent fixed point."""
    c, j = wp.tid()
    if j >= valid_samples[c]:
        return
    k = label[c]
    d = slice_samples[c, j] - centroid[k, j]
    wp.atomic_add(spread_sum, k, j, squared_length_to_fixed(d, root_inv_quantum_sq))


@wp.kernel
def accumulate_bin_spread(
    points: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    point_curve: wp.array(dtype=wp.int32),
    label: wp.array(dtype=wp.int32),
    point_bin: wp.array(dtype=wp.int32),
    guide_points: wp.array2d(dtype=wp.vec3),
    root_inv_quantum_sq: float,
    # outputs
    spread_sum: wp.array2d(dtype=wp.int64),
):
    """Planes binning: sum over each (clump, bin)'s member points of their squared distance to the
    bin's mean, in order-independent fixed point."""
    i = wp.tid()
    k = label[point_curve[i]]
    b = point_bin[i]
    d = local_point(points, i, origin) - guide_points[k, b]
    wp.atomic_add(spread_sum, k, b, squared_length_to_fixed(d, root_inv_quantum_sq))


@wp.kernel
def centroid_uncertainty(
    spread_sum: wp.array2d(dtype=wp.int64),
    slice_count: wp.array2d(dtype=wp.int32),
    root_inv_quantum_sq: float,
    # outputs
    bound: wp.array2d(dtype=wp.float32),
):
    """Standard error of each centroid point along any one direction, ``sqrt(sum d^2 / 3) / n``
    (the members' RMS spread per axis over the square root of their count): the typical distance
    noise has moved the mean along the direction smoothing moves it."""
    k, j = wp.tid()
    n = slice_count[k, j]
    value = float(0.0)
    if n > 0:
        value = wp.sqrt(wp.max(square_from_fixed(spread_sum[k, j], 3, root_inv_quantum_sq), 0.0)) / float(n)
    bound[k, j] = value


@wp.kernel
def smooth_guides(
    anchor: wp.array2d(dtype=wp.vec3),
    bound: wp.array2d(dtype=wp.float32),
    smoothing_iterations: int,
    smoothing_strength: float,
    # outputs
    guide_points: wp.array2d(dtype=wp.vec3),
):
    """Laplacian smoothing of every guide in place, the first and last points held. With a
    non-empty ``bound``, no point moves further than ``bound[k, b]`` from ``anchor[k, b]`` (its
    place before smoothing): smoothing then removes noise of that size, not the clump's shape."""
    k = wp.tid()
    bins = guide_points.shape[1]
    bounded = bound.shape[0] > 0
    for _it in range(smoothing_iterations):
        previous = guide_points[k, 0]
        for b in range(1, bins - 1):
            current = guide_points[k, b]
            target = 0.5 * (previous + guide_points[k, b + 1])
            moved = current + smoothing_strength * (target - current)
            if bounded:
                offset = moved - anchor[k, b]
                reach = wp.length(offset)
                if reach > bound[k, b]:
                    moved = anchor[k, b] + offset * (bound[k, b] / reach)
            guide_points[k, b] = moved
            previous = current


@wp.kernel
def accumulate_curve_attributes(
    label: wp.array(dtype=wp.int32),
    attributes: wp.array2d(dtype=wp.float32),
    attribute_inv_quantum: wp.array(dtype=wp.float32),
    # outputs
    clump_sum: wp.array2d(dtype=wp.int64),
    clump_count: wp.array(dtype=wp.int32),
):
    c = wp.tid()
    k = label[c]
    for a in range(attributes.shape[1]):
        wp.atomic_add(clump_sum, k, a, to_fixed(attributes[c, a], attribute_inv_quantum[a]))
    wp.atomic_add(clump_count, k, 1)


@wp.kernel
def finish_curve_attributes(
    clump_sum: wp.array2d(dtype=wp.int64),
    clump_count: wp.array(dtype=wp.int32),
    attribute_inv_quantum: wp.array(dtype=wp.float32),
    # outputs
    clump_mean: wp.array2d(dtype=wp.float32),
):
    k, a = wp.tid()
    clump_mean[k, a] = from_fixed(clump_sum[k, a], wp.max(clump_count[k], 1), attribute_inv_quantum[a])
