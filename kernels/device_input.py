"""Checks of a groom handed over in device memory, and small gathers for results kept there.

The checks reduce on the device into a three-slot int64 summary (slots named below) with integer
atomics only, so they give the same answer in any thread order; the host reads its 24 bytes once.
Each thread of a check walks a grid stride (``stride`` = the launch size), so a million curves
make a few thousand atomics, not a million on one address.
"""

from typing import Any

import warp as wp

wp.set_module_options({"enable_backward": False, "fuse_fp": False})

# slots of the summary: the sum of the vertex counts (or the last offset), the first curve at
# fault (initialised to C), the first point with a non-finite coordinate (initialised to P)
SUMMARY_POINTS = wp.constant(0)
SUMMARY_BAD_CURVE = wp.constant(1)
SUMMARY_BAD_POINT = wp.constant(2)


@wp.kernel
def check_vertex_counts(
    counts: wp.array(dtype=Any),
    stride: int,
    # outputs
    summary: wp.array(dtype=wp.int64),
):
    """Adds every vertex count into ``summary[SUMMARY_POINTS]`` (int64, so no count can wrap it)
    and lowers ``summary[SUMMARY_BAD_CURVE]`` to the first curve with fewer than one vertex."""
    t = wp.tid()
    total = wp.int64(0)
    first_bad = wp.int64(counts.shape[0])
    c = t
    while c < counts.shape[0]:
        n = wp.int64(counts[c])
        total += n
        if n < wp.int64(1):
            first_bad = wp.min(first_bad, wp.int64(c))
        c += stride
    wp.atomic_add(summary, SUMMARY_POINTS, total)
    wp.atomic_min(summary, SUMMARY_BAD_CURVE, first_bad)


@wp.kernel
def check_curve_offsets(
    offsets: wp.array(dtype=Any),
    stride: int,
    # outputs
    summary: wp.array(dtype=wp.int64),
):
    """Writes the last offset into ``summary[SUMMARY_POINTS]`` and lowers
    ``summary[SUMMARY_BAD_CURVE]`` to the first curve ``c`` whose offsets do not rise by at least
    one (``offsets[c + 1] - offsets[c] < 1``), or to 0 when ``offsets[0]`` is not 0."""
    t = wp.tid()
    curves = offsets.shape[0] - 1
    first_bad = wp.int64(curves)
    if t == 0:
        summary[SUMMARY_POINTS] = wp.int64(offsets[curves])
        if wp.int64(offsets[0]) != wp.int64(0):
            first_bad = wp.int64(0)
    c = t
    while c < curves:
        if wp.int64(offsets[c + 1]) - wp.int64(offsets[c]) < wp.int64(1):
            first_bad = wp.min(first_bad, wp.int64(c))
        c += stride
    wp.atomic_min(summary, SUMMARY_BAD_CURVE, first_bad)


for _dtype in (wp.int32, wp.int64):
    wp.overload(check_vertex_counts, {"counts": wp.array(dtype=_dtype)})
    wp.overload(check_curve_offsets, {"offsets": wp.array(dtype=_dtype)})


@wp.kernel
def find_nonfinite_point(
    points: wp.array(dtype=wp.vec3),
    stride: int,
    # outputs
    summary: wp.array(dtype=wp.int64),
):
    """Lowers ``summary[SUMMARY_BAD_POINT]`` to the first point with a NaN or infinite coordinate."""
    t = wp.tid()
    first_bad = wp.int64(points.shape[0])
    i = t
    while i < points.shape[0]:
        p = points[i]
        if not (wp.isfinite(p[0]) and wp.isfinite(p[1]) and wp.isfinite(p[2])):
            first_bad = wp.min(first_bad, wp.int64(i))
        i += stride
    wp.atomic_min(summary, SUMMARY_BAD_POINT, first_bad)


@wp.kernel
def narrow_to_int32(
    values: wp.array(dtype=wp.int64),
    # outputs
    narrowed: wp.array(dtype=wp.int32),
):
    """int64 values already checked to fit, as int32."""
    i = wp.tid()
    narrowed[i] = wp.int32(values[i])


@wp.kernel
def curve_lengths_in_points(
    curve_offsets: wp.array(dtype=wp.int32),
    curves: wp.array(dtype=wp.int32),
    # outputs
    counts: wp.array(dtype=wp.int32),
):
    """Vertex count of each curve in ``curves`` (the guide curves, say)."""
    k = wp.tid()
    c = curves[k]
    counts[k] = curve_offsets[c + 1] - curve_offsets[c]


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
