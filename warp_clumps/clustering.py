"""Trajectory clustering: resample, K nearest roots, pair distances, union-find, guard, dissolution."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import warp as wp

from .device_groom import DeviceGroom
from .kernels import centroid as ck
from .kernels import merge as mk
from .kernels import resample as rk
from .kernels import seeds as sk
from .kernels import trajectory as tk
from .labels import clump_sizes, connected_components, dense_labels, iota, smallest_members
from .neighbours import nearest_roots
from .params import ClumpParams
from .progress import ProgressCallback, report

__all__ = ["Resampled", "ClumpSlices", "Clustering", "resample", "nearest_roots", "cluster", "clump_slices"]

_log = logging.getLogger(__name__)

# largest resolution of the root hash grid per axis; cells hash into it, so it only bounds memory
_GRID_DIM = 128
# how many rounds of the parallel seed cover run before the rest are made seeds at once
_MAX_SEED_ROUNDS = 64
# seed rounds launched between two reads of the "still undecided" flag
_SEED_ROUNDS_PER_READ = 4
# how many times an over-spread clump may be split again, at half the link radius each time
_MAX_SPLIT_ROUNDS = 8
# rounds of centroid-linkage merging after a split
_MAX_MERGE_ROUNDS = 32
# passes of small-clump dissolution
_MAX_DISSOLVE_PASSES = 8


@dataclass
class Resampled:
    """Curves sampled at arc lengths: ``samples [C, S]`` vec3, and per curve the samples
    that lie on it (``valid``), its length and its straightness (chord / arc)."""

    samples: wp.array
    valid: wp.array
    length: wp.array
    straightness: wp.array


def resample(dg: DeviceGroom, sample_count: int, spacing: wp.array | None = None,
             previous: tuple[Resampled, wp.array] | None = None,
             known_length: wp.array | None = None) -> Resampled:
    """Sample every curve at ``sample_count`` regular arc fractions, or at ``j * spacing[c]``.

    One launch over all curves. ``previous`` (an earlier result and its
    spacing) is updated in place, recomputing only the curves whose spacing
    changed. ``known_length`` (the ``length`` of an earlier result) skips the
    pass that measures the curves; the result then carries that array as its
    length and no straightness.
    """
    device = dg.device
    c = dg.curve_count
    none = wp.empty(0, dtype=wp.float32, device=device)
    if previous is not None:
        out, previous_spacing = previous
    else:
        out = Resampled(
            samples=wp.empty((c, sample_count), dtype=wp.vec3, device=device),
            valid=wp.empty(c, dtype=wp.int32, device=device),
            length=known_length if known_length is not None else wp.empty(c, dtype=wp.float32, device=device),
            straightness=none if known_length is not None else wp.empty(c, dtype=wp.float32, device=device),
        )
    use_fractions = 1 if spacing is None else 0
    if spacing is None:
        spacing = wp.zeros(c, dtype=wp.float32, device=device)
    if previous is None:
        previous_spacing = spacing
    wp.launch(rk.resample_curves, dim=c,
              inputs=[dg.points, dg.origin_vec, dg.curve_offsets, dg.curve_order, spacing, use_fractions,
                      previous_spacing, int(previous is not None),
                      known_length if known_length is not None else none],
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
                 slice_count: int, previous: ClumpSlices | None = None,
                 dirty_clump: wp.array | None = None) -> ClumpSlices:
    """Centroid trajectories of all clumps: members resampled at their clump's arc slices and
    averaged per slice in order-independent fixed point.

    With ``previous`` (same curves), members whose clump kept its longest length are not
    resampled again. With ``dirty_clump`` as well (same clump ids as ``previous``), only the
    flagged clumps' sums and centroids are rebuilt; the rest are kept bit for bit.
    """
    device = dg.device
    c = dg.curve_count
    clump_length = wp.zeros(clump_count, dtype=wp.float32, device=device)
    wp.launch(ck.clump_longest_length, dim=c, inputs=[label, curve_length, clump_length], device=device)
    spacing = wp.empty(c, dtype=wp.float32, device=device)
    wp.launch(ck.slice_spacing, dim=c, inputs=[label, clump_length, slice_count], outputs=[spacing], device=device)
    sliced = resample(dg, slice_count, spacing, None if previous is None else (previous.sliced, previous.spacing),
                      known_length=curve_length)
    if dirty_clump is not None and previous is not None:
        slice_sum, slice_hits, centroid = previous.slice_sum, previous.slice_hits, previous.centroid
        wp.launch(ck.clear_dirty_sums, dim=(clump_count, slice_count), inputs=[dirty_clump],
                  outputs=[slice_sum, slice_hits], device=device)
    else:
        dirty_clump = wp.full(clump_count, 1, dtype=wp.int32, device=device)
        slice_sum = wp.zeros((clump_count, slice_count, 3), dtype=wp.int64, device=device)
        slice_hits = wp.zeros((clump_count, slice_count), dtype=wp.int32, device=device)
        centroid = wp.empty((clump_count, slice_count), dtype=wp.vec3, device=device)
    wp.launch(ck.accumulate_slices, dim=(c, slice_count),
              inputs=[label, sliced.samples, sliced.valid, dg.inv_quantum, dirty_clump],
              outputs=[slice_sum, slice_hits], device=device)
    wp.launch(ck.finish_centroids, dim=clump_count, inputs=[slice_sum, slice_hits, dg.inv_quantum, dirty_clump],
              outputs=[centroid], device=device)
    return ClumpSlices(clump_length, centroid, sliced, spacing, slice_sum, slice_hits)


def renumber_slices(slices: ClumpSlices, old_label: wp.array, new_label: wp.array, new_count: int) -> ClumpSlices:
    """The same centroid trajectories under new clump ids (``new_label`` renumbers ``old_label``
    clump for clump), without recomputing them: bit for bit what :func:`clump_slices` would give."""
    device = old_label.device
    old_count = slices.clump_length.shape[0]
    slice_count = slices.centroid.shape[1]
    new_id = wp.full(old_count, -1, dtype=wp.int32, device=device)
    wp.launch(ck.map_clump_ids, dim=old_label.shape[0], inputs=[old_label, new_label, new_id], device=device)
    out = ClumpSlices(
        clump_length=wp.empty(new_count, dtype=wp.float32, device=device),
        centroid=wp.empty((new_count, slice_count), dtype=wp.vec3, device=device),
        sliced=slices.sliced,
        spacing=slices.spacing,
        slice_sum=wp.empty((new_count, slice_count, 3), dtype=wp.int64, device=device),
        slice_hits=wp.empty((new_count, slice_count), dtype=wp.int32, device=device),
    )
    wp.launch(ck.renumber_clumps, dim=old_count,
              inputs=[new_id, slices.clump_length, slices.centroid, slices.slice_sum, slices.slice_hits],
              outputs=[out.clump_length, out.centroid, out.slice_sum, out.slice_hits], device=device)
    return out


def member_spread(dg: DeviceGroom, label: wp.array, clump_count: int, slices: ClumpSlices,
                  resampled: Resampled, first_sample: int, window: int = 0,
                  previous: tuple[wp.array, wp.array] | None = None) -> tuple[wp.array, wp.array]:
    """Per curve, the mean distance of its samples to its clump's centroid trajectory relative
    to the clump's longest curve; per clump, the largest of its members'. ``previous`` (the
    per-curve spreads of the last call and a dirty flag per curve) recomputes only dirty curves."""
    device = dg.device
    if previous is None:
        spread = wp.empty(dg.curve_count, dtype=wp.float32, device=device)
        dirty = wp.full(dg.curve_count, 1, dtype=wp.int32, device=device)
    else:
        spread, dirty = previous
    clump_spread = wp.zeros(clump_count, dtype=wp.float32, device=device)
    wp.launch(ck.member_spread, dim=dg.curve_count,
              inputs=[label, resampled.samples, resampled.length, slices.centroid, slices.clump_length, first_sample,
                      window, dirty],
              outputs=[spread, clump_spread], device=device)
    return spread, clump_spread


def _split_spread_clumps(dg: DeviceGroom, label: wp.array, clump_count: int, neighbour_index: wp.array,
                         pair_distance: wp.array, resampled: Resampled, params: ClumpParams,
                         progress: ProgressCallback):
    """Split over-spread clumps around seeds (see :func:`cluster`). Returns the labels, their
    count, and the centroid trajectories and spreads of those labels (None when the last round
    still split: they would be of the labels before it)."""
    device = dg.device
    c = dg.curve_count
    radius = float(params.threshold)
    state = wp.empty(c, dtype=wp.int32, device=device)
    state_next = wp.empty(c, dtype=wp.int32, device=device)
    priority = wp.empty(c, dtype=wp.int64, device=device)
    flag = wp.zeros(1, dtype=wp.int32, device=device)
    slices = None
    spread_state = None
    for split_round in range(_MAX_SPLIT_ROUNDS):
        slices = clump_slices(dg, label, clump_count, resampled.length, params.samples, slices)
        spread, clump_spread = member_spread(dg, label, clump_count, slices, resampled, params.first_compared_sample,
                                             params.search_window, spread_state)
        flag.zero_()
        wp.launch(sk.prepare_split, dim=c,
                  inputs=[label, clump_spread, float(params.max_member_distance), neighbour_index, pair_distance,
                          radius], outputs=[state, priority, flag], device=device)
        to_split = int(flag.numpy()[0])
        if to_split == 0:
            return label, clump_count, (slices, spread, clump_spread)
        _log.debug("guard round %d: splitting clumps holding %d curves (link radius %g)", split_round, to_split, radius)
        # rounds go in batches between reads of the flag: a round after the cover is complete
        # changes nothing, so the batch gives the same states as stopping at once
        converged = False
        for seed_round in range(_MAX_SEED_ROUNDS):
            flag.zero_()
            wp.launch(sk.seed_round, dim=c,
                      inputs=[label, neighbour_index, pair_distance, radius, priority, state, 0],
                      outputs=[state_next, flag], device=device)
            state, state_next = state_next, state
            if seed_round % _SEED_ROUNDS_PER_READ == _SEED_ROUNDS_PER_READ - 1 and int(flag.numpy()[0]) == 0:
                converged = True
                break
        if not converged:
            # the rest are made seeds at once
            wp.launch(sk.seed_round, dim=c,
                      inputs=[label, neighbour_index, pair_distance, radius, priority, state, 1],
                      outputs=[state_next, flag], device=device)
            state, state_next = state_next, state
        # one more pass so curves next to the last seeds are covered rather than left undecided
        wp.launch(sk.seed_round, dim=c, inputs=[label, neighbour_index, pair_distance, radius, priority, state, 1],
                  outputs=[state_next, flag], device=device)
        state, state_next = state_next, state
        representative = smallest_members(label, clump_count)
        seeded = wp.empty(c, dtype=wp.int32, device=device)
        wp.launch(sk.join_nearest_seed, dim=c,
                  inputs=[label, representative, neighbour_index, pair_distance, radius, state], outputs=[seeded],
                  device=device)
        label, clump_count = dense_labels(seeded)
        dirty = wp.empty(c, dtype=wp.int32, device=device)
        wp.launch(sk.mark_touched, dim=c, inputs=[state, dirty], device=device)
        spread_state = (spread, dirty)
        radius *= 0.5
        report(progress, "guard", (split_round + 1) / _MAX_SPLIT_ROUNDS)
    return label, clump_count, None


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
        slices: The clumps' centroid trajectories, when the last stage left them valid, else None.
    """

    label: wp.array
    clump_count: int
    resampled: Resampled
    neighbour_index: wp.array
    pair_distance: wp.array
    slices: ClumpSlices | None = None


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


