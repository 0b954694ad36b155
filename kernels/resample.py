"""Arc-length resampling of curves stored flat (points + curve offsets)."""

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


@wp.kernel
def label_points(
    curve_offsets: wp.array(dtype=wp.int32),
    curve_rank: wp.array(dtype=wp.int32),
    # outputs
    point_curve: wp.array(dtype=wp.int32),
):
    """For each point, the root-order row of its curve."""
    c = wp.tid()
    row = curve_rank[c]
    for i in range(curve_offsets[c], curve_offsets[c + 1]):
        point_curve[i] = row


@wp.func
def spread_bits(x: int) -> int:
    """Put the 10 low bits of ``x`` three apart (one axis of a Morton code)."""
    x = x & 0x3FF
    x = (x | (x << 16)) & 0x30000FF
    x = (x | (x << 8)) & 0x300F00F
    x = (x | (x << 4)) & 0x30C30C3
    x = (x | (x << 2)) & 0x9249249
    return x


@wp.kernel
def morton_codes(
    points: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    curve_offsets: wp.array(dtype=wp.int32),
    cells_per_unit: float,
    # outputs
    codes: wp.array(dtype=wp.int32),
    curve: wp.array(dtype=wp.int32),
):
    """30-bit Morton code of each root on a 1024^3 grid over the roots' bounding box."""
    c = wp.tid()
    p = local_point(points, curve_offsets[c], origin) * cells_per_unit
    x = wp.clamp(int(p[0]), 0, 1023)
    y = wp.clamp(int(p[1]), 0, 1023)
    z = wp.clamp(int(p[2]), 0, 1023)
    codes[c] = spread_bits(x) | (spread_bits(y) << 1) | (spread_bits(z) << 2)
    curve[c] = c


@wp.kernel
def invert_order(curve_order: wp.array(dtype=wp.int32), curve_rank: wp.array(dtype=wp.int32)):
    t = wp.tid()
    curve_rank[curve_order[t]] = t


@wp.kernel
def gather_roots(
    points: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    curve_offsets: wp.array(dtype=wp.int32),
    curve_order: wp.array(dtype=wp.int32),
    # outputs
    sorted_roots: wp.array(dtype=wp.vec3),
):
    """Local root of curve ``curve_order[t]`` into row ``t``."""
    t = wp.tid()
    sorted_roots[t] = local_point(points, curve_offsets[curve_order[t]], origin)


@wp.kernel
def groom_bounds(
    points: wp.array(dtype=wp.vec3),
    curve_offsets: wp.array(dtype=wp.int32),
    contiguous: int,
    # outputs
    partial: wp.array2d(dtype=wp.vec3),
):
    """Bounding boxes of the roots and of all points (scene coordinates), one partial box of each
    per thread, ``partial[t] = (root low, root high, point low, point high)``; the host merges the
    partials (min and max are exact in any order, and no single-address atomics queue thousands
    of threads). Each thread reads a contiguous run of points with ``contiguous`` (cache lines on
    the CPU), else a grid stride (coalesced reads on a GPU); roots always by a grid stride."""
    t = wp.tid()
    threads = partial.shape[0]
    curves = curve_offsets.shape[0] - 1
    root_low = points[curve_offsets[t]]
    root_high = root_low
    c = t + threads
    while c < curves:
        root = points[curve_offsets[c]]
        root_low = wp.min(root_low, root)
        root_high = wp.max(root_high, root)
        c += threads
    count = points.shape[0]
    run = (count + threads - 1) / threads
    low = root_low
    high = root_high
    for j in range(run):
        i = t + j * threads
        if contiguous != 0:
            i = t * run + j
        if i < count:
            low = wp.min(low, points[i])
            high = wp.max(high, points[i])
    partial[t, 0] = root_low
    partial[t, 1] = root_high
    partial[t, 2] = low
    partial[t, 3] = high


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
    """Copies groom curve ``source_curve[k]`` to ``out_points[out_offsets[k]:]``, in local coordinates."""
    k = wp.tid()
    source = source_curve[k]
    start = curve_offsets[source]
    first = out_offsets[k]
    for i in range(curve_offsets[source + 1] - start):
        out_points[first + i] = local_point(points, start + i, origin)
