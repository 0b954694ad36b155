"""Width stage: clump width along each guide, from slabs perpendicular to the guide's local tangent."""

import warp as wp

from .fixedpoint import from_fixed, square_from_fixed, square_to_fixed, to_fixed
from .labels import chunk_stop
from .registers import max_registers
from .resample import local_point

# no fused multiply-add: CUDA would fuse where the CPU does not, and the two must agree to the bit
wp.set_module_options({"enable_backward": False, "fuse_fp": False})

# threads per chunk of members (and per guide, for its tangents): each takes every
# GUIDE_LANES-th point of the clump's guide
GUIDE_LANES = wp.constant(32)


@wp.func
def segment_or_zero(points: wp.array(dtype=wp.vec3), i: int, end: int) -> float:
    """The length of segment ``i - 1 .. i`` of a curve ending before ``end``, 0 past it."""
    length = wp.length(points[wp.min(i, end - 1)] - points[wp.min(i - 1, end - 1)])
    if i >= end:
        length = 0.0
    return length


@wp.kernel
def guide_half_thickness(
    guide_points: wp.array(dtype=wp.vec3),
    guide_offsets: wp.array(dtype=wp.int32),
    slab_fraction: float,
    # outputs
    half: wp.array(dtype=wp.float32),
):
    """Half the slab thickness of guide ``k``: ``slab_fraction`` x its arc length / 2, the
    segments added root to tip, eight loaded before the first is added (adding 0.0 past the tip
    changes no bit of the non-negative sum, so it is the loop's)."""
    k = wp.tid()
    start = guide_offsets[k]
    end = guide_offsets[k + 1]
    length = float(0.0)
    i = start + 1
    while i < end:
        s0 = segment_or_zero(guide_points, i, end)
        s1 = segment_or_zero(guide_points, i + 1, end)
        s2 = segment_or_zero(guide_points, i + 2, end)
        s3 = segment_or_zero(guide_points, i + 3, end)
        s4 = segment_or_zero(guide_points, i + 4, end)
        s5 = segment_or_zero(guide_points, i + 5, end)
        s6 = segment_or_zero(guide_points, i + 6, end)
        s7 = segment_or_zero(guide_points, i + 7, end)
        length += s0
        length += s1
        length += s2
        length += s3
        length += s4
        length += s5
        length += s6
        length += s7
        i += 8
    half[k] = 0.5 * slab_fraction * length


@wp.kernel
def guide_tangents(
    guide_points: wp.array(dtype=wp.vec3),
    guide_offsets: wp.array(dtype=wp.int32),
    guide_half: wp.array(dtype=wp.float32),
    # outputs
    tangent: wp.array(dtype=wp.vec3),
    half_thickness: wp.array(dtype=wp.float32),
):
    """Central-difference unit tangents (between the nearest distinct points either side where
    points repeat; +z for a guide of one place); every point of guide k gets its half slab
    thickness (:func:`guide_half_thickness`). Thread ``(k, lane)`` takes points ``lane``,
    ``lane + GUIDE_LANES``, ..."""
    k, lane = wp.tid()
    start = guide_offsets[k]
    end = guide_offsets[k + 1]
    for i in range(start + lane, end, GUIDE_LANES):
        low = wp.max(i - 1, start)
        high = wp.min(i + 1, end - 1)
        d = guide_points[high] - guide_points[low]
        # repeated points (a guide whose tip vertex is doubled): the nearest distinct ones either
        # side stand in (a tangent along +z there measured the clump across its length)
        while wp.length(d) == 0.0 and (low > start or high < end - 1):
            low = wp.max(low - 1, start)
            high = wp.min(high + 1, end - 1)
            d = guide_points[high] - guide_points[low]
        if wp.length(d) > 0.0:
            tangent[i] = wp.normalize(d)
        else:
            tangent[i] = wp.vec3(0.0, 0.0, 1.0)
        half_thickness[i] = guide_half[k]


@wp.func
def nearer(nearest: float, r: float) -> float:
    """The smaller of ``r`` and ``nearest`` (-1 for none yet)."""
    if nearest < 0.0 or r < nearest:
        return r
    return nearest


