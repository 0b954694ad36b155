"""Width stage: clump width along each guide, from slabs perpendicular to the guide's local tangent."""

import warp as wp

from .fixedpoint import from_fixed, to_fixed
from .resample import local_point

# no fused multiply-add: CUDA would fuse where the CPU does not, and the two must agree to the bit
wp.set_module_options({"enable_backward": False, "fuse_fp": False})


@wp.kernel
def guide_tangents(
    guide_points: wp.array(dtype=wp.vec3),
    guide_offsets: wp.array(dtype=wp.int32),
    slab_fraction: float,
    # outputs
    tangent: wp.array(dtype=wp.vec3),
    half_thickness: wp.array(dtype=wp.float32),
):
    """Central-difference unit tangents; every point of guide k gets half the slab thickness
    (``slab_fraction`` x the guide's arc length / 2)."""
    k = wp.tid()
    start = guide_offsets[k]
    end = guide_offsets[k + 1]
    length = float(0.0)
    for i in range(start + 1, end):
        length += wp.length(guide_points[i] - guide_points[i - 1])
    for i in range(start, end):
        a = guide_points[wp.max(i - 1, start)]
        b = guide_points[wp.min(i + 1, end - 1)]
        d = b - a
        if wp.length(d) > 0.0:
            tangent[i] = wp.normalize(d)
        else:
            tangent[i] = wp.vec3(0.0, 0.0, 1.0)
        half_thickness[i] = 0.5 * slab_fraction * length


@wp.func
def clump_of_guide_point(guide_offsets: wp.array(dtype=wp.int32), clump_count: int, g: int) -> int:
    """The clump ``k`` whose guide holds point ``g`` (``guide_offsets[k] <= g < guide_offsets[k + 1]``,
    by bisection; ``g`` below ``guide_offsets[clump_count]``)."""
    lo = int(0)
    hi = clump_count
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if guide_offsets[mid] <= g:
            lo = mid
        else:
            hi = mid
    return lo


@wp.kernel
def slab_sums(
    points: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    curve_offsets: wp.array(dtype=wp.int32),
    curve_order: wp.array(dtype=wp.int32),
    member_rows: wp.array(dtype=wp.int32),
    member_start: wp.array(dtype=wp.int32),
    skip_curve: wp.array(dtype=wp.int32),
    guide_points: wp.array(dtype=wp.vec3),
    guide_offsets: wp.array(dtype=wp.int32),
    clump_count: int,
    tangent: wp.array(dtype=wp.vec3),
    half_thickness: wp.array(dtype=wp.float32),
    inv_quantum: float,
    inv_quantum_sq: float,
    # outputs
    distance_sum: wp.array(dtype=wp.int64),
    distance_sq_sum: wp.array(dtype=wp.int64),
    hit_count: wp.array(dtype=wp.int32),
):
    """For guide point ``g``: the sums, over every point of its clump's members that its slab
    holds, of the point's distance to ``g`` measured perpendicular to the guide's tangent there,
    and of its square, and how many there are. The guide curve itself (``skip_curve``, selection
    mode) is left out. A thread per guide point walks its clump's members (``member_rows`` from
    ``member_start``), so no two threads add to one sum: the threads of a clump read the same
    member point at once, where a thread per point had all of a clump's members adding to the
    same guide point's sums (atomics that queue). The sums are fixed point, as those were."""
    g = wp.tid()
    if g >= guide_offsets[clump_count]:
        return
    k = clump_of_guide_point(guide_offsets, clump_count, g)
    centre = guide_points[g]
    t = tangent[g]
    half = half_thickness[g]
    skip = skip_curve[k]
    total = wp.int64(0)
    total_sq = wp.int64(0)
    hits = int(0)
    for m in range(member_start[k], member_start[k + 1]):
        row = member_rows[m]
        if row == skip:
            continue
        curve = curve_order[row]
        for i in range(curve_offsets[curve], curve_offsets[curve + 1]):
            d = local_point(points, i, origin) - centre
            along = wp.dot(d, t)
            if wp.abs(along) <= half:
                # measured in the slab's plane, so the slab's own thickness does not widen the clump
                r = wp.length(d - along * t)
                total += to_fixed(r, inv_quantum)
                total_sq += to_fixed(r * r, inv_quantum_sq)
                hits += 1
    distance_sum[g] = total
    distance_sq_sum[g] = total_sq
    hit_count[g] = hits


@wp.kernel
def finish_widths(
    guide_offsets: wp.array(dtype=wp.int32),
    distance_sum: wp.array(dtype=wp.int64),
    distance_sq_sum: wp.array(dtype=wp.int64),
    hit_count: wp.array(dtype=wp.int32),
    inv_quantum: float,
    inv_quantum_sq: float,
    # outputs
    width: wp.array(dtype=wp.float32),
    radius: wp.array(dtype=wp.float32),
):
    """Width: mean slab distance per guide point (0 for an empty slab). Radius per clump:
    sqrt(2) x the slab's RMS distance, which is the radius of a
    uniformly filled disc with that RMS, averaged over the guide points whose slab holds points
    (a mean rather than a maximum, so one stray member does not set the clump's radius)."""
    k = wp.tid()
    total = float(0.0)
    filled = int(0)
    for g in range(guide_offsets[k], guide_offsets[k + 1]):
        n = hit_count[g]
        if n > 0:
            width[g] = from_fixed(distance_sum[g], n, inv_quantum)
            rms = wp.sqrt(wp.max(from_fixed(distance_sq_sum[g], n, inv_quantum_sq), 0.0))
            total += 1.4142135 * rms
            filled += 1
        else:
            width[g] = 0.0
    radius[k] = wp.where(filled > 0, total / float(wp.max(filled, 1)), 0.0)
