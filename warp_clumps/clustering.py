"""Trajectory clustering: resample, K nearest roots, pair distances, union-find, guard, dissolution."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import warp as wp

from .agglomerate import agglomerate
from .device_groom import DeviceGroom
from .kernels import centroid as ck
from .kernels import resample as rk
from .kernels import trajectory as tk
from .labels import connected_components, dense_labels, iota
from .neighbours import nearest_roots
from .params import ClumpParams
from .progress import ProgressCallback, report

__all__ = ["Resampled", "ClumpSlices", "Clustering", "resample", "nearest_roots", "cluster", "clump_slices"]

_log = logging.getLogger(__name__)

# largest resolution of the root hash grid per axis; cells hash into it, so it only bounds memory
_GRID_DIM = 128
# the threshold is at least this many root spacings (relative to length): see cluster()
SPACING_FLOOR = 2.0
# a budget's clumps come from merges alone; a few passes of member reassignment then even them out
# (on the threshold's clumps they changed the ARI by under 0.001 on every family, for their cost)
BUDGET_REFINE_PASSES = 3
# a budget's exchange: this share of its clumps is cut in two and merged back once (ARI at the true
# count up on every synthetic family; sparse_guides 0.750 -> 0.778 at commit ffeeee4's settings)
BUDGET_SWAP_SHARE = 0.1


@dataclass
class Resampled:
    """Curves sampled at arc lengths: ``samples [C, S]`` vec3, and per curve the samples
    that lie on it (``valid``), its length and its straightness (chord / arc)."""

    samples: wp.array
    valid: wp.array
    length: wp.array
    straightness: wp.array


def resample(dg: DeviceGroom, sample_count: int, spacing: wp.array | None = None,
             known_length: wp.array | None = None) -> Resampled:
    """Sample every curve at ``sample_count`` regular arc fractions, or at ``j * spacing[c]``.

    One launch over all curves. ``known_length`` (the ``length`` of an earlier result) skips the
    pass that measures the curves; the result then carries that array as its length and no
    straightness.
    """
    device = dg.device
    c = dg.curve_count
    none = wp.empty(0, dtype=wp.float32, device=device)
    out = Resampled(
        samples=wp.empty((c, sample_count), dtype=wp.vec3, device=device),
        valid=wp.empty(c, dtype=wp.int32, device=device),
        length=known_length if known_length is not None else wp.empty(c, dtype=wp.float32, device=device),
        straightness=none if known_length is not None else wp.empty(c, dtype=wp.float32, device=device),
    )
    use_fractions = 1 if spacing is None else 0
    if spacing is None:
        spacing = wp.zeros(c, dtype=wp.float32, device=device)
    # the kernel can keep curves whose spacing did not change (reuse = 0: every curve is sampled)
    wp.launch(rk.resample_curves, dim=c,
              inputs=[dg.points, dg.origin_vec, dg.curve_offsets, dg.curve_order, spacing, use_fractions,
                      spacing, 0, known_length if known_length is not None else none],
              outputs=[out.samples, out.valid, out.length, out.straightness], device=device)
    return out


@dataclass
class ClumpSlices:
    """Per clump: longest member length and centroid trajectory at ``S`` arc slices; per member:
    its positions at those slices (the tip past its end), how many slices it reaches, and the
    slice spacing they were taken at."""

    clump_length: wp.array
    centroid: wp.array
    sliced: Resampled
    spacing: wp.array
    slice_sum: wp.array
    slice_hits: wp.array

    @property
    def slice_samples(self) -> wp.array:
        return self.sliced.samples


def clump_slices(dg: DeviceGroom, label: wp.array, clump_count: int, curve_length: wp.array,
                 slice_count: int) -> ClumpSlices:
    """Centroid trajectories of all clumps: members resampled at their clump's arc slices and
    averaged per slice in order-independent fixed point."""
    device = dg.device
    c = dg.curve_count
    clump_length = wp.zeros(clump_count, dtype=wp.float32, device=device)
    wp.launch(ck.clump_longest_length, dim=c, inputs=[label, curve_length, clump_length], device=device)
    spacing = wp.empty(c, dtype=wp.float32, device=device)
    wp.launch(ck.slice_spacing, dim=c, inputs=[label, clump_length, slice_count], outputs=[spacing], device=device)
    sliced = resample(dg, slice_count, spacing, known_length=curve_length)
    every_clump = wp.full(clump_count, 1, dtype=wp.int32, device=device)
    slice_sum = wp.zeros((clump_count, slice_count, 3), dtype=wp.int64, device=device)
    slice_hits = wp.zeros((clump_count, slice_count), dtype=wp.int32, device=device)
    centroid = wp.empty((clump_count, slice_count), dtype=wp.vec3, device=device)
    wp.launch(ck.accumulate_slices, dim=(c, slice_count),
              inputs=[label, sliced.samples, sliced.valid, dg.inv_quantum, every_clump],
              outputs=[slice_sum, slice_hits], device=device)
    wp.launch(ck.finish_centroids, dim=clump_count, inputs=[slice_sum, slice_hits, dg.inv_quantum, every_clump],
              outputs=[centroid], device=device)
    return ClumpSlices(clump_length, centroid, sliced, spacing, slice_sum, slice_hits)


def member_spread(dg: DeviceGroom, label: wp.array, clump_count: int, slices: ClumpSlices,
                  resampled: Resampled, first_sample: int, window: int = 0) -> tuple[wp.array, wp.array]:
    """Per curve, the mean distance of its samples to its clump's centroid trajectory relative
    to the clump's longest curve; per clump, the largest of its members'."""
    device = dg.device
    spread = wp.empty(dg.curve_count, dtype=wp.float32, device=device)
    every_curve = wp.full(dg.curve_count, 1, dtype=wp.int32, device=device)
    clump_spread = wp.zeros(clump_count, dtype=wp.float32, device=device)
    wp.launch(ck.member_spread, dim=dg.curve_count,
              inputs=[label, resampled.samples, resampled.length, slices.centroid, slices.clump_length, first_sample,
                      window, every_curve],
              outputs=[spread, clump_spread], device=device)
    return spread, clump_spread


@dataclass
class Clustering:
    """What the clustering leaves on the device for the later stages.

    Attributes:
        label: int32 ``[C]`` clump id per curve, ``0..clump_count-1`` in the
            order of each clump's smallest curve index.
        clump_count: K.
        resampled: The curves at regular arc fractions.
        neighbour_index: int32 ``[C, neighbours]``, -1 padded.
        pair_distance: float32 ``[C, neighbours]`` relative trajectory distance.
    """

    label: wp.array
    clump_count: int
    resampled: Resampled
    neighbour_index: wp.array
    pair_distance: wp.array
    threshold: float = 0.0
    spacing: float = 0.0
    budget_met: bool = True
    rounds: dict | None = None


def neighbour_distances(dg: DeviceGroom, params: ClumpParams, progress: ProgressCallback = None,
                        exact: bool = False):
    """Resample, find the K nearest roots and their relative trajectory distances.

    Only distances under ``params.threshold`` decide anything (links, seeds, merges), so the
    search of a pair stops once its distance cannot fall under it, and such pairs get a value at
    or above the threshold; ``exact=True`` computes every distance in full.
    """
    device = dg.device
    resampled = resample(dg, params.samples)
    report(progress, "resample", 1.0)
    neighbour_index, _ = nearest_roots(dg, params.neighbours)
    report(progress, "neighbours", 1.0)
    pair_distance = wp.empty(neighbour_index.shape, dtype=wp.float32, device=device)
    wp.launch(tk.pair_distances, dim=neighbour_index.shape,
              inputs=[resampled.samples, resampled.length, neighbour_index, params.first_compared_sample,
                      params.search_window, 3.4e38 if exact else float(params.threshold)],
              outputs=[pair_distance], device=device)
    wp.launch(tk.copy_mirrored_distances, dim=neighbour_index.shape, inputs=[neighbour_index],
              outputs=[pair_distance], device=device)
    report(progress, "distances", 1.0)
    return resampled, neighbour_index, pair_distance


def root_spacing(neighbour_dist2: wp.array, curve_length: wp.array) -> float:
    """The groom's root spacing relative to its curves' length: the median over curves of the
    distance to the 4th nearest root (half of it: about the gap between neighbouring roots) over
    the curve's length. Medians keep outlier points and duplicated roots from moving it."""
    k = neighbour_dist2.shape[1]
    if k == 0 or neighbour_dist2.shape[0] < 2:
        return 0.0
    column = min(3, k - 1)
    dist2 = neighbour_dist2.numpy()[:, column].astype(np.float64)
    length = curve_length.numpy().astype(np.float64)
    ok = (dist2 < 1.0e38) & (length > 0.0)
    if not np.any(ok):
        return 0.0
    return float(np.median(np.sqrt(dist2[ok]) / length[ok]) * 0.5)