@wp.func
def slab_visit(nearest: float, d: wp.vec3, along: float, before: wp.vec3, before_along: float, crossing: bool,
               t: wp.vec3, half: float) -> float:
    """``nearest`` (-1 for none yet) after a member point at ``d`` from the guide point, ``along``
    the tangent ``t``: its distance in the slab's plane if it lies in the slab, and where the
    segment from the point before (``before``, ``before_along``; with ``crossing``) crosses the
    slab's middle plane."""
    if wp.abs(along) <= half:
        # measured in the slab's plane, so the slab's own thickness does not widen the clump
        nearest = nearer(nearest, wp.length(d - along * t))
    if crossing and ((before_along < 0.0 and along > 0.0) or (before_along > 0.0 and along < 0.0)):
        cross = before + (before_along / (before_along - along)) * (d - before)
        nearest = nearer(nearest, wp.length(cross - wp.dot(cross, t) * t))
    return nearest


@wp.func
def nearest_in_slab(points: wp.array(dtype=wp.vec3), origin: wp.vec3, start: int, stop: int, centre: wp.vec3,
                    t: wp.vec3, half: float) -> float:
    """The distance of a member's (points ``start..stop``) nearest place in the slab of the guide
    point ``centre`` (tangent ``t``, half thickness ``half``), -1 if none: a point at a time."""
    nearest = float(-1.0)
    before = wp.vec3(0.0)
    before_along = float(0.0)
    for i in range(start, stop):
        d = local_point(points, i, origin) - centre
        along = wp.dot(d, t)
        nearest = slab_visit(nearest, d, along, before, before_along, i > start, t, half)
        before = d
        before_along = along
    return nearest


@wp.func
def visit_eight(nearest: float, points: wp.array(dtype=wp.vec3), origin: wp.vec3, i: int, start: int, last: int,
                centre: wp.vec3, t: wp.vec3, half: float, before: wp.vec3, before_along: float) -> float:
    """``nearest`` after visiting points ``i..min(i + 7, last)`` (the point before at ``before``,
    ``before_along``; a crossing from it is looked for past ``start``), all eight loaded before
    the first is visited, in the order and with the operations of :func:`nearest_in_slab`."""
    d0 = local_point(points, i, origin) - centre
    d1 = local_point(points, wp.min(i + 1, last), origin) - centre
    d2 = local_point(points, wp.min(i + 2, last), origin) - centre
    d3 = local_point(points, wp.min(i + 3, last), origin) - centre
    d4 = local_point(points, wp.min(i + 4, last), origin) - centre
    d5 = local_point(points, wp.min(i + 5, last), origin) - centre
    d6 = local_point(points, wp.min(i + 6, last), origin) - centre
    d7 = local_point(points, wp.min(i + 7, last), origin) - centre
    a0 = wp.dot(d0, t)
    a1 = wp.dot(d1, t)
    a2 = wp.dot(d2, t)
    a3 = wp.dot(d3, t)
    a4 = wp.dot(d4, t)
    a5 = wp.dot(d5, t)
    a6 = wp.dot(d6, t)
    a7 = wp.dot(d7, t)
    nearest = slab_visit(nearest, d0, a0, before, before_along, i > start, t, half)
    if i + 1 <= last:
        nearest = slab_visit(nearest, d1, a1, d0, a0, True, t, half)
    if i + 2 <= last:
        nearest = slab_visit(nearest, d2, a2, d1, a1, True, t, half)
    if i + 3 <= last:
        nearest = slab_visit(nearest, d3, a3, d2, a2, True, t, half)
    if i + 4 <= last:
        nearest = slab_visit(nearest, d4, a4, d3, a3, True, t, half)
    if i + 5 <= last:
        nearest = slab_visit(nearest, d5, a5, d4, a4, True, t, half)
    if i + 6 <= last:
        nearest = slab_visit(nearest, d6, a6, d5, a5, True, t, half)
    if i + 7 <= last:
        nearest = slab_visit(nearest, d7, a7, d6, a6, True, t, half)
    return nearest


@wp.func
def nearest_in_slab_eight(points: wp.array(dtype=wp.vec3), origin: wp.vec3, start: int, stop: int,
                          centre: wp.vec3, t: wp.vec3, half: float) -> float:
    """:func:`nearest_in_slab` with eight points loaded before the first is visited, where the loop
    waits for each load in turn (the latency of a member's points in a row bounded the launch).
    The points are visited in the same order with the same operations, so the same float."""
    nearest = float(-1.0)
    before = wp.vec3(0.0)
    before_along = float(0.0)
    last = stop - 1
    i = start
    while i < stop:
        nearest = visit_eight(nearest, points, origin, i, start, last, centre, t, half, before, before_along)
        before = local_point(points, wp.min(i + 7, last), origin) - centre
        before_along = wp.dot(before, t)
        i += 8
    return nearest


