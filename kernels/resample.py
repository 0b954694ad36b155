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
def point_arc_lengths(
    points: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    curve_offsets: wp.array(dtype=wp.int32),
    # outputs
    point_arc: wp.array(dtype=wp.float32),
):
    """Arc length from its curve's root to every point, summed root to tip (the order every
    length of a curve is summed in, so the tip's value is the curve's length to the bit)."""
    source = wp.tid()
    start = curve_offsets[source]
    end = curve_offsets[source + 1]
    if end <= start:
        return
    arc = float(0.0)
    point_arc[start] = arc
    for i in range(start + 1, end):
        arc += wp.length(local_point(points, i, origin) - local_point(points, i - 1, origin))
        point_arc[i] = arc


@wp.kernel
def resample_curves(
    points: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    curve_offsets: wp.array(dtype=wp.int32),
    curve_order: wp.array(dtype=wp.int32),
    point_arc: wp.array(dtype=wp.float32),
    spacing: wp.array(dtype=wp.float32),
    use_fractions: int,
    known_length: wp.array(dtype=wp.float32),
    # outputs
    samples: wp.array2d(dtype=wp.vec3),
    valid_samples: wp.array(dtype=wp.int32),
    curve_length: wp.array(dtype=wp.float32),
    straightness: wp.array(dtype=wp.float32),
):
    """Samples each curve at arc lengths ``j * step``, by exact linear interpolation; a thread per
    (curve row, sample), which finds its segment by bisection in the points' arc lengths
    (``point_arc``), so a CUDA warp writes one curve's samples side by side.

    With ``use_fractions`` the step is ``length / (S - 1)`` (regular arc
    fractions, every sample valid); otherwise it is ``spacing[c]`` and samples
    past the tip repeat the tip, ``valid_samples[c]`` counting those that do not.
    Row ``c`` holds curve ``curve_order[c]`` of the groom (curves in root order, see
    ``order_by_root``). A non-empty ``known_length`` (lengths from an earlier call) is the
    length used; length and straightness are then not written. The segment found is the first
    whose far end's arc length reaches the target, as a walk from the root would find it.
    """
    c, j = wp.tid()
    source = curve_order[c]
    start = curve_offsets[source]
    end = curve_offsets[source + 1]
    sample_count = samples.shape[1]
    total = point_arc[end - 1]
    if known_length.shape[0] > 0:
        total = known_length[c]
    elif j == 0:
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
    if j == 0:
        samples[c, 0] = local_point(points, start, origin)
        # the samples that lie on the curve are a prefix (their arc lengths grow with j)
        valid = int(1)
        for i in range(1, sample_count):
            at = step * float(i)
            if at >= total or end - start < 2:
                # within float noise of the tip still counts as reaching it
                if at <= total * 1.000001 and total > 0.0:
                    valid = i + 1
            else:
                valid = i + 1
        if use_fractions != 0:
            valid = sample_count
        valid_samples[c] = valid
        return
    target = step * float(j)
    if target >= total or end - start < 2:
        samples[c, j] = local_point(points, end - 1, origin)
        return
    lo = start
    hi = end - 2
    while lo < hi:
        mid = (lo + hi) // 2
        if point_arc[mid + 1] >= target:
            hi = mid
        else:
            lo = mid + 1
    seg_len = wp.length(local_point(points, lo + 1, origin) - local_point(points, lo, origin))
    u = float(0.0)
    if seg_len > 0.0:
        u = wp.clamp((target - point_arc[lo]) / seg_len, 0.0, 1.0)
    samples[c, j] = wp.lerp(local_point(points, lo, origin), local_point(points, lo + 1, origin), u)
