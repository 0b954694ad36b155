"""The public entry point: clumps and guides of a groom."""

from __future__ import annotations

import functools
import logging
import weakref
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import warp as wp

from . import agglomerate, replay
from . import width as width_stage
from .centroid import clump_slices, member_spread
from .clustering import cluster
from .device_groom import DeviceGroom, upload_for_call
from .errors import GroomError
from .generate import generate_guides
from .groom import Groom
from .guides import clump_colors
from .kernels import extract as extract_kernels
from .labels import clump_members, clump_sizes, dense_labels, gather
from .locking import one_at_a_time
from .params import ClumpParams
from .progress import ProgressCallback, report
from .quiet import with_quiet_warp
from .resample import resample
from .select import select_guides, selected_guides
from .width import measure_widths

__all__ = ["ClumpResult", "external_clump_labels", "extract_clumps"]

_log = logging.getLogger(__name__)

# threads of the reductions behind the member-distance statistics of device results
_PARTIAL_SUMS = 16384
# a fixed-point step of the position sums past this share of the curves' length is warned of (one
# far stray curve by 2k head-hair curves: at 8e-4 1 % of the widths fall to 0, at 5e-4 none do)
COARSE_SUMS = 4.0e-4


@dataclass
class ClumpResult:
    """Clumps and guides of a groom.

    With ``extract_clumps(..., device_arrays=True)`` the array fields (``clumpid``, ``guideid``,
    ``is_guide``, ``clump_width``, ``clump_radius``, ``clump_color``, ``member_distance`` and
    ``stats["clump_sizes"]``) are Warp arrays on the device the job ran on, with the same values
    (``.numpy()`` gives the host arrays; :meth:`to_host` all of them at once); ``guides`` is a host
    ``Groom`` either way.

    Attributes:
        clumpid: int32 ``[C]`` clump per curve, ``0..clump_count-1``, numbered in
            the order of each clump's smallest curve index.
        clump_count: K.
        guideid: int32 ``[C]``. Selection mode: the input curve index of the
            clump's guide. Generation mode: the index of the clump's guide in
            ``guides`` (which equals the clump id).
        is_guide: bool ``[C]``; selection: exactly one True per clump;
            generation: all False (no input curve is a guide).
        guides: One curve per clump, in clump order, with point attribute
            ``clumpwidth`` and curve attributes ``clumpradius`` and ``clumpid``.
        clump_width: float32 ``[guide points]``, the same as
            ``guides.point_attributes["clumpwidth"]``, scene units.
        clump_radius: float32 ``[K]``, scene units.
        clump_color: float32 ``[K, 3]`` RGB in [0, 1].
        member_distance: float32 ``[C]``: each curve's mean distance to its
            clump's centroid trajectory, relative to the clump's longest curve.
        mode: ``"select"`` or ``"generate"``.
        params: The parameters used.
        device: The Warp device it ran on.
    """

    clumpid: np.ndarray
    clump_count: int
    guideid: np.ndarray
    is_guide: np.ndarray
    guides: Groom
    clump_width: np.ndarray
    clump_radius: np.ndarray
    clump_color: np.ndarray
    member_distance: np.ndarray
    mode: str
    params: ClumpParams
    device: str
    stats: dict[str, Any] = field(default_factory=dict)

    _ARRAY_FIELDS = ("clumpid", "guideid", "is_guide", "clump_width", "clump_radius", "clump_color",
                     "member_distance")

    @property
    def on_device(self) -> bool:
        """Whether the array fields are Warp arrays (``device_arrays=True``)."""
        return isinstance(self.clumpid, wp.array)

    def detached(self) -> ClumpResult:
        """This result with its device arrays copied (device-to-device), so that none of them is
        a buffer that a later call writes (a replayed call's are its recording's)."""
        if not self.on_device:
            return self
        stats = dict(self.stats)
        stats["clump_sizes"] = wp.clone(stats["clump_sizes"])
        return replace(self, stats=stats, **{name: wp.clone(getattr(self, name)) for name in self._ARRAY_FIELDS})

    def to_host(self) -> ClumpResult:
        """This result with every array field as a numpy array (itself if they already are)."""
        if not self.on_device:
            return self
        stats = dict(self.stats)
        stats["clump_sizes"] = stats["clump_sizes"].numpy()
        return replace(self, stats=stats, **{name: getattr(self, name).numpy() for name in self._ARRAY_FIELDS})


