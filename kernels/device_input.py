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
def sum_and_max_partials(
    values: wp.array(dtype=wp.float32),
    stride: int,
    # outputs
    partial_sum: wp.array(dtype=wp.float64),
    partial_max: wp.array(dtype=wp.float32),
):
    """Thread ``t`` sums (in float64) and takes the largest of ``values[t::stride]``, in index
    order, so the partials are the same on every run and every device."""
    t = wp.tid()
    total = wp.float64(0.0)
    largest = values[t]
    i = t
    while i < values.shape[0]:
        total += wp.float64(values[i])
        largest = wp.max(largest, values[i])
        i += stride
    partial_sum[t] = total
    partial_max[t] = largest