def _merge_under_bound(dg: DeviceGroom, label: wp.array, clump_count: int, neighbour_index: wp.array,
                       pair_distance: wp.array, resampled: Resampled, params: ClumpParams,
                       progress: ProgressCallback, known=None):
    """Merge linked clumps by centroid linkage while a conservative estimate says the spread bound
    holds, so the pieces of a split chain grow back to clumps as large as the bound allows.

    Each round, every clump proposes its cheapest feasible linked clump; the smaller of a pair
    moves, a clump that receives does not move, and a target takes all its givers when the sum of
    their pulls on its centroid keeps the bound (else only its cheapest giver).

    ``known`` (centroid trajectories and spreads of ``label``) spares the first round computing
    them. Returns dense labels, their count, and their centroid trajectories (None when the last
    round still merged)."""
    device = dg.device
    merges = wp.zeros(1, dtype=wp.int32, device=device)
    bound = float(params.max_member_distance)
    inv_quantum = float(2.0**40 / max(bound, 1e-30) / max(dg.curve_count, 1))
    # clump ids stay those of the first round (a merged clump takes its target's id), so the
    # sums and spreads of clumps no merge touched carry over; ids are made dense at the end
    count = clump_count
    dirty_clump = None
    slices = None if known is None else known[0]
    spread_state = None
    best = wp.empty(count, dtype=wp.int64, device=device)
    receives = wp.empty(count, dtype=wp.int32, device=device)
    inflow = wp.empty(count, dtype=wp.int64, device=device)
    best_giver = wp.empty(count, dtype=wp.int64, device=device)
    merge_into = wp.empty(count, dtype=wp.int32, device=device)
    changed = wp.empty(count, dtype=wp.int32, device=device)
    link_count = wp.zeros(1, dtype=wp.int32, device=device)
    link_from = link_to = wp.empty(0, dtype=wp.int32, device=device)
    wp.launch(mk.collect_cross_links, dim=neighbour_index.shape,
              inputs=[label, neighbour_index, pair_distance, float(params.threshold), 0],
              outputs=[link_from, link_to, link_count], device=device)
    links = int(link_count.numpy()[0])
    if links:
        link_from = wp.empty(links, dtype=wp.int32, device=device)
        link_to = wp.empty(links, dtype=wp.int32, device=device)
        link_count.zero_()
        wp.launch(mk.collect_cross_links, dim=neighbour_index.shape,
                  inputs=[label, neighbour_index, pair_distance, float(params.threshold), 1],
                  outputs=[link_from, link_to, link_count], device=device)
    settled = links == 0
    for merge_round in range(_MAX_MERGE_ROUNDS):
        if links == 0:
            break
        if merge_round == 0 and known is not None:
            slices, spread, clump_spread = known
        else:
            slices = clump_slices(dg, label, count, resampled.length, params.samples, slices, dirty_clump)
            spread, clump_spread = member_spread(dg, label, count, slices, resampled,
                                                 params.first_compared_sample, params.search_window, spread_state)
        size = clump_sizes(label, count)
        best.fill_(9223372036854775807)
        wp.launch(mk.propose_merges, dim=links,
                  inputs=[label, link_from, link_to, slices.centroid, slices.clump_length, clump_spread, size,
                          params.first_compared_sample, params.search_window, bound],
                  outputs=[best], device=device)
        receives.zero_()
        wp.launch(mk.mark_receivers, dim=count, inputs=[best, size], outputs=[receives], device=device)
        inflow.zero_()
        best_giver.fill_(9223372036854775807)
        wp.launch(mk.gather_givers, dim=count, inputs=[best, size, receives, bound, inv_quantum],
                  outputs=[inflow, best_giver], device=device)
        changed.zero_()
        merges.zero_()
        wp.launch(mk.accept_givers, dim=count,
                  inputs=[best, size, clump_spread, receives, inflow, best_giver, bound, inv_quantum],
                  outputs=[merge_into, merges, changed], device=device)
        if int(merges.numpy()[0]) == 0:
            settled = True
            break
        merged = wp.empty_like(label)
        dirty = wp.empty_like(label)
        wp.launch(mk.apply_merges, dim=dg.curve_count, inputs=[label, merge_into, changed], outputs=[merged, dirty],
                  device=device)
        label = merged
        spread_state = (spread, dirty)
        dirty_clump = wp.clone(changed)
        report(progress, "merge", (merge_round + 1) / _MAX_MERGE_ROUNDS)
    dense, dense_count = dense_labels(label)
    if not settled or slices is None:
        return dense, dense_count, None
    return dense, dense_count, renumber_slices(slices, label, dense, dense_count)