def external_clump_labels(groom: Groom | DeviceGroom, clump_ids: Any, attribute: str) -> np.ndarray:
    """Clump ids given from outside (spec: External Clump IDs), relabelled ``0..K-1``.

    Args:
        groom: The groom (or a DeviceGroom: its curve attributes are read).
        clump_ids: ``True`` or an attribute name to read a curve attribute of
            the groom, or an integer array ``[C]``.
        attribute: The attribute name used when ``clump_ids`` is ``True``.

    Returns:
        int32 ``[C]`` labels in ``[0, C)``, equal for curves with equal ids.
        Ids may be any integers; a negative id means "in no clump", and each
        such curve becomes a clump of its own.

    Raises:
        GroomError: If the attribute is missing, or the ids are not integers
            or have the wrong length.
    """
    if clump_ids is True or isinstance(clump_ids, str):
        name = attribute if clump_ids is True else clump_ids
        if name not in groom.curve_attributes:
            raise GroomError(f"curve attribute '{name}' (external clump ids) is not on the groom; "
                             f"it has: {', '.join(sorted(groom.curve_attributes)) or 'no curve attributes'}")
        ids = groom.curve_attributes[name]
        source = f"curve attribute '{name}'"
    else:
        ids = np.asarray(clump_ids)
        source = "clump_ids"
    if ids.ndim == 2 and ids.shape[1] == 1:
        ids = ids[:, 0]
    if ids.ndim != 1 or ids.shape[0] != groom.curve_count:
        raise GroomError(f"{source} has shape {ids.shape}; expected one id per curve ({groom.curve_count},)")
    if ids.dtype.kind == "f":
        if not np.all(np.isfinite(ids)) or not np.all(ids == np.round(ids)):
            bad = int(np.flatnonzero(~np.isfinite(ids) | (ids != np.round(ids)))[0])
            raise GroomError(f"{source} holds a non-integer id {ids[bad]!r} at curve {bad}")
        if ids.size and np.abs(ids).max() >= 2.0**63:
            bad = int(np.argmax(np.abs(ids)))
            raise GroomError(f"{source} holds id {ids[bad]!r} at curve {bad}, outside the int64 range")
        ids = ids.astype(np.int64)
    if ids.dtype.kind not in "iu":
        raise GroomError(f"{source} has dtype {ids.dtype}; expected integers")
    if ids.dtype.kind == "u" and ids.size and ids.max() > np.iinfo(np.int64).max:
        bad = int(np.argmax(ids))
        raise GroomError(f"{source} holds id {ids[bad]} at curve {bad}, outside the int64 range")
    ids = ids.astype(np.int64)
    _, first_index, inverse = np.unique(ids, return_index=True, return_inverse=True)
    label = first_index[inverse].astype(np.int64)
    negative = ids < 0
    label[negative] = np.flatnonzero(negative)
    return label.astype(np.int32)


# a threshold call's clumps whose members lie on average further than this from their centroid
# (relative to the clump's longest curve) were made by minimum-size joins, not by likeness: the
# real grooms' clumps lie under 0.17 (ct2hair's Curly_100 of 100 strands: 0.33); a budget's, at
# 20 curves a guide, under 0.18 (Curly_100 0.415, fur of random directions 0.42)
LOOSE_CLUMPS = 0.25
# a member further than this from its clump's centroid (relative, as above) is a stray joined to
# reach the minimum size: real grooms' farthest lie under 0.6 with the defaults and with a budget
# of 50 curves a guide, but ct2hair's Curly_100 (1.02 and 0.99)
FAR_MEMBER = 1.5
# roots at fewer distinct places than this share of the curves: copies or shared follicles
SHARED_ROOTS = 0.9


