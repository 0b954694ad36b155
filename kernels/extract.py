"""Results kept on the device (``extract_clumps(..., device_arrays=True)``): the guide flags and
the member-distance statistics, reduced on the device for a single read."""

import warp as wp

wp.set_module_options({"enable_backward": False, "fuse_fp": False})


@wp.kernel
def mark_curves(
    curves: wp.array(dtype=wp.int32),
    # outputs
    marked: wp.array(dtype=wp.bool),
):
    """``marked[curves[k]] = True`` (``marked`` zeroed before)."""
    k = wp.tid()
    marked[curves[k]] = True


@wp.kernel
def largest_value(
    values: wp.array(dtype=wp.float32),
    stride: int,
    # outputs
    largest: wp.array(dtype=wp.float32),
):
    """``largest[0]`` = the largest of ``values`` (zeroed before; max is exact in any order)."""
    t = wp.tid()
    local = values[t]
    i = t + stride
    while i < values.shape[0]:
        local = wp.max(local, values[i])
        i += stride
    wp.atomic_max(largest, 0, local)


@wp.kernel
def fixed_point_sum(
    values: wp.array(dtype=wp.float32),
    stride: int,
    largest: wp.array(dtype=wp.float32),
    # outputs
    total: wp.array(dtype=wp.int64),
):
    """``total[0]`` = the sum of non-negative ``values`` in 64-bit fixed point (zeroed before):
    the scale maps ``values.shape[0]`` times the largest to 2**62, so the sum cannot overflow,
    and integer addition gives the same total in any order."""
    t = wp.tid()
    scale = fixed_point_scale(largest[0], values.shape[0])
    local = wp.int64(0)
    i = t
    while i < values.shape[0]:
        local += wp.int64(wp.float64(values[i]) * scale)
        i += stride
    wp.atomic_add(total, 0, local)


@wp.func
def fixed_point_scale(largest: wp.float32, count: int) -> wp.float64:
    if largest > wp.float32(0.0):
        return wp.float64(4.611686018427387904e18) / (wp.float64(largest) * wp.float64(count))
    return wp.float64(1.0)


@wp.kernel
def finish_mean_and_max(
    total: wp.array(dtype=wp.int64),
    largest: wp.array(dtype=wp.float32),
    count: int,
    # outputs
    mean_and_max: wp.array(dtype=wp.float64),
):
    """``mean_and_max = (total / scale / count, largest)``, one thread, for a single read."""
    scale = fixed_point_scale(largest[0], count)
    mean_and_max[0] = wp.float64(total[0]) / scale / wp.float64(count)
    mean_and_max[1] = wp.float64(largest[0])


@wp.kernel
def regular_offsets(
    step: int,
    # outputs
    offsets: wp.array(dtype=wp.int32),
):
    """``offsets[k] = k * step``: the curve offsets of curves of ``step`` points each."""
    k = wp.tid()
    offsets[k] = k * step


# a member distance counts in its clump's sum up to this: a stray thousands of strands away still
# makes its clump loose, and the sums of every curve stay in range
LOOSE_SUM_CAP = wp.constant(1000.0)


@wp.kernel
def clump_distance_sums(
    label: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.float32),
    scale: wp.float64,
    # outputs
    sums: wp.array(dtype=wp.int64),
):
    """Each clump's sum of its members' ``values`` (capped at ``LOOSE_SUM_CAP``) in 64-bit fixed
    point (zeroed before; the same total in any order)."""
    c = wp.tid()
    value = wp.min(values[c], LOOSE_SUM_CAP)
    wp.atomic_add(sums, label[c], wp.int64(wp.float64(value) * scale))


@wp.kernel
def count_loose_clumps(
    sums: wp.array(dtype=wp.int64),
    sizes: wp.array(dtype=wp.int32),
    scale: wp.float64,
    level: wp.float64,
    # outputs
    loose: wp.array(dtype=wp.int64),
):
    """``loose`` = (clumps whose mean member value is over ``level``, their curves, the largest
    such mean in millionths), zeroed before; integer atomics, so the same on every run."""
    k = wp.tid()
    n = sizes[k]
    if n == 0:
        return
    mean = wp.float64(sums[k]) / scale / wp.float64(n)
    if mean > level:
        wp.atomic_add(loose, 0, wp.int64(1))
        wp.atomic_add(loose, 1, wp.int64(n))
        wp.atomic_max(loose, 2, wp.int64(mean * wp.float64(1.0e6)))
