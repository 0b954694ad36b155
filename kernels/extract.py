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