def _quality_warnings(curve_count: int, clump_count: int, stats: dict, params: ClumpParams,
                      budget_met: bool, external: bool = False, root_places: int = 0) -> list[str]:
    """Say when clumping did little (or a budget asked for small clumps), made clumps of curves
    that are not alike, joined a stray curve, or could not meet a budget, with the parameter to
    change. Clumps given by the caller (``external``) are theirs: nothing is said of them."""
    warnings = []
    if external:
        return warnings
    target = params.target_clump_count(curve_count)
    over_cap = bool(params.clump_count) and params.clump_count > curve_count
    if target is not None and (over_cap or not budget_met):
        if params.clump_count:
            asked = f"clump_count={params.clump_count}"
            if over_cap:
                asked += f" (capped at the groom's {curve_count} curve{'' if curve_count == 1 else 's'})"
        else:
            asked = f"curves_per_guide={params.curves_per_guide} ({target} clumps of {curve_count} curves)"
        why = (f"clumps of min_clump_size={params.min_clump_size} curves leave no finer partition; lower "
               f"min_clump_size for more" if not budget_met else "a clump holds at least one curve")
        warnings.append(f"guide budget not met: asked for {asked}, got {clump_count} "
                        f"clump{'' if clump_count == 1 else 's'}: {why}")
    if curve_count >= 2 * params.min_clump_size and stats["mean_clump_size"] < 2 * params.min_clump_size:
        size = f"mean clump size {stats['mean_clump_size']:.1f} curves is under 2 x min_clump_size " \
               f"({2 * params.min_clump_size})"
        if target is not None:
            # the budget asked for these clumps: say they are small, not that clumping failed
            warnings.append(f"clumps are small: {size}, as the budget asks; for larger clumps, ask for fewer "
                            f"(raise curves_per_guide or lower clump_count)")
        else:
            warnings.append(f"clumping did little: {size}; raise threshold (--threshold) and max_member_distance "
                            f"(--max-member-distance, which bounds each clump's spread and often stops merges "
                            f"first), or set a guide budget (--clump-count / --curves-per-guide)")
    # (with neither a budget nor a minimum size, every clump came from likeness: none is loose)
    joined = target is not None or params.min_clump_size > 1
    if joined and stats["mean_member_distance"] > LOOSE_CLUMPS:
        why = ("the budget's clumps hold curves that go different ways, which one guide does not follow; ask for "
               "more clumps (raise clump_count or lower curves_per_guide)" if target is not None else
               f"the curves have few alike neighbours (a sparse groom), so joins to reach "
               f"min_clump_size={params.min_clump_size} made most clumps; lower min_clump_size to leave unlike "
               f"curves apart")
        warnings.append(f"clumps are loose: members lie on average {stats['mean_member_distance']:.2f} of their "
                        f"clump's longest curve from its centroid (over {LOOSE_CLUMPS}): {why}")
    elif joined and stats.get("loose_clumps", 0) > 0:
        # the groom's mean hides a few clumps of unlike curves (the two sides of a part, a stray pair)
        count, curves = stats["loose_clumps"], stats["loose_clump_curves"]
        hint = ("ask for more clumps (raise clump_count or lower curves_per_guide)" if target is not None
                else "lower min_clump_size to leave unlike curves apart")
        are, their = ("is", "its") if count == 1 else ("are", "their")
        warnings.append(f"{count} of {clump_count} clump{'' if clump_count == 1 else 's'} ({curves} curve"
                        f"{'' if curves == 1 else 's'}) {are} loose: {their} members lie on average over "
                        f"{LOOSE_CLUMPS} of the clump's longest curve from its centroid (the loosest clump's "
                        f"mean {stats['loosest_clump']:.2f}; each curve's is in member_distance): curves that go "
                        f"different ways, joined {'by the budget' if target is not None else 'to reach min_clump_size'}"
                        f"; {hint}")
    if 0 < root_places < SHARED_ROOTS * curve_count:
        warnings.append(f"{curve_count - root_places} of {curve_count} curves have their root where another "
                        f"curve's is (duplicated curves, or hairs sharing follicles): min_clump_size counts every "
                        f"copy, and curves from one root that go different ways are told apart by their "
                        f"trajectories alone (many curves from a few roots do not clump well)")
    if stats["max_member_distance"] > FAR_MEMBER:
        why = ("a stray curve, or curves unlike the rest, joined by the budget; remove strays, or ask for more "
               "clumps" if target is not None else f"a stray curve joined to reach "
               f"min_clump_size={params.min_clump_size}; remove strays, or lower min_clump_size")
        warnings.append(f"a curve lies {stats['max_member_distance']:.3g} times its clump's longest curve from the "
                        f"clump's centroid (see member_distance): {why}")
    return warnings


