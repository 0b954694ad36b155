"""Upload stage: a groom on a Warp device, checked, in local coordinates, its curves in the roots'
Morton order (kernels: ``kernels/device_groom.py``)."""

from __future__ import annotations

import functools
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import warp as wp

from . import replay
from .errors import GroomError
from .groom import Groom, _as_attribute
from .kernels import device_groom as upload_kernels
from .kernels import resample as resample_kernels
from .locking import one_at_a_time
from .quiet import with_quiet_warp

__all__ = ["DeviceGroom", "upload_groom", "release_upload_buffers"]

# threads of the bounding reduction over all points; each keeps one partial box
_PARTIAL_BOXES = 32768
# threads of the checks of a groom handed over in device memory (each walks a grid stride)
_CHECK_THREADS = 16384
# staging of a host upload: two buffers of this size (or of the groom's points, if fewer), filled
# in turn while the other one's copy to the device runs; host threads that fill one (numpy's copy
# releases the GIL). On an H100 host, 1M curves x 32 points: 31.8 ms with 16 MiB buffers, 26.3
# with 32 MiB (16 threads), 22.0 with 64 MiB (8 threads; 21.9 with 16), 29.2 against 31.0 with
# 128 MiB in a slower run; on an H200 host 26.4 ms with 128 MiB and 16 threads against 31.8 with
# 64 MiB and 8 (benchmarks/upload_ab.py). The host's memory bandwidth bounds the fill, not the
# copies (7.0 ms from a pinned buffer; the fill 12.6 ms on 8 threads, 9.0 on 16: host_register.py)
_STAGING_BYTES = 128 << 20
# the first chunk of a staged upload, the later ones doubling up to _STAGING_BYTES: the first copy
# waits for a whole fill, and on an H200 host the pinned copies (about 17 GB/s) are slower than the
# fills (22 GB/s), so a short first fill starts the copy engine sooner (equal to _STAGING_BYTES:
# every chunk the same size, as before; not yet timed on a GPU: benchmarks/upload_ab.py)
_FIRST_CHUNK_BYTES = 128 << 20
_STAGING_THREADS = max(1, min(16, os.cpu_count() or 1))
# extract_clumps on a host groom may send its roots first and copy the points from a host thread
# meanwhile (upload_for_call); off by default: on an H100 at 1M curves the whole call took 181.2 ms
# with it against 113.9 with the points copied first (benchmarks/results/cuda_0a3aa47); on an H200
# the roots' ordering took 68 ms against 12, with their copy then from pageable memory
# (cuda_1884c86_h200/roots_first_timeline.txt). The roots now go from pinned memory ahead of the
# points' chunks (_send_roots), not yet timed on a GPU
ROOTS_FIRST = False
# device memory Warp's pool keeps reserved once freed (its release threshold, raised to this on a
# device's first upload where it is lower; a user's higher setting stays): with CUDA's default of
# 0 every synchronisation hands the freed blocks back to the driver, and a call from host memory,
# which allocates all its arrays anew, mapped them again each time: 1M head hair from host memory
# 132.8 / 138.5 ms with 0, 114.9 / 118.3 with half the device kept, on an H200
# (benchmarks/results/cuda_1884c86_h200/roots_first_timeline.txt). A call on 1M curves of 32
# points peaks at about 3.4 GB on the device (8.8 times its points); only what a call used is kept
POOL_KEPT_BYTES = 8 << 30


