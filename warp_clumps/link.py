"""Link stage: the relative trajectory distance of every (curve, root neighbour) pair, and
union-find over the pairs closer than the threshold (kernels: ``kernels/link.py``)."""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from . import replay
from .device_groom import DeviceGroom
from .kernels import link as link_kernels
from .labels import iota
from .neighbours import RootNeighbours, nearest_roots
from .params import ClumpParams
from .progress import ProgressCallback, report
from .resample import Resampled, resample

__all__ = ["PairDistances", "pair_distances", "neighbour_distances", "connected_components"]

# the cutoff of a search that computes every distance in full
_NO_CUTOFF = 3.4e38


def pair_distances(resampled: Resampled, neighbour_index: wp.array, first_sample: int, window: int,
                   cutoff: float) -> wp.array:
    """float32 ``[C, K]`` relative trajectory distance of every (curve, neighbour) pair, infinite
    for padding; exact under ``cutoff``, a value at or above it otherwise. A pair listed both ways is
    computed once and copied to its mirror."""
    device = neighbour_index.device
    pair_distance = wp.empty(neighbour_index.shape, dtype=wp.float32, device=device)
    wp.launch(link_kernels.pair_distances, dim=neighbour_index.shape,
              inputs=[resampled.samples, resampled.length, neighbour_index, first_sample, window, float(cutoff)],
              outputs=[pair_distance], device=device)
    wp.launch(link_kernels.copy_mirrored_distances, dim=neighbour_index.shape, inputs=[neighbour_index],
              outputs=[pair_distance], device=device)
    return pair_distance


@dataclass
class PairDistances:
    """The curves resampled, their root neighbours and the pairs' relative trajectory distances.

    Attributes:
        resampled: The curves at ``params.samples`` regular arc fractions.
        neighbours: The K nearest roots of every curve.
        distance: float32 ``[C, K]``, aligned with ``neighbours.index``.
    """

    resampled: Resampled
    neighbours: RootNeighbours
    distance: wp.array


def neighbour_distances(dg: DeviceGroom, params: ClumpParams, progress: ProgressCallback = None,
                        exact: bool = False) -> PairDistances:
    """Resample, find the K nearest roots and their relative trajectory distances.

    Only distances under ``params.threshold`` decide anything (links, seeds, merges), so the
    search of a pair stops once its distance cannot fall under it, and such pairs get a value at
    or above the threshold; ``exact=True`` computes every distance in full.
    """
    resampled = resample(dg, params.samples)
    report(progress, "resample", 1.0)
    neighbours = nearest_roots(dg, params.neighbours)
    report(progress, "neighbours", 1.0)
    distance = pair_distances(resampled, neighbours.index, params.first_compared_sample, params.search_window,
                              _NO_CUTOFF if exact else params.threshold)
    report(progress, "distances", 1.0)
    return PairDistances(resampled, neighbours, distance)


def connected_components(
    neighbour_index: wp.array, pair_distance: wp.array, threshold: float
) -> wp.array:
    """Union-find over the (curve, neighbour) pairs closer than ``threshold``.

    Hooking and path compression are repeated until a device flag says no
    root changed; every component ends labelled by its smallest curve index,
    whatever the thread order.

    Returns:
        int32 ``[C]``: the smallest curve index of each curve's component.
    """
    device = neighbour_index.device
    curve_count, k = neighbour_index.shape
    parent = iota(curve_count, device)
    changed = wp.zeros(1, dtype=wp.int32, device=device)
    # each pass at least halves the depth of every chain of roots: this bound is never met
    for _ in range(64 + curve_count.bit_length() * 4):
        changed.zero_()
        if k:
            wp.launch(link_kernels.hook_edges, dim=(curve_count, k),
                      inputs=[neighbour_index, pair_distance, float(threshold)],
                      outputs=[parent, changed], device=device)
        wp.launch(link_kernels.compress_paths, dim=curve_count, inputs=[parent], device=device)
        if int(replay.read(changed)[0]) == 0:
            break
    return parent