# a pair's search work (samples x segments searched) past this many times the defaults' is said
# before the job: with search_window=0 it grows as the square of samples (256: 585x)
SLOW_SEARCH_FACTOR = 50


def search_cost_warning(params: ClumpParams) -> str | None:
    """The warning, said before the job, when ``params`` make each curve pair's distance far more
    work than the defaults (every sample searched against every segment of many samples), or None."""
    return _search_cost_warning(params.samples, params.search_window)


@functools.lru_cache(maxsize=64)
def _search_cost_warning(samples: int, search_window: int) -> str | None:
    """:func:`search_cost_warning` by the two parameters it reads (kept: every call asks)."""
    def work(samples: int, search_window: int) -> tuple[int, int]:
        segments = samples - 1 if search_window == 0 else min(samples - 1, 2 * search_window + 1)
        return samples * segments, segments

    defaults = ClumpParams()
    (ours, segments), (base, _) = work(samples, search_window), work(defaults.samples, defaults.search_window)
    if ours <= SLOW_SEARCH_FACTOR * base:
        return None
    wider = segments > min(samples - 1, 2 * defaults.search_window + 1)
    window = defaults.search_window
    cut = (f"a window bounds it (search_window={window} searches {2 * window + 1} segments)" if wider
           else f"fewer samples cut it (samples={defaults.samples} at the defaults)")
    return (f"search_window={search_window} with samples={samples} compares each sample with "
            f"{segments} segments of the other curve: about {ours / base:.0f}x a curve pair's work at the defaults "
            f"(samples={defaults.samples}, search_window={defaults.search_window}), so a large groom takes far "
            f"longer; {cut}")


def _precision_warnings(dg: DeviceGroom, long_length: float) -> list[str]:
    """Say when the fixed-point step of the position sums is coarse against the curves: a groom
    whose extent is many times its curves' length (curves stray far from the rest) gets centroids,
    widths and radii in steps too large for its clumps."""
    quantum = 1.0 / dg.inv_quantum
    if not long_length > 0.0 or quantum <= COARSE_SUMS * long_length:
        return []
    extent = 2.0**31 * quantum
    return [f"positions are summed in steps of {quantum:.3g} scene units, {quantum / long_length:.2g} of the "
            f"curves' length ({long_length:.3g}, 95th percentile): the groom reaches {extent:.3g} units from its "
            f"bounding box's corner, far more than its curves, so clumps, widths and radii are coarse; curves far "
            f"from the rest (stray or misplaced) do this: remove them, or clump the groom in parts"]


def _loose_clumps(label: wp.array, spread: wp.array, sizes: wp.array, clump_count: int) -> wp.array:
    """int64 ``[3]`` on the device: the clumps whose members lie on average over ``LOOSE_CLUMPS``
    of their longest curve from their centroid (``spread`` per device row, ``label`` its clump),
    their curves, and the loosest such clump's mean in millionths; fixed-point sums, two launches."""
    dev = spread.device
    scale = 2.0**62 / (max(spread.shape[0], 1) * float(extract_kernels.LOOSE_SUM_CAP))
    sums = wp.zeros(max(clump_count, 1), dtype=wp.int64, device=dev)
    loose = wp.zeros(3, dtype=wp.int64, device=dev)
    wp.launch(extract_kernels.clump_distance_sums, dim=spread.shape[0], inputs=[label, spread, scale],
              outputs=[sums], device=dev)
    wp.launch(extract_kernels.count_loose_clumps, dim=clump_count, inputs=[sums, sizes, scale, LOOSE_CLUMPS],
              outputs=[loose], device=dev)
    return loose


def _mean_and_max(values: wp.array) -> wp.array:
    """Mean and largest of a non-negative float32 device array, as float64 ``[2]`` on the device:
    the largest by an exact max, the sum in 64-bit fixed point (the same on every run and device),
    three launches."""
    dev = values.device
    threads = min(values.shape[0], _PARTIAL_SUMS)
    largest = wp.zeros(1, dtype=wp.float32, device=dev)
    total = wp.zeros(1, dtype=wp.int64, device=dev)
    out = wp.empty(2, dtype=wp.float64, device=dev)
    wp.launch(extract_kernels.largest_value, dim=threads, inputs=[values, threads], outputs=[largest], device=dev)
    wp.launch(extract_kernels.fixed_point_sum, dim=threads, inputs=[values, threads, largest], outputs=[total],
              device=dev)
    wp.launch(extract_kernels.finish_mean_and_max, dim=1, inputs=[total, largest, values.shape[0]], outputs=[out],
              device=dev)
    return out


