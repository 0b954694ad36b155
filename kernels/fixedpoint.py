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


# Squares are scaled before they are squared: the scale of a square is the square of a distance's,
# which overflows float32 on a groom under about 1e-12 units wide (every radius was then 0).


@wp.func
def squared_length_to_fixed(v: wp.vec3, root_inv_quantum: float) -> wp.int64:
    """``|v|^2`` in fixed point whose quantum is ``1 / root_inv_quantum^2``."""
    scaled = v * root_inv_quantum
    return wp.int64(wp.round(wp.dot(scaled, scaled)))


@wp.func
def square_to_fixed(value: float, root_inv_quantum: float) -> wp.int64:
    """``value^2`` in fixed point whose quantum is ``1 / root_inv_quantum^2``."""
    scaled = value * root_inv_quantum
    return wp.int64(wp.round(scaled * scaled))


@wp.func
def square_from_fixed(total: wp.int64, count: int, root_inv_quantum: float) -> float:
    """The mean of ``count`` squares summed by :func:`square_to_fixed`."""
    root = wp.float64(root_inv_quantum)
    return float(wp.float64(total) / wp.float64(count) / root / root)


@wp.func
def add_slice_position(slice_sum: wp.array3d(dtype=wp.int64), slice_hits: wp.array2d(dtype=wp.int32), row: int,
                       j: int, p: wp.vec3, inv_quantum: float):
    """Add a position to row ``row``, slice ``j`` of a fixed-point slice sum, and count it."""
    wp.atomic_add(slice_sum, row, j, 0, to_fixed(p[0], inv_quantum))
    wp.atomic_add(slice_sum, row, j, 1, to_fixed(p[1], inv_quantum))
    wp.atomic_add(slice_sum, row, j, 2, to_fixed(p[2], inv_quantum))
    wp.atomic_add(slice_hits, row, j, 1)
