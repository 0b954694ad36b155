"""Select stage: the most representative member of every clump becomes its guide (kernels:
``kernels/select.py``), and the chosen curves gathered into a guides groom."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import warp as wp

from . import replay
from .centroid import ClumpSlices
from .device_groom import DeviceGroom
from .groom import Groom
from .kernels import select as select_kernels
from .params import ClumpParams
from .readback import read_together
from .resample import Resampled

# selection scores the whole arc: skipping the root region (sample_start) made the median rank of
# the guide among long members by centre distance 0.125 instead of 0.091 on layered head hair
_FIRST_SCORED_SLICE = 0

__all__ = ["select_guides", "SelectedGuides", "selected_guides"]

# the guide points' buffers are sized for the groom's K longest curves, unless that is more than
# this many times K curves of mean length (plus the floor): then the exact count is read
_BOUND_SLACK = 4.0
_BOUND_FLOOR = 65536


def select_guides(dg: DeviceGroom, label: wp.array, clump_count: int, resampled: Resampled,
                  slices: ClumpSlices, params: ClumpParams) -> wp.array:
    """The most representative member of every clump (spec: Guide Selection).

    A member's score is its mean distance to the clump's centroid trajectory over every slice
    (root included, unlike the pair distance: a guide should be central from its root on; its
    tip standing in for slices past its end), weighted by
    ``1 + straightness_bias x p_s`` and ``1 + length_bias x p_l``, where the penalties are
    ``1 - straightness`` and ``1 - length / longest`` normalised by their spread over the clump's
    eligible members (0 for the straightest / longest, 1 for the least straight / shortest).
    Members shorter than ``min_length_ratio`` x the longest are not eligible. The lowest score
    wins, ties to the lower curve index.

    Returns:
        int32 ``[clump_count]``: the selected row (device curve index) per clump.
    """
    device = dg.device
    c = dg.curve_count
    distance = wp.empty(c, dtype=wp.float32, device=device)
    eligible = wp.empty(c, dtype=wp.int32, device=device)
    bend_low = wp.full(clump_count, 3.0e38, dtype=wp.float32, device=device)
    bend_high = wp.zeros(clump_count, dtype=wp.float32, device=device)
    short_high = wp.zeros(clump_count, dtype=wp.float32, device=device)
    wp.launch(select_kernels.measure_members, dim=c,
              inputs=[label, slices.slice_samples, slices.centroid, resampled.length, resampled.straightness,
                      slices.clump_length, _FIRST_SCORED_SLICE, float(params.min_length_ratio)],
              outputs=[distance, eligible, bend_low, bend_high, short_high], device=device)
    score = wp.empty(c, dtype=wp.float32, device=device)
    best = wp.full(clump_count, 3.4e38, dtype=wp.float32, device=device)
    wp.launch(select_kernels.score_members, dim=c,
              inputs=[label, distance, eligible, resampled.length, resampled.straightness, slices.clump_length,
                      bend_low, bend_high, short_high, float(params.straightness_bias), float(params.length_bias)],
              outputs=[score, best], device=device)
    guide = wp.full(clump_count, c, dtype=wp.int32, device=device)
    wp.launch(select_kernels.pick_best_member, dim=c, inputs=[label, score, best], outputs=[guide], device=device)
    return guide


@dataclass
class SelectedGuides:
    """The selected guide curves.

    The guide points are gathered on the device into buffers sized for the ``K`` longest curves
    of the groom (a bound known without reading the selection back); the host learns the guides'
    curves with the caller's other results (:meth:`host_reads`) and makes the groom
    (:meth:`finish`).

    Attributes:
        groom: The guides as a host groom, with the groom's attributes (None until :meth:`finish`).
        curve: int32 ``[K]`` on the host: each guide's curve index in the groom (None until
            :meth:`finish`).
        points: wp.vec3 on the device, local coordinates: guide ``k``'s points from ``offsets[k]``
            (the buffer's tail past ``offsets[K]`` is unused).
        offsets: int32 ``[K + 1]`` on the device, the guides' curve offsets.
        scene_points: As ``points``, scene coordinates (a groom handed over in device memory only;
            a host groom's own points serve, bit for bit, and are not read back).
        counts: int32 ``[K]`` on the host, the guides' vertex counts (None until :meth:`finish`).
        device_groom: The device groom they were selected from.
        curve_device: int32 ``[K]`` on the device, the guides' curve indices.
        counts_device: int32 ``[K]`` on the device, the guides' vertex counts.
    """

    groom: Groom | None
    curve: np.ndarray | None
    points: wp.array
    offsets: wp.array
    scene_points: wp.array | None
    counts: np.ndarray | None
    device_groom: DeviceGroom
    curve_device: wp.array
    counts_device: wp.array
    # (curves, counts, offsets, point indices, points) of the last host groom made, for replays
    _made: tuple | None = field(default=None, repr=False, compare=False)

    def host_reads(self) -> list[wp.array]:
        """The device arrays :meth:`finish` needs on the host, in its order."""
        if self.device_groom.groom is not None:
            return [self.curve_device]
        return [self.curve_device, self.counts_device, self.scene_points]

    def finish(self, *host: np.ndarray) -> SelectedGuides:
        """This selection with its host groom, from the arrays of :meth:`host_reads` read back."""
        dg = self.device_groom
        curve = np.asarray(host[0], dtype=np.int32)
        if dg.groom is not None:
            made = self._made
            if made is None or not np.array_equal(made[0], curve):
                # (a replayed call selects the same curves: their points are gathered once)
                counts = dg.groom.curve_vertex_counts[curve].astype(np.int32)
                offsets = np.concatenate([[0], np.cumsum(counts, dtype=np.int64)]).astype(np.int32)
                point_index = dg.groom._subset_point_index(curve, offsets)
                made = self._made = (curve.copy(), counts, offsets, point_index,
                                     np.take(dg.groom.points, point_index, axis=0))
            _, counts, offsets, point_index, points = made
            counts = counts.copy()
            guides = dg.groom._subset(curve, offsets.copy(), points.copy(), point_index)
        else:
            counts = np.asarray(host[1], dtype=np.int32)
            total = int(counts.sum(dtype=np.int64))
            scene_host = np.ascontiguousarray(host[2], dtype=np.float32).reshape(-1, 3)[:total]
            guides = Groom(scene_host, counts, curve_attributes={k: v[curve] for k, v in dg.curve_attributes.items()})
        return replace(self, groom=guides, curve=curve, counts=counts)


def selected_guides(dg: DeviceGroom, guide_curve: wp.array, points_on_host: bool = True) -> SelectedGuides:
    """The guide curves ``guide_curve`` (groom curve indices, one per clump) as a groom, its points
    copied on the device, so bit for bit the groom's; see :class:`SelectedGuides`. Nothing is read
    back to size them. With ``points_on_host=False`` the caller reads :meth:`SelectedGuides.host_reads`
    with its other results and passes them to :meth:`SelectedGuides.finish`."""
    device = dg.device
    k = guide_curve.shape[0]
    counts = wp.empty(k, dtype=wp.int32, device=device)
    offsets = wp.zeros(k + 1, dtype=wp.int32, device=device)
    if k:
        wp.launch(select_kernels.curve_lengths_in_points, dim=k, inputs=[dg.curve_offsets, guide_curve],
                  outputs=[counts], device=device)
        replay.inclusive_scan(counts, offsets[1:])
    bound = dg.guide_point_bound(k)
    if bound > _BOUND_SLACK * dg.point_count * k / max(dg.curve_count, 1) + _BOUND_FLOOR:
        # a few curves far longer than the rest would size every buffer for them: read the exact
        # count instead (one read more, on such grooms only)
        bound = int(replay.read(offsets[k : k + 1])[0])
    local = wp.empty(bound, dtype=wp.vec3, device=device)
    scene = wp.empty(bound, dtype=wp.vec3, device=device) if dg.groom is None else None
    for origin, out in ((dg.origin_vec, local), (wp.vec3(0.0, 0.0, 0.0), scene)):
        if out is not None and k:
            wp.launch(select_kernels.gather_curves, dim=(k, int(select_kernels.GATHER_LANES)),
                      inputs=[dg.points, origin, dg.curve_offsets, guide_curve, offsets], outputs=[out],
                      device=device)
    selected = SelectedGuides(None, None, local, offsets, scene, None, dg, guide_curve, counts)
    return selected.finish(*read_together(*selected.host_reads())) if points_on_host else selected