@with_quiet_warp
@one_at_a_time
def extract_clumps(
    groom: Groom | DeviceGroom,
    *,
    device: str | None = None,
    params: ClumpParams | None = None,
    clump_ids: Any = None,
    progress: ProgressCallback = None,
    device_arrays: bool = False,
    capture: bool = True,
    **parameters: Any,
) -> ClumpResult:
    """Cluster a groom into clumps and pick or make one guide per clump.

    Args:
        groom: The curves: a :class:`Groom`, or a :class:`DeviceGroom` from
            :func:`upload_groom` to reuse a groom already on the device.
        device: Warp device, ``"cpu"`` or ``"cuda:0"``; default ``"cpu"``, or
            the device a ``DeviceGroom`` lives on.
        params: A ``ClumpParams``; keyword ``parameters`` override its fields
            (``neighbours``, ``samples``, ``sample_start``, ``threshold``,
            ``min_clump_size``, ``max_member_distance``, ``mode``,
            ``straightness_bias``, ``length_bias``, ``min_length_ratio``,
            ``guide_points``, ``generate_binning``, ``smoothing_iterations``,
            ``smoothing_strength``, ``slab_fraction``, ``clump_attribute``).
        clump_ids: ``None`` to cluster by trajectory; ``True`` to read the
            curve attribute ``params.clump_attribute``; an attribute name; or
            an integer array ``[C]``. Negative ids put a curve in a clump of
            its own. Clustering is skipped when ids are given.
        progress: Optional ``callback(stage, fraction)``.
        device_arrays: Keep the result's arrays on the device as Warp arrays (see
            :class:`ClumpResult`): nothing per curve is read back to the host, only per-clump
            figures (the guides, their widths and radii, the clump sizes) and the member-distance
            statistics (whose mean is then summed on the device in 64-bit fixed point, so it may
            differ from the host path's float32 mean in the last digits).
        capture: Record the clustering's iterative phases (the minimum-size rounds, and the
            threshold's or the budget's merge rounds) each into one Warp graph and replay it (on
            CUDA and on the CPU), so the rounds run with no host read between them; ``False`` runs
            the same rounds from the host, reading a device flag each round (for debugging). Both
            give the same decisions. On the CPU a ``progress`` callback runs them from the host, so
            that it sees every round. On a ``DeviceGroom`` (no external ids, no ``progress``, no
            attributes in generate mode), the second call with the same parameters records the
            whole call into one graph and later ones replay it with one read
            (:mod:`warp_clumps.replay`); ``False`` runs every call from the host.

    Calls run one at a time in a process (with :func:`upload_groom` too): from several threads they
    wait for each other, since a graph being recorded takes every launch made meanwhile. For work
    in parallel, use processes (:mod:`warp_clumps.batch`).

    Returns:
        A :class:`ClumpResult`.

    Raises:
        GroomError: Bad groom, parameters or clump ids.
    """
    resident = groom if isinstance(groom, DeviceGroom) else None
    if resident is not None:
        groom = resident.groom  # None for a groom handed over in device memory
    elif not isinstance(groom, Groom):
        raise GroomError(f"extract_clumps expects a warp_clumps.Groom or DeviceGroom, got {type(groom).__name__}")
    if params is not None and not isinstance(params, ClumpParams):
        raise GroomError(f"params must be a warp_clumps.ClumpParams, got {type(params).__name__}: "
                         "pass fields as keywords")
    params = (params or ClumpParams()).replace(**parameters) if parameters else (params or ClumpParams())
    if device is None:
        device = resident.device if resident is not None else "cpu"
    try:
        dev = wp.get_device(device)
    except Exception as exc:  # noqa: BLE001 - Warp raises RuntimeError or ValueError for unknown devices
        raise GroomError(f"device {device!r} is not available: {exc}") from None
    if resident is not None and resident.device != dev:
        raise GroomError(f"the DeviceGroom lives on {resident.device}, but device {device!r} was asked for; "
                         f"upload the groom to that device with upload_groom")
    slow = search_cost_warning(params)
    if slow is not None:
        _log.warning(slow)  # before the job, which it says will be long (the result's warnings hold it too)
    with wp.ScopedDevice(dev):
        dg = resident if resident is not None else upload_for_call(groom, dev)
        try:
            return _run_call(dg, resident, groom, params, clump_ids, progress, device_arrays, capture, dev)
        finally:
            # (a host groom's points may still be on their way when the call fails early: the copy
            # reads the caller's memory, so it ends before the call does)
            dg.settle_upload()