@dataclass
class DeviceGroom:
    """Device arrays of a groom.

    Points are read translated so the roots' bounding box starts at the origin:
    float32 keeps its precision for grooms far from the scene origin, and the
    hash grid only ever sees non-negative coordinates.

    Make one with :func:`upload_groom` and pass it to
    :func:`warp_clumps.extract_clumps` in place of the groom to run several
    parameter sets on one upload.

    Attributes:
        groom: The host groom it was made from (attributes and outputs stay on the host),
            or None for a groom handed over in device memory (``upload_groom(points, ...)``).
        device: The Warp device.
        points: ``[P]`` wp.vec3, scene coordinates; kernels read them in local
            coordinates (``points[i] - origin_vec``). For a groom handed over in device
            memory, a view of the caller's buffer (not a copy).
        origin_vec: The translation as a wp.vec3.
        curve_offsets: ``[C + 1]`` int32, in the groom's curve order.
        curve_order: ``[C]`` int32: row ``t`` of every per-curve device array
            holds the groom's curve ``curve_order[t]``. Rows follow the roots'
            Morton order, so neighbouring curves sit close in memory.
        curve_rank: ``[C]`` int32, the inverse: the row of each groom curve.
        curve_order_host: ``curve_order`` on the host (read back on first use).
        curve_rank_host: ``curve_rank`` on the host (read back on first use).
        roots_host: the local roots on the host, in row order (read back on first use).
        roots_extent: float32 ``[3]``, size of the roots' bounding box.
        roots: ``[C]`` wp.vec3, local coordinates, in row order.
        point_curve: ``[P]`` int32, the row of each point's curve (made on first use).
        point_arc: ``[P]`` float32, the arc length from each point's root (made on the first
            resampling; every resampling bisects it).
        origin: float64 ``[3]``, the translation (scene = local + origin).
        inv_quantum: Scale for order-independent fixed-point sums of positions.
        curve_count: C.
        point_count: P.
        curve_attributes: Host curve attributes ``{name: [C, ...]}`` (the groom's own dict).
        point_attributes: Host point attributes ``{name: [P, ...]}`` (empty for a groom
            handed over in device memory).
        derived: What the clustering computed from the groom alone and keeps for later calls
            (its resampled curves, root neighbours and scales, for one ``samples`` and
            ``neighbours`` pair; see :func:`warp_clumps.clustering.groom_trajectories`).
            :meth:`forget_derived` frees it.
    """

    groom: Groom | None
    device: wp.context.Device
    _points: wp.array = field(repr=False)
    curve_offsets: wp.array
    curve_order: wp.array
    curve_rank: wp.array
    roots: wp.array
    origin_vec: wp.vec3
    roots_extent: np.ndarray
    origin: np.ndarray
    _inv_quantum: float | None
    curve_count: int
    point_count: int
    curve_attributes: dict[str, np.ndarray] = field(default_factory=dict)
    point_attributes: dict[str, np.ndarray] = field(default_factory=dict)
    derived: dict[Any, Any] = field(default_factory=dict, repr=False, compare=False)
    # the points' staged copy while a host thread still feeds it (an upload that sent the roots first)
    _arriving: _Transfer | None = field(default=None, repr=False, compare=False)

    @property
    def points(self) -> wp.array:
        """``[P]`` wp.vec3, scene coordinates (see the class's attributes). While the upload that
        made this groom still copies them (roots sent first), the device's later work waits for
        the last chunk from here on."""
        if self._arriving is not None:
            replay.refuse_while_recording("the wait for the groom's points")
            self._arriving.finish()  # raises what the copy raised, every time it is asked
            self._arriving = None
        return self._points

    @property
    def inv_quantum(self) -> float:
        """Scale for order-independent fixed-point sums of positions: ``2**31`` over the largest
        coordinate of any point, from the groom's origin (found on first use when the upload sent
        the roots first)."""
        if self._inv_quantum is None:
            replay.refuse_while_recording("the groom's fixed-point scale")
            boxes = _bounds(self.points, self.curve_offsets, self.device)
            self._inv_quantum = _fixed_point_scale(boxes, self.origin.astype(np.float32))
        return self._inv_quantum

    def settle_upload(self) -> None:
        """Wait for the host thread that may still copy the points (no device wait, no error)."""
        if self._arriving is not None:
            self._arriving.release()

    def forget_derived(self) -> None:
        """Free what earlier calls kept in :attr:`derived` (the next call computes it again)."""
        self.derived.clear()

    @functools.cached_property
    def curve_order_host(self) -> np.ndarray:
        return self.curve_order.numpy()

    @functools.cached_property
    def curve_rank_host(self) -> np.ndarray:
        return self.curve_rank.numpy()

    @functools.cached_property
    def point_curve(self) -> wp.array:
        replay.refuse_while_recording("the device groom's point_curve")
        out = wp.empty(self.point_count, dtype=wp.int32, device=self.device)
        wp.launch(upload_kernels.label_points, dim=self.curve_count, inputs=[self.curve_offsets, self.curve_rank],
                  outputs=[out], device=self.device)
        return out

    @functools.cached_property
    def point_arc(self) -> wp.array:
        replay.refuse_while_recording("the device groom's point_arc")
        out = wp.empty(self.point_count, dtype=wp.float32, device=self.device)
        wp.launch(resample_kernels.point_arc_lengths, dim=self.curve_count,
                  inputs=[self.points, self.origin_vec, self.curve_offsets], outputs=[out], device=self.device)
        return out

    @functools.cached_property
    def roots_host(self) -> np.ndarray:
        return self.roots.numpy()

    @functools.cached_property
    def _length_histogram(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # the curves' point counts as a histogram, longest first: each count, how many curves have
        # it or more, and their points (a groom in device memory reads its offsets once, on first
        # use). A bincount, not a sort: sorting 1M counts took 5-7 ms of a call's host time
        if self.groom is not None:
            counts = self.groom.curve_vertex_counts
        else:
            counts = np.diff(self.curve_offsets.numpy())
        tally = np.bincount(np.asarray(counts, dtype=np.int64)) if len(counts) else np.zeros(1, np.int64)
        lengths = np.flatnonzero(tally)[::-1]
        curves = np.cumsum(tally[lengths])
        return lengths, curves, np.cumsum(tally[lengths] * lengths)

    def guide_point_bound(self, k: int) -> int:
        """The most points ``k`` distinct curves of the groom can hold (its ``k`` longest): a buffer
        of guide points sized without reading the guides' choice back."""
        k = min(max(int(k), 0), self.curve_count)
        lengths, curves, points = self._length_histogram
        if k == 0 or lengths.size == 0:
            return 0
        # the first length whose curves, with the longer ones, reach k: the longer ones whole, k
        # less those of that length
        at = int(np.searchsorted(curves, k))
        before_curves = int(curves[at - 1]) if at else 0
        before_points = int(points[at - 1]) if at else 0
        return before_points + (k - before_curves) * int(lengths[at])


def _get_device(device: Any) -> wp.context.Device:
    try:
        return wp.get_device(device)
    except Exception as exc:  # noqa: BLE001 - Warp raises RuntimeError or ValueError for unknown devices
        raise GroomError(f"device {device!r} is not available: {exc}") from None


def _dtype_name(dtype: Any) -> str:
    return getattr(dtype, "__name__", str(dtype))


class _CudaInterface:
    """``value``'s ``__cuda_array_interface__`` with the ``__len__`` that ``wp.array`` asks of its data
    (an exporter need not give one); Warp keeps this object, and so ``value``, alive with the array."""

    def __init__(self, value: Any):
        self.owner = value
        self.__cuda_array_interface__ = value.__cuda_array_interface__
        shape = self.__cuda_array_interface__.get("shape") or (0,)
        self._length = int(shape[0])

    def __len__(self) -> int:
        return self._length


def _as_warp_array(value: Any, name: str, device: Any) -> wp.array:
    """A Warp array over ``value``'s memory, with no copy: a Warp array as it is, anything with
    ``__dlpack__`` (PyTorch, CuPy, JAX, numpy) through ``wp.from_dlpack``, anything with only
    ``__cuda_array_interface__`` (Numba) on ``device`` or the current CUDA device."""
    if isinstance(value, wp.array):
        return value
    try:
        if hasattr(value, "__dlpack__"):
            return wp.from_dlpack(value)
        if hasattr(value, "__cuda_array_interface__"):
            if wp.get_cuda_device_count() == 0:
                raise GroomError(f"{name} is in CUDA memory (__cuda_array_interface__), but no CUDA device is "
                                 f"available")
            dev = _get_device("cuda" if device is None else device)
            if not dev.is_cuda:
                raise GroomError(f"{name} is in CUDA memory (__cuda_array_interface__), "
                                 f"but device {device!r} was asked for")
            return wp.array(_CudaInterface(value), device=dev)
    except GroomError:
        raise
    except Exception as exc:  # noqa: BLE001 - the exporter or Warp refused the buffer (dtype, layout, device)
        raise GroomError(f"{name} could not be read as a device array: {exc}") from None
    raise GroomError(f"{name} is a {type(value).__name__}; expected a Warp array or an array with __dlpack__ or "
                     f"__cuda_array_interface__ (or pass a warp_clumps.Groom to copy from host memory)")


def _device_points(value: Any, device: Any) -> wp.array:
    """``[P]`` wp.vec3 over the caller's ``[P, 3]`` float32 buffer (or ``[P]`` vec3), on its device."""
    raw = _as_warp_array(value, "points", device)
    if raw.size == 0:
        raise GroomError(f"the groom has no points (points have shape {tuple(raw.shape)})")
    if raw.dtype == wp.vec3 and raw.ndim == 1:
        points = raw
    elif raw.dtype == wp.float32 and raw.ndim == 2 and raw.shape[1] == 3 and raw.strides[1] == 4:
        points = wp.from_dlpack(raw, dtype=wp.vec3)
    else:
        raise GroomError(f"points have shape {tuple(raw.shape)} and dtype {_dtype_name(raw.dtype)}; "
                         f"expected [P, 3] float32 (the last axis contiguous) or [P] vec3")
    if device is not None and _get_device(device) != points.device:
        raise GroomError(f"points live on {points.device}, but device {device!r} was asked for; pass a "
                         f"warp_clumps.Groom to copy from host memory, or the arrays on that device")
    if points.shape[0] >= 2**31:
        raise GroomError(f"the groom has {points.shape[0]} points; at most 2**31 - 1 are supported")
    # a strided view (every other row of a bigger tensor, say) is made contiguous on the device
    return points.contiguous()


def _checked_offsets(points: wp.array, counts: Any, offsets: Any) -> wp.array:
    """int32 ``[C + 1]`` curve offsets on the points' device, from vertex counts or offsets there,
    checked (every curve has a vertex, they add up to the points, every point is finite) by
    device reductions and one read of three int64 values."""
    if (counts is None) == (offsets is None):
        raise GroomError("give the curves as exactly one of curve_vertex_counts [C] or curve_offsets [C + 1]")
    dev = points.device
    name = "curve_vertex_counts" if counts is not None else "curve_offsets"
    raw = _as_warp_array(counts if counts is not None else offsets, name, dev)
    if raw.device != dev:
        raise GroomError(f"{name} lives on {raw.device} but the points on {dev}; put both on one device")
    if raw.ndim != 1 or raw.dtype not in (wp.int32, wp.int64):
        raise GroomError(f"{name} has shape {tuple(raw.shape)} and dtype {_dtype_name(raw.dtype)}; "
                         f"expected a 1-d array of int32 or int64")
    curves = raw.shape[0] - (offsets is not None)
    if curves < 1:
        raise GroomError(f"the groom has no curves ({name} has length {raw.shape[0]})")
    point_count = points.shape[0]
    summary = wp.array(np.array([0, curves, point_count], dtype=np.int64), dtype=wp.int64, device=dev)
    check = upload_kernels.check_vertex_counts if counts is not None else upload_kernels.check_curve_offsets
    threads = min(curves, _CHECK_THREADS)
    wp.launch(check, dim=threads, inputs=[raw, threads], outputs=[summary], device=dev)
    threads = min(point_count, _CHECK_THREADS)
    wp.launch(upload_kernels.find_nonfinite_point, dim=threads, inputs=[points, threads], outputs=[summary], device=dev)
    total, bad_curve, bad_point = (int(v) for v in summary.numpy())  # the one read of the checks
    if bad_curve < curves:
        if counts is not None:
            count = int(raw[bad_curve:bad_curve + 1].numpy()[0])
            raise GroomError(f"curve {bad_curve} has {count} vertices; every curve needs at least 1")
        pair = raw[bad_curve:bad_curve + 2].numpy().tolist()
        if bad_curve == 0 and pair[0] != 0:
            raise GroomError(f"curve_offsets[0] is {pair[0]}; expected 0")
        raise GroomError(f"curve {bad_curve} has {pair[1] - pair[0]} vertices (curve_offsets {pair[0]} to "
                         f"{pair[1]}); every curve needs at least 1")
    if total != point_count:
        what = "curve_vertex_counts add up to" if counts is not None else "curve_offsets end at"
        raise GroomError(f"{what} {total} points but {point_count} points were given")
    if raw.dtype == wp.int64:
        narrowed = wp.empty(raw.shape[0], dtype=wp.int32, device=dev)
        wp.launch(upload_kernels.narrow_to_int32, dim=raw.shape[0], inputs=[raw.contiguous()], outputs=[narrowed],
                  device=dev)
        raw = narrowed
    if offsets is not None:
        curve_offsets = raw.contiguous()
    else:
        curve_offsets = wp.zeros(curves + 1, dtype=wp.int32, device=dev)
        wp.utils.array_scan(raw.contiguous(), curve_offsets[1:], inclusive=True)
    if bad_point < point_count:
        host_offsets = curve_offsets.numpy()  # only on the way to the error
        bad = int(np.searchsorted(host_offsets, bad_point, side="right") - 1)
        value = points[bad_point:bad_point + 1].numpy()[0].tolist()
        raise GroomError(f"curve {bad} has a non-finite point (point {bad_point}: {value})")
    return curve_offsets


class _Staging:
    """Two host buffers (pinned on CUDA) and a copy stream of one device, kept between uploads,
    and the transfer that last used them (which a host thread may still be feeding)."""

    def __init__(self, dev: wp.context.Device, rows: int):
        self.rows = rows
        self.buffers = [wp.empty(rows, dtype=wp.vec3, device="cpu", pinned=dev.is_cuda) for _ in range(2)]
        self.views = [buffer.numpy() for buffer in self.buffers]
        self.stream = wp.Stream(dev) if dev.is_cuda else None
        self.pending: list[Any] = [None, None]
        self.transfer: _Transfer | None = None

    def settle(self) -> None:
        """Wait for the host thread of the last transfer (its buffers are then free to fill) and
        for the buffers' copies."""
        if self.transfer is not None:
            self.transfer.release()
        for k, event in enumerate(self.pending):
            if event is not None:
                wp.synchronize_event(event)
                self.pending[k] = None


_staging: dict[str, _Staging] = {}
_fill_pool: ThreadPoolExecutor | None = None


@one_at_a_time
def release_upload_buffers() -> int:
    """Free the staging buffers that uploads from host memory keep for later ones (two pinned
    buffers of up to 128 MiB per CUDA device, and one of the roots where they were sent first),
    once their last copies are done, and hand the device memory that Warp's pool keeps reserved
    after earlier calls back to the driver (see :func:`keep_pool_memory`; the threshold stays).
    The next staged upload makes the buffers again.

    Returns:
        The bytes of staging buffers freed.
    """
    freed = 0
    for key in list(_staging):
        staging = _staging.pop(key)
        staging.settle()
        freed += sum(buffer.capacity for buffer in staging.buffers)
    for key in list(_roots_staging):
        roots = _roots_staging.pop(key)
        roots.settle()
        freed += roots.buffer.capacity
    for key in _pool_kept:
        dev = wp.get_device(key)
        if wp.is_mempool_enabled(dev):
            # the pool hands back what it holds over its threshold at the next synchronisation
            kept = wp.get_mempool_release_threshold(dev)
            wp.set_mempool_release_threshold(dev, 0)
            wp.synchronize_device(dev)
            wp.set_mempool_release_threshold(dev, kept)
    return freed


def _pool() -> ThreadPoolExecutor:
    global _fill_pool
    if _fill_pool is None:
        _fill_pool = ThreadPoolExecutor(_STAGING_THREADS, thread_name_prefix="warp-clumps-staging")
    return _fill_pool


def _fill(dest: np.ndarray, source: np.ndarray) -> None:
    """``dest[:] = source``, in slices on a few host threads when it is large."""
    pieces = min(_STAGING_THREADS, max(1, dest.nbytes >> 21))  # at least 2 MiB a thread
    if pieces == 1:
        np.copyto(dest, source)
        return
    bounds = np.linspace(0, dest.shape[0], pieces + 1).astype(np.int64)
    list(_pool().map(lambda k: np.copyto(dest[bounds[k]:bounds[k + 1]], source[bounds[k]:bounds[k + 1]]),
                     range(pieces)))


def _gather_rows(source: np.ndarray, rows: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``source[rows]`` (into ``out`` if given), in slices on the fill threads when there are many
    rows (a million roots spread over a groom's points: 12-20 ms on one core, bound by memory
    latency)."""
    if out is None:
        out = np.empty((rows.shape[0], *source.shape[1:]), dtype=source.dtype)
    pieces = min(_STAGING_THREADS, max(1, rows.shape[0] >> 15))
    bounds = np.linspace(0, rows.shape[0], pieces + 1).astype(np.int64)
    list(_pool().map(lambda k: np.take(source, rows[bounds[k]:bounds[k + 1]], axis=0, mode="clip",
                                       out=out[bounds[k]:bounds[k + 1]]), range(pieces)))
    return out


class _Transfer:
    """One staged copy of host points into a device array, in chunks through two staging
    buffers taken in turn: while one chunk's copy to the device runs on the staging stream, the
    host fills the other buffer. :meth:`run` does it in the calling thread, :meth:`start` on a
    host thread of its own (the device meanwhile works on what does not need the points);
    :meth:`finish` makes the device's stream wait for every chunk (an event, not a host sync)."""

    def __init__(self, staging: _Staging, source: np.ndarray, dest: wp.array, chunks: list[tuple[int, int]]):
        self.staging, self.source, self.dest, self.chunks = staging, source, dest, chunks
        self.error: BaseException | None = None
        self.thread: threading.Thread | None = None
        if staging.stream is not None:
            # dest was allocated in the device's stream order; waited for here, in the caller's
            # thread, before the device's stream takes later work
            staging.stream.wait_stream(dest.device.stream)

    def run(self) -> None:
        staging, source, dest = self.staging, self.source, self.dest
        stream = staging.stream
        for k, (start, stop) in enumerate(self.chunks):
            slot = k % 2
            if staging.pending[slot] is not None:  # the buffer's previous copy must be done
                wp.synchronize_event(staging.pending[slot])
                staging.pending[slot] = None
            _fill(staging.views[slot][: stop - start], source[start:stop])
            wp.copy(dest, staging.buffers[slot], dest_offset=start, src_offset=0, count=stop - start, stream=stream)
            if stream is not None:
                staging.pending[slot] = stream.record_event()

    def start(self) -> None:
        def run_keeping_error():
            try:
                self.run()
            except BaseException as exc:  # noqa: BLE001 - raised again in the caller's thread by finish()
                self.error = exc

        thread = threading.Thread(target=run_keeping_error, name="warp-clumps-upload", daemon=True)
        thread.start()  # (one that cannot start is never joined)
        self.thread = thread

    def join(self) -> None:
        """Wait for the host thread, if one runs the copy (the chunks are then all queued)."""
        if self.thread is not None:
            self.thread.join()
            self.thread = None

    def finish(self) -> None:
        """Wait for the chunks to be queued; work queued on the device's stream from now on runs
        after the last one. Raises what the copy raised."""
        self.join()
        if self.error is not None:
            raise self.error  # (kept: every later ask fails too, the points never all arrived)
        self.release()

    def release(self) -> None:
        """Wait for the host thread (no error raised); later work on the device's stream (a free
        of ``dest`` among it) then waits for every chunk queued, and neither the caller's points
        nor ``dest`` are kept by the staging."""
        self.join()
        if self.staging.stream is not None:
            self.dest.device.stream.wait_stream(self.staging.stream)
        self.source = None
        if self.staging.transfer is self:
            self.staging.transfer = None


def _chunk_bounds(rows: int, chunk: int, first_chunk: int) -> list[tuple[int, int]]:
    """Row ranges of a staged copy's chunks: the first of ``first_chunk`` rows (at most ``chunk``),
    each later one twice the one before, up to ``chunk``."""
    bounds, start, size = [], 0, max(1, min(chunk, first_chunk))
    while start < rows:
        stop = min(rows, start + size)
        bounds.append((start, stop))
        start, size = stop, min(chunk, 2 * size)
    return bounds


def _staged_copy(source: np.ndarray, dest: wp.array, chunk_rows: int | None = None,
                 background: bool = False) -> _Transfer | None:
    """Copy host points ``source`` ``[P, 3]`` float32 into ``dest`` ``[P]`` vec3 in chunks (see
    :class:`_Transfer`). Work queued afterwards on the device's stream waits for the last chunk.
    With ``background``, a host thread feeds the copy and the transfer is returned: the caller
    calls its ``finish()`` before queuing work that reads ``dest``. On the CPU the buffers are
    plain memory and each copy finishes before the next fill, the same bytes as a plain copy."""
    dev = dest.device
    rows = source.shape[0]
    chunk = max(1, min(rows, chunk_rows or _STAGING_BYTES // 12))
    key = str(dev)
    staging = _staging.get(key)
    if staging is not None:
        staging.settle()  # its buffers may still feed an earlier upload
    if staging is None or staging.rows < chunk:
        staging = _staging[key] = _Staging(dev, chunk)
    first_chunk = chunk if chunk_rows else max(1, _FIRST_CHUNK_BYTES // 12)
    transfer = staging.transfer = _Transfer(staging, source, dest, _chunk_bounds(rows, chunk, first_chunk))
    if background:
        transfer.start()
        return transfer
    transfer.run()
    transfer.finish()
    return None


def _host_points_on(points: np.ndarray, dev: wp.context.Device, staged: bool | None) -> wp.array:
    """A host groom's points on ``dev``: shared with the groom on the CPU; through pinned
    staging on CUDA (``staged=None`` or True); by one plain copy from pageable memory with
    ``staged=False``. ``staged=True`` on the CPU runs the chunked path with plain buffers."""
    if staged is None:
        staged = dev.is_cuda
    if not staged:
        # on the CPU the device array shares the groom's buffer instead of copying it
        return wp.array(points, dtype=wp.vec3, device=dev, copy=not dev.is_cpu)
    dest = wp.empty(points.shape[0], dtype=wp.vec3, device=dev)
    _staged_copy(points, dest)
    return dest


_pool_kept: set[str] = set()


def keep_pool_memory(dev: wp.context.Device) -> None:
    """Raise the device's memory-pool release threshold to :data:`POOL_KEPT_BYTES` (at most a
    quarter of the device's memory), once per device, where the pool is on and its threshold is
    lower, so that a later call's arrays take the blocks an earlier call freed instead of new ones
    from the driver (see :data:`POOL_KEPT_BYTES`). Warp's :func:`wp.set_mempool_release_threshold`
    sets it otherwise; the pool's kept blocks go back with :func:`release_upload_buffers`."""
    key = str(dev)
    if not dev.is_cuda or key in _pool_kept:
        return
    _pool_kept.add(key)
    if not wp.is_mempool_enabled(dev):
        return
    kept = min(POOL_KEPT_BYTES, dev.total_memory // 4)
    if wp.get_mempool_release_threshold(dev) < kept:
        wp.set_mempool_release_threshold(dev, kept)


def _upload_host_groom(groom: Groom, dev: wp.context.Device, staged: bool | None, roots_first: bool) -> DeviceGroom:
    """A host groom on ``dev`` (see :func:`upload_groom`). With ``roots_first`` and a staged
    upload, the roots (gathered on the host) go first and the points follow from a host thread:
    the groom returned holds them in flight (:attr:`DeviceGroom.points` waits for them), so the
    device can order the roots and find their neighbours while the host fills the staging buffers."""
    keep_pool_memory(dev)
    offsets = wp.array(groom.curve_offsets, dtype=wp.int32, device=dev)
    if staged is None:
        staged = dev.is_cuda
    if not (staged and roots_first):
        points = _host_points_on(groom.points, dev, staged)
        return _place(groom, dev, points, offsets, groom.curve_attributes, groom.point_attributes)
    # gathered before the copy starts (the fill would hold the host threads the gather runs on),
    # into a pinned buffer, and queued for the device before the points' chunks: from pageable
    # memory the copy went in pieces between the chunks' copies, and the upload's ordering of the
    # roots took 68 ms instead of 12 on an H200 (benchmarks/results/cuda_1884c86_h200)
    host_roots, device_roots = _send_roots(groom, dev)
    points = wp.empty(groom.points.shape[0], dtype=wp.vec3, device=dev)
    arriving = _staged_copy(groom.points, points, background=True)
    try:
        return _place(groom, dev, points, offsets, groom.curve_attributes, groom.point_attributes,
                      host_roots=host_roots, device_roots=device_roots, arriving=arriving)
    except BaseException:
        arriving.release()
        raise


class _RootsStaging:
    """A pinned host buffer for a host groom's roots, kept between uploads to one device, and the
    event after its last copy (the next upload fills it once that copy is done)."""

    def __init__(self, rows: int, dev: wp.context.Device):
        self.buffer = wp.empty(rows, dtype=wp.vec3, device="cpu", pinned=dev.is_cuda)
        self.view = self.buffer.numpy()
        self.copied = None

    def settle(self) -> None:
        """Wait for the buffer's last copy (it may then be filled again or freed)."""
        if self.copied is not None:
            wp.synchronize_event(self.copied)
            self.copied = None


_roots_staging: dict[str, _RootsStaging] = {}


def _send_roots(groom: Groom, dev: wp.context.Device) -> tuple[np.ndarray, wp.array]:
    """A host groom's roots gathered into pinned memory and their copy to ``dev`` queued on the
    device's stream: the host view (valid until the next upload to ``dev``) and the device array."""
    count = groom.curve_count
    staging = _roots_staging.get(str(dev))
    if staging is not None:
        staging.settle()
    if staging is None or staging.view.shape[0] < count:
        staging = _roots_staging[str(dev)] = _RootsStaging(count, dev)
    host_roots = _gather_rows(groom.points, groom.curve_offsets[:-1], out=staging.view[:count])
    device_roots = wp.empty(count, dtype=wp.vec3, device=dev)
    wp.copy(device_roots, staging.buffer, count=count)
    if dev.is_cuda:
        staging.copied = dev.stream.record_event()
    return host_roots, device_roots


def upload_for_call(groom: Groom, dev: wp.context.Device) -> DeviceGroom:
    """The upload that ``extract_clumps`` makes of a host groom: with :data:`ROOTS_FIRST`, on CUDA
    (where it is staged), the roots first and the points in flight while the call's first stages
    need only the roots. The call settles the copy (:meth:`DeviceGroom.settle_upload`) before it
    returns, so the groom's memory is not read after it."""
    return _upload_host_groom(groom, dev, None, roots_first=ROOTS_FIRST)


@with_quiet_warp
@one_at_a_time
def upload_groom(
    groom: Any,
    device: str | wp.context.Device | None = None,
    *,
    curve_vertex_counts: Any = None,
    curve_offsets: Any = None,
    curve_attributes: dict[str, Any] | None = None,
    staged: bool | None = None,
) -> DeviceGroom:
    """Put a groom's geometry on a device, in local coordinates, curves in root order.

    Two kinds of input:

    * a :class:`Groom` in host memory: its points are copied to ``device`` (default ``"cpu"``,
      where the device array shares the groom's buffer instead), from CUDA through pinned
      staging buffers in chunks, the host filling one while the other's copy runs;
    * a groom already in device memory: ``groom`` is the points ``[P, 3]`` float32 (or ``[P]``
      vec3) as a Warp array, anything with ``__dlpack__`` (a PyTorch tensor, CuPy or JAX array;
      numpy arrays too, on the CPU) or with ``__cuda_array_interface__``, and the curves are
      ``curve_vertex_counts`` ``[C]`` or ``curve_offsets`` ``[C + 1]`` (int32 or int64) on the
      same device. Nothing is copied to the host: the points are a view of the caller's buffer
      (do not change it while the ``DeviceGroom`` is in use), and the checks (every curve has a
      vertex, the curves add up to the points, every point is finite) run as device reductions
      with one read of three integers. Curve attributes (for external clump ids) are host
      arrays; point attributes are not taken.

    Args:
        groom: A Groom, or the points of a groom in device memory.
        device: Warp device, ``"cpu"`` or ``"cuda:0"``. Default: ``"cpu"`` for a Groom, the
            points' own device for device arrays (another device is refused).
        curve_vertex_counts: Device input only: vertices per curve ``[C]``.
        curve_offsets: Device input only: offsets ``[C + 1]`` (0, then the running sum).
        curve_attributes: Device input only: host curve attributes ``{name: [C, ...]}``.
        staged: Host input only: None (default) stages through pinned memory on CUDA and shares
            the buffer on the CPU; False copies from pageable memory in one piece; True forces the
            chunked path (on the CPU, with plain buffers). The device arrays are the same bytes
            whichever is used.

    Returns:
        A :class:`DeviceGroom`, which ``extract_clumps`` accepts in place of
        the groom (the upload is then skipped).

    Raises:
        GroomError: If the input is neither a Groom nor a device array, an array has the wrong
            shape, dtype or device, a curve has no vertex, the counts do not add up to the
            points, a point is not finite, or the device is not available.
    """
    if isinstance(groom, Groom):
        if curve_vertex_counts is not None or curve_offsets is not None or curve_attributes is not None:
            raise GroomError("curve_vertex_counts, curve_offsets and curve_attributes are for points in device "
                             "memory; a Groom carries its own")
        dev = _get_device("cpu" if device is None else device)
        return _upload_host_groom(groom, dev, staged, roots_first=False)
    if (isinstance(groom, (DeviceGroom, list, tuple)) or np.isscalar(groom) or groom is None
            or (curve_vertex_counts is None and curve_offsets is None)):
        raise GroomError(f"upload_groom expects a warp_clumps.Groom, or device points [P, 3] with "
                         f"curve_vertex_counts or curve_offsets; got {type(groom).__name__}")
    if staged is not None:
        raise GroomError("staged is for a Groom in host memory; device arrays are not copied")
    points = _device_points(groom, device)
    keep_pool_memory(points.device)
    offsets = _checked_offsets(points, curve_vertex_counts, curve_offsets)
    count = offsets.shape[0] - 1
    attributes = {str(k): _as_attribute(str(k), v, count, "curve") for k, v in (curve_attributes or {}).items()}
    return _place(None, points.device, points, offsets, attributes, {})


def _bounds(points: wp.array, curve_offsets: wp.array, dev: wp.context.Device) -> np.ndarray:
    """Partial boxes ``[T, 4]`` of the roots and of all points (``groom_bounds``), read back."""
    count = curve_offsets.shape[0] - 1
    partial = wp.empty((min(count, _PARTIAL_BOXES), 4), dtype=wp.vec3, device=dev)
    wp.launch(upload_kernels.groom_bounds, dim=partial.shape[0], inputs=[points, curve_offsets, int(dev.is_cpu)],
              outputs=[partial], device=dev)
    return partial.numpy()


def _fixed_point_scale(boxes: np.ndarray, origin32: np.ndarray) -> float:
    """``2**31`` over the largest coordinate of any point from ``origin32``: int64 sums of up to
    ``2**31`` terms of at most ``2**31`` each cannot overflow."""
    max_abs = float(max(np.abs(boxes[:, 2].min(axis=0) - origin32).max(),
                        np.abs(boxes[:, 3].max(axis=0) - origin32).max()))
    return float(2.0**31 / max_abs) if max_abs > 0.0 else 1.0


def _place(groom: Groom | None, dev: wp.context.Device, points: wp.array, curve_offsets: wp.array,
           curve_attributes: dict, point_attributes: dict, host_roots: np.ndarray | None = None,
           device_roots: wp.array | None = None, arriving: _Transfer | None = None) -> DeviceGroom:
    """The device groom over ``points`` and ``curve_offsets``: local frame, scales, root order.

    With ``host_roots`` (``[C, 3]`` float32, each curve's first point) and ``device_roots`` (their
    copy on ``dev``; an upload that sends the roots first while ``arriving`` still copies the
    points), the frame and the order come from the roots alone and the fixed-point scale waits for
    its first use."""
    count = curve_offsets.shape[0] - 1
    if host_roots is None:
        # one read back for the origin, the roots' extent and the fixed-point scale
        boxes = _bounds(points, curve_offsets, dev)
        root_low, root_high = boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0)
        root_source, roots_only = points, 0
    else:
        root_low, root_high = host_roots.min(axis=0), host_roots.max(axis=0)
        root_source, roots_only = device_roots, 1
    # (+0: a root at -0 and one at +0 give the same origin whichever the reduction met first)
    origin32 = root_low + np.float32(0.0)
    # kernels subtract the origin as they read a point: it is itself a float32 value, so the
    # float32 difference is the correctly rounded exact difference, as it would be in float64;
    # rounding is monotonic, so the extremes of the differences are the differences of the extremes
    roots_extent = root_high - origin32
    inv_quantum = _fixed_point_scale(boxes, origin32) if host_roots is None else None
    origin = origin32.astype(np.float64)
    origin_vec = wp.vec3(*origin32.tolist())
    # Morton order of the roots, ties by curve index (the radix sort is stable)
    extent = float(roots_extent.max())
    codes = wp.empty(2 * count, dtype=wp.int32, device=dev)
    order = wp.empty(2 * count, dtype=wp.int32, device=dev)
    wp.launch(upload_kernels.morton_codes, dim=count,
              inputs=[root_source, origin_vec, curve_offsets, roots_only, 1023.0 / extent if extent > 0.0 else 0.0],
              outputs=[codes, order], device=dev)
    wp.utils.radix_sort_pairs(codes, order, count)
    curve_order = wp.clone(order[:count])
    curve_rank = wp.empty(count, dtype=wp.int32, device=dev)
    wp.launch(upload_kernels.invert_order, dim=count, inputs=[curve_order, curve_rank], device=dev)
    roots = wp.empty(count, dtype=wp.vec3, device=dev)
    wp.launch(upload_kernels.gather_roots, dim=count,
              inputs=[root_source, origin_vec, curve_offsets, roots_only, curve_order], outputs=[roots], device=dev)
    return DeviceGroom(
        groom=groom,
        device=dev,
        curve_order=curve_order,
        curve_rank=curve_rank,
        _points=points,
        origin_vec=origin_vec,
        curve_offsets=curve_offsets,
        roots=roots,
        roots_extent=roots_extent,
        origin=origin,
        _inv_quantum=inv_quantum,
        curve_count=count,
        point_count=points.shape[0],
        curve_attributes=curve_attributes,
        point_attributes=point_attributes,
        _arriving=arriving,
    )
