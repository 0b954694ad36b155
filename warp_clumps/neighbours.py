"""Neighbours stage: the K nearest roots of every curve, by a hash grid over groups of coincident roots
with a radius per curve (kernels: ``kernels/neighbours.py``); the groom's root spacing from them."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from .device_groom import DeviceGroom
from .kernels import neighbours as neighbour_kernels
from .labels import iota
from .progress import ProgressCallback, report
from .readback import read_now

__all__ = ["RootNeighbours", "nearest_roots", "root_spacing", "RootGroups", "group_roots"]

_log = logging.getLogger(__name__)

# largest resolution of the root hash grid per axis; cells hash into it, so it only bounds memory
_GRID_DIM = 128
# hash cells across a query's radius: a query reads every group in the cells its box touches, a
# box of about (2 + 2 / n) radii a side for n cells a radius (3 radii at 1, 2.5 at 2): smaller cells
# meet fewer groups outside the radius, more of them empty
_CELLS_PER_RADIUS = 1
# strided subset of root positions whose K-th neighbour distances estimate the density
_DENSITY_SUBSET = 512
# a query that meets more than this many groups per neighbour wanted (and _BUDGET_FLOOR) is
# asked again at half the radius: the work per curve stays O(K) whatever the root distribution
_BUDGET_PER_NEIGHBOUR = 32
_BUDGET_FLOOR = 256
# a curve's neighbour list reaches at least this many places: a place gives k // this of its curves
_PLACES_PER_LIST = 8
# levels a dense query falls at once (each level halves the radius). Every answer is the same
# whatever it is; only the launches differ: on 1M head hair 427 curves were dense at the first
# radius and short at 1/4 of it, and a fall of 5 took three more launches (of about 0.1 ms each on
# an H100) to climb back up: 11 launches and 17.8 ms for the search, 8 and 17.6 with a fall of 2
_DENSE_JUMP = 2
# a query's box is this much wider than its radius, relative to the radius and to the roots'
# extent: a few float32 roundings of a coordinate, so that the grid's float32 cell arithmetic
# never leaves out a group within the radius
_QUERY_PAD_RELATIVE = 1.0 + 2.0**-20
_QUERY_PAD_OF_EXTENT = 2.0**-22
# smallest radius as a fraction of the roots' diagonal (a dense query there runs without a
# budget); finer cells than the coordinates' float32 resolution only merge, which is still exact
_SMALLEST_RADIUS = 2.0**-60
# no budget at all
_UNBOUNDED = 2**31 - 1
# for K up to neighbour_kernels.HELD_SLOTS, each query keeps its list in its thread's own memory
# and writes its row once (nearest_grouped_roots_held) instead of inserting into the row; the same
# answers (not yet timed on a GPU: benchmarks/neighbours_profile.py --held-lists)
HELD_LISTS = False


class RootGroups:
    """Roots grouped by exact position: ``members`` lists the rows in (Morton code, position, row) order,
    group ``g`` owning ``members[group_start[g]:group_start[g + 1]]`` (rows ascending) at
    ``position[g]``; ``group_of_row`` is each row's group, ``place_of_row`` its place in
    ``members``."""

    def __init__(self, dg: DeviceGroom) -> None:
        device = dg.device
        count = dg.curve_count
        keys = wp.empty(2 * count, dtype=wp.float32, device=device)
        order = wp.empty(2 * count, dtype=wp.int32, device=device)
        wp.copy(order, iota(count, device), count=count)
        # four stable sorts, least significant key first: (Morton code, x, y, z) order, ties by
        # row. Coincident roots share a code, so each place's rows are contiguous; the codes put
        # groups that are near in space near in memory, as the grid's queries read them
        for axis in (2, 1, 0):
            wp.launch(neighbour_kernels.sort_keys_by_axis, dim=count, inputs=[dg.roots, order, axis], outputs=[keys],
                      device=device)
            wp.utils.radix_sort_pairs(keys, order, count)
        extent = float(dg.roots_extent.max())
        codes = wp.empty(2 * count, dtype=wp.int32, device=device)
        wp.launch(neighbour_kernels.morton_keys_by_order, dim=count,
                  inputs=[dg.roots, order, 1023.0 / extent if extent > 0.0 else 0.0], outputs=[codes], device=device)
        wp.utils.radix_sort_pairs(codes, order, count)
        members = wp.clone(order[:count])
        starts = wp.empty(count, dtype=wp.int32, device=device)
        wp.launch(neighbour_kernels.mark_position_starts, dim=count, inputs=[dg.roots, members], outputs=[starts],
                  device=device)
        number = wp.empty(count, dtype=wp.int32, device=device)
        wp.utils.array_scan(starts, number, inclusive=True)
        self.group_count = int(read_now(number[count - 1:])[0])
        self.group_of_row = wp.empty(count, dtype=wp.int32, device=device)
        self.place_of_row = wp.empty(count, dtype=wp.int32, device=device)
        self.group_start = wp.empty(self.group_count + 1, dtype=wp.int32, device=device)
        self.position = wp.empty(self.group_count, dtype=wp.vec3, device=device)
        wp.launch(neighbour_kernels.write_position_groups, dim=count, inputs=[dg.roots, members, starts, number],
                  outputs=[self.group_of_row, self.place_of_row, self.group_start, self.position], device=device)
        self.members = members


def group_roots(dg: DeviceGroom) -> RootGroups:
    """Group a device groom's roots by exact position (see :class:`RootGroups`)."""
    return RootGroups(dg)


