"""point_segment_dist2 against the clamped formula that always divides, in a module compiled as the
kernels are (no fused multiply-add), so the two are compared to the bit."""

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False, "fuse_fp": False})


def test_segment_distance_without_needless_divisions_is_the_clamped_formula_to_the_bit(device):
    # point_segment_dist2 divides only where the projection falls inside the segment (clamped
    # otherwise, where the quotient is 0 or 1 exactly): the formula that always divides, bit for
    # bit, for points before, beside and past segments, segments of no length and far coordinates
    from warp_clumps.kernels.trajectory import point_segment_dist2

    @wp.kernel
    def both(p: wp.array(dtype=wp.vec3), a: wp.array(dtype=wp.vec3), b: wp.array(dtype=wp.vec3),
             got: wp.array(dtype=wp.float32), want: wp.array(dtype=wp.float32)):
        i = wp.tid()
        got[i] = point_segment_dist2(p[i], a[i], b[i])
        ab = b[i] - a[i]
        denom = wp.dot(ab, ab)
        u = float(0.0)
        if denom > 0.0:
            u = wp.clamp(wp.dot(p[i] - a[i], ab) / denom, 0.0, 1.0)
        want[i] = wp.length_sq(p[i] - (a[i] + u * ab))

    rng = np.random.default_rng(17)
    n = 20000
    a = rng.normal(0, 1, (n, 3)) * 10.0 ** rng.integers(-3, 5, (n, 1))
    b = a + rng.normal(0, 1, (n, 3)) * 10.0 ** rng.integers(-4, 2, (n, 1))
    b[::50] = a[::50]  # segments of no length
    t = rng.uniform(-1.5, 2.5, (n, 1))
    p = a + t * (b - a) + rng.normal(0, 1, (n, 3)) * 10.0 ** rng.integers(-5, 1, (n, 1))
    p[1::50] = a[1::50]  # the points at an end
    p[2::50] = b[2::50]
    arrays = [wp.array(x.astype(np.float32), dtype=wp.vec3, device=device) for x in (p, a, b)]
    got = wp.zeros(n, dtype=wp.float32, device=device)
    want = wp.zeros(n, dtype=wp.float32, device=device)
    wp.launch(both, dim=n, inputs=[*arrays, got, want], device=device)
    np.testing.assert_array_equal(got.numpy(), want.numpy())
