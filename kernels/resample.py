"""Arc-length resampling of curves stored flat (points + curve offsets)."""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def resample_curves(
    points: wp.array(dtype=wp.vec3),
    curve_offsets: wp.array(dtype=wp.int32),
    spacing: wp.array(dtype=wp.float32),
    use_fractions: int,
    previous_spacing: wp.array(dtype=wp.float32),
    reuse: int,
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
    """
    c = wp.tid()
    if reuse != 0 and use_fractions == 0 and spacing[c] == previous_spacing[c]:
        return
    start = curve_offsets[c]
    end = curve_offsets[c + 1]
    sample_count = samples.shape[1]
    total = float(0.0)
    for i in range(start + 1, end):
        total += wp.length(points[i] - points[i - 1])
    chord = wp.length(points[end - 1] - points[start])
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
            samples[c, j] = points[start]
            valid = 1
            continue
        if target >= total or end - start < 2:
            samples[c, j] = points[end - 1]
            # within float noise of the tip still counts as reaching it
            if target <= total * 1.000001 and total > 0.0:
                valid = j + 1
            continue
        seg_len = wp.length(points[seg + 1] - points[seg])
        while seg + 2 < end and seg_start_arc + seg_len < target:
            seg_start_arc += seg_len
            seg += 1
            seg_len = wp.length(points[seg + 1] - points[seg])
        u = float(0.0)
        if seg_len > 0.0:
            u = wp.clamp((target - seg_start_arc) / seg_len, 0.0, 1.0)
        samples[c, j] = wp.lerp(points[seg], points[seg + 1], u)
        valid = j + 1
    if use_fractions != 0:
        valid = sample_count
    valid_samples[c] = valid
