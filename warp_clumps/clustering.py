"""Trajectory clustering: the stages from resampling to the final partition, driven by :func:`cluster`.

Each stage has its own orchestrator module beside its kernel module: :mod:`~warp_clumps.resample`,
:mod:`~warp_clumps.neighbours`, :mod:`~warp_clumps.link` (pair distances, union-find) and
:mod:`~warp_clumps.agglomerate` (minimum size, merges); :mod:`~warp_clumps.centroid` holds the clump
centroid slices and member spreads that the later stages share. Their public names stay importable
from here.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import warp as wp

from . import replay
from .agglomerate import agglomerate
from .centroid import ClumpSlices, MemberSpread, clump_slices, member_spread
from .device_groom import DeviceGroom
from .kernels import link as link_kernels
from .labels import dense_labels, iota
from .link import PairDistances, connected_components, neighbour_distances
from .neighbours import RootNeighbours, groom_scales, nearest_roots, root_spacing
from .params import ClumpParams
from .progress import ProgressCallback, report
from .resample import Resampled, resample

__all__ = ["Resampled", "ClumpSlices", "MemberSpread", "RootNeighbours", "PairDistances", "Clustering",
           "GroomTrajectories", "groom_trajectories", "resample", "nearest_roots", "root_spacing",
           "neighbour_distances", "cluster", "clump_slices", "member_spread"]

_log = logging.getLogger(__name__)

# the threshold is at least this many root spacings (relative to length): see cluster()
SPACING_FLOOR = 2.0
# a budget's clumps come from merges alone; a few passes of member reassignment then even them out
# (on the threshold's clumps they changed the ARI by under 0.001 on every family, for their cost)
BUDGET_REFINE_PASSES = 3
# a budget's exchange: this share of its clumps is cut in two and merged back once (ARI at the true
# count up on every synthetic family; sparse_guides 0.750 -> 0.778 at commit ffeeee4's settings)
BUDGET_SWAP_SHARE = 0.1
# a budget's pair distances are relative to the shorter clump's longest member, but to no less
# than this share of the groom's long length (its 95th percentile): stubble 0.4 long among hair 25
# long, each patch far from the next relative to its own length, took 42 of 43 clumps (the hair's
# ARI 0.0; 0.75 with this floor); a floor of 0.5 let bangs mix with the long hair behind them
# again (benchmarks/RESULTS.md, twelfth session)
BUDGET_LENGTH_FLOOR = 0.25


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
    # the 95th-percentile curve length
    long_length: float = 0.0
    # distinct places the roots are at
    root_places: int = 0


@dataclass
class GroomTrajectories:
    """The clustering's inputs that depend on the groom alone (for one ``samples`` and
    ``neighbours`` pair), kept on the :class:`~warp_clumps.device_groom.DeviceGroom` so that later
    calls on a resident groom skip their launches and reads.

    Attributes:
        resampled: The curves at ``samples`` regular arc fractions.
        neighbour_index: int32 ``[C, neighbours]``: every curve's nearest roots (rows, -1 padded).
        spacing: The groom's root spacing relative to its curves' length (see
            :func:`~warp_clumps.neighbours.root_spacing`).
        sliced: The curves sliced at one arc step, ``samples - 1`` steps spanning the
            95th-percentile curve length, so slice j lies at the same arc length on every curve.
        long_length: That 95th-percentile curve length.
        root_places: How many distinct places the roots are at.
        clump_graphs: The last call's first two clump graphs over these trajectories
            (:meth:`~warp_clumps.agglomerate.ClumpGraph.pooled`): a later call whose graphs have the
            same sizes reuses their buffers and replays their recorded loops. A call takes them
            for its duration (:meth:`take_graphs`), so a call made inside it (from a progress
            callback; calls from other threads wait, see :mod:`warp_clumps.locking`) makes its own.
    """

    resampled: Resampled
    neighbour_index: wp.array
    spacing: float
    sliced: Resampled
    long_length: float = 0.0
    root_places: int = 0
    clump_graphs: dict = field(default_factory=dict, repr=False, compare=False)

    def take_graphs(self) -> dict:
        """The kept clump graphs, for one call to use and :meth:`give_back_graphs`; none are left
        for a call made meanwhile."""
        graphs, self.clump_graphs = self.clump_graphs, {}
        return graphs

    def give_back_graphs(self, graphs: dict) -> None:
        self.clump_graphs = graphs


def groom_trajectories(dg: DeviceGroom, samples: int, neighbours: int,
                       progress: ProgressCallback = None) -> GroomTrajectories:
    """Find the curves' root neighbours, resample the curves and find the groom's scales, or take them from
    ``dg.derived`` when an earlier call on the same device groom computed them.

    They depend on the groom's geometry and these two parameters alone, and the geometry of a
    device groom does not change (see :func:`~warp_clumps.device_groom.upload_groom`). Only the
    last pair asked for is kept, so memory stays bounded (``C * (24 * samples + 4 * neighbours +
    16)`` bytes); :meth:`~warp_clumps.device_groom.DeviceGroom.forget_derived` frees it.
    """
    key = ("trajectories", int(samples), int(neighbours))
    kept = dg.derived.get(key)
    if kept is not None:
        report(progress, "neighbours", 1.0)
        report(progress, "resample", 1.0)
        return kept
    replay.refuse_while_recording("the groom's trajectories")
    device = dg.device
    # the neighbours first: they need only the roots, which an upload from host memory sends
    # before the points (the search runs while the points are still on their way)
    found = nearest_roots(dg, neighbours, progress=progress)
    report(progress, "neighbours", 1.0)
    resampled = resample(dg, samples)
    report(progress, "resample", 1.0)
    spacing, long_length = groom_scales(found.dist2, resampled.length, 0.95)
    # every curve is sliced at one arc step, so slice j lies at the same arc length on every curve
    # (a member cut short reaches fewer slices); the step spans the 95th-percentile curve length
    step = long_length / (samples - 1) if dg.curve_count else 1.0
    local_spacing = wp.full(dg.curve_count, max(step, 1.0e-30), dtype=wp.float32, device=device)
    sliced = resample(dg, samples, local_spacing, known_length=resampled.length)
    kept = GroomTrajectories(resampled, found.index, spacing, sliced, long_length, found.places)
    for other in [k for k in dg.derived if k[0] == "trajectories"]:
        del dg.derived[other]
    # recorded calls ran on the trajectories dropped: they go too (so only the last pair is kept)
    replay.forget(dg.derived)
    dg.derived[key] = kept
    return kept


def cluster(dg: DeviceGroom, params: ClumpParams, progress: ProgressCallback = None,
            capture: bool = True) -> Clustering:
    """Cluster curves by trajectory.

    1. Resample every curve at ``params.samples`` arc fractions and find each curve's
       ``params.neighbours`` nearest roots (:func:`groom_trajectories`: kept on the device groom
       for later calls).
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
    trajectories = groom_trajectories(dg, params.samples, params.neighbours, progress)
    resampled, spacing, sliced = trajectories.resampled, trajectories.spacing, trajectories.sliced
    neighbour_index = trajectories.neighbour_index
    floor = SPACING_FLOOR * spacing
    threshold = max(params.threshold, floor)
    # the guard widens with the floor, by how far the floor lies above the default threshold; it
    # must not depend on the threshold itself, or a larger threshold could split more
    guard = params.max_member_distance * max(1.0, floor / ClumpParams.threshold)
    pair_distance = None
    if params.max_member_distance == 0.0:
        pair_distance = wp.empty(neighbour_index.shape, dtype=wp.float32, device=device)
        wp.launch(link_kernels.pair_distances, dim=neighbour_index.shape,
                  inputs=[resampled.samples, resampled.length, neighbour_index, params.first_compared_sample,
                          params.search_window, float(threshold)],
                  outputs=[pair_distance], device=device)
        wp.launch(link_kernels.copy_mirrored_distances, dim=neighbour_index.shape, inputs=[neighbour_index],
                  outputs=[pair_distance], device=device)
        start, start_count = dense_labels(connected_components(neighbour_index, pair_distance, threshold))
        report(progress, "union-find", 1.0)
    else:
        start, start_count = iota(dg.curve_count, device), dg.curve_count
    target = params.target_clump_count(dg.curve_count)
    # (a call that raises drops them: the next one makes new graphs)
    graphs = trajectories.take_graphs() if capture else None
    merged = agglomerate(dg, start, start_count, neighbour_index, sliced, resampled.length,
                         sample_start=params.sample_start, window=params.search_window, min_size=params.min_clump_size,
                         threshold=threshold if params.max_member_distance > 0.0 else 0.0,
                         spread_bound=guard, target=target,
                         attach_cost=max(ClumpParams.threshold, SPACING_FLOOR * spacing),
                         length_floor=BUDGET_LENGTH_FLOOR * trajectories.long_length,
                         refine_passes=0 if target is None else BUDGET_REFINE_PASSES,
                         swap_share=0.0 if target is None else BUDGET_SWAP_SHARE,
                         singletons=params.max_member_distance != 0.0, capture=capture,
                         progress=progress, pool=graphs)
    if graphs is not None:
        trajectories.give_back_graphs(graphs)
    report(progress, "merge", 1.0)
    rounds = {"min_size": merged.min_size_rounds, "merge": merged.merge_rounds, "splits": merged.split_rounds,
              "level": merged.level}
    return Clustering(merged.label, merged.clump_count, resampled, neighbour_index, pair_distance,
                      threshold=threshold, spacing=spacing, budget_met=merged.budget_met, rounds=rounds,
                      long_length=trajectories.long_length, root_places=trajectories.root_places)
