"""Order-independent sums: floats accumulated as 64-bit fixed point.

Float atomics give sums that depend on thread order on CUDA. Converting each
term to an int64 multiple of a quantum first makes every sum exact, so CPU and
CUDA, and any two runs, agree to the last bit.
"""

import warp as wp


@wp.func
def to_fixed(value: float, inv_quantum: float) -> wp.int64:
    return wp.int64(wp.round(value * inv_quantum))


@wp.func
def from_fixed(total: wp.int64, count: int, inv_quantum: float) -> float:
    return float(wp.float64(total) / (wp.float64(count) * wp.float64(inv_quantum)))


@wp.func
def add_slice_position(slice_sum: wp.array3d(dtype=wp.int64), slice_hits: wp.array2d(dtype=wp.int32), row: int,
                       j: int, p: wp.vec3, inv_quantum: float):
    """Add a position to row ``row``, slice ``j`` of a fixed-point slice sum, and count it."""
    wp.atomic_add(slice_sum, row, j, 0, to_fixed(p[0], inv_quantum))
    wp.atomic_add(slice_sum, row, j, 1, to_fixed(p[1], inv_quantum))
    wp.atomic_add(slice_sum, row, j, 2, to_fixed(p[2], inv_quantum))
    wp.atomic_add(slice_hits, row, j, 1)