def _run_call(dg: DeviceGroom, resident: DeviceGroom | None, groom: Groom | None, params: ClumpParams,
              clump_ids: Any, progress: ProgressCallback, device_arrays: bool, capture: bool, dev) -> ClumpResult:
    """The call on its device groom: a warm call on a resident groom replays its recording."""
    # a warm call on a resident groom replays the recording of the same call (warp_clumps.replay)
    key = None
    # (generate mode makes the guides' attributes on the host: not with attributes)
    if (resident is not None and capture and clump_ids is None and progress is None
            and (params.mode == "select" or not (dg.point_attributes or dg.curve_attributes))):
        # (and the module settings the recorded launches were shaped by)
        key = (params, bool(device_arrays), agglomerate.READ_EDGE_COUNTS_ON_CPU, agglomerate._round_settings(),
               width_stage.SLAB_THREADS, width_stage.SLAB_PARTS, width_stage.SLAB_LOADS_AT_ONCE,
               width_stage.SLAB_SKIP_FAR)
    result, replayed = replay.run_call(
        dg.derived, key, dev,
        lambda: _queue_device_work(dg, groom, params, clump_ids, progress, device_arrays, capture, dev),
        lambda: _recording_buffers(dg), lambda: _forget_clump_graphs(dg))
    # the replayed result's device arrays are the recording's buffers: the next replay overwrites them
    return result.detached() if replayed and device_arrays else result


def _recording_buffers(dg: DeviceGroom) -> list:
    """What a recorded call's launches use that the device groom may drop later: its trajectories,
    the clump graphs pooled on them (a later call with other sizes replaces those) and what those
    graphs hold that a later call may replace (a CUDA graph keeps none of its buffers alive)."""
    kept = _kept_trajectories(dg)
    graphs = [graph for trajectories in kept for graph in trajectories.clump_graphs.values()]
    # with what a later call may swap out of a graph: its pair table, edge buffers and first edges
    return kept + graphs + [(graph.pair_table, graph.edge_buffers, tuple(graph.first_edges.values()), graph.core)
                            for graph in graphs]


def _kept_trajectories(dg: DeviceGroom) -> list:
    return [value for name, value in dg.derived.items() if isinstance(name, tuple) and name[0] == "trajectories"]


def _forget_clump_graphs(dg: DeviceGroom) -> None:
    for trajectories in _kept_trajectories(dg):
        trajectories.clump_graphs = {}


