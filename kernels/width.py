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


@wp.kernel
def accumulate_slabs(
    points: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    point_curve: wp.array(dtype=wp.int32),
    label: wp.array(dtype=wp.int32),
    skip_curve: wp.array(dtype=wp.int32),
    guide_points: wp.array(dtype=wp.vec3),
    guide_offsets: wp.array(dtype=wp.int32),
    tangent: wp.array(dtype=wp.vec3),
    half_thickness: wp.array(dtype=wp.float32),
    inv_quantum: float,
    inv_quantum_sq: float,
    # outputs
    distance_sum: wp.array(dtype=wp.int64),
    distance_sq_sum: wp.array(dtype=wp.int64),
    hit_count: wp.array(dtype=wp.int32),
):
    """Each point of the groom adds its distance to every point of its clump's guide whose slab
    holds it, measured perpendicular to the guide's tangent there. The guide curve itself
    (``skip_curve``, selection mode) is left out. One thread per point (``point_curve``: its
    curve's row), so the threads of a CUDA warp, neighbouring points of one curve, mostly add to
    different guide points (a thread per curve had a warp of neighbouring members all adding to
    the same guide point at once); the sums are fixed point, so their order does not matter."""
    i = wp.tid()
    c = point_curve[i]
    k = label[c]
    if skip_curve[k] == c:
        return
    p = local_point(points, i, origin)
    for g in range(guide_offsets[k], guide_offsets[k + 1]):
        d = p - guide_points[g]
        along = wp.dot(d, tangent[g])
        if wp.abs(along) <= half_thickness[g]:
            # measured in the slab's plane, so the slab's own thickness does not widen the clump
            r = wp.length(d - along * tangent[g])
            wp.atomic_add(distance_sum, g, to_fixed(r, inv_quantum))
            wp.atomic_add(distance_sq_sum, g, to_fixed(r * r, inv_quantum_sq))
            wp.atomic_add(hit_count, g, 1)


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
