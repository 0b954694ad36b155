"""Per-clump minima and maxima from many threads: each thread reads the value held before its
atomic, and skips the atomic when it cannot change it (maxima only grow, minima only fall, so the
result is the atomics' in any order). Thousands of a large clump's curves contending for one
address made float atomics, a compare-and-swap loop on CUDA, the cost of their launches; the float
forms here are one integer atomic each on CUDA instead (:func:`keep_max_float`); :func:`keep_min`
serves integer arrays (a hardware atomic already)."""

from typing import Any

import warp as wp


@wp.func
def keep_min(values: wp.array(dtype=Any), k: int, value: Any):
    """``values[k] = min(values[k], value)``, atomically, where it can change it."""
    if value < values[k]:
        wp.atomic_min(values, k, value)


# A float's bits order as a signed integer's among floats whose sign bit is clear (and the bits of
# one whose sign bit is set, -0 among them, are a negative integer), and as an unsigned integer's,
# reversed, among floats whose sign bit is set (their bits all above the others'): so the larger of
# two floats is the signed maximum of their bits where the new value's sign bit is clear, and the
# unsigned minimum where it is set (by the sign bit, not by ``>= 0``: -0 is the largest of the
# negative values, which a signed maximum of its bits would never keep); the smaller, the other
# way about. One hardware atomic, where Warp's float atomic_max and atomic_min
# retry a compare-and-swap until no other thread changed the value between its read and its swap
# (a clump's thousands of curves at once). The CPU runs a launch's threads one after another.
@wp.func_native("""
#if defined(__CUDA_ARCH__)
    if (__float_as_int(value) >= 0) atomicMax((int*)address, __float_as_int(value));
    else atomicMin((unsigned int*)address, __float_as_uint(value));
#else
    float* held = (float*)address;
    if (value > *held) *held = value;
#endif
""")
def atomic_max_float_at(address: wp.uint64, value: float): ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    if (__float_as_int(value) >= 0) atomicMin((int*)address, __float_as_int(value));
    else atomicMax((unsigned int*)address, __float_as_uint(value));
#else
    float* held = (float*)address;
    if (value < *held) *held = value;
#endif
""")
def atomic_min_float_at(address: wp.uint64, value: float): ...


@wp.func
def keep_max_float(values: wp.array(dtype=wp.float32), k: int, value: float):
    """``values[k] = max(values[k], value)`` on a float32 array (finite values), atomically, where it
    can change it: one integer atomic on CUDA."""
    if value > values[k]:
        atomic_max_float_at(wp.address_of(values[k]), value)


@wp.func
def keep_min_float(values: wp.array(dtype=wp.float32), k: int, value: float):
    """:func:`keep_min` of a float32 array (finite values): one integer atomic on CUDA."""
    if value < values[k]:
        atomic_min_float_at(wp.address_of(values[k]), value)
