"""Whole-call replay: a warm call on a resident groom as one recorded graph and one read.

A call on a :class:`~warp_clumps.device_groom.DeviceGroom` reads the device three times (more
with a guide budget, whose splits and last round the host drives): the clumps left after the
minimum-size rounds, after the merges, and the results. Each read stops
the host from queuing the next stage until the device is done, and the host's launches between
them cost more than the kernels on small grooms. A device groom's geometry does not change, so
a later call with the same parameters makes the same reads with the same values:

1. the first call runs as usual and keeps the values of its reads (:class:`CallReads`);
2. the second records the whole call into one graph (``wp.ScopedCapture``, its loops as
   ``wp.capture_while`` inside it), taking the kept values where it would read; each such read
   becomes a launch that counts the bytes in which the device's value differs from the kept one;
3. that call and every later one replay the graph and read once: the results with the count.

A count that is not zero (a kept value no longer holds) drops the recording and the call runs
again as in 1, so a replayed call decides what a call run from the host decides. A call
that cannot be recorded (a read or a library call the recording cannot take) is run from the
host from then on. On the CPU, Warp's sort and scan run when called instead of being recorded:
:func:`sort_pairs` and :func:`inclusive_scan` launch kernels there while a call is recorded.

Calls run one at a time (:mod:`warp_clumps.locking`), so the active recording is module state.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import weakref
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import warp as wp

from .kernels import replay as replay_kernels
from .readback import StagedRead, read_now, stage_together

__all__ = ["CallReads", "RecordedCall", "NotReplayable", "RecordLater", "refuse_while_recording", "read",
           "recording", "sort_pairs", "inclusive_scan", "forget", "run_call", "KEPT_CALLS", "DEFERRALS"]

_log = logging.getLogger(__name__)

# where a device groom keeps the recordings of its last calls, by their parameters (see
# DeviceGroom.derived), and how many: each keeps its call's buffers alive
_KEPT = "recorded calls"
KEPT_CALLS = 2
# recordings a parameter set may put off (RecordLater) before it runs from the host for good
DEFERRALS = 2


class NotReplayable(RuntimeError):
    """The call did something a recording cannot take (a read it was not told of, a library call
    that runs at once, data copied from host memory); it runs from the host instead, now and later."""


class RecordLater(NotReplayable):
    """The recording would make something that outlives the call (a clump graph, trajectories or a
    table kept for later calls): those are made by a call run from the host, and a later call
    records. Raised by the code that would make them, while :func:`recording`."""


def refuse_while_recording(what: str) -> None:
    """Raise :class:`RecordLater` if a call is being recorded: ``what`` would outlive the call, and
    made inside a recording its contents would be made only when the recording replays."""
    if recording():
        raise RecordLater(f"{what} would be made while the call is recorded")


class CallReads:
    """The host reads one call makes, in order: taken from the device (a call run from the host),
    or, while a call is recorded, the kept values of the call before it, each checked on the
    device by a launch that counts the bytes that differ (:attr:`differing`)."""

    def __init__(self, device: wp.context.Device, kept: list[np.ndarray] | None = None):
        self.device = device
        self.values: list[np.ndarray] = []
        self.kept = kept
        self.inside_read = False
        # uploaded before the recording starts: a copy from host memory is not recorded
        self.kept_on_device = [wp.array(v.reshape(-1).view(np.uint8), dtype=wp.uint8, device=device)
                               for v in kept] if kept is not None else []
        self.differing = wp.zeros(1, dtype=wp.int32, device=device) if kept is not None else None

    @property
    def recording(self) -> bool:
        return self.kept is not None

    def read(self, array: wp.array) -> np.ndarray:
        if not self.recording:
            self.inside_read = True
            try:
                value = read_now(array)
            finally:
                self.inside_read = False
            self.values.append(np.array(value, copy=True))
            return value
        at = len(self.values)
        if at >= len(self.kept):
            raise NotReplayable(f"the call reads more than the {len(self.kept)} times it read before")
        kept = self.kept[at]
        nbytes = array.size * wp.types.type_size_in_bytes(array.dtype)
        if not array.is_contiguous or nbytes != kept.nbytes:
            raise NotReplayable(f"read {at + 1} has another size than before")
        if nbytes:
            now = wp.array(ptr=array.ptr, dtype=wp.uint8, shape=nbytes, device=self.device)
            wp.launch(replay_kernels.count_differing_bytes, dim=nbytes,
                      inputs=[now, self.kept_on_device[at]], outputs=[self.differing], device=self.device)
        self.values.append(kept)
        return np.array(kept, copy=True)


_active: CallReads | None = None
# calls under way (a call from a progress callback runs inside another)
_depth = 0


def read(array: wp.array) -> np.ndarray:
    """``array.numpy()`` (:func:`~warp_clumps.readback.read_now`: on CUDA on the device's own stream),
    through the active call's :class:`CallReads` when there is one: a call that may be recorded
    reads the device here, not with ``numpy()`` itself."""
    if _active is None:
        return read_now(array)
    return _active.read(array)


def recording() -> bool:
    """Whether a call is being recorded now (loops are then recorded in line, not as graphs of
    their own, and the CPU's sort and scan are kernels)."""
    return _active is not None and _active.recording


def sort_pairs(keys: wp.array, values: wp.array, count: int) -> None:
    """``wp.utils.radix_sort_pairs``; while a CPU call is recorded, the same stable sort as one
    recorded kernel (int64 keys)."""
    if recording() and keys.device.is_cpu:
        if keys.dtype != wp.int64:
            raise NotReplayable(f"no recorded CPU sort for {keys.dtype.__name__} keys")
        wp.launch(replay_kernels.serial_sort_pairs, dim=1, inputs=[keys, values, int(count)], device=keys.device)
        return
    wp.utils.radix_sort_pairs(keys, values, count)


def inclusive_scan(source: wp.array, out: wp.array) -> None:
    """``wp.utils.array_scan(source, out, inclusive=True)``; while a CPU call is recorded, the same
    int32 scan as one recorded kernel."""
    if recording() and source.device.is_cpu:
        if source.dtype != wp.int32:
            raise NotReplayable(f"no recorded CPU scan for {source.dtype.__name__}")
        wp.launch(replay_kernels.serial_inclusive_scan, dim=1, inputs=[source, int(source.shape[0]), out],
                  device=source.device)
        return
    wp.utils.array_scan(source, out, inclusive=True)


@contextlib.contextmanager
def _reading(reads: CallReads | None) -> Iterator[None]:
    global _active
    saved, _active = _active, reads
    try:
        yield
    finally:
        _active = saved


@contextlib.contextmanager
def _unrouted_work_refused(reads: CallReads) -> Iterator[None]:
    """While a call is recorded, in its thread: a read that does not go through :func:`read`, an
    array made from host data, and on the CPU a library call (which would run now, not on replay)
    raise :class:`NotReplayable`."""
    saved = []
    # only the recording thread is refused: other threads' Warp work goes on as usual
    recorder = threading.get_ident()

    def refuse(owner, name, allowed=None, required=False):
        original = getattr(owner, name, None)
        if original is None:
            if required:
                # (a Warp whose arrays are made otherwise: no recording can be trusted there)
                raise NotReplayable(f"this Warp has no {name} to guard")
            return

        def refused(*args, **kwargs):
            if threading.get_ident() != recorder or (allowed is not None and allowed(*args, **kwargs)):
                return original(*args, **kwargs)
            raise NotReplayable(f"{name} while the call was recorded")

        saved.append((owner, name, original))
        setattr(owner, name, refused)

    try:
        refuse(wp.array, "numpy", lambda *args, **kwargs: reads.inside_read, required=True)
        # an array made from host data copies it when the recording replays, from a buffer gone by then
        refuse(wp.array, "_init_from_data", required=True)
        if reads.device.is_cpu:
            for name in ("radix_sort_pairs", "array_scan", "segmented_sort_pairs", "runlength_encode"):
                refuse(wp.utils, name)
            refuse(wp.HashGrid, "build")
        yield
    finally:
        for owner, name, original in reversed(saved):
            setattr(owner, name, original)


@dataclass
class RecordedCall:
    """One of the last calls on a device groom (:data:`KEPT_CALLS` of them, by their parameters,
    ``key``): the values of its reads, then its recording.

    Attributes:
        key: What the call was asked (parameters and options).
        reads: The values of its host reads, in order.
        graph: The recorded call (None until a second call records it; False: it cannot be).
        staged: The recorded call's results, copied into one buffer on the device.
        finish: Makes the call's result from the host copy of ``staged`` (whose last array counts
            the bytes in which a replay's reads differ from ``reads``).
        keep: What the recording's launches use that nothing else would keep alive.
        deferred: Recordings put off so far (:class:`RecordLater`); past :data:`DEFERRALS` the
            call runs from the host for good.
        stream: On CUDA, the stream the call was recorded on (see :func:`_record`).
        pinned: The host buffers the replays read ``staged`` into (pinned on CUDA).
    """

    key: tuple
    reads: list[np.ndarray]
    graph: Any = None
    staged: StagedRead | None = None
    finish: Callable | None = None
    keep: list = field(default_factory=list)
    deferred: int = 0
    stream: Any = None
    pinned: Any = None


def _run_unrecorded(device_part: Callable) -> Any:
    # (a call made from inside another's progress callback reads for itself, not for the other)
    with _reading(None):
        wanted, finish = device_part()
        return finish(stage_together(*wanted).fetch())


def _kept_calls(derived: dict) -> dict:
    return derived.setdefault(_KEPT, {})


def _run_from_host(derived: dict, key: tuple, device, device_part: Callable, deferred: int = 0) -> Any:
    reads = CallReads(device)
    with _reading(reads):
        wanted, finish = device_part()
        staged = stage_together(*wanted)
    result = finish(staged.fetch())
    kept = _kept_calls(derived)
    kept.pop(key, None)
    while len(kept) >= KEPT_CALLS:
        del kept[next(iter(kept))]
    kept[key] = RecordedCall(key, reads.values, deferred=deferred)
    return result


def _record(kept: RecordedCall, device, device_part: Callable, keep: list) -> None:
    reads = CallReads(device, kept.reads)
    # loaded before the recording, so that none loads while it runs
    wp.load_module(replay_kernels, device=device)
    # On CUDA the call is recorded on a stream of its own: Warp's radix sort keeps one scratch
    # buffer per stream and frees it when a larger sort on that stream needs more, so a graph
    # recorded on the device's stream would keep the address of a buffer that any later, larger
    # sort there frees (and its replays would write memory handed to other arrays). On a stream
    # that no other work uses while this recording is kept, nothing frees the scratch it holds.
    stream = _recording_stream(device) if device.is_cuda else None
    with _reading(reads), _unrouted_work_refused(reads), _current_stream(stream):
        with wp.ScopedCapture(device=device, stream=stream) as capture:
            wanted, finish = device_part()
            if len(reads.values) != len(kept.reads):
                raise NotReplayable(f"the call read {len(reads.values)} times, not {len(kept.reads)}")
            staged = stage_together(*wanted, reads.differing)
    kept.graph, kept.staged, kept.finish = capture.graph, staged, finish
    kept.keep = [reads, *keep]
    # (on the CPU too: the staged buffer is the device's, which the next replay writes)
    kept.pinned = staged.pinned_host_buffer()
    if stream is not None:
        kept.stream = stream
        # the stream (and the sort scratch Warp keeps for it) goes to the next recording once this
        # one is dropped: a stream of its own for each would leave each one's scratch behind
        weakref.finalize(kept, _FREE_STREAMS.setdefault(str(device), []).append, stream)


# per CUDA device, streams whose recordings were dropped (see _record)
_FREE_STREAMS: dict[str, list] = {}


def _recording_stream(device) -> wp.Stream:
    free = _FREE_STREAMS.get(str(device))
    return free.pop() if free else wp.Stream(device)


def _current_stream(stream) -> contextlib.AbstractContextManager:
    return contextlib.nullcontext() if stream is None else wp.ScopedStream(stream)


def forget(derived: dict) -> None:
    """Drop every recording kept in ``derived`` (the trajectories they ran on were replaced)."""
    derived.pop(_KEPT, None)


def run_call(derived: dict, key: tuple | None, device, device_part: Callable, keep: Callable[[], list],
             forget_pools: Callable[[], None] = lambda: None) -> tuple:
    """Run one call: from the host, recorded, or replayed (see the module's docstring).

    Args:
        derived: The device groom's kept data (``DeviceGroom.derived``), where the recording lives.
        key: The call's parameters and options; None for a call that is never recorded.
        device: The device.
        device_part: Queues the call's device work and returns ``(wanted, finish)``: the device
            arrays the result is made from (read back together, see
            :func:`~warp_clumps.readback.stage_together`) and the function that makes the call's
            result from their host copies.
        keep: What a recording must keep alive (the buffers its launches use that the device
            groom does not hold itself), asked for after the recording.
        forget_pools: Drops the clump graphs kept for later calls (after a recording that failed
            part way).

    Returns:
        ``(result, replayed)``: the result, and whether it came from a replay (its device arrays
        are then the recording's buffers, which the next replay overwrites).
    """
    global _depth
    _depth += 1
    try:
        if key is None or _depth > 1:
            # (or a call made from another's progress callback: a replay would write the clump
            # graphs the other call is using)
            return _run_unrecorded(device_part), False
        return _run_call(derived, key, device, device_part, keep, forget_pools)
    finally:
        _depth -= 1


def _run_call(derived: dict, key: tuple, device, device_part: Callable, keep: Callable[[], list],
              forget_pools: Callable[[], None]) -> tuple:
    kept = _kept_calls(derived).get(key)
    if kept is None:
        return _run_from_host(derived, key, device, device_part), False
    # the most recently used last in line for eviction
    _kept_calls(derived)[key] = _kept_calls(derived).pop(key)
    if kept.graph is False:
        return _run_unrecorded(device_part), False
    if kept.graph is None:
        try:
            _record(kept, device, device_part, keep())
        except Exception as exc:  # noqa: BLE001 - any failure to record leaves the call to the host
            # what the aborted recording touched was set up by launches that never ran: the clump
            # graphs it reset are dropped (the call below makes new ones)
            forget_pools()
            if isinstance(exc, RecordLater) and kept.deferred < DEFERRALS:
                _log.info("recording deferred (%s): this call runs from the host, the next records", exc)
                _kept_calls(derived).pop(key, None)
                return _run_from_host(derived, key, device, device_part, kept.deferred + 1), False
            _log.info("this call cannot be replayed (%s); later calls run from the host", exc)
            kept.graph = False
            return _run_unrecorded(device_part), False
    try:
        wp.capture_launch(kept.graph)
        host = kept.staged.fetch(kept.pinned)
    except Exception as exc:  # noqa: BLE001 - a recording the device will not replay leaves the call to the host
        _log.info("the recorded call did not replay (%s); later calls run from the host", exc)
        kept.graph = False
        return _run_unrecorded(device_part), False
    if int(host[-1][0]) != 0:
        # the device's values differ from the recorded call's: the groom changed under it
        _log.info("a replayed call read other values than its recording; recording again")
        _kept_calls(derived).pop(key, None)
        return _run_from_host(derived, key, device, device_part), False
    return kept.finish(host[:-1]), True
