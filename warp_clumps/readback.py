"""Device arrays read back to the host together: one synchronising read for many results."""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass

import numpy as np
import warp as wp
from warp.types import type_size_in_bytes

__all__ = ["read_together", "stage_together", "StagedRead"]

# every array starts at a multiple of this in the shared buffer (the widest scalar, a vec of
# float64, is 8-aligned; 16 keeps vectors aligned as Warp allocates them)
_ALIGN = 16


def _host_layout(array: wp.array) -> tuple[np.dtype, tuple[int, ...]]:
    """The numpy dtype and shape that ``array.numpy()`` gives."""
    dtype = array.dtype
    if hasattr(dtype, "_wp_scalar_type_"):
        return np.dtype(wp.dtype_to_numpy(dtype._wp_scalar_type_)), (*array.shape, *dtype._shape_)
    return np.dtype(wp.dtype_to_numpy(dtype)), tuple(array.shape)


@dataclass
class StagedRead:
    """Arrays copied on the device into one buffer, for one read (:meth:`fetch`)."""

    arrays: tuple
    buffer: wp.array
    layouts: list
    offsets: list

    def fetch(self, pinned: tuple[wp.array, np.ndarray] | None = None) -> list[np.ndarray]:
        """The host copies of the arrays, from one read of the buffer.

        Args:
            pinned: A pinned host array of the buffer's size and a numpy view of it
                (:meth:`pinned_host_buffer`) to read through, for a read made again and again (a
                replayed call's): a copy into pinned memory is faster than one into the fresh
                pageable array that ``numpy()`` allocates.
        """
        if pinned is None:
            host = self.buffer.numpy()
        else:
            wp.copy(pinned[0], self.buffer)
            if self.buffer.device.is_cuda:
                wp.synchronize_stream(wp.get_stream(self.buffer.device))
            host = pinned[1]
        if pinned is not None:
            # one copy out of the pinned buffer, which the next read overwrites; the arrays are views of it
            host = host.copy()
        out = []
        for (dtype, shape), offset in zip(self.layouts, self.offsets):
            count = math.prod(shape)
            out.append(host[offset : offset + count * dtype.itemsize].view(dtype).reshape(shape))
        return out

    def pinned_host_buffer(self) -> tuple[wp.array, np.ndarray]:
        """A host array the size of the buffer (pinned for a CUDA buffer) and a numpy view of it, for
        :meth:`fetch`."""
        size = self.buffer.shape[0]
        pinned = wp.empty(size, dtype=wp.uint8, device="cpu", pinned=self.buffer.device.is_cuda)
        # a view over its memory, made once (no numpy() call: the device-work counter counts those)
        view = np.ctypeslib.as_array(ctypes.cast(pinned.ptr, ctypes.POINTER(ctypes.c_uint8)), shape=(size,))
        return pinned, view


def stage_together(*arrays: wp.array) -> StagedRead:
    """Copy ``arrays`` (contiguous, on one device) into one device buffer (device-to-device
    copies, queued behind the work that makes them), to be read back in one read
    (:meth:`StagedRead.fetch`). Launches and copies only, so it can be recorded into a graph."""
    if not arrays:
        raise ValueError("stage_together: no arrays")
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
    return StagedRead(tuple(arrays), buffer, layouts, offsets)


def read_together(*arrays: wp.array) -> list[np.ndarray]:
    """The host copies of ``arrays`` (contiguous, on one device), from one read.

    On a CUDA device each ``array.numpy()`` waits for the device; here the arrays are first copied
    on the device into one buffer (:func:`stage_together`), and that buffer comes back in one
    read. The values are the same bytes.

    Args:
        *arrays: Contiguous Warp arrays on one device, any dtype and shape.

    Returns:
        One numpy array per input, with the dtype and shape ``array.numpy()`` would give.
    """
    if not arrays:
        return []
    return stage_together(*arrays).fetch()