def _initial_radius(positions: wp.array, k: int) -> float:
    """Density estimate of the radius holding ``k`` neighbours, from a strided subset of distinct
    root positions.

    Roots lie on a skin, a surface, so the k-th neighbour distance scales with the square root
    of the subset fraction. The median of the subset's k-th distances decides it, so a few
    outlying roots do not move it. Curves that find fewer than ``k`` within it get a wider
    radius afterwards, those that meet too many a narrower one, so the estimate only sets speed.
    Returns 0 when the subset is too small to say.
    """
    count = positions.shape[0]
    take = min(count, _DENSITY_SUBSET)
    if take <= k:
        return 0.0
    rows = wp.array(np.arange(0, count, max(1, count // take), dtype=np.int32)[:take], device=positions.device)
    # brute force over the subset on the device: one small launch and one read of [take] floats
    nearest_index = wp.empty((take, k), dtype=wp.int32, device=positions.device)
    nearest_dist2 = wp.empty((take, k), dtype=wp.float32, device=positions.device)
    kth = wp.empty(take, dtype=wp.float32, device=positions.device)
    wp.launch(neighbour_kernels.subset_kth_distance, dim=take, inputs=[positions, rows],
              outputs=[nearest_index, nearest_dist2, kth], device=positions.device)
    kth = read_now(kth).astype(np.float64)
    return float(np.median(np.sqrt(kth)) * np.sqrt(take / count) * 1.5)


def _concatenate(parts: list[wp.array], device) -> wp.array:
    out = wp.empty(sum(p.shape[0] for p in parts), dtype=wp.int32, device=device)
    at = 0
    for part in parts:
        wp.copy(out, part, dest_offset=at, count=part.shape[0])
        at += part.shape[0]
    return out


@dataclass
class RootNeighbours:
    """The ``k`` nearest other roots of every curve, sorted by distance (ties by row index).

    Attributes:
        index: int32 ``[C, k]`` rows of the neighbours, -1 padded.
        dist2: float32 ``[C, k]`` their squared root distances, 3e38 for padding.
        places: How many distinct places the roots are at (``C`` where no two coincide).
    """

    index: wp.array
    dist2: wp.array
    places: int = 0


def nearest_roots(dg: DeviceGroom, k: int, progress: ProgressCallback = None) -> RootNeighbours:
    """The ``k`` nearest other roots of every curve, sorted by distance (ties by row index),
    at most ``k // 8`` (at least one) of any one place.

    Coincident roots are grouped first, and a ``wp.HashGrid`` holds one point per group, so
    the work per curve stays O(k) when many curves share a root (curves duplicated on export,
    all roots at the origin). A place gives its first ``k // 8`` curves in row order, so the
    list reaches 8 places however many copies each root has (with five copies of every curve
    of a ponytail, the 16 nearest were copies of three or four places, the root spacing 0 and
    the clumps single strands). Among the curves that share its root, a curve takes the
    ``k // 8`` that follow it in row order, wrapping around (not the group's first, which every
    member would otherwise pick), and more of them where even the radius that covers every root
    leaves room (curves at a few places: a tassel, every root at the origin). Each curve starts
    at the radius that the root density suggests;
    a curve that found fewer than ``k`` is asked again at twice its radius (up to one that
    covers every root), and one whose query met more than a fixed budget of groups (a dense
    patch) at 1/32 of it; a curve that is dense at one radius and short at half of it is
    answered at the larger radius without a budget. Every answer is exact under that rule. Rows are padded
    with -1 (and a squared distance of 3e38) when the groom has ``k`` curves or fewer.

    Args:
        dg: The device groom; rows and indices are its row order.
        k: Neighbours per curve.
        progress: Optional ``callback("neighbours", fraction)``, called after each round with
            the fraction of curves answered (below 1: the caller reports the end).

    Returns:
        A :class:`RootNeighbours`: ``index`` int32 ``[C, k]`` and ``dist2`` float32 ``[C, k]``.
    """
    device = dg.device
    count = dg.curve_count
    index = wp.full((count, k), -1, dtype=wp.int32, device=device)
    dist2 = wp.full((count, k), 3.0e38, dtype=wp.float32, device=device)
    wanted = min(k, count - 1)
    if wanted <= 0:
        return RootNeighbours(index, dist2, count)
    groups = RootGroups(dg)
    # the radius that covers every root: local roots start at the origin of their bounding box
    diagonal = float(np.linalg.norm(dg.roots_extent.astype(np.float64)))
    full_radius = diagonal * 1.001 + 1e-30
    start = _initial_radius(groups.position, min(k, groups.group_count - 1)) if groups.group_count > 1 else 0.0
    if not start > 0.0 or start >= full_radius:
        start = full_radius
    start = max(start, full_radius * _SMALLEST_RADIUS)
    top_level = max(0, math.ceil(math.log2(full_radius / start)))
    # levels (halvings) below the estimate a dense query may go before it runs without a budget
    lowest_level = min(0, math.ceil(math.log2(full_radius * _SMALLEST_RADIUS / start)))
    budget = max(_BUDGET_FLOOR, _BUDGET_PER_NEIGHBOUR * k)
    per_group = max(1, k // _PLACES_PER_LIST)
    found = wp.zeros(count, dtype=wp.int32, device=device)
    short_at = wp.full(count, lowest_level - 2, dtype=wp.int32, device=device)
    dense_at = wp.full(count, top_level + 2, dtype=wp.int32, device=device)
    # about as many hash cells as groups: more only costs memory (two int32 per cell)
    dim = int(min(_GRID_DIM, max(8, round(groups.group_count ** (1.0 / 3.0) * 1.5))))
    extent = float(dg.roots_extent.max())
    # one grid a radius, each built once: a round's launches at several radii are queued together
    grids: dict[float, wp.HashGrid] = {}
    held = HELD_LISTS and k <= neighbour_kernels.HELD_SLOTS
    query_kernel = neighbour_kernels.nearest_grouped_roots_held if held else neighbour_kernels.nearest_grouped_roots
    # work still to do, by (level, unbounded): lists of curves; a level's radius is start * 2**level.
    # Each round asks every pending list once, the lists of one level in one launch, each launch
    # routing its curves into lists of its own; the host reads the round's counts once all are queued
    pending: dict[tuple[int, bool], list[wp.array]] = {(0, False): [iota(count, device)]}
    while pending:
        queued = []
        for (level, unbounded), parts in sorted(pending.items()):
            query = parts[0] if len(parts) == 1 else _concatenate(parts, device)
            radius = min(start * 2.0**level, full_radius)
            grid = grids.get(radius)
            if grid is None:
                grid = grids[radius] = wp.HashGrid(dim, dim, dim, device=device)
                grid.build(groups.position, radius / _CELLS_PER_RADIUS)
            wp.launch(query_kernel, dim=query.shape[0],
                      inputs=[grid.id, groups.position, groups.group_start, groups.members, groups.group_of_row,
                              groups.place_of_row, dg.roots, query, float(radius),
                              radius * _QUERY_PAD_RELATIVE + extent * _QUERY_PAD_OF_EXTENT,
                              _UNBOUNDED if unbounded else budget,
                              per_group, int(radius >= full_radius)],
                      outputs=[index, dist2, found], device=device)
            next_curves = wp.empty((4, query.shape[0]), dtype=wp.int32, device=device)
            next_count = wp.zeros(4, dtype=wp.int32, device=device)
            wp.launch(neighbour_kernels.route_queries, dim=query.shape[0],
                      inputs=[query, found, wanted, level, lowest_level, int(level >= top_level)],
                      outputs=[short_at, dense_at, next_curves, next_count], device=device)
            queued.append((level, radius, query.shape[0], next_curves, next_count))
        arriving: dict[tuple[int, bool], list[wp.array]] = {}
        for level, radius, asked, next_curves, next_count in queued:
            routed = read_now(next_count)
            destinations = ((level + 1, False), (level + 1, True), (max(level - _DENSE_JUMP, lowest_level), False),
                            (level, True))
            for route, destination in enumerate(destinations):
                if routed[route]:
                    arriving.setdefault(destination, []).append(next_curves[route, :int(routed[route])])
            if routed.any():
                _log.debug("root radius %g: of %d curves, %s go wider, wider without a budget, narrower, "
                           "again without a budget", radius, asked, routed.tolist())
        pending = arriving
        left = sum(part.shape[0] for parts in pending.values() for part in parts)
        if pending:
            report(progress, "neighbours", min(0.99, 1.0 - left / count))
    return RootNeighbours(index, dist2, groups.group_count)


# curves shorter than this share of the long length (the 95th percentile's lower sorted place)
# leave the root spacing to the others: see spacing_sort_keys
SPACING_SHORT_SHARE = 0.25


def groom_scales(neighbour_dist2: wp.array, curve_length: wp.array,
                 length_quantile: float = 0.95) -> tuple[float, float]:
    """The groom's root spacing relative to its curves' length (see :func:`root_spacing`) and the
    ``length_quantile`` quantile of the curve lengths, from one small read.

    The order statistics are taken on the device (two sorts), so the host reads five numbers,
    not every curve's ratio and length; the values are numpy's ``np.median`` of the ratios and
    ``np.quantile`` (linear) of the float32 lengths to the bit.
    """
    c, k = neighbour_dist2.shape
    if c == 0:
        return 0.0, 0.0
    device = curve_length.device
    # numpy's linear quantile: the value between sorted places floor(q (n - 1)) and the next
    place = length_quantile * (c - 1)
    below = int(math.floor(place))
    above = min(below + 1, c - 1)
    ratio_keys = wp.empty(2 * c, dtype=wp.int64, device=device)
    ratio_values = wp.empty(2 * c, dtype=wp.int32, device=device)
    length_keys = wp.empty(2 * c, dtype=wp.float32, device=device)
    length_values = wp.empty(2 * c, dtype=wp.int32, device=device)
    ratio_count = wp.zeros(1, dtype=wp.int32, device=device)
    picked = wp.zeros(5, dtype=wp.float64, device=device)
    # with no neighbour column there is no ratio: a zero distance column stands in, never counted
    dist2 = neighbour_dist2 if k else wp.full((c, 1), 3.4e38, dtype=wp.float32, device=device)
    wp.launch(neighbour_kernels.length_sort_keys, dim=c, inputs=[curve_length], outputs=[length_keys, length_values],
              device=device)
    wp.utils.radix_sort_pairs(length_keys, length_values, c)
    wp.launch(neighbour_kernels.spacing_sort_keys, dim=c,
              inputs=[dist2, curve_length, min(3, max(k - 1, 0)), length_keys, below, SPACING_SHORT_SHARE],
              outputs=[ratio_keys, ratio_values, ratio_count], device=device)
    wp.utils.radix_sort_pairs(ratio_keys, ratio_values, c)
    wp.launch(neighbour_kernels.pick_order_statistics, dim=1,
              inputs=[ratio_keys, ratio_count, length_keys, below, above], outputs=[picked], device=device)
    host = read_now(picked)
    # the same arithmetic as numpy's over the whole arrays: the mean of the two middle values, and
    # the linear interpolation between the two places at the same fraction
    lengths = np.array(host[2:4], dtype=np.float32)
    length = float(np.quantile(lengths, place - below)) if c > 1 else float(lengths[0])
    if c < 2 or host[4] == 0:
        return 0.0, length
    return float(np.median(host[0:2]) * 0.5), length


def root_spacing(neighbour_dist2: wp.array, curve_length: wp.array) -> float:
    """The groom's root spacing relative to its curves' length: the median over curves of the
    distance to the 4th nearest root (half of it: about the gap between neighbouring roots) over
    the curve's length. Medians keep outlier points and duplicated roots from moving it; curves
    shorter than a quarter of the groom's long length (the 95th percentile) are left out, so an
    undercoat or fuzz among long hair, however many, does not set it."""
    return groom_scales(neighbour_dist2, curve_length)[0]
