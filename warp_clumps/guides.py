"""Guides per clump: selection or generation, then clump width, radius and colours."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .attributes import column_inv_quantum, float_columns, mode_per_group, split_columns
from .clustering import ClumpSlices, Resampled, clump_slices
from .device_groom import DeviceGroom
from .groom import Groom
from .kernels import binning as bk
from .kernels import select as select_kernels
from .kernels import slab as sk
from .params import ClumpParams

# selection scores the whole arc: skipping the root region (sample_start) made the median rank of
# the guide among long members by centre distance 0.125 instead of 0.091 on layered head hair
_FIRST_SCORED_SLICE = 0

__all__ = ["select_guides", "generate_guides", "measure_widths", "clump_colors", "GeneratedGuides"]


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
class GeneratedGuides:
    """Generated guides: points ``[K, B]`` (local coordinates), point attributes ``[K, B, ...]``,
    curve attributes ``[K, ...]``."""

    points: wp.array
    point_attributes: dict[str, np.ndarray]
    curve_attributes: dict[str, np.ndarray]


def generate_guides(dg: DeviceGroom, groom: Groom, label: wp.array, label_groom: np.ndarray, clump_count: int,
                    slices: ClumpSlices, point_curve: wp.array, params: ClumpParams) -> GeneratedGuides:
    """A centroid curve through every clump (spec: Guide Generation).

    ``generate_binning="arc"`` (the default): the guide is the clump's centroid trajectory at
    ``guide_points`` arc slices of its longest curve, from the root centroid to the longest
    members' tips (each member adds its position at every slice it reaches, by exact linear
    interpolation); every member point adds its float point attributes to the bin of the guide
    point nearest its arc length. A clump that bends is so averaged section by section.
    ``"planes"`` (the spec's own wording): planes perpendicular to the clump's direction (root
    centroid to tip centroid) cut it into ``guide_points`` bins over its extent; every member
    point adds its position and float point attributes to its bin's mean.

    Either way, a bin that no member point reaches takes the linear blend of its nearest filled
    neighbours. Float curve attributes are averaged over members; integer and string attributes
    take the most common value (per bin for point attributes, per clump for curve attributes;
    ties to the smallest value). Laplacian smoothing then removes noise, the first and last
    points held; in arc binning no point moves further from the centroid than its standard error
    along one direction (``sqrt(sum d^2 / 3) / n`` over the members reaching that slice), so the
    passes cannot pull a bent or curly clump's guide off its centre line.

    ``label`` holds the clump of each device row, ``label_groom`` (host) of each curve in the
    groom's order; ``slices`` are the clumps' centroid trajectories (the guide itself in arc
    binning when ``guide_points`` equals their slice count, else the clump direction).
    """
    device = dg.device
    bins = params.guide_points
    point_columns, point_layout = float_columns(groom.point_attributes, groom.point_count)
    attr = wp.array(point_columns, dtype=wp.float32, device=device)
    attr_q = wp.array(column_inv_quantum(point_columns), dtype=wp.float32, device=device)
    width = point_columns.shape[1]
    bin_attr = wp.zeros((clump_count, bins, max(width, 1)), dtype=wp.int64, device=device)
    bin_count = wp.zeros((clump_count, bins), dtype=wp.int32, device=device)
    point_bin = wp.empty(dg.point_count, dtype=wp.int32, device=device)
    if params.generate_binning == "arc":
        trajectory = slices if slices.centroid.shape[1] == bins else clump_slices(
            dg, label, clump_count, slices.sliced.length, bins)
        guide_points = wp.clone(trajectory.centroid)
        anchor = trajectory.centroid
        # smoothing may move each point by the centroid's standard error there, no further
        inv_q_sq = _squared_distance_scale(dg)
        spread_sum = wp.zeros((clump_count, bins), dtype=wp.int64, device=device)
        wp.launch(bk.accumulate_slice_spread, dim=(dg.curve_count, bins),
                  inputs=[label, trajectory.slice_samples, trajectory.sliced.valid, trajectory.centroid, inv_q_sq],
                  outputs=[spread_sum], device=device)
        bound = wp.empty((clump_count, bins), dtype=wp.float32, device=device)
        wp.launch(bk.centroid_uncertainty, dim=(clump_count, bins),
                  inputs=[spread_sum, trajectory.slice_hits, inv_q_sq],
                  outputs=[bound], device=device)
        wp.launch(bk.accumulate_arc_bins, dim=dg.curve_count,
                  inputs=[dg.points, dg.origin_vec, dg.curve_offsets, dg.curve_order, label, trajectory.clump_length,
                          attr, attr_q],
                  outputs=[bin_attr, bin_count, point_bin], device=device)
    else:
        origin = wp.empty(clump_count, dtype=wp.vec3, device=device)
        direction = wp.empty(clump_count, dtype=wp.vec3, device=device)
        wp.launch(bk.clump_axes, dim=clump_count, inputs=[slices.centroid], outputs=[origin, direction],
                  device=device)
        projection = wp.empty(dg.point_count, dtype=wp.float32, device=device)
        extent = wp.zeros(clump_count, dtype=wp.float32, device=device)
        wp.launch(bk.project_points, dim=dg.point_count,
                  inputs=[dg.points, dg.origin_vec, point_curve, label, origin, direction],
                  outputs=[projection, extent], device=device)
        bin_sum = wp.zeros((clump_count, bins, 3), dtype=wp.int64, device=device)
        wp.launch(bk.accumulate_bins, dim=dg.point_count,
                  inputs=[dg.points, dg.origin_vec, point_curve, label, projection, extent, attr, attr_q,
                          dg.inv_quantum],
                  outputs=[bin_sum, bin_attr, bin_count, point_bin], device=device)
        guide_points = wp.empty((clump_count, bins), dtype=wp.vec3, device=device)
        wp.launch(bk.finish_position_bins, dim=clump_count, inputs=[bin_sum, bin_count, dg.inv_quantum],
                  outputs=[guide_points], device=device)
        anchor = guide_points
        bound = wp.empty((0, bins), dtype=wp.float32, device=device)
    guide_attr = wp.empty((clump_count, bins, width), dtype=wp.float32, device=device)
    wp.launch(bk.finish_attribute_bins, dim=clump_count, inputs=[bin_attr, bin_count, attr_q], outputs=[guide_attr],
              device=device)
    wp.launch(bk.smooth_guides, dim=clump_count,
              inputs=[anchor, bound, params.smoothing_iterations, float(params.smoothing_strength)],
              outputs=[guide_points],
              device=device)
    point_attributes = split_columns(guide_attr.numpy().reshape(clump_count * bins, width), point_layout)

    label_host = label_groom
    other_point = {k: v for k, v in groom.point_attributes.items() if v.dtype.kind != "f"}
    if other_point:
        group = label_host[groom.curve_index_per_point].astype(np.int64) * bins + point_bin.numpy()
        for name, values in other_point.items():
            point_attributes[name] = mode_per_group(group, values, clump_count * bins)

    curve_columns, curve_layout = float_columns(groom.curve_attributes, groom.curve_count)
    curve_attributes: dict[str, np.ndarray] = {}
    if curve_columns.shape[1]:
        cq = wp.array(column_inv_quantum(curve_columns), dtype=wp.float32, device=device)
        csum = wp.zeros((clump_count, curve_columns.shape[1]), dtype=wp.int64, device=device)
        ccount = wp.zeros(clump_count, dtype=wp.int32, device=device)
        rows = wp.array(curve_columns[dg.curve_order_host], dtype=wp.float32, device=device)
        wp.launch(bk.accumulate_curve_attributes, dim=groom.curve_count,
                  inputs=[label, rows, cq],
                  outputs=[csum, ccount], device=device)
        cmean = wp.empty((clump_count, curve_columns.shape[1]), dtype=wp.float32, device=device)
        wp.launch(bk.finish_curve_attributes, dim=cmean.shape, inputs=[csum, ccount, cq], outputs=[cmean],
                  device=device)
        curve_attributes = split_columns(cmean.numpy(), curve_layout)
    for name, values in groom.curve_attributes.items():
        if values.dtype.kind != "f":
            curve_attributes[name] = mode_per_group(label_host, values, clump_count)
    return GeneratedGuides(guide_points, point_attributes, curve_attributes)


def _squared_distance_scale(dg: DeviceGroom) -> float:
    """Fixed-point scale for sums of squared distances between points of the groom: the largest
    square maps to 2**31, so 2**32 terms fit an int64."""
    largest = 2.0**31 / dg.inv_quantum * 3.5  # no point lies further than this from any other
    return float(2.0**31 / (largest * largest))


def measure_widths(dg: DeviceGroom, label: wp.array, clump_count: int,
                   guide_points: wp.array, guide_offsets: wp.array, skip_curve: wp.array,
                   params: ClumpParams) -> tuple[wp.array, wp.array]:
    """Clump width at every guide point and a radius per clump (spec: Clump Width, Clump Radius).

    Width at a guide point: the mean distance to that point, measured in the
    slab's plane (perpendicular to the tangent), of the clump's points inside
    the slab through it, perpendicular to the local tangent and
    ``slab_fraction`` x the guide's arc length thick; 0 where the slab holds
    none. Radius: sqrt(2) x the slab's RMS distance (the radius of a uniformly
    filled tube with that spread), averaged over the guide points whose slab
    holds points.

    Returns:
        ``width`` float32 ``[guide points]`` and ``radius`` float32 ``[clump_count]``.
    """
    device = dg.device
    n = guide_points.shape[0]
    tangent = wp.empty(n, dtype=wp.vec3, device=device)
    half = wp.empty(n, dtype=wp.float32, device=device)
    wp.launch(sk.guide_tangents, dim=clump_count, inputs=[guide_points, guide_offsets, float(params.slab_fraction)],
              outputs=[tangent, half], device=device)
    largest = 2.0**31 / dg.inv_quantum * 3.5  # no point lies further than this from any other
    inv_q = float(2.0**31 / largest)
    inv_q_sq = _squared_distance_scale(dg)
    dist_sum = wp.zeros(n, dtype=wp.int64, device=device)
    dist_sq_sum = wp.zeros(n, dtype=wp.int64, device=device)
    hits = wp.zeros(n, dtype=wp.int32, device=device)
    wp.launch(sk.accumulate_slabs, dim=dg.curve_count,
              inputs=[dg.points, dg.origin_vec, dg.curve_offsets, dg.curve_order, label, skip_curve, guide_points,
                      guide_offsets, tangent, half,
                      inv_q, inv_q_sq],
              outputs=[dist_sum, dist_sq_sum, hits], device=device)
    width = wp.empty(n, dtype=wp.float32, device=device)
    radius = wp.empty(clump_count, dtype=wp.float32, device=device)
    wp.launch(sk.finish_widths, dim=clump_count, inputs=[guide_offsets, dist_sum, dist_sq_sum, hits, inv_q, inv_q_sq],
              outputs=[width, radius], device=device)
    return width, radius


def clump_colors(clump_count: int) -> np.ndarray:
    """float32 ``[K, 3]`` RGB in [0, 1]: hues spread by the golden ratio over a hashed clump order,
    so neighbouring ids (which are usually neighbouring clumps) get unlike colours."""
    k = np.arange(clump_count, dtype=np.uint64)
    mixed = (k * np.uint64(0x9E3779B1)) % np.uint64(2**32)
    hue = (k.astype(np.float64) * 0.6180339887498949) % 1.0
    saturation = 0.55 + 0.35 * ((mixed >> np.uint64(8)) % np.uint64(3)).astype(np.float64) / 2.0
    value = 0.95 - 0.2 * ((mixed >> np.uint64(12)) % np.uint64(2)).astype(np.float64)
    h6 = hue * 6.0
    i = np.floor(h6).astype(np.int64) % 6
    f = h6 - np.floor(h6)
    p = value * (1 - saturation)
    q = value * (1 - saturation * f)
    t = value * (1 - saturation * (1 - f))
    table = np.stack([
        np.stack([value, t, p], 1), np.stack([q, value, p], 1), np.stack([p, value, t], 1),
        np.stack([p, q, value], 1), np.stack([t, p, value], 1), np.stack([value, p, q], 1),
    ])
    return table[i, np.arange(clump_count)].astype(np.float32)
