"""Device arrays read back to the host together: one synchronising read for many results."""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np
import warp as wp
from warp.types import type_size_in_bytes

__all__ = ["read_now", "read_together", "stage_together", "StagedRead", "PinnedReads"]

# every array starts at a multiple of this in the shared buffer (the widest scalar, a vec of
# float64, is 8-aligned; 16 keeps vectors aligned as Warp allocates them)
_ALIGN = 16


def _host_layout(array: wp.array) -> tuple[np.dtype, tuple[int, ...]]:
    """The numpy dtype and shape that ``array.numpy()`` gives."""
    dtype = array.dtype
    if hasattr(dtype, "_wp_scalar_type_"):
        return np.dtype(wp.dtype_to_numpy(dtype._wp_scalar_type_)), (*array.shape, *dtype._shape_)
    return np.dtype(wp.dtype_to_numpy(dtype)), tuple(array.shape)


def read_now(array: wp.array) -> np.ndarray:
    """``array.numpy()``, on CUDA copied on the device's own stream and waited for there.

    ``numpy()`` copies on CUDA's legacy default stream, which waits for the work of every other
    stream of the device first: an upload's chunks still on their way (roots sent first) would
    hold each read of the neighbour search. Non-contiguous arrays and the CPU take ``numpy()``.
    """
    if not array.device.is_cuda or not array.is_contiguous:
        return array.numpy()
    dtype, shape = _host_layout(array)
    out = np.empty(shape, dtype)
    if out.size:
        host = wp.array(ptr=out.ctypes.data, dtype=array.dtype, shape=array.shape, device="cpu")
        wp.copy(host, array)
        wp.synchronize_stream(wp.get_stream(array.device))
    return out


@dataclass
class StagedRead:
    """Arrays copied on the device into one buffer, for one read (:meth:`fetch`)."""

    arrays: tuple
    buffer: wp.array
    layouts: list
    offsets: list

    def fetch(self, pinned: PinnedReads | None = None) -> list[np.ndarray]:
        """The host copies of the arrays, from one read of the buffer.

        Args:
            pinned: Pinned host buffers of the buffer's size (:meth:`pinned_host_buffer`) to read
                into, for a read made again and again (a replayed call's): a copy into pinned
                memory is faster than one into the fresh pageable array that ``numpy()``
                allocates, and the arrays returned are views of a buffer that no later read
                writes while any of them is alive (:class:`PinnedReads`).
        """
        if pinned is None:
            host = self.buffer.numpy()
        else:
            target, host, private = pinned.take()
            if self.buffer.device.is_cuda:
                wp.copy(target, self.buffer)
                wp.synchronize_stream(wp.get_stream(self.buffer.device))
            else:
                # the CPU's buffer, which the next replay writes, copied out (its view counts as the read)
                np.copyto(host, self.buffer.numpy())
            if private:
                # every handed-out buffer is still in use: the arrays are copied out of this one
                host = host.copy()
        out = []
        for (dtype, shape), offset in zip(self.layouts, self.offsets):
            count = math.prod(shape)
            out.append(host[offset : offset + count * dtype.itemsize].view(dtype).reshape(shape))
        return out

    def pinned_host_buffer(self) -> PinnedReads:
        """Host buffers the size of the buffer (pinned for a CUDA buffer) for :meth:`fetch`."""
        return PinnedReads(self.buffer.shape[0], self.buffer.device.is_cuda)


class _HostBuffer:
    """A host Warp array as numpy sees it: arrays made from it (``np.asarray``) hold it, so the
    memory lives while any of them does, and a weak reference to it tells whether one does."""

    def __init__(self, array: wp.array):
        self.array = array
        self.__array_interface__ = {"shape": (array.shape[0],), "typestr": "|u1", "data": (array.ptr, False),
                                    "version": 3}


class PinnedReads:
    """Host buffers (pinned for a CUDA read) that a replayed call's read lands in (see
    :meth:`StagedRead.fetch`).

    A read takes a buffer that no array of an earlier read still uses, and its arrays are views of
    that buffer: no copy (at 1M curves a warm call's 12 MB copy out of a single reused buffer took
    about 1 ms). While ``SHARED`` buffers are all in use (the caller keeps the results of that many
    calls), a read goes through a private buffer and its arrays are copied out of it.
    """

    SHARED = 3

    def __init__(self, size: int, pinned: bool):
        self.size, self.pinned = size, pinned
        self.shared: list[tuple[wp.array, weakref.ref | None]] = []
        self.private: tuple[wp.array, np.ndarray] | None = None

    def _allocate(self) -> wp.array:
        return wp.empty(self.size, dtype=wp.uint8, device="cpu", pinned=self.pinned)

    def take(self) -> tuple[wp.array, np.ndarray, bool]:
        """``(buffer, a numpy view of it, whether its arrays must be copied out)`` for one read."""
        for i, (array, used) in enumerate(self.shared):
            if used is None or used() is None:
                return self._hand_out(i, array)
        if len(self.shared) < self.SHARED:
            self.shared.append((self._allocate(), None))
            return self._hand_out(len(self.shared) - 1, self.shared[-1][0])
        if self.private is None:
            array = self._allocate()
            # a view made once over its memory (no numpy() call: the device-work counter counts those)
            self.private = (array, np.asarray(_HostBuffer(array)))
        return self.private[0], self.private[1], True

    def _hand_out(self, i: int, array: wp.array) -> tuple[wp.array, np.ndarray, bool]:
        owner = _HostBuffer(array)
        self.shared[i] = (array, weakref.ref(owner))
        return array, np.asarray(owner), False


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
