"""Resample stage: arc-length resampling of curves stored flat (points + curve offsets), and the
``local_point`` read that every kernel reading the groom's points shares."""

import warp as wp

# no fused multiply-add: CUDA would fuse where the CPU does not, and the two must agree to the bit
wp.set_module_options({"enable_backward": False, "fuse_fp": False})


@wp.func
def local_point(points: wp.array(dtype=wp.vec3), i: int, origin: wp.vec3) -> wp.vec3:
    """A point in the groom's local frame (translated by ``origin``), computed on read so the
    groom's own buffer needs no translated copy."""
    return points[i] - origin


@wp.kernel
def resample_curves(
    points: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    curve_offsets: wp.array(dtype=wp.int32),
    curve_order: wp.array(dtype=wp.int32),
    spacing: wp.array(dtype=wp.float32),
    use_fractions: int,
    previous_spacing: wp.array(dtype=wp.float32),
    reuse: int,
    known_length: wp.array(dtype=wp.float32),
    # outputs
    samples: wp.array2d(dtype=wp.vec3),
    valid_samples: wp.array(dtype=wp.int32),
    curve_length: wp.array(dtype=wp.float32),
    straightness: wp.array(dtype=wp.float32),
):
    """Samples each curve at arc lengths ``j * step``, by exact linear interpolation.

    With ``use_fractions`` the step is ``length / (S - 1)`` (regular arc
    fractions, every sample valid); otherwise it is ``spacing[c]`` and samples
    past the tip repeat the tip, ``valid_samples[c]`` counting those that do not. With ``reuse``,
    a curve whose spacing equals ``previous_spacing[c]`` keeps the outputs already in the buffers.
    Row ``c`` holds curve ``curve_order[c]`` of the groom (curves in root order, see
    ``order_by_root``). A non-empty ``known_length`` (lengths from an earlier call, computed by
    this same loop) saves the length pass; length and straightness are then not written.
    """
    c = wp.tid()
    if reuse != 0 and use_fractions == 0 and spacing[c] == previous_spacing[c]:
        return
    source = curve_order[c]
    start = curve_offsets[source]
    end = curve_offsets[source + 1]
    sample_count = samples.shape[1]
    total = float(0.0)
    if known_length.shape[0] > 0:
        total = known_length[c]
    else:
        for i in range(start + 1, end):
            total += wp.length(local_point(points, i, origin) - local_point(points, i - 1, origin))
        chord = wp.length(local_point(points, end - 1, origin) - local_point(points, start, origin))
        curve_length[c] = total
        if total > 0.0:
            straightness[c] = wp.min(chord / total, 1.0)
        else:
            straightness[c] = 1.0
    step = float(0.0)
    if use_fractions != 0:
        step = total / float(sample_count - 1)
    else:
        step = spacing[c]
    seg = start
    seg_start_arc = float(0.0)
    valid = int(0)
    for j in range(sample_count):
        target = step * float(j)
        if j == 0:
            samples[c, j] = local_point(points, start, origin)
            valid = 1
            continue
        if target >= total or end - start < 2:
            samples[c, j] = local_point(points, end - 1, origin)
            # within float noise of the tip still counts as reaching it
            if target <= total * 1.000001 and total > 0.0:
                valid = j + 1
            continue
        seg_len = wp.length(local_point(points, seg + 1, origin) - local_point(points, seg, origin))
        while seg + 2 < end and seg_start_arc + seg_len < target:
            seg_start_arc += seg_len
            seg += 1
            seg_len = wp.length(local_point(points, seg + 1, origin) - local_point(points, seg, origin))
        u = float(0.0)
        if seg_len > 0.0:
            u = wp.clamp((target - seg_start_arc) / seg_len, 0.0, 1.0)
        samples[c, j] = wp.lerp(local_point(points, seg, origin), local_point(points, seg + 1, origin), u)
        valid = j + 1
    if use_fractions != 0:
        valid = sample_count
    valid_samples[c] = valid