def _dissolve_small_clumps(dg: DeviceGroom, label: wp.array, clump_count: int, neighbour_index: wp.array,
                           resampled: Resampled, params: ClumpParams, known: ClumpSlices | None = None):
    """Move the curves of clumps under ``min_clump_size`` into the nearest larger clump.

    Each such curve looks at the clumps of its K neighbours that hold at least
    ``min_clump_size`` curves and joins the one whose centroid trajectory it
    lies nearest to; with the guard on, only if that distance is within
    ``max_member_distance``. Passes repeat while curves move, so a chain of
    small clumps drains into a large one. A curve with no such clump among its
    neighbours stays, and its clump is kept even though it is small.

    ``known`` (the centroid trajectories of ``label``) spares the first pass computing them.
    Returns the labels, their count and their centroid trajectories (None when the last pass
    still moved curves).
    """
    if params.min_clump_size <= 1:
        return label, clump_count, known
    device = dg.device
    bound = params.max_member_distance if params.max_member_distance > 0.0 else 3.4e38
    changed = wp.zeros(1, dtype=wp.int32, device=device)
    # clump ids stay those of the first pass, so the centroids of clumps no curve left or joined
    # carry over; ids are made dense at the end
    count = clump_count
    slices = known
    dirty_clump = None
    settled = False
    for dissolve_pass in range(_MAX_DISSOLVE_PASSES):
        if dissolve_pass > 0 or slices is None:
            slices = clump_slices(dg, label, count, resampled.length, params.samples, slices, dirty_clump)
        size = clump_sizes(label, count)
        rank = smallest_members(label, count)
        changed.zero_()
        moved = wp.empty_like(label)
        wp.launch(mk.absorb_small_clumps, dim=dg.curve_count,
                  inputs=[label, size, neighbour_index, resampled.samples, resampled.length, slices.centroid,
                          slices.clump_length, params.first_compared_sample, params.search_window,
                          int(params.min_clump_size), float(bound), rank],
                  outputs=[moved, changed], device=device)
        if int(changed.numpy()[0]) == 0:
            settled = True
            break
        dirty_clump = wp.zeros(count, dtype=wp.int32, device=device)
        wp.launch(mk.mark_moved, dim=dg.curve_count, inputs=[label, moved, dirty_clump], device=device)
        label = moved
    dense, dense_count = dense_labels(label)
    if not settled:
        return dense, dense_count, None
    return dense, dense_count, renumber_slices(slices, label, dense, dense_count)