@wp.func
def nearest_in_slab_skipping(points: wp.array(dtype=wp.vec3), origin: wp.vec3, point_arc: wp.array(dtype=wp.float32),
                             start: int, stop: int, centre: wp.vec3, t: wp.vec3, half: float,
                             tolerance: float) -> float:
    """:func:`nearest_in_slab_eight`, passing over the groups of eight points that cannot reach
    the slab. A point of a group lies no further along the tangent from the point before the
    group (the first point, for the first group) nor from the group's last point than the arc
    between them, so a point between two at ``a`` and ``b`` along it, ``S`` of arc apart, lies at
    least ``(a + b - S) / 2`` along (both positive; the same below for both negative): where that
    exceeds the slab's half thickness and the floats' rounding (``tolerance`` for the distances',
    a share of the arc for the arc lengths'), no point of the group is in the slab and no segment
    crosses its middle plane. A thread passes over its far groups before it visits its next near
    one, so the threads of a warp, each at its own guide point, visit their near groups together
    (a guide point's slab meets one or two of a member's groups; visited in step, a warp visited
    every group that any of its guide points' slabs met). The near groups' visits are those of
    :func:`nearest_in_slab_eight`, so the same float."""
    nearest = float(-1.0)
    last = stop - 1
    # the arc lengths' rounding, a share of the arc (a prefix sum's error grows with its terms)
    arc_rounding = 1.0e-6 * float(stop - start + 7)
    before = local_point(points, start, origin) - centre
    before_along = wp.dot(before, t)
    before_arc = point_arc[start]
    # the last group tested's last point (the group visited next, where the test found it near)
    d_end = before
    a_end = before_along
    end = start
    i = start
    while i < stop:
        # pass over the far groups
        far = bool(True)
        while far and i < stop:
            end = wp.min(i + 7, last)
            d_end = local_point(points, end, origin) - centre
            a_end = wp.dot(d_end, t)
            room = 2.0 * (half + tolerance + arc_rounding * point_arc[end]) + (point_arc[end] - before_arc)
            far = (before_along > 0.0 and a_end > 0.0 and before_along + a_end > room) or (
                before_along < 0.0 and a_end < 0.0 and -(before_along + a_end) > room)
            if far:
                before = d_end
                before_along = a_end
                before_arc = point_arc[end]
                i += 8
        if i < stop:
            nearest = visit_eight(nearest, points, origin, i, start, last, centre, t, half, before, before_along)
            before = d_end
            before_along = a_end
            before_arc = point_arc[end]
            i += 8
    return nearest




@wp.kernel
def member_point_ranges(
    chunk_total: wp.array(dtype=wp.int32),
    chunk_first: wp.array(dtype=wp.int32),
    chunk_clump: wp.array(dtype=wp.int32),
    member_start: wp.array(dtype=wp.int32),
    member_rows: wp.array(dtype=wp.int32),
    curve_offsets: wp.array(dtype=wp.int32),
    curve_order: wp.array(dtype=wp.int32),
    skip_curve: wp.array(dtype=wp.int32),
    # outputs
    member_points: wp.array(dtype=wp.vec2i),
):
    """The points of the member at each member position (start, stop), none for the curve left
    out of its clump (``skip_curve``): one load for :func:`slab_sums` where the member's row, its
    curve and the curve's offsets were three in a row."""
    q, i = wp.tid()
    if q >= chunk_total[0]:
        return
    k = chunk_clump[q]
    m = chunk_first[q] + i
    if m >= chunk_stop(chunk_first, member_start, q, k):
        return
    row = member_rows[m]
    curve = curve_order[row]
    start = curve_offsets[curve]
    stop = curve_offsets[curve + 1]
    if row == skip_curve[k]:
        stop = start
    member_points[m] = wp.vec2i(start, stop)