def _queue_device_work(dg: DeviceGroom, groom: Groom | None, params: ClumpParams, clump_ids: Any,
                       progress: ProgressCallback, device_arrays: bool, capture: bool, dev) -> tuple:
    """The device work of :func:`extract_clumps`, queued: returns the device arrays to read back
    (together, in one read) and the function that makes the :class:`ClumpResult` from their host
    copies."""
    # device arrays hold curves in root order (rows); clump ids are numbered in the groom's order
    if clump_ids is not None:
        ids = wp.array(external_clump_labels(dg, clump_ids, params.clump_attribute), dtype=wp.int32, device=dev)
        label_groom, clump_count = dense_labels(ids)
        resampled = resample(dg, params.samples)
        report(progress, "external ids", 1.0)
    else:
        clustering = cluster(dg, params, progress, capture=capture)
        label_groom, clump_count = dense_labels(gather(clustering.label, dg.curve_rank), clustering.clump_count)
        resampled = clustering.resampled
    label = gather(label_groom, dg.curve_order)
    # guide generation reads the labels on the host only for integer and string attributes
    early_labels = params.mode == "generate" and any(
        v.dtype.kind != "f" for v in (*dg.point_attributes.values(), *dg.curve_attributes.values()))
    label_host = replay.read(label_groom) if early_labels else None
    # centroid trajectories of the final clumps serve the guides and the member distances
    members = clump_members(label, clump_count)
    slices = clump_slices(dg, label, members, clump_count, resampled.length, params.samples)
    if params.mode == "select":
        guide_row = select_guides(dg, label, clump_count, resampled, slices, params)
        guide_curve = gather(dg.curve_order, guide_row)
        selected = selected_guides(dg, guide_curve, points_on_host=False)
        guide_local, guide_offsets = selected.points, selected.offsets
        guideid = gather(guide_curve, label_groom)
        is_guide = None  # (on the host: made from the guides' curves once they are read)
        if device_arrays:
            is_guide = wp.zeros(dg.curve_count, dtype=wp.bool, device=dev)
            wp.launch(extract_kernels.mark_curves, dim=clump_count, inputs=[guide_curve], outputs=[is_guide],
                      device=dev)
        skip = guide_row
    else:
        generated = generate_guides(dg, groom if groom is not None else dg, label, label_host, clump_count,
                                    slices, dg.point_curve, params)
        guide_local = generated.points.flatten()
        guide_offsets = wp.empty(clump_count + 1, dtype=wp.int32, device=dev)
        wp.launch(extract_kernels.regular_offsets, dim=clump_count + 1, inputs=[params.guide_points],
                  outputs=[guide_offsets], device=dev)
        guideid = wp.clone(label_groom) if device_arrays else None
        is_guide = wp.zeros(dg.curve_count, dtype=wp.bool, device=dev) if device_arrays else np.zeros(
            dg.curve_count, dtype=bool)
        skip = wp.full(clump_count, -1, dtype=wp.int32, device=dev)
    report(progress, "guides", 1.0)
    widths = measure_widths(dg, members, clump_count, guide_local, guide_offsets, skip, params)
    width, radius = widths.width, widths.radius
    report(progress, "width", 1.0)
    spread = member_spread(dg, label, clump_count, slices, resampled, params.first_compared_sample).curve
    spread_groom = gather(spread, dg.curve_rank)
    sizes_device = clump_sizes(label_groom, clump_count)
    loose = _loose_clumps(label, spread, sizes_device, clump_count)
    # every result the host needs comes back in one read
    guide_reads = selected.host_reads() if params.mode == "select" else [guide_local]
    # (the member distances' mean and largest made on the device for a host result too: on the
    # host numpy's mean of 1M floats took longer than the device's three launches)
    wanted = [width, radius, sizes_device, loose, *guide_reads, _mean_and_max(spread_groom)]
    if not device_arrays:
        wanted.append(spread_groom)
        if label_host is None:
            wanted.append(label_groom)
        if params.mode == "select":
            wanted.append(guideid)

    # the device groom by a weak proxy: a recording kept on it holds these, and would keep it alive
    groom_proxy = weakref.proxy(dg)
    results = _QueuedResults(groom_proxy, params, device_arrays, dev, clump_count, label_groom, label_host,
                             guideid, is_guide, width, radius, sizes_device, spread_groom, len(guide_reads),
                             replace(selected, device_groom=groom_proxy) if params.mode == "select" else None,
                             None if params.mode == "select" else generated,
                             clustering if clump_ids is None else None)
    return wanted, results.finish


