"""Width stage: clump width at every guide point and a radius per clump, from slabs across the guide
(kernels: ``kernels/width.py``)."""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from .device_groom import DeviceGroom
from .kernels import width as width_kernels
from .labels import MEMBER_CHUNK, ClumpMembers
from .params import ClumpParams

__all__ = ["ClumpWidths", "measure_widths", "distance_scale", "squared_distance_scale"]

# on CUDA the slab sums take about this many threads: a chunk's members are shared among up to
# MEMBER_CHUNK threads a guide lane when the chunks are too few (a 10k-curve groom's ~600 chunks
# make 19k threads, each walking 32 members' points in a row: 0.35 ms of a 2.4 ms call on an
# H100); Warp's CPU runs threads one after another, where a thread a (chunk, lane) serves. None:
# the rule; a number: that many parts on every device (tests)
SLAB_THREADS = 1 << 20
SLAB_PARTS = None
# a member's points loaded eight at a time in the slab sums (the same floats as one at a time)
SLAB_LOADS_AT_ONCE = True
# and its groups of eight that cannot reach a slab passed over (the same floats)
SLAB_SKIP_FAR = True


def slab_parts(chunk_bound: int, device) -> int:
    """How many threads share a chunk's members in a guide lane (see ``SLAB_THREADS``)."""
    if SLAB_PARTS is not None:
        return int(SLAB_PARTS)
    if not wp.get_device(device).is_cuda:
        return 1
    lanes = max(chunk_bound, 1) * int(width_kernels.GUIDE_LANES)
    return max(1, min(MEMBER_CHUNK, SLAB_THREADS // lanes))


@dataclass
class ClumpWidths:
    """Clump width at every guide point, ``width`` float32 ``[guide points]`` (as long as the guide
    points' buffer: past ``guide_offsets[K]`` unused), and ``radius`` float32 ``[K]`` per clump,
    both on the device, scene units."""

    width: wp.array
    radius: wp.array


def _largest_distance(dg: DeviceGroom) -> float:
    """A bound on the distance between any two points of the groom, from its fixed-point scale."""
    return 2.0**31 / dg.inv_quantum * 3.5


def _distance_rounding(dg: DeviceGroom) -> float:
    """A bound, with room to spare, on the rounding of a distance along a guide's tangent between
    two points of the groom in float32 (about 5 x 2**-24 of the largest distance)."""
    return 1.0e-5 * _largest_distance(dg)


def _term_room(dg: DeviceGroom, terms: int | None = None) -> float:
    """What one term of a fixed-point sum over members may reach: a sum adds at most one term
    per curve (or ``terms`` terms), so that many of them fit an int64."""
    return 2.0**62 / max(dg.curve_count if terms is None else terms, 1)


def distance_scale(dg: DeviceGroom) -> float:
    """Fixed-point scale for sums over members of distances between points of the groom: the
    largest distance maps to :func:`_term_room`."""
    return float(_term_room(dg) / _largest_distance(dg))


def squared_distance_scale(dg: DeviceGroom, terms: int | None = None) -> float:
    """Fixed-point scale for sums over members of squared distances between points of the groom,
    as its square root (a distance times it, squared, is the term: the scale itself overflows
    float32 on grooms under about 1e-12 units wide): the largest square maps to
    :func:`_term_room`. (Mapping it to 2**31 rounded the squares of distances under 1/13,000 of
    the groom's extent to 0: a clump's radius was 0 where the groom was 10,000 times as wide as its
    clumps.) ``terms``: the most terms one sum adds, if not one per curve."""
    return float(_term_room(dg, terms) ** 0.5 / _largest_distance(dg))


def measure_widths(dg: DeviceGroom, members: ClumpMembers, clump_count: int,
                   guide_points: wp.array, guide_offsets: wp.array, skip_curve: wp.array,
                   params: ClumpParams) -> ClumpWidths:
    """Clump width at every guide point and a radius per clump (spec: Clump Width, Clump Radius).

    Width at a guide point: the mean over the clump's members that reach the
    slab through it (perpendicular to the local tangent, ``slab_fraction`` x
    the guide's arc length thick) of each member's distance to that point,
    measured in the slab's plane: the distance of the member's nearest place
    in the slab (its points inside, and the points where its segments cross
    the slab's middle plane); 0 where no member reaches the slab. The spec
    averages every point in the slab: that counts a coil's other turns, which
    cross the same plane further out (a radius of 2.73 for members 0.1 around
    a coil of 6 turns, 0.207 this way), and misses members whose points step
    over a thin slab. Radius:
    sqrt(2) x the members' RMS distance (the radius of a uniformly filled
    tube with that spread), averaged over the guide points that members reach.

    Args:
        dg: The device groom.
        members: The rows of each clump (:func:`warp_clumps.labels.clump_members`).
        clump_count: K.
        guide_points: The guides' points, float32 vec3, in the groom's local frame.
        guide_offsets: int32 ``[K + 1]``: guide ``k``'s points start at ``guide_offsets[k]``.
        skip_curve: int32 ``[K]``: the row of a member to leave out of clump ``k`` (its selected
            guide), or -1.
        params: ``slab_fraction`` sets the slabs' thickness.

    Returns:
        A :class:`ClumpWidths`: ``width`` float32 ``[guide points]``, ``radius`` float32 ``[clump_count]``.
    """
    device = dg.device
    n = guide_points.shape[0]
    tangent = wp.empty(n, dtype=wp.vec3, device=device)
    half = wp.empty(n, dtype=wp.float32, device=device)
    guide_half = wp.empty(clump_count, dtype=wp.float32, device=device)
    wp.launch(width_kernels.guide_half_thickness, dim=clump_count,
              inputs=[guide_points, guide_offsets, float(params.slab_fraction)], outputs=[guide_half], device=device)
    wp.launch(width_kernels.guide_tangents, dim=(clump_count, int(width_kernels.GUIDE_LANES)),
              inputs=[guide_points, guide_offsets, guide_half], outputs=[tangent, half], device=device)
    inv_q = distance_scale(dg)
    root_inv_q_sq = squared_distance_scale(dg)
    dist_sum = wp.zeros(n, dtype=wp.int64, device=device)
    dist_sq_sum = wp.zeros(n, dtype=wp.int64, device=device)
    hits = wp.zeros(n, dtype=wp.int32, device=device)
    parts = slab_parts(members.chunk_bound, device)
    member_points = wp.empty(dg.curve_count, dtype=wp.vec2i, device=device)
    wp.launch(width_kernels.member_point_ranges, dim=(members.chunk_bound, MEMBER_CHUNK),
              inputs=[*members.chunk_inputs(), dg.curve_offsets, dg.curve_order, skip_curve], outputs=[member_points],
              device=device)
    wp.launch(width_kernels.slab_sums, dim=(members.chunk_bound, parts, int(width_kernels.GUIDE_LANES)),
              inputs=[*members.chunk_inputs(), dg.points, dg.origin_vec, member_points, guide_points, guide_offsets,
                      tangent, half, inv_q, root_inv_q_sq, parts, int(SLAB_LOADS_AT_ONCE),
                      int(SLAB_LOADS_AT_ONCE and SLAB_SKIP_FAR), dg.point_arc, _distance_rounding(dg)],
              outputs=[dist_sum, dist_sq_sum, hits], device=device)
    width = wp.empty(n, dtype=wp.float32, device=device)
    radius = wp.empty(clump_count, dtype=wp.float32, device=device)
    wp.launch(width_kernels.finish_widths, dim=clump_count,
              inputs=[guide_offsets, dist_sum, dist_sq_sum, hits, inv_q, root_inv_q_sq],
              outputs=[width, radius], device=device)
    return ClumpWidths(width, radius)