@wp.kernel(cuda_max_registers=max_registers("slab_sums"))
def slab_sums(
    chunk_total: wp.array(dtype=wp.int32),
    chunk_first: wp.array(dtype=wp.int32),
    chunk_clump: wp.array(dtype=wp.int32),
    member_start: wp.array(dtype=wp.int32),
    member_rows: wp.array(dtype=wp.int32),
    points: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    member_points: wp.array(dtype=wp.vec2i),
    guide_points: wp.array(dtype=wp.vec3),
    guide_offsets: wp.array(dtype=wp.int32),
    tangent: wp.array(dtype=wp.vec3),
    half_thickness: wp.array(dtype=wp.float32),
    inv_quantum: float,
    root_inv_quantum_sq: float,
    parts: int,
    loads_at_once: int,
    skip_far: int,
    point_arc: wp.array(dtype=wp.float32),
    tolerance: float,
    # outputs
    distance_sum: wp.array(dtype=wp.int64),
    distance_sq_sum: wp.array(dtype=wp.int64),
    hit_count: wp.array(dtype=wp.int32),
):
    """For a guide point ``g`` and a chunk of its clump's members: the sums, over the members that
    reach ``g``'s slab, of each member's distance to ``g`` (measured perpendicular to the guide's
    tangent there) and of its square, and how many members there are, added to ``g``'s (zeroed
    first). ``member_points``: each member position's points (:func:`member_point_ranges`). A
    member's distance is that of its nearest place in the slab: its points inside it and
    the points where its segments cross the slab's middle plane (so a member whose points all
    step over a thin slab still counts, and the other turns of a coil, which cross the same plane
    further away, do not). The guide curve itself (selection mode) has no points there. A
    thread per (chunk, lane) takes the guide points ``lane``, ``lane + GUIDE_LANES``, ... (see
    ``warp_clumps.labels.ClumpMembers``): the threads of a warp read the same member point at
    once, and a few threads add to each sum, where a thread per point had all of a clump's
    members adding to the same guide point's sums. With ``parts`` > 1 a chunk's members are shared
    among that many threads a lane (thread ``part`` takes members ``part``, ``part + parts``, ...):
    a small groom's chunks are too few to fill the GPU, and one thread's 32 members of 32 points
    in a row bound the launch. With ``loads_at_once``, a member's points are loaded eight at a time
    (:func:`nearest_in_slab_eight`, the same floats); with ``skip_far`` too, groups of eight that
    cannot reach the slab are passed over (:func:`nearest_in_slab_skipping`, the same floats;
    ``point_arc`` the points' arc lengths, ``tolerance`` a bound on their rounding and the
    distances'). The sums are fixed point, so their order does not matter."""
    q, part, lane = wp.tid()
    if q >= chunk_total[0]:
        return
    k = chunk_clump[q]
    first = chunk_first[q]
    last = chunk_stop(chunk_first, member_start, q, k)
    for g in range(guide_offsets[k] + lane, guide_offsets[k + 1], GUIDE_LANES):
        centre = guide_points[g]
        t = tangent[g]
        half = half_thickness[g]
        total = wp.int64(0)
        total_sq = wp.int64(0)
        hits = int(0)
        m = first + part
        span = wp.vec2i(0, 0)
        if m < last:
            span = member_points[m]
        while m < last:
            start = span[0]
            stop = span[1]
            # the next member's points, loaded while this one's are visited
            m += parts
            if m < last:
                span = member_points[m]
            if stop <= start:
                continue
            nearest = float(-1.0)
            if skip_far != 0:
                nearest = nearest_in_slab_skipping(points, origin, point_arc, start, stop, centre, t, half, tolerance)
            elif loads_at_once != 0:
                nearest = nearest_in_slab_eight(points, origin, start, stop, centre, t, half)
            else:
                nearest = nearest_in_slab(points, origin, start, stop, centre, t, half)
            if nearest >= 0.0:
                total += to_fixed(nearest, inv_quantum)
                total_sq += square_to_fixed(nearest, root_inv_quantum_sq)
                hits += 1
        if hits > 0:
            wp.atomic_add(distance_sum, g, total)
            wp.atomic_add(distance_sq_sum, g, total_sq)
            wp.atomic_add(hit_count, g, hits)


@wp.kernel
def finish_widths(
    guide_offsets: wp.array(dtype=wp.int32),
    distance_sum: wp.array(dtype=wp.int64),
    distance_sq_sum: wp.array(dtype=wp.int64),
    hit_count: wp.array(dtype=wp.int32),
    inv_quantum: float,
    root_inv_quantum_sq: float,
    # outputs
    width: wp.array(dtype=wp.float32),
    radius: wp.array(dtype=wp.float32),
):
    """Width: mean member distance per guide point (0 where no member reaches the slab). Radius per clump:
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
            rms = wp.sqrt(wp.max(square_from_fixed(distance_sq_sum[g], n, root_inv_quantum_sq), 0.0))
            total += 1.4142135 * rms
            filled += 1
        else:
            width[g] = 0.0
    radius[k] = wp.where(filled > 0, total / float(wp.max(filled, 1)), 0.0)
