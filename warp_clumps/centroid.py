"""Clump centroid trajectories at arc slices and each member's spread about them (kernels:
``kernels/centroid.py``): what guide selection and generation score against, and the
member-distance figures of the result."""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from .device_groom import DeviceGroom
from .kernels import centroid as centroid_kernels
from .labels import ClumpMembers
from .resample import Resampled, resample

__all__ = ["ClumpSlices", "clump_slices", "MemberSpread", "member_spread"]


@dataclass
class ClumpSlices:
    """Per clump: longest member length and centroid trajectory at ``S`` arc slices; per member:
    its positions at those slices (the tip past its end), how many slices it reaches, and the
    slice spacing they were taken at; the clumps' rows they were made from."""

    clump_length: wp.array
    centroid: wp.array
    sliced: Resampled
    spacing: wp.array
    slice_sum: wp.array
    slice_hits: wp.array
    members: ClumpMembers

    @property
    def slice_samples(self) -> wp.array:
        return self.sliced.samples


def clump_slices(dg: DeviceGroom, label: wp.array, members: ClumpMembers, clump_count: int, curve_length: wp.array,
                 slice_count: int) -> ClumpSlices:
    """Centroid trajectories of all clumps: members resampled at their clump's arc slices and
    averaged per slice in order-independent fixed point.

    Args:
        dg: The device groom.
        label: int32 ``[C]`` clump of each row.
        members: The same clumps' rows (:func:`warp_clumps.labels.clump_members`).
        clump_count: K.
        curve_length: float32 ``[C]`` arc length of each row's curve.
        slice_count: S, slices per clump.

    Returns:
        The :class:`ClumpSlices`.
    """
    device = dg.device
    c = dg.curve_count
    clump_length = wp.zeros(clump_count, dtype=wp.float32, device=device)
    wp.launch(centroid_kernels.clump_longest_length, dim=c, inputs=[label, curve_length, clump_length], device=device)
    spacing = wp.empty(c, dtype=wp.float32, device=device)
    wp.launch(centroid_kernels.slice_spacing, dim=c, inputs=[label, clump_length, slice_count], outputs=[spacing],
              device=device)
    sliced = resample(dg, slice_count, spacing, known_length=curve_length)
    every_clump = wp.full(clump_count, 1, dtype=wp.int32, device=device)
    slice_sum = wp.zeros((clump_count, slice_count, 3), dtype=wp.int64, device=device)
    slice_hits = wp.zeros((clump_count, slice_count), dtype=wp.int32, device=device)
    centroid = wp.empty((clump_count, slice_count), dtype=wp.vec3, device=device)
    wp.launch(centroid_kernels.sum_slices, dim=(members.chunk_bound, slice_count),
              inputs=[*members.chunk_inputs(), sliced.samples, sliced.valid, dg.inv_quantum],
              outputs=[slice_sum, slice_hits], device=device)
    wp.launch(centroid_kernels.finish_centroids, dim=clump_count,
              inputs=[slice_sum, slice_hits, dg.inv_quantum, every_clump], outputs=[centroid], device=device)
    return ClumpSlices(clump_length, centroid, sliced, spacing, slice_sum, slice_hits, members)


@dataclass
class MemberSpread:
    """How far members lie from their clump's centroid trajectory, relative to the clump's longest
    curve: ``curve`` float32 ``[C]`` per curve (device rows), ``clump`` float32 ``[K]`` the largest
    of each clump's members'."""

    curve: wp.array
    clump: wp.array


def member_spread(dg: DeviceGroom, label: wp.array, clump_count: int, slices: ClumpSlices,
                  resampled: Resampled, first_sample: int, window: int = 0) -> MemberSpread:
    """Per curve, the mean distance of its samples to its clump's centroid trajectory relative
    to the clump's longest curve; per clump, the largest of its members'."""
    device = dg.device
    spread = MemberSpread(curve=wp.empty(dg.curve_count, dtype=wp.float32, device=device),
                          clump=wp.zeros(clump_count, dtype=wp.float32, device=device))
    every_curve = wp.full(dg.curve_count, 1, dtype=wp.int32, device=device)
    wp.launch(centroid_kernels.member_spread, dim=dg.curve_count,
              inputs=[label, resampled.samples, resampled.length, slices.centroid, slices.clump_length, first_sample,
                      window, every_curve],
              outputs=[spread.curve, spread.clump], device=device)
    return spread
