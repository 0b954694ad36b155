"""Select stage: the most representative member of every clump becomes its guide (kernels:
``kernels/select.py``), and the chosen curves gathered into a guides groom."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import warp as wp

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

    Attributes:
        groom: The guides as a host groom, with the groom's curve attributes (None until
            :meth:`with_points` when ``selected_guides(..., points_on_host=False)``).
        curve: int32 ``[K]`` on the host: each guide's curve index in the groom.
        points: ``[guide points]`` wp.vec3 on the device, local coordinates.
        offsets: int32 ``[K + 1]`` on the device, the guides' curve offsets.
        scene_points: ``[guide points]`` wp.vec3 on the device, scene coordinates.
        counts: int32 ``[K]`` on the host, the guides' vertex counts.
        device_groom: The device groom they were selected from.
    """

    groom: Groom | None
    curve: np.ndarray
    points: wp.array
    offsets: wp.array
    scene_points: wp.array
    counts: np.ndarray
    device_groom: DeviceGroom

    def with_points(self, scene_host: np.ndarray) -> SelectedGuides:
        """This selection with its host groom, from ``scene_points`` read back (``[guide points, 3]``)."""
        dg = self.device_groom
        scene_host = np.ascontiguousarray(scene_host, dtype=np.float32).reshape(-1, 3)
        offsets = np.concatenate([[0], np.cumsum(self.counts)]).astype(np.int32)
        if dg.groom is not None:
            guides = dg.groom._subset(self.curve, offsets, scene_host, None)
        else:
            guides = Groom(scene_host, self.counts,
                           curve_attributes={k: v[self.curve] for k, v in dg.curve_attributes.items()})
        return replace(self, groom=guides)


def selected_guides(dg: DeviceGroom, guide_curve: wp.array, points_on_host: bool = True) -> SelectedGuides:
    """The guide curves ``guide_curve`` (groom curve indices, one per clump) as a groom, its points
    copied on the device, so bit for bit the groom's; see :class:`SelectedGuides`. With
    ``points_on_host=False`` the points stay on the device (``scene_points``) for the caller to
    read with its other results and pass to :meth:`SelectedGuides.with_points`."""
    groom = dg.groom
    if groom is not None:
        source = guide_curve.numpy()
        counts = groom.curve_vertex_counts[source]
    else:  # a groom handed over in device memory: the guides' vertex counts from its offsets
        device_counts = wp.empty(guide_curve.shape[0], dtype=wp.int32, device=dg.device)
        wp.launch(select_kernels.curve_lengths_in_points, dim=guide_curve.shape[0],
                  inputs=[dg.curve_offsets, guide_curve], outputs=[device_counts], device=dg.device)
        source, counts = read_together(guide_curve, device_counts)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    guide_offsets = wp.array(offsets, dtype=wp.int32, device=dg.device)
    local = wp.empty(int(offsets[-1]), dtype=wp.vec3, device=dg.device)
    scene = wp.empty(int(offsets[-1]), dtype=wp.vec3, device=dg.device)
    for origin, out in ((dg.origin_vec, local), (wp.vec3(0.0, 0.0, 0.0), scene)):
        wp.launch(select_kernels.gather_curves, dim=guide_curve.shape[0],
                  inputs=[dg.points, origin, dg.curve_offsets, guide_curve, guide_offsets], outputs=[out],
                  device=dg.device)
    selected = SelectedGuides(None, source, local, guide_offsets, scene, np.asarray(counts, dtype=np.int32), dg)
    return selected.with_points(scene.numpy()) if points_on_host else selected
