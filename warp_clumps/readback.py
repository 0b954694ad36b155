"""Device arrays read back to the host together: one synchronising read for many results."""

from __future__ import annotations

import numpy as np
import warp as wp
from warp.types import type_size_in_bytes

__all__ = ["read_together"]

# every array starts at a multiple of this in the shared buffer (the widest scalar, a vec of
# float64, is 8-aligned; 16 keeps vectors aligned as Warp allocates them)
_ALIGN = 16


def _host_layout(array: wp.array) -> tuple[np.dtype, tuple[int, ...]]:
    """The numpy dtype and shape that ``array.numpy()`` gives."""
    dtype = array.dtype
    if hasattr(dtype, "_wp_scalar_type_"):
        return np.dtype(wp.dtype_to_numpy(dtype._wp_scalar_type_)), (*array.shape, *dtype._shape_)
    return np.dtype(wp.dtype_to_numpy(dtype)), tuple(array.shape)


def read_together(*arrays: wp.array) -> list[np.ndarray]:
    """The host copies of ``arrays`` (contiguous, on one device), from one read.

    On a CUDA device each ``array.numpy()`` waits for the device; here the arrays are first copied
    on the device into one buffer (device-to-device copies, queued behind the work that makes
    them), and that buffer comes back in one read. The values are the same bytes.

    Args:
        *arrays: Contiguous Warp arrays on one device, any dtype and shape.

    Returns:
        One numpy array per input, with the dtype and shape ``array.numpy()`` would give.
    """
    if not arrays:
        return []
    device = arrays[0].device
    layouts, offsets, at = [], [], 0
    for array in arrays:
        if array.device != device:
            raise ValueError(f"read_together: arrays on {device} and {array.device}")
        if not array.is_contiguous:
            raise ValueError("read_together: arrays must be contiguous")
        layouts.append(_host_layout(array))
        offsets.append(at)
        at += -(-array.size * type_size_in_bytes(array.dtype) // _ALIGN) * _ALIGN
    buffer = wp.empty(max(at, 1), dtype=wp.uint8, device=device)
    for array, offset in zip(arrays, offsets):
        if array.size:
            alias = wp.array(ptr=buffer.ptr + offset, dtype=array.dtype, shape=array.shape, device=device)
            wp.copy(alias, array)
    host = buffer.numpy()
    out = []
    for (dtype, shape), offset in zip(layouts, offsets):
        count = int(np.prod(shape, dtype=np.int64))
        out.append(host[offset : offset + count * dtype.itemsize].view(dtype).reshape(shape).copy())
    return out
