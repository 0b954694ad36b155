"""Guide generation: slice each clump along its direction, average member points per bin, smooth."""

import warp as wp

from .fixedpoint import from_fixed, to_fixed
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
    wp.atomic_max(clump_extent, k, t)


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


@wp.func
def bin_value(bin_sum: wp.array3d(dtype=wp.int64), bin_count: wp.array2d(dtype=wp.int32), k: int, b: int, inv_quantum: float) -> wp.vec3:
    n = bin_count[k, b]
    return wp.vec3(
        from_fixed(bin_sum[k, b, 0], n, inv_quantum),
        from_fixed(bin_sum[k, b, 1], n, inv_quantum),
        from_fixed(bin_sum[k, b, 2], n, inv_quantum),
    )


@wp.kernel
def finish_bins(
    bin_sum: wp.array3d(dtype=wp.int64),
    bin_attribute_sum: wp.array3d(dtype=wp.int64),
    bin_count: wp.array2d(dtype=wp.int32),
    attribute_inv_quantum: wp.array(dtype=wp.float32),
    inv_quantum: float,
    smoothing_iterations: int,
    smoothing_strength: float,
    # outputs
    guide_points: wp.array2d(dtype=wp.vec3),
    guide_attributes: wp.array3d(dtype=wp.float32),
):
    """Bin means; an empty bin takes the linear blend of the nearest filled bins on either side
    (or the nearest one at an end). Then Laplacian smoothing, the first and last points held."""
    k = wp.tid()
    bins = bin_count.shape[1]
    attribute_count = guide_attributes.shape[2]
    for b in range(bins):
        if bin_count[k, b] > 0:
            guide_points[k, b] = bin_value(bin_sum, bin_count, k, b, inv_quantum)
            for a in range(attribute_count):
                guide_attributes[k, b, a] = from_fixed(bin_attribute_sum[k, b, a], bin_count[k, b], attribute_inv_quantum[a])
            continue
        lo = b - 1
        while lo >= 0 and bin_count[k, lo] == 0:
            lo -= 1
        hi = b + 1
        while hi < bins and bin_count[k, hi] == 0:
            hi += 1
        a_idx = wp.where(lo >= 0, lo, hi)
        b_idx = wp.where(hi < bins, hi, lo)
        w = float(0.0)
        if a_idx != b_idx:
            w = float(b - a_idx) / float(b_idx - a_idx)
        guide_points[k, b] = wp.lerp(
            bin_value(bin_sum, bin_count, k, a_idx, inv_quantum), bin_value(bin_sum, bin_count, k, b_idx, inv_quantum), w
        )
        for a in range(attribute_count):
            va = from_fixed(bin_attribute_sum[k, a_idx, a], bin_count[k, a_idx], attribute_inv_quantum[a])
            vb = from_fixed(bin_attribute_sum[k, b_idx, a], bin_count[k, b_idx], attribute_inv_quantum[a])
            guide_attributes[k, b, a] = va + (vb - va) * w
    for _it in range(smoothing_iterations):
        previous = guide_points[k, 0]
        for b in range(1, bins - 1):
            current = guide_points[k, b]
            target = 0.5 * (previous + guide_points[k, b + 1])
            guide_points[k, b] = current + smoothing_strength * (target - current)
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
