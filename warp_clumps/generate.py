"""Generate stage: a guide made for every clump by binning and averaging its members (kernels:
``kernels/generate.py``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .attributes import column_inv_quantum, float_columns, mode_per_group, split_columns
from .centroid import ClumpSlices, clump_slices
from .device_groom import DeviceGroom
from .groom import Groom
from .kernels import generate as generate_kernels
from .params import ClumpParams
from .width import squared_distance_scale

__all__ = ["generate_guides", "GeneratedGuides"]

# arc binning: where shorter members end, the guide closes in on the centroid of the rest by at
# most this share of a step per slice (a turn of at most atan(0.5) = 27 degrees per slice), not at
# once (folds of up to 174 degrees on ponytail_side); 1.0 kept the guides nearer the centroids
# (quality.py's centre ratio) but left turns of up to 95 degrees
_CENTROID_PULL = 0.5


@dataclass
class GeneratedGuides:
    """Generated guides: points ``[K, B]`` (local coordinates), point attributes ``[K, B, ...]``,
    curve attributes ``[K, ...]``; ``left_out``: warnings for the float attributes not averaged
    (a NaN or infinite value in the groom's)."""

    points: wp.array
    point_attributes: dict[str, np.ndarray]
    curve_attributes: dict[str, np.ndarray]
    left_out: list[str]


def _device_columns(columns: np.ndarray, device) -> wp.array:
    if columns.size == 0:
        return wp.empty(columns.shape, dtype=wp.float32, device=device)
    return wp.array(columns, dtype=wp.float32, device=device)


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
    points held; no point moves further from the centroid than its standard error along one
    direction (``sqrt(sum d^2 / 3) / n`` over the members reaching that slice in arc binning, over
    the bin's member points in planes binning; a bin no point reaches is held), so the passes
    cannot pull a bent, curly or wavy clump's guide off its centre line.

    ``label`` holds the clump of each device row, ``label_groom`` (host) of each curve in the
    groom's order; ``slices`` are the clumps' centroid trajectories (the guide itself in arc
    binning when ``guide_points`` equals their slice count, else the clump direction).
    """
    device = dg.device
    bins = params.guide_points
    point_columns, point_layout, point_left_out = float_columns(groom.point_attributes, groom.point_count)
    # (a groom with no point attribute copies nothing from the host: a call can then be recorded)
    attr = _device_columns(point_columns, device)
    attr_q = (_device_columns(column_inv_quantum(point_columns), device) if point_columns.shape[1]
              else wp.full(1, 1.0, dtype=wp.float32, device=device))
    width = point_columns.shape[1]
    bin_attr = wp.zeros((clump_count, bins, max(width, 1)), dtype=wp.int64, device=device)
    bin_count = wp.zeros((clump_count, bins), dtype=wp.int32, device=device)
    point_bin = wp.empty(dg.point_count, dtype=wp.int32, device=device)
    if params.generate_binning == "arc":
        trajectory = slices if slices.centroid.shape[1] == bins else clump_slices(
            dg, label, slices.members, clump_count, slices.sliced.length, bins)
        # the guide walks the members' mean step slice by slice, pulled towards the centroid of
        # those reaching each slice (integrate_slice_steps), so it does not jump sideways or back
        # where shorter members end
        step_sum = wp.zeros((clump_count, bins, 3), dtype=wp.int64, device=device)
        step_hits = wp.zeros((clump_count, bins), dtype=wp.int32, device=device)
        wp.launch(generate_kernels.accumulate_slice_steps, dim=(dg.curve_count, bins),
                  inputs=[label, trajectory.slice_samples, trajectory.sliced.valid, dg.inv_quantum],
                  outputs=[step_sum, step_hits], device=device)
        anchor = wp.empty((clump_count, bins), dtype=wp.vec3, device=device)
        wp.launch(generate_kernels.integrate_slice_steps, dim=clump_count,
                  inputs=[trajectory.centroid, step_sum, step_hits, dg.inv_quantum, _CENTROID_PULL],
                  outputs=[anchor], device=device)
        guide_points = wp.clone(anchor)
        # smoothing may move each point by the centroid's standard error there, no further
        root_inv_q_sq = squared_distance_scale(dg)
        spread_sum = wp.zeros((clump_count, bins), dtype=wp.int64, device=device)
        wp.launch(generate_kernels.accumulate_slice_spread, dim=(dg.curve_count, bins),
                  inputs=[label, trajectory.slice_samples, trajectory.sliced.valid, trajectory.centroid, root_inv_q_sq],
                  outputs=[spread_sum], device=device)
        bound = wp.empty((clump_count, bins), dtype=wp.float32, device=device)
        wp.launch(generate_kernels.centroid_uncertainty, dim=(clump_count, bins),
                  inputs=[spread_sum, trajectory.slice_hits, root_inv_q_sq],
                  outputs=[bound], device=device)
        wp.launch(generate_kernels.accumulate_arc_bins, dim=dg.curve_count,
                  inputs=[dg.points, dg.origin_vec, dg.curve_offsets, dg.curve_order, label, trajectory.clump_length,
                          attr, attr_q],
                  outputs=[bin_attr, bin_count, point_bin], device=device)
    else:
        origin = wp.empty(clump_count, dtype=wp.vec3, device=device)
        direction = wp.empty(clump_count, dtype=wp.vec3, device=device)
        wp.launch(generate_kernels.clump_axes, dim=clump_count, inputs=[slices.centroid], outputs=[origin, direction],
                  device=device)
        projection = wp.empty(dg.point_count, dtype=wp.float32, device=device)
        extent = wp.zeros(clump_count, dtype=wp.float32, device=device)
        wp.launch(generate_kernels.project_points, dim=dg.point_count,
                  inputs=[dg.points, dg.origin_vec, point_curve, label, origin, direction],
                  outputs=[projection, extent], device=device)
        bin_sum = wp.zeros((clump_count, bins, 3), dtype=wp.int64, device=device)
        wp.launch(generate_kernels.accumulate_bins, dim=dg.point_count,
                  inputs=[dg.points, dg.origin_vec, point_curve, label, projection, extent, attr, attr_q,
                          dg.inv_quantum],
                  outputs=[bin_sum, bin_attr, bin_count, point_bin], device=device)
        guide_points = wp.empty((clump_count, bins), dtype=wp.vec3, device=device)
        wp.launch(generate_kernels.finish_position_bins, dim=clump_count, inputs=[bin_sum, bin_count, dg.inv_quantum],
                  outputs=[guide_points], device=device)
        anchor = wp.clone(guide_points)
        # smoothing may move each point by its bin mean's standard error, no further (unbounded,
        # the passes flattened a wave's amplitude to a fifth)
        root_inv_q_sq = squared_distance_scale(dg, terms=dg.point_count)
        spread_sum = wp.zeros((clump_count, bins), dtype=wp.int64, device=device)
        wp.launch(generate_kernels.accumulate_bin_spread, dim=dg.point_count,
                  inputs=[dg.points, dg.origin_vec, point_curve, label, point_bin, anchor, root_inv_q_sq],
                  outputs=[spread_sum], device=device)
        bound = wp.empty((clump_count, bins), dtype=wp.float32, device=device)
        wp.launch(generate_kernels.centroid_uncertainty, dim=(clump_count, bins),
                  inputs=[spread_sum, bin_count, root_inv_q_sq], outputs=[bound], device=device)
    guide_attr = wp.empty((clump_count, bins, width), dtype=wp.float32, device=device)
    wp.launch(generate_kernels.finish_attribute_bins, dim=clump_count, inputs=[bin_attr, bin_count, attr_q],
              outputs=[guide_attr], device=device)
    wp.launch(generate_kernels.smooth_guides, dim=clump_count,
              inputs=[anchor, bound, params.smoothing_iterations, float(params.smoothing_strength)],
              outputs=[guide_points],
              device=device)
    # (a groom with no float point attributes has nothing to read back)
    attr_host = guide_attr.numpy() if width else np.zeros((clump_count, bins, 0), dtype=np.float32)
    point_attributes = split_columns(attr_host.reshape(clump_count * bins, width), point_layout)

    label_host = label_groom
    other_point = {k: v for k, v in groom.point_attributes.items() if v.dtype.kind != "f"}
    if other_point:
        group = label_host[groom.curve_index_per_point].astype(np.int64) * bins + point_bin.numpy()
        for name, values in other_point.items():
            point_attributes[name] = mode_per_group(group, values, clump_count * bins)

    curve_columns, curve_layout, curve_left_out = float_columns(groom.curve_attributes, groom.curve_count)
    curve_attributes: dict[str, np.ndarray] = {}
    if curve_columns.shape[1]:
        cq = wp.array(column_inv_quantum(curve_columns), dtype=wp.float32, device=device)
        csum = wp.zeros((clump_count, curve_columns.shape[1]), dtype=wp.int64, device=device)
        ccount = wp.zeros(clump_count, dtype=wp.int32, device=device)
        rows = wp.array(curve_columns[dg.curve_order_host], dtype=wp.float32, device=device)
        wp.launch(generate_kernels.accumulate_curve_attributes, dim=groom.curve_count,
                  inputs=[label, rows, cq],
                  outputs=[csum, ccount], device=device)
        cmean = wp.empty((clump_count, curve_columns.shape[1]), dtype=wp.float32, device=device)
        wp.launch(generate_kernels.finish_curve_attributes, dim=cmean.shape, inputs=[csum, ccount, cq], outputs=[cmean],
                  device=device)
        curve_attributes = split_columns(cmean.numpy(), curve_layout)
    for name, values in groom.curve_attributes.items():
        if values.dtype.kind != "f":
            curve_attributes[name] = mode_per_group(label_host, values, clump_count)
    left_out = [f"{kind} attribute '{name}' has a NaN or infinite value: the generated guides have no '{name}'"
                for kind, names in (("point", point_left_out), ("curve", curve_left_out)) for name in names]
    return GeneratedGuides(guide_points, point_attributes, curve_attributes, left_out)
