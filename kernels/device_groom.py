"""Upload stage: the checks of a groom handed over in device memory, the bounds of the roots and
points, the roots' Morton order and the per-point curve rows (orchestrator:
``warp_clumps/device_groom.py``).

The checks reduce on the device into a three-slot int64 summary (slots named below) with integer
atomics only, so they give the same answer in any thread order; the host reads its 24 bytes once.
Each thread of a check walks a grid stride (``stride`` = the launch size), so a million curves
make a few thousand atomics, not a million on one address.
"""

from typing import Any

import warp as wp

from .resample import local_point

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
def groom_bounds(
    points: wp.array(dtype=wp.vec3),
    curve_offsets: wp.array(dtype=wp.int32),
    contiguous: int,
    # outputs
    partial: wp.array2d(dtype=wp.vec3),
):
    """Bounding boxes of the roots and of all points (scene coordinates), one partial box of each
    per thread, ``partial[t] = (root low, root high, point low, point high)``; the host merges the
    partials (min and max are exact in any order, and no single-address atomics queue thousands
    of threads). Each thread reads a contiguous run of points with ``contiguous`` (cache lines on
    the CPU), else a grid stride (coalesced reads on a GPU); roots always by a grid stride."""
    t = wp.tid()
    threads = partial.shape[0]
    curves = curve_offsets.shape[0] - 1
    root_low = points[curve_offsets[t]]
    root_high = root_low
    c = t + threads
    while c < curves:
        root = points[curve_offsets[c]]
        root_low = wp.min(root_low, root)
        root_high = wp.max(root_high, root)
        c += threads
    count = points.shape[0]
    run = (count + threads - 1) / threads
    low = root_low
    high = root_high
    for j in range(run):
        i = t + j * threads
        if contiguous != 0:
            i = t * run + j
        if i < count:
            low = wp.min(low, points[i])
            high = wp.max(high, points[i])
    partial[t, 0] = root_low
    partial[t, 1] = root_high
    partial[t, 2] = low
    partial[t, 3] = high


@wp.func
def spread_bits(x: int) -> int:
    """Put the 10 low bits of ``x`` three apart (one axis of a Morton code)."""
    x = x & 0x3FF
    x = (x | (x << 16)) & 0x30000FF
    x = (x | (x << 8)) & 0x300F00F
    x = (x | (x << 4)) & 0x30C30C3
    x = (x | (x << 2)) & 0x9249249
    return x


@wp.func
def morton_code(cell: wp.vec3) -> int:
    """30-bit Morton code of a point given in cells of a 1024^3 grid (clamped into it)."""
    x = wp.clamp(int(cell[0]), 0, 1023)
    y = wp.clamp(int(cell[1]), 0, 1023)
    z = wp.clamp(int(cell[2]), 0, 1023)
    return spread_bits(x) | (spread_bits(y) << 1) | (spread_bits(z) << 2)


@wp.func
def root_of(points: wp.array(dtype=wp.vec3), curve_offsets: wp.array(dtype=wp.int32), c: int,
            roots_only: int) -> int:
    """Index of curve ``c``'s root in ``points``: the curve's first point, or ``c`` itself when
    ``points`` holds the roots alone (``roots_only``, an upload that sends the roots first)."""
    if roots_only != 0:
        return c
    return curve_offsets[c]


@wp.kernel
def morton_codes(
    points: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    curve_offsets: wp.array(dtype=wp.int32),
    roots_only: int,
    cells_per_unit: float,
    # outputs
    codes: wp.array(dtype=wp.int32),
    curve: wp.array(dtype=wp.int32),
):
    """30-bit Morton code of each root on a 1024^3 grid over the roots' bounding box."""
    c = wp.tid()
    codes[c] = morton_code(local_point(points, root_of(points, curve_offsets, c, roots_only), origin)
                           * cells_per_unit)
    curve[c] = c


@wp.kernel
def invert_order(curve_order: wp.array(dtype=wp.int32), curve_rank: wp.array(dtype=wp.int32)):
    t = wp.tid()
    curve_rank[curve_order[t]] = t


@wp.kernel
def gather_roots(
    points: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    curve_offsets: wp.array(dtype=wp.int32),
    roots_only: int,
    curve_order: wp.array(dtype=wp.int32),
    # outputs
    sorted_roots: wp.array(dtype=wp.vec3),
):
    """Local root of curve ``curve_order[t]`` into row ``t``."""
    t = wp.tid()
    sorted_roots[t] = local_point(points, root_of(points, curve_offsets, curve_order[t], roots_only), origin)


@wp.kernel
def label_points(
    curve_offsets: wp.array(dtype=wp.int32),
    curve_rank: wp.array(dtype=wp.int32),
    # outputs
    point_curve: wp.array(dtype=wp.int32),
):
    """For each point, the root-order row of its curve."""
    c = wp.tid()
    row = curve_rank[c]
    for i in range(curve_offsets[c], curve_offsets[c + 1]):
        point_curve[i] = row
