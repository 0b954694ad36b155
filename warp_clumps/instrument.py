"""Counts of the device work a call makes: kernel launches and reads back to the host.

A test and benchmark utility, not used on the library's own path. :func:`count_device_work`
wraps Warp's entry points while it is open, so it sees every launch and read that the
orchestrators (``extract_clumps``, ``upload_groom`` and what they call) make::

    with count_device_work() as work:
        extract_clumps(resident)
    print(work.reads, work.launches, work.read_sites.most_common(3))

A *read* is a call of ``wp.array.numpy()`` (on CUDA a device-to-host copy and a wait; on the CPU
a view, counted the same so that CI checks the same number) or a ``wp.copy`` from a device into
host memory. A *launch* is a ``wp.launch``; *library calls* are Warp's sorts, scans and hash-grid
builds, which launch their own kernels; *graph launches* are ``wp.capture_launch`` replays.
Not thread-safe: one counter at a time, in one thread.
"""

from __future__ import annotations

import collections
import contextlib
import os
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import warp as wp
import warp.utils
from warp.types import type_size_in_bytes

__all__ = ["DeviceWork", "count_device_work"]

_LIBRARY_CALLS = ("radix_sort_pairs", "segmented_sort_pairs", "array_scan", "runlength_encode", "array_sum",
                  "array_inner")


@dataclass
class DeviceWork:
    """What one :func:`count_device_work` block did.

    Attributes:
        launches: ``wp.launch`` calls.
        library_calls: Warp sort, scan, reduction and hash-grid build calls.
        graph_launches: ``wp.capture_launch`` calls.
        reads: Reads back to the host (``array.numpy()``, ``wp.copy`` into host memory).
        read_bytes: Bytes those reads moved.
        kernels: Launches per kernel name.
        read_sites: Reads per calling ``file:line`` (outside Warp), to say which code reads.
    """

    launches: int = 0
    library_calls: int = 0
    graph_launches: int = 0
    reads: int = 0
    read_bytes: int = 0
    kernels: collections.Counter = field(default_factory=collections.Counter)
    read_sites: collections.Counter = field(default_factory=collections.Counter)

    def summary(self) -> str:
        """One line: the counts and the three sites that read most."""
        sites = ", ".join(f"{site} x{n}" for site, n in self.read_sites.most_common(3))
        return (f"{self.reads} reads ({self.read_bytes} bytes), {self.launches} launches, "
                f"{self.library_calls} library calls, {self.graph_launches} graph launches; most reads at: {sites}")


_WARP_DIR = os.path.dirname(os.path.abspath(wp.__file__))
# frames that only pass a read on: this module, the replay's read function and the read helpers
_PASSING = {os.path.abspath(__file__)} | {os.path.join(os.path.dirname(os.path.abspath(__file__)), name)
                                          for name in ("replay.py", "readback.py")}


def _caller() -> str:
    """``file:line`` of the innermost frame outside Warp, this module, :mod:`warp_clumps.replay` and
    :mod:`warp_clumps.readback`."""
    frame = sys._getframe(2)
    while frame is not None:
        path = os.path.abspath(frame.f_code.co_filename)
        if not path.startswith(_WARP_DIR) and path not in _PASSING:
            return f"{os.path.basename(path)}:{frame.f_lineno}"
        frame = frame.f_back
    return "?"


@contextlib.contextmanager
def count_device_work() -> Iterator[DeviceWork]:
    """Count launches and host reads made inside the block (see the module's docstring).

    Yields:
        A :class:`DeviceWork` that fills as the block runs.
    """
    work = DeviceWork()
    array_type = wp.array
    saved: list[tuple[object, str, Callable]] = []
    depth = [0]  # inside a counted read, Warp's own copies are part of it
    counting_thread = threading.get_ident()  # the library's own host threads (the upload's copy) pass through

    def patch(owner: object, name: str, make: Callable[[Callable], Callable]) -> None:
        original = getattr(owner, name)
        saved.append((owner, name, original))
        setattr(owner, name, make(original))

    def counted_numpy(original):
        def numpy(self, *args, **kwargs):
            if threading.get_ident() != counting_thread:
                return original(self, *args, **kwargs)
            if depth[0] == 0:
                work.reads += 1
                work.read_bytes += self.size * type_size_in_bytes(self.dtype)
                work.read_sites[_caller()] += 1
            depth[0] += 1
            try:
                return original(self, *args, **kwargs)
            finally:
                depth[0] -= 1
        return numpy

    def counted_copy(original):
        def copy(dest, src, *args, **kwargs):
            if threading.get_ident() != counting_thread:
                return original(dest, src, *args, **kwargs)
            if depth[0] == 0 and dest.device.is_cpu and not src.device.is_cpu:
                work.reads += 1
                count = args[2] if len(args) > 2 else kwargs.get("count", 0)
                work.read_bytes += (count or src.size) * type_size_in_bytes(src.dtype)
                work.read_sites[_caller()] += 1
            depth[0] += 1
            try:
                return original(dest, src, *args, **kwargs)
            finally:
                depth[0] -= 1
        return copy

    def counted_launch(original):
        def launch(kernel, *args, **kwargs):
            work.launches += 1
            work.kernels[getattr(kernel, "key", str(kernel))] += 1
            return original(kernel, *args, **kwargs)
        return launch

    def counted_call(attribute):
        def make(original):
            def call(*args, **kwargs):
                setattr(work, attribute, getattr(work, attribute) + 1)
                return original(*args, **kwargs)
            return call
        return make

    try:
        patch(array_type, "numpy", counted_numpy)
        patch(wp, "copy", counted_copy)
        patch(wp, "launch", counted_launch)
        patch(wp, "capture_launch", counted_call("graph_launches"))
        patch(wp.HashGrid, "build", counted_call("library_calls"))
        for name in _LIBRARY_CALLS:
            if hasattr(warp.utils, name):
                patch(warp.utils, name, counted_call("library_calls"))
        yield work
    finally:
        for owner, name, original in reversed(saved):
            setattr(owner, name, original)
