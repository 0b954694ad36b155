"""Clump centroid trajectories at arc slices and member spreads, shared by selection, generation and
the member-distance figures (orchestrator: ``warp_clumps/centroid.py``)."""

import warp as wp

from .fixedpoint import from_fixed, to_fixed
from .labels import chunk_stop
from .reduce import keep_max_float
from .registers import max_registers
from .trajectory import INFINITE_DISTANCE, length_ratio, mean_distance_to_polyline

# no fused multiply-add: CUDA would fuse where the CPU does not, and the two must agree to the bit
wp.set_module_options({"enable_backward": False, "fuse_fp": False})


@wp.kernel
def clump_longest_length(
    label: wp.array(dtype=wp.int32), curve_length: wp.array(dtype=wp.float32), clump_length: wp.array(dtype=wp.float32)
):
    c = wp.tid()
    keep_max_float(clump_length, label[c], curve_length[c])


@wp.kernel
def slice_spacing(
    label: wp.array(dtype=wp.int32),
    clump_length: wp.array(dtype=wp.float32),
    slice_count: int,
    # outputs
    spacing: wp.array(dtype=wp.float32),
):
    """Arc-length step of the clump's slices: its longest curve split into ``slice_count - 1`` steps."""
    c = wp.tid()
    spacing[c] = clump_length[label[c]] / float(slice_count - 1)


@wp.kernel
def sum_slices(
    chunk_total: wp.array(dtype=wp.int32),
    chunk_first: wp.array(dtype=wp.int32),
    chunk_clump: wp.array(dtype=wp.int32),
    member_start: wp.array(dtype=wp.int32),
    member_rows: wp.array(dtype=wp.int32),
    slice_samples: wp.array2d(dtype=wp.vec3),
    valid_samples: wp.array(dtype=wp.int32),
    inv_quantum: float,
    # outputs
    slice_sum: wp.array3d(dtype=wp.int64),
    slice_count: wp.array2d(dtype=wp.int32),
):
    """Adds the positions at slice ``j`` of a chunk of a clump's members (those that reach it)
    to the clump's fixed-point slice sum (zeroed first), and counts them: a thread per (chunk,
    slice), so a few threads add to each sum (see ``warp_clumps.labels.ClumpMembers``)."""
    q, j = wp.tid()
    if q >= chunk_total[0]:
        return
    k = chunk_clump[q]
    x = wp.int64(0)
    y = wp.int64(0)
    z = wp.int64(0)
    n = int(0)
    for m in range(chunk_first[q], chunk_stop(chunk_first, member_start, q, k)):
        c = member_rows[m]
        if j < valid_samples[c]:
            p = slice_samples[c, j]
            x += to_fixed(p[0], inv_quantum)
            y += to_fixed(p[1], inv_quantum)
            z += to_fixed(p[2], inv_quantum)
            n += 1
    if n > 0:
        wp.atomic_add(slice_sum, k, j, 0, x)
        wp.atomic_add(slice_sum, k, j, 1, y)
        wp.atomic_add(slice_sum, k, j, 2, z)
        wp.atomic_add(slice_count, k, j, n)


@wp.kernel
def finish_centroids(
    slice_sum: wp.array3d(dtype=wp.int64),
    slice_count: wp.array2d(dtype=wp.int32),
    inv_quantum: float,
    dirty_clump: wp.array(dtype=wp.int32),
    # outputs
    centroid: wp.array2d(dtype=wp.vec3),
):
    """Mean position per (clump, slice); a slice no member reaches repeats the previous one.
    Clumps not flagged in ``dirty_clump`` keep their centroid."""
    k = wp.tid()
    if dirty_clump[k] == 0:
        return
    previous = wp.vec3(0.0, 0.0, 0.0)
    for j in range(centroid.shape[1]):
        n = slice_count[k, j]
        if n > 0:
            previous = wp.vec3(
                from_fixed(slice_sum[k, j, 0], n, inv_quantum),
                from_fixed(slice_sum[k, j, 1], n, inv_quantum),
                from_fixed(slice_sum[k, j, 2], n, inv_quantum),
            )
        centroid[k, j] = previous


@wp.func
def relative_distance_to_clump(
    samples: wp.array2d(dtype=wp.vec3),
    c: int,
    curve_length: wp.array(dtype=wp.float32),
    centroid: wp.array2d(dtype=wp.vec3),
    clump_length: wp.array(dtype=wp.float32),
    k: int,
    first_sample: int,
    window: int,
) -> float:
    """Mean distance from curve ``c``'s samples (from ``first_sample`` on) to clump ``k``'s
    centroid polyline, relative to the clump's longest curve (0 for a clump of zero length)."""
    ratio = length_ratio(curve_length[c], clump_length[k])
    mean = mean_distance_to_polyline(samples, c, centroid, k, ratio, first_sample, window, INFINITE_DISTANCE)
    if clump_length[k] > 0.0:
        return mean / clump_length[k]
    return 0.0


@wp.kernel(cuda_max_registers=max_registers("member_spread"))
def member_spread(
    label: wp.array(dtype=wp.int32),
    samples: wp.array2d(dtype=wp.vec3),
    curve_length: wp.array(dtype=wp.float32),
    centroid: wp.array2d(dtype=wp.vec3),
    clump_length: wp.array(dtype=wp.float32),
    first_sample: int,
    window: int,
    dirty: wp.array(dtype=wp.int32),
    # outputs
    spread: wp.array(dtype=wp.float32),
    clump_spread: wp.array(dtype=wp.float32),
):
    """Mean distance from a member's samples (from ``first_sample`` on) to its clump's centroid
    polyline, relative to the clump's longest curve: the pair distance's measure, taken against the
    centroid. ``window`` > 0 searches only the centroid segments within ``window`` of the slice at
    the sample's arc length (0: all). The clump keeps the largest of its members'. A curve with
    ``dirty[c] == 0`` (its clump unchanged) keeps the spread already in ``spread``."""
    c = wp.tid()
    k = label[c]
    if dirty[c] == 0:
        keep_max_float(clump_spread, k, spread[c])
        return
    value = relative_distance_to_clump(samples, c, curve_length, centroid, clump_length, k, first_sample, window)
    spread[c] = value
    keep_max_float(clump_spread, k, value)