def cluster(dg: DeviceGroom, params: ClumpParams, progress: ProgressCallback = None,
            capture: bool = True) -> Clustering:
    """Cluster curves by trajectory.

    1. Resample every curve at ``params.samples`` arc fractions and find each curve's
       ``params.neighbours`` nearest roots.
    2. The effective threshold is ``params.threshold``, raised to ``SPACING_FLOOR`` root spacings
       (relative to length) on grooms whose roots lie further apart than that: curves a root gap
       apart cannot be told apart more finely. The guard widens by the floor's ratio to the
       default threshold.
    3. Starting partition: every curve alone (default), or with ``max_member_distance=0`` the spec's
       plain union-find over neighbour pairs whose trajectory distance is under the threshold.
    4. :func:`~warp_clumps.agglomerate.agglomerate`: clumps under ``min_clump_size`` join their
       nearest clump; then clumps merge by centroid-trajectory distance up to the threshold (the
       guard bounding each merged clump's spread), or down to the clump budget.
    """
    device = dg.device
    resampled = resample(dg, params.samples)
    report(progress, "resample", 1.0)
    neighbour_index, neighbour_dist2 = nearest_roots(dg, params.neighbours, progress=progress)
    report(progress, "neighbours", 1.0)
    spacing = root_spacing(neighbour_dist2, resampled.length)
    floor = SPACING_FLOOR * spacing
    threshold = max(params.threshold, floor)
    # the guard widens with the floor, by how far the floor lies above the default threshold; it
    # must not depend on the threshold itself, or a larger threshold could split more
    guard = params.max_member_distance * max(1.0, floor / ClumpParams.threshold)
    pair_distance = None
    if params.max_member_distance == 0.0:
        pair_distance = wp.empty(neighbour_index.shape, dtype=wp.float32, device=device)
        wp.launch(tk.pair_distances, dim=neighbour_index.shape,
                  inputs=[resampled.samples, resampled.length, neighbour_index, params.first_compared_sample,
                          params.search_window, float(threshold)],
                  outputs=[pair_distance], device=device)
        wp.launch(tk.copy_mirrored_distances, dim=neighbour_index.shape, inputs=[neighbour_index],
                  outputs=[pair_distance], device=device)
        start, start_count = dense_labels(connected_components(neighbour_index, pair_distance, threshold))
        report(progress, "union-find", 1.0)
    else:
        start, start_count = iota(dg.curve_count, device), dg.curve_count
    # every curve is sliced at one arc step, so slice j lies at the same arc length on every curve
    # (a member cut short reaches fewer slices); the step spans the 95th-percentile curve length
    lengths = resampled.length.numpy()
    step = float(np.quantile(lengths, 0.95)) / (params.samples - 1) if lengths.size else 1.0
    local_spacing = wp.full(dg.curve_count, max(step, 1.0e-30), dtype=wp.float32, device=device)
    sliced = resample(dg, params.samples, local_spacing, known_length=resampled.length)
    target = params.target_clump_count(dg.curve_count)
    merged = agglomerate(dg, start, start_count, neighbour_index, sliced, resampled.length,
                         sample_start=params.sample_start, window=params.search_window, min_size=params.min_clump_size,
                         threshold=threshold if params.max_member_distance > 0.0 else 0.0,
                         spread_bound=guard, target=target,
                         attach_cost=max(ClumpParams.threshold, SPACING_FLOOR * spacing),
                         refine_passes=0 if target is None else BUDGET_REFINE_PASSES,
                         swap_share=0.0 if target is None else BUDGET_SWAP_SHARE, capture=capture,
                         progress=progress)
    report(progress, "merge", 1.0)
    rounds = {"min_size": merged.min_size_rounds, "merge": merged.merge_rounds, "level": merged.level}
    return Clustering(merged.label, merged.clump_count, resampled, neighbour_index, pair_distance,
                      threshold=threshold, spacing=spacing, budget_met=merged.budget_met, rounds=rounds)
