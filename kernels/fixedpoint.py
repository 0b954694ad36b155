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
