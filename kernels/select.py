"""Select stage: each member's centroid distance, weighted by straightness and length penalties.

The score of a member is its mean distance to the clump's centroid trajectory (relative to the
clump's longest curve), multiplied by ``1 + straightness_bias * p_s`` and ``1 + length_bias * p_l``.
The penalties ``p`` are normalised by the clump's own spread of the quantity among its eligible
members: ``(x - min) / (max - min)`` in [0, 1], 0 for the straightest (longest) eligible member, 1
for the least straight (shortest). So the biases mean the same at every groom scale and at every
spread of straightness: at the defaults the distance decides among members of like shape, bias 0
picks the most central eligible member, and as a bias grows the straightest (longest) member wins,
its factor staying 1 while every other's grows without bound. Minima and maxima are float atomics,
which do not depend on order; the winner is decided by equal scores and the lowest curve index.

The chosen curves are then gathered, bit for bit, into the guides (``gather_curves``).
"""

import warp as wp

from .reduce import keep_max_float, keep_min_float
from .registers import max_registers
from .resample import local_point
from .trajectory import length_ratio

# no fused multiply-add: CUDA would fuse where the CPU does not, and the two must agree to the bit
wp.set_module_options({"enable_backward": False, "fuse_fp": False})

# threads a guide curve is copied by (gather_curves)
GATHER_LANES = wp.constant(32)

# score of a member that is not eligible (shorter than min_length_ratio x longest)
NOT_ELIGIBLE = wp.constant(3.0e38)


@wp.kernel(cuda_max_registers=max_registers("measure_members"))
def measure_members(
    label: wp.array(dtype=wp.int32),
    slice_samples: wp.array2d(dtype=wp.vec3),
    centroid: wp.array2d(dtype=wp.vec3),
    curve_length: wp.array(dtype=wp.float32),
    straightness: wp.array(dtype=wp.float32),
    clump_length: wp.array(dtype=wp.float32),
    first_slice: int,
    min_length_ratio: float,
    # outputs
    distance: wp.array(dtype=wp.float32),
    eligible: wp.array(dtype=wp.int32),
    bend_low: wp.array(dtype=wp.float32),
    bend_high: wp.array(dtype=wp.float32),
    short_high: wp.array(dtype=wp.float32),
):
    """Per member: mean distance to its clump's centroid at every slice from ``first_slice`` on (the
    tip standing in for slices past its end), relative to the clump's longest curve, and whether it
    is eligible (length >= ``min_length_ratio`` x longest). Per clump, over eligible members: the
    least and greatest ``1 - straightness`` (``bend_low``, ``bend_high``, to be filled with +big and
    0) and the greatest ``1 - length / longest`` (``short_high``, filled with 0)."""
    c = wp.tid()
    k = label[c]
    longest = clump_length[k]
    slices = slice_samples.shape[1]
    total = float(0.0)
    for j in range(first_slice, slices):
        total += wp.length(slice_samples[c, j] - centroid[k, j])
    value = float(0.0)
    if longest > 0.0:
        value = total / (float(slices - first_slice) * longest)
    distance[c] = value
    ratio = length_ratio(curve_length[c], longest)
    if ratio < min_length_ratio:
        eligible[c] = 0
        return
    eligible[c] = 1
    bend = 1.0 - straightness[c]
    keep_min_float(bend_low, k, bend)
    keep_max_float(bend_high, k, bend)
    keep_max_float(short_high, k, 1.0 - ratio)


@wp.func
def spread_penalty(value: float, low: float, high: float) -> float:
    """``(value - low) / (high - low)`` clamped to [0, 1]; 0 when the clump has no spread."""
    if high > low:
        return wp.clamp((value - low) / (high - low), 0.0, 1.0)
    return 0.0


@wp.kernel(cuda_max_registers=max_registers("score_members"))
def score_members(
    label: wp.array(dtype=wp.int32),
    distance: wp.array(dtype=wp.float32),
    eligible: wp.array(dtype=wp.int32),
    curve_length: wp.array(dtype=wp.float32),
    straightness: wp.array(dtype=wp.float32),
    clump_length: wp.array(dtype=wp.float32),
    bend_low: wp.array(dtype=wp.float32),
    bend_high: wp.array(dtype=wp.float32),
    short_high: wp.array(dtype=wp.float32),
    straightness_bias: float,
    length_bias: float,
    # outputs
    score: wp.array(dtype=wp.float32),
    best_score: wp.array(dtype=wp.float32),
):
    """Guide score, lower is better: ``distance x (1 + straightness_bias x p_s) x (1 + length_bias x
    p_l)`` (see the module docstring); ``NOT_ELIGIBLE`` for members too short (chosen only when no
    member of the clump is eligible)."""
    c = wp.tid()
    k = label[c]
    value = NOT_ELIGIBLE
    if eligible[c] != 0:
        p_s = spread_penalty(1.0 - straightness[c], bend_low[k], bend_high[k])
        p_l = spread_penalty(1.0 - length_ratio(curve_length[c], clump_length[k]), 0.0, short_high[k])
        value = distance[c] * (1.0 + straightness_bias * p_s) * (1.0 + length_bias * p_l)
    score[c] = value
    keep_min_float(best_score, k, value)


@wp.kernel
def pick_best_member(
    label: wp.array(dtype=wp.int32),
    score: wp.array(dtype=wp.float32),
    best_score: wp.array(dtype=wp.float32),
    # outputs
    guide: wp.array(dtype=wp.int32),
):
    """The member whose score equals its clump's best; ties go to the lowest curve index."""
    c = wp.tid()
    k = label[c]
    if score[c] == best_score[k]:
        wp.atomic_min(guide, k, c)


@wp.kernel
def curve_lengths_in_points(
    curve_offsets: wp.array(dtype=wp.int32),
    curves: wp.array(dtype=wp.int32),
    # outputs
    counts: wp.array(dtype=wp.int32),
):
    """Vertex count of each curve in ``curves`` (the guide curves, say)."""
    k = wp.tid()
    c = curves[k]
    counts[k] = curve_offsets[c + 1] - curve_offsets[c]


@wp.kernel
def gather_curves(
    points: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    curve_offsets: wp.array(dtype=wp.int32),
    source_curve: wp.array(dtype=wp.int32),
    out_offsets: wp.array(dtype=wp.int32),
    # outputs
    out_points: wp.array(dtype=wp.vec3),
):
    """Copies groom curve ``source_curve[k]`` to ``out_points[out_offsets[k]:]``, in local
    coordinates: thread ``(k, lane)`` copies points ``lane``, ``lane + GATHER_LANES``, ... (a
    thread a curve copied its points one after another, a 32-point curve's loads in a row)."""
    k, lane = wp.tid()
    source = source_curve[k]
    start = curve_offsets[source]
    first = out_offsets[k]
    for i in range(lane, curve_offsets[source + 1] - start, GATHER_LANES):
        out_points[first + i] = local_point(points, start + i, origin)