def cluster(dg: DeviceGroom, params: ClumpParams, progress: ProgressCallback = None) -> Clustering:
    """Cluster curves by trajectory, following the spec's Clustering section.

    1. Resample every curve at ``params.samples`` arc fractions.
    2. Find each curve's ``params.neighbours`` nearest roots.
    3. Link each (curve, neighbour) pair whose relative trajectory distance is
       under ``params.threshold``; union-find gives the components.
    4. Chaining guard (``params.max_member_distance > 0``): a component whose
       members stray further than that from its centroid trajectory is split
       around seed curves (each member joining its nearest linked seed;
       repeated at half the link radius while any piece is still too spread),
       then linked pieces merge back by centroid linkage for as long as the
       merged clump is estimated (conservatively) to keep every member within the bound.
    5. Clumps under ``params.min_clump_size`` are dissolved: each curve joins
       the larger clump among its neighbours' whose centroid trajectory it
       lies nearest to (with the guard on, only within ``max_member_distance``).
       A curve with no such clump keeps its own.
    """
    resampled, neighbour_index, pair_distance = neighbour_distances(dg, params, progress)
    label, clump_count = dense_labels(connected_components(neighbour_index, pair_distance, params.threshold))
    report(progress, "union-find", 1.0)
    slices = None
    if params.max_member_distance > 0.0:
        label, clump_count, known = _split_spread_clumps(dg, label, clump_count, neighbour_index, pair_distance,
                                                         resampled, params, progress)
        label, clump_count, slices = _merge_under_bound(dg, label, clump_count, neighbour_index, pair_distance,
                                                        resampled, params, progress, known)
    report(progress, "guard", 1.0)
    label, clump_count, slices = _dissolve_small_clumps(dg, label, clump_count, neighbour_index, resampled, params,
                                                        slices)
    report(progress, "dissolve", 1.0)
    return Clustering(label, clump_count, resampled, neighbour_index, pair_distance, slices)
