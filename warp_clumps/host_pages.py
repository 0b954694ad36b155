"""Copies from a caller's host memory to a CUDA device through the driver's page registration.

An upload through pinned staging buffers spends most of its time on the host, copying the
groom's points into the buffers (on an H200 host, 1M curves x 32 points: the fill 12.6 ms on
8 threads, the copies 7.0 ms, the staged upload 19.4 ms; ``benchmarks/host_register.py``).
Registering the caller's own pages with the driver (``cuMemHostRegister``) makes them pinned
where they are, so the device copies from them directly and nothing is filled: the registration
of each chunk runs while the previous chunk's copy does, the copy returns once the last chunk is
on the device, and the pages are unregistered on a background thread (the next registered copy
waits for that first).

Warp does not expose registration, so the driver is called through ``ctypes``. Where the
driver library cannot be loaded, or refuses a range (pages already registered by someone else,
a driver without the call), :func:`registered_copy` returns False and the caller stages instead.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import mmap
import sys
import threading
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
import warp as wp

__all__ = ["registered_copy", "chunk_edges", "wait_for_unregistering"]

_log = logging.getLogger(__name__)

# bytes a chunk: its registration overlaps the copy of the one before
CHUNK_BYTES = 64 << 20
# CUresult of a range some of whose pages are registered already
_ALREADY_REGISTERED = 712

_driver_lock = threading.Lock()
_driver: ctypes.CDLL | None | bool = None  # False: tried, not available
_unregistering: Future | None = None
_unregister_pool: ThreadPoolExecutor | None = None


def _load_driver() -> ctypes.CDLL | None:
    """The CUDA driver library with the calls used here typed, or None where it is missing."""
    global _driver
    with _driver_lock:
        if _driver is None:
            names = ["nvcuda.dll"] if sys.platform == "win32" else ["libcuda.so.1", ctypes.util.find_library("cuda")]
            _driver = False
            for name in names:
                if not name:
                    continue
                try:
                    lib = ctypes.CDLL(name)
                    lib.cuMemHostRegister_v2.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint]
                    lib.cuMemHostUnregister.argtypes = [ctypes.c_void_p]
                    lib.cuCtxPushCurrent_v2.argtypes = [ctypes.c_void_p]
                    lib.cuCtxPopCurrent_v2.argtypes = [ctypes.POINTER(ctypes.c_void_p)]
                except (OSError, AttributeError):
                    continue
                _driver = lib
                break
        return _driver or None


class _InContext:
    """The device's context current on this thread for the driver calls, as it was afterwards."""

    def __init__(self, lib: ctypes.CDLL, context: int):
        self.lib = lib
        self.context = context

    def __enter__(self) -> None:
        status = self.lib.cuCtxPushCurrent_v2(ctypes.c_void_p(self.context))
        if status:
            raise OSError(f"cuCtxPushCurrent failed (CUresult {status})")

    def __exit__(self, *exc) -> None:
        popped = ctypes.c_void_p()
        self.lib.cuCtxPopCurrent_v2(ctypes.byref(popped))


def chunk_edges(address: int, nbytes: int, chunk: int = CHUNK_BYTES, page: int = mmap.PAGESIZE) -> list[int]:
    """Addresses that cut ``[address, address + nbytes)`` into chunks of about ``chunk`` bytes, each
    inner edge on a page boundary, so that no page belongs to two chunks' registrations."""
    end = address + nbytes
    edges = [address]
    at = address + chunk
    while at < end:
        edge = -(-at // page) * page  # the next page boundary
        if edge >= end:
            break
        if edge > edges[-1]:
            edges.append(edge)
        at = edge + chunk
    edges.append(end)
    return edges


def wait_for_unregistering() -> None:
    """Wait until the pages of the last registered copy are unregistered."""
    global _unregistering
    if _unregistering is not None:
        _unregistering.result()
        _unregistering = None


def _unregister(lib: ctypes.CDLL, context: int, source: np.ndarray, starts: list[int]) -> None:
    # ``source`` is an argument so that its pages cannot be freed before they are unregistered
    with _InContext(lib, context):
        for start in starts:
            status = lib.cuMemHostUnregister(ctypes.c_void_p(start))
            if status:
                _log.debug("cuMemHostUnregister of %#x failed (CUresult %d)", start, status)


def registered_copy(source: np.ndarray, dest: wp.array, stream: wp.Stream) -> bool:
    """Copy the C-contiguous host array ``source`` into the CUDA array ``dest`` (the same bytes) on
    ``stream``, from ``source``'s own pages, registered chunk by chunk. Returns once every copy is
    done (the caller may change ``source`` afterwards); the pages are unregistered in the
    background.

    Returns:
        False, having copied nothing that the caller must redo, where the driver cannot be
        loaded or refuses the first chunk; the caller then copies another way. A refusal after
        the first chunk copies the rest from pageable memory and returns True.
    """
    global _unregistering, _unregister_pool
    lib = _load_driver()
    dev = dest.device
    if lib is None or not dev.is_cuda or not source.flags.c_contiguous or source.nbytes != dest.capacity:
        return False
    wait_for_unregistering()
    base = source.ctypes.data
    edges = chunk_edges(base, source.nbytes)
    registered: list[int] = []
    with _InContext(lib, dev.context):
        for start, stop in zip(edges[:-1], edges[1:], strict=True):
            status = lib.cuMemHostRegister_v2(ctypes.c_void_p(start), stop - start, 0)
            host = wp.array(ptr=start, dtype=wp.uint8, shape=(stop - start,), device="cpu")
            device_part = wp.array(ptr=dest.ptr + (start - base), dtype=wp.uint8, shape=(stop - start,), device=dev)
            if status and start == base and status != _ALREADY_REGISTERED:
                _log.debug("cuMemHostRegister refused %d bytes (CUresult %d): staging instead", stop - start, status)
                return False
            # a chunk the driver refused after the first is copied from pageable memory (the copy
            # waits for itself); pages registered by someone else are pinned already
            wp.copy(device_part, host, stream=stream)
            if status == 0:
                registered.append(start)
    wp.synchronize_stream(stream)
    if registered:
        if _unregister_pool is None:
            _unregister_pool = ThreadPoolExecutor(1, thread_name_prefix="warp-clumps-unregister")
        _unregistering = _unregister_pool.submit(_unregister, lib, dev.context, source, registered)
    return True