@dataclass
class _QueuedResults:
    """What a call's device work left for its :class:`ClumpResult`: the device arrays it returns
    or reads, and what the host knows already; :meth:`finish` makes the result from the host
    copies of the staged reads. A replayed call (:mod:`warp_clumps.replay`) finishes the same
    object each time, so nothing here is handed out without a copy."""

    dg: Any
    params: ClumpParams
    device_arrays: bool
    dev: Any
    clump_count: int
    label_groom: wp.array
    label_host: np.ndarray | None
    guideid: Any
    is_guide: Any
    width: wp.array
    radius: wp.array
    sizes_device: wp.array
    spread_groom: wp.array
    guide_read_count: int
    selected: Any
    generated: Any
    clustering: Any

    def finish(self, host: list[np.ndarray]) -> ClumpResult:
        """The result, from the host copies of the staged reads."""
        dg, params, device_arrays, dev = self.dg, self.params, self.device_arrays, self.dev
        clump_count, label_groom = self.clump_count, self.label_groom
        label_host = None if self.label_host is None else self.label_host.copy()
        guideid, width, radius, spread_groom = self.guideid, self.width, self.radius, self.spread_groom
        is_guide = self.is_guide.copy() if isinstance(self.is_guide, np.ndarray) else self.is_guide
        selected, generated, clustering = self.selected, self.generated, self.clustering
        sizes_device = self.sizes_device
        width_host, radius_host, sizes, loose = host[:4]
        guide_host = host[4 : 4 + self.guide_read_count]
        rest = host[4 + self.guide_read_count:]
        spread_mean, spread_max = rest[0].tolist()
        if not device_arrays:
            spread_host = rest[1]
            if label_host is None:
                label_host = rest[2]
            guideid = rest[-1] if params.mode == "select" else label_host.astype(np.int32)
        if params.mode == "select":
            selected = selected.finish(*guide_host)
            guide_point_count = int(selected.groom.point_count)
            # the width buffer holds room for the longest curves; its tail is unused
            width_host = width_host[:guide_point_count]
            if device_arrays:
                width = width[:guide_point_count]
            if not device_arrays:
                is_guide = np.zeros(dg.curve_count, dtype=bool)
                is_guide[selected.curve] = True
        else:
            guide_points_host = guide_host[0]
        if params.mode == "select":
            guides = selected.groom
        else:
            guides = Groom((guide_points_host.astype(np.float64) + dg.origin).astype(np.float32),
                           np.full(clump_count, params.guide_points, np.int32),
                           {name: np.array(values, copy=True) for name, values in generated.point_attributes.items()},
                           {name: np.array(values, copy=True) for name, values in generated.curve_attributes.items()})
        guides.point_attributes["clumpwidth"] = width_host
        guides.curve_attributes["clumpradius"] = radius_host
        guides.curve_attributes[params.clump_attribute] = np.arange(clump_count, dtype=np.int32)
        stats = {
            "clump_count": clump_count,
            "clump_sizes": sizes_device if device_arrays else sizes,
            "mean_clump_size": float(sizes.mean()) if clump_count else 0.0,
            "smallest_clump": int(sizes.min()) if clump_count else 0,
            "largest_clump": int(sizes.max()) if clump_count else 0,
            "clumps_under_min_size": int(np.count_nonzero(sizes < params.min_clump_size)),
            "mean_member_distance": spread_mean,
            "max_member_distance": spread_max,
            "loose_clumps": int(loose[0]),
            "loose_clump_curves": int(loose[1]),
            "loosest_clump": float(loose[2]) / 1.0e6,
        }
        if clustering is not None:
            stats.update(threshold_used=clustering.threshold, root_spacing=clustering.spacing,
                         rounds=dict(clustering.rounds))
        stats["warnings"] = _quality_warnings(dg.curve_count, clump_count, stats, params,
                                              clustering.budget_met if clustering is not None else True,
                                              external=clustering is None,
                                              root_places=clustering.root_places if clustering is not None else 0)
        if clustering is not None:
            stats["warnings"] += _precision_warnings(dg, clustering.long_length)
        if params.mode != "select":
            stats["warnings"] += generated.left_out
        for message in stats["warnings"]:
            _log.warning(message)
        slow = search_cost_warning(params)
        if slow is not None:
            stats["warnings"].append(slow)  # (logged before the job)
        colors = clump_colors(clump_count)
        if device_arrays:
            colors = wp.array(colors, dtype=wp.float32, device=dev)
        return ClumpResult(
            clumpid=label_groom if device_arrays else label_host,
            clump_count=clump_count,
            guideid=guideid if device_arrays else guideid.astype(np.int32, copy=False),
            is_guide=is_guide,
            guides=guides,
            clump_width=width if device_arrays else width_host,
            clump_radius=radius if device_arrays else radius_host,
            clump_color=colors,
            member_distance=spread_groom if device_arrays else spread_host,
            mode=params.mode,
            params=params,
            device=str(dev),
            stats=stats,
        )
