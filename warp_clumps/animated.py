"""Animated grooms: clumps decided on a rest frame, guides, widths and radii on every frame.

A USD groom whose ``points`` are time-sampled is clustered once, on its rest
frame: clump ids and (selection mode) guide choices are decided there and held
on every frame. Each frame then gets its guides, clump widths and radii
recomputed from each clump's members at that frame, a few launches per frame
over all clumps. The output is the input stage with the clump primvars on its
curves and a guides prim whose points, ``clumpwidth`` and ``clumpradius`` are
time-sampled.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import warp as wp

from .centroid import clump_slices
from .device_groom import upload_groom
from .errors import GroomError, GroomFileError
from .extract import ClumpResult, extract_clumps
from .generate import generate_guides
from .groom import Groom
from .io import read_groom
from .labels import clump_members, gather
from .locking import one_at_a_time
from .params import ClumpParams
from .progress import ProgressCallback, report
from .readback import read_together
from .resample import resample
from .select import selected_guides
from .width import measure_widths

__all__ = [
    "FrameGuides",
    "RestDecision",
    "decide_on_rest",
    "extract_animated",
    "frame_file_times",
    "frame_guides",
    "read_frames",
    "time_codes",
    "write_animated_usd",
]

_log = logging.getLogger(__name__)


@dataclass
class RestDecision:
    """What the rest frame decides, held on every frame.

    Attributes:
        source: The USD file.
        rest_time: The rest frame's time code.
        times: Every frame's time code, in order.
        result: The full result on the rest frame (clump ids, guide choices, colours).
        metadata: The rest groom's metadata (source prims and their curve ranges).
        curve_vertex_counts: int32 ``[C]`` vertex counts of the rest frame; every frame must match.
        frame_files: One USD file per frame (``{time code: path}``), or None when the frames are
            time samples of ``source``. ``source`` is then the rest frame's file.
    """

    source: str
    rest_time: float
    times: list[float]
    result: ClumpResult
    metadata: dict[str, Any]
    curve_vertex_counts: np.ndarray
    frame_files: dict[float, str] | None = None

    @property
    def guide_curves(self) -> np.ndarray | None:
        """int32 ``[K]`` selected guide per clump (input curve index), or None in generation mode."""
        if self.result.mode != "select":
            return None
        return self.result.guideid[_first_member(self.result.clumpid, self.result.clump_count)]


@dataclass
class FrameGuides:
    """Guides of one frame: points float32 ``[G, 3]`` (scene space), ``clump_width`` float32 ``[G]``,
    ``clump_radius`` float32 ``[K]``; the curve counts are the rest frame's guides'."""

    time: float
    points: np.ndarray
    clump_width: np.ndarray
    clump_radius: np.ndarray
    seconds: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)


def _first_member(clumpid: np.ndarray, clump_count: int) -> np.ndarray:
    """Index of one curve of each clump (its smallest)."""
    first = np.full(clump_count, clumpid.shape[0], dtype=np.int64)
    np.minimum.at(first, clumpid.astype(np.int64), np.arange(clumpid.shape[0]))
    return first


def _pxr():
    from pxr import Usd, UsdGeom

    return Usd, UsdGeom


def _open_stage(path: str):
    from .io.usd_stage import describe

    Usd, _ = _pxr()
    if not os.path.isfile(path):
        raise GroomFileError(f"{path}: no such file")
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:  # noqa: BLE001  (pxr raises Tf.ErrorException)
        raise GroomFileError(f"{path}: not a readable USD file: {describe(exc)}") from None
    if stage is None:
        raise GroomFileError(f"{path}: not a readable USD file")
    return stage


def time_codes(path: str | os.PathLike, *, prim: str | None = None) -> list[float]:
    """The time codes at which a USD groom's curve points are sampled.

    Args:
        path: A ``.usd``, ``.usda`` or ``.usdc`` file.
        prim: Only this BasisCurves prim (default: all of them).

    Returns:
        The sorted union of the time samples of the ``points`` of the
        BasisCurves prims; empty (or one code) for a groom that is not animated.

    Raises:
        GroomFileError: The file does not open.
    """
    _, UsdGeom = _pxr()
    stage = _open_stage(os.fspath(path))
    if prim is not None:
        try:
            found = stage.GetPrimAtPath(prim)
        except Exception:  # noqa: BLE001 - pxr raises for a string that is not a prim path
            found = None
        if not found or not found.IsA(UsdGeom.BasisCurves):
            kind = f"a prim of type {found.GetTypeName() or 'none'}" if found else "no prim"
            raise GroomFileError(f"{path}: {prim} is {kind}, not a BasisCurves prim")
        prims = [found]
    else:
        prims = [p for p in stage.Traverse() if p.IsA(UsdGeom.BasisCurves)]
    codes: set[float] = set()
    for p in prims:
        codes.update(float(t) for t in UsdGeom.BasisCurves(p).GetPointsAttr().GetTimeSamples())
    return sorted(codes)


def is_animated(path: str | os.PathLike, *, prim: str | None = None) -> bool:
    """True for a USD file whose curve points have more than one time sample."""
    usd = os.fspath(path).lower().endswith((".usd", ".usda", ".usdc", ".usdz"))
    return usd and len(time_codes(path, prim=prim)) > 1


def frame_number(path: str) -> float | None:
    """The frame number in a per-frame file's name: its last dot-separated part before the
    extension (``walk.1001.usd``: 1001; ``walk.-5.usd``: -5), with the part before it as a
    subframe's whole part (``walk.1001.5.usd``: 1001.5); else the last number in the name
    (``walk_1001.usd``); None if it holds none."""
    parts = os.path.splitext(os.path.basename(path))[0].split(".")
    whole = re.compile(r"-?\d+")
    if len(parts) > 1 and whole.fullmatch(parts[-1]):
        if len(parts) > 2 and whole.fullmatch(parts[-2]):
            return float(f"{parts[-2]}.{parts[-1]}")
        return float(parts[-1])
    numbers = re.findall(r"\d+", ".".join(parts))
    return float(numbers[-1]) if numbers else None


def frame_file_times(paths: Sequence[str | os.PathLike], warn: bool = True) -> dict[float, str]:
    """Time codes of a sequence of per-frame files (see :func:`frame_number`), in order. Warns
    (``warn``) where whole frames skip one (1001, 1003): a missing file.

    Raises:
        GroomError: A name holds no number, two files name the same frame, or a file is missing.
    """
    out: dict[float, str] = {}
    for path in map(os.fspath, paths):
        t = frame_number(path)
        if t is None:
            raise GroomError(f"{path}: a per-frame file's name must end in its frame number (walk.1001.usd)")
        if t in out:
            raise GroomError(f"{path} and {out[t]} are both frame {t:g}")
        if not os.path.isfile(path):
            raise GroomFileError(f"{path}: no such file")
        out[t] = path
    times = sorted(out)
    if len(times) > 2 and all(t == int(t) for t in times):
        steps = np.diff(times)
        step = steps.min()
        gaps = [(a, b) for a, b, d in zip(times, times[1:], steps) if d > step]
        if gaps and warn:
            shown = ", ".join(f"{a:g} to {b:g}" for a, b in gaps[:5])
            _log.warning("the frame files skip frames (%s%s; the others are %g apart): are files missing?", shown,
                         ", ..." if len(gaps) > 5 else "", step)
    if not out:
        raise GroomError("an animated groom given as one file per frame needs at least one file")
    return dict(sorted(out.items()))


def decide_on_rest(path: str | os.PathLike | None = None, *, frames: Sequence[str | os.PathLike] | None = None,
                   params: ClumpParams | None = None, rest_frame: float | None = None, prim: str | None = None,
                   device: str = "cpu", clump_ids: Any = None, progress: ProgressCallback = None) -> RestDecision:
    """Cluster an animated USD groom on its rest frame.

    Args:
        path: The USD file with time-sampled curve points.
        frames: Instead of ``path``: one USD file per frame, each named with its
            frame number (see :func:`frame_file_times`).
        params: Clustering and guide parameters.
        rest_frame: Time code of the rest frame (default: the first time code).
            With per-frame files it must be one of their frame numbers.
        prim: Only this BasisCurves prim.
        device: Warp device.
        clump_ids: As for :func:`warp_clumps.extract_clumps`.
        progress: Optional ``callback(stage, fraction)`` for the rest frame's clustering.

    Returns:
        A :class:`RestDecision`.

    Raises:
        GroomFileError: The file does not open or holds no time-sampled curves.
        GroomError: Bad parameters, or a rest frame that is not one of the frames.
    """
    if frames is not None:
        files = frame_file_times(frames)
        times = list(files)
        rest = times[0] if rest_frame is None else float(rest_frame)
        if rest not in files:
            raise GroomError(f"rest frame {rest:g} is not one of the frame files' numbers {times[0]:g}..{times[-1]:g}")
        path = files[rest]
        own = time_codes(path, prim=prim)
        groom = read_groom(path, prim=prim, time=own[0] if own else None)
    else:
        if path is None:
            raise GroomError("decide_on_rest needs a path or per-frame files")
        files = None
        path = os.fspath(path)
        times = time_codes(path, prim=prim)
        if not times:
            raise GroomFileError(f"{path}: the curve points have no time samples; it is not an animated groom")
        rest = times[0] if rest_frame is None else float(rest_frame)
        if not times[0] <= rest <= times[-1]:
            raise GroomError(f"rest frame {rest:g} lies outside the groom's time codes {times[0]:g}..{times[-1]:g}")
        groom = read_groom(path, prim=prim, time=rest)
    result = extract_clumps(groom, device=device, params=params, clump_ids=clump_ids, progress=progress)
    return RestDecision(os.fspath(path), rest, times, result, dict(groom.metadata), groom.curve_vertex_counts.copy(),
                        files)


def read_frames(decision: RestDecision, times: Sequence[float]) -> list[tuple[float, np.ndarray]]:
    """World-space points of the groom at each of ``times``, checked against the rest frame.

    The prims are those the rest frame was read from, in the same order, each
    with its local-to-world transform at that time; with per-frame files, each
    frame is read from its own file.

    Returns:
        ``(time, points float32 [P, 3])`` per time code.

    Raises:
        GroomFileError: A frame's curve count or vertex counts differ from the
            rest frame's (the message names the frame, the prim and the curve),
            or its points are not finite.
    """
    Usd, UsdGeom = _pxr()
    shared = _open_stage(decision.source) if decision.frame_files is None else None
    rest_counts = decision.curve_vertex_counts
    out = []
    for t in times:
        if shared is not None:
            stage, code, name = shared, Usd.TimeCode(float(t)), decision.source
        else:
            if float(t) not in decision.frame_files:
                raise GroomError(f"frame {float(t):g} is not one of the groom's frame files")
            name = decision.frame_files[float(t)]
            # a per-frame file holds its points as default values or as one time sample
            stage, code = _open_stage(name), Usd.TimeCode.EarliestTime()
        cache = UsdGeom.XformCache(code)
        chunks = []
        where = f"{name}: frame {float(t):g}"
        for info in decision.metadata["prims"]:
            p = stage.GetPrimAtPath(info["path"])
            if not p or not p.IsA(UsdGeom.BasisCurves):
                raise GroomFileError(f"{where}: prim {info['path']} is not a BasisCurves prim at this frame")
            curves = UsdGeom.BasisCurves(p)
            counts = curves.GetCurveVertexCountsAttr().Get(code)
            counts = np.zeros(0, np.int64) if counts is None else np.asarray(counts, dtype=np.int64)
            expected = rest_counts[info["curve_start"]:info["curve_start"] + info["curve_count"]]
            if counts.size != expected.size:
                raise GroomFileError(f"{where}: prim {info['path']} has {counts.size} curves; "
                                     f"the rest frame {decision.rest_time:g} has {expected.size}")
            differ = np.flatnonzero(counts != expected)
            if differ.size:
                c = int(differ[0])
                raise GroomFileError(f"{where}: prim {info['path']} curve {c} has {int(counts[c])} vertices; "
                                     f"at the rest frame {decision.rest_time:g} it has {int(expected[c])}")
            pts = curves.GetPointsAttr().Get(code)
            pts = np.zeros((0, 3)) if pts is None else np.asarray(pts, dtype=np.float64).reshape(-1, 3)
            if pts.shape[0] != info["point_count"]:
                raise GroomFileError(f"{where}: prim {info['path']} has {pts.shape[0]} points; "
                                     f"its vertex counts add up to {info['point_count']}")
            matrix = np.asarray(cache.GetLocalToWorldTransform(p), dtype=np.float64)
            with np.errstate(over="ignore", invalid="ignore"):
                world = pts @ matrix[:3, :3] + matrix[3, :3]
            finite = np.isfinite(world).all(axis=1) & (np.abs(world) <= np.finfo(np.float32).max).all(axis=1)
            if not finite.all():
                bad = int(np.flatnonzero(~finite)[0])
                raise GroomFileError(f"{where}: prim {info['path']} point {bad} is not finite in world space")
            chunks.append(world.astype(np.float32))
        out.append((float(t), np.concatenate(chunks)))
    return out


@one_at_a_time
def frame_guides(decision: RestDecision, time: float, points: np.ndarray, *, device: str = "cpu") -> FrameGuides:
    """Guides, clump widths and radii of one frame, from each clump's members at that frame.

    The clump ids and (selection) the guide curves are the rest frame's.
    Selection: the guide is the chosen curve at this frame. Generation: the
    clump is binned and averaged again at this frame. Width and radius are
    measured around this frame's guides. A few launches over all curves and
    clumps; no loop over clumps.

    Args:
        decision: The rest frame's decision.
        time: The frame's time code (carried into the result).
        points: float32 ``[P, 3]`` the frame's points, in the rest frame's curve order.
        device: Warp device.

    Returns:
        A :class:`FrameGuides`.
    """
    import time as clock

    started = clock.perf_counter()
    result = decision.result
    params = result.params
    groom = Groom(points, decision.curve_vertex_counts)
    k = result.clump_count
    with wp.ScopedDevice(device):
        dg = upload_groom(groom, device)
        dev = dg.device
        label = gather(wp.array(result.clumpid, dtype=wp.int32, device=dev), dg.curve_order)
        members = clump_members(label, k)
        if params.mode == "select":
            guide_curve = wp.array(decision.guide_curves.astype(np.int32), dtype=wp.int32, device=dev)
            selected = selected_guides(dg, guide_curve)
            guide_local, guide_offsets = selected.points, selected.offsets
            skip = gather(dg.curve_rank, guide_curve)
            guide_points = selected.groom.points
        else:
            resampled = resample(dg, params.samples)
            slices = clump_slices(dg, label, members, k, resampled.length, params.samples)
            generated = generate_guides(dg, groom, label, result.clumpid, k, slices, dg.point_curve, params)
            guide_local = generated.points.flatten()
            guide_points = (guide_local.numpy().astype(np.float64) + dg.origin).astype(np.float32)
            guide_offsets = wp.array(result.guides.curve_offsets, dtype=wp.int32, device=dev)
            skip = wp.full(k, -1, dtype=wp.int32, device=dev)
        widths = measure_widths(dg, members, k, guide_local, guide_offsets, skip, params)
        width_host, radius_host = read_together(widths.width, widths.radius)
        # a selection's buffers hold room for the groom's longest curves; the tail is unused
        width_host = width_host[: len(guide_points)]
    return FrameGuides(float(time), np.ascontiguousarray(guide_points, dtype=np.float32), width_host, radius_host,
                       clock.perf_counter() - started)


def frames_chunk(decision: RestDecision, times: Sequence[float], *, device: str = "cpu") -> list[FrameGuides]:
    """:func:`read_frames` then :func:`frame_guides` for each of ``times`` (one task of a batch); each
    frame's ``seconds`` and ``extra["cpu_seconds"]`` include its share of the reading."""
    import time as clock

    started, cpu_started = clock.perf_counter(), clock.process_time()
    read = read_frames(decision, times)
    read_seconds = (clock.perf_counter() - started) / max(len(read), 1)
    read_cpu = (clock.process_time() - cpu_started) / max(len(read), 1)
    out = []
    for t, pts in read:
        cpu = clock.process_time()
        frame = frame_guides(decision, t, pts, device=device)
        frame.seconds += read_seconds
        frame.extra["cpu_seconds"] = clock.process_time() - cpu + read_cpu
        out.append(frame)
    return out


def check_animated_output(path: str | os.PathLike, decision: RestDecision | None = None,
                          sources: Sequence[str] = ()) -> str:
    """Raise GroomFileError unless ``path`` can be an animated groom's output: a USD file in an
    existing folder that is none of the groom's input files (``decision``'s, or ``sources``).
    Returns the partial file's path beside it. Called before any frame is computed, so a bad
    output fails at once."""
    from .io.usd import check_usd_output, refuse_sources

    path = os.fspath(path)
    temp = check_usd_output(path, "an animated groom is written as USD: the output")
    inputs = list(sources)
    if decision is not None:
        inputs += [decision.source, *(decision.frame_files or {}).values()]
    refuse_sources(path, [os.fspath(p) for p in inputs])
    return temp


def write_animated_usd(path: str | os.PathLike, decision: RestDecision, frames: Sequence[FrameGuides]) -> None:
    """Write the animated groom with its clumps, and time-sampled guides beside it.

    The source stage (with per-frame files, the rest frame's file) is copied
    whole (time-sampled points kept); its
    curve prims get the rest frame's uniform primvars (``clumpid``,
    ``guideid``, ``guide``, ``guide_curve_index``, ``displayColor``) as
    :func:`warp_clumps.write_usd` writes them. The guides prim gets a time
    sample of ``points``, ``extent``, ``clumpwidth`` and ``clumpradius`` at
    every frame, and the rest frame's guides as default values. The file is
    written beside the target and renamed over it.

    Raises:
        GroomError: The frames do not belong to the decision.
        GroomFileError: The output cannot be written.
    """
    from pxr import Sdf, Usd, UsdGeom, Vt

    from .io.usd import (
        _INPUT_CURVE_RESULTS,
        _define_curves,
        _result_primvars,
        free_guides_path,
        mark_guides,
        prepare_copied_stage,
    )

    path = os.fspath(path)
    temp = check_animated_output(path, decision)
    result = decision.result
    guide_point_count = result.guides.point_count
    for f in frames:
        if f.points.shape != (guide_point_count, 3) or f.clump_radius.shape != (result.clump_count,):
            raise GroomError(f"frame {f.time:g} has {f.points.shape[0]} guide points and {f.clump_radius.shape[0]} "
                             f"radii; the rest frame has {guide_point_count} and {result.clump_count}")
    try:
        _open_stage(decision.source).Flatten().Export(temp)
        stage = Usd.Stage.Open(temp)
        for info in decision.metadata["prims"]:
            curves = UsdGeom.BasisCurves(stage.GetPrimAtPath(info["path"]))
            _result_primvars(curves, result, info["curve_start"], info["curve_start"] + info["curve_count"])
        parent = prepare_copied_stage(stage, decision.metadata)
        guides_path = free_guides_path(stage, parent)
        parent_prim = stage.GetPrimAtPath(parent) if parent else None

        def world_to_local(code) -> np.ndarray | None:
            if parent_prim is None:
                return None
            matrix = UsdGeom.XformCache(code).GetLocalToWorldTransform(parent_prim)
            return np.asarray(matrix.GetInverse(), dtype=np.float64)

        rest_code = Usd.TimeCode(decision.rest_time)
        guide_prim = _define_curves(stage, guides_path, result.guides, world_to_local(rest_code),
                                    skip=_INPUT_CURVE_RESULTS)
        mark_guides(guide_prim, result)
        points_attr = guide_prim.GetPointsAttr()
        extent_attr = guide_prim.GetExtentAttr()
        primvars = UsdGeom.PrimvarsAPI(guide_prim.GetPrim())
        width_pv = primvars.GetPrimvar("clumpwidth")
        radius_pv = primvars.GetPrimvar("clumpradius")
        if not width_pv:
            width_pv = primvars.CreatePrimvar("clumpwidth", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex)
        if not radius_pv:
            radius_pv = primvars.CreatePrimvar("clumpradius", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform)
        for f in sorted(frames, key=lambda f: f.time):
            code = Usd.TimeCode(f.time)
            local = f.points
            matrix = world_to_local(code)
            if matrix is not None:
                local = (local.astype(np.float64) @ matrix[:3, :3] + matrix[3, :3]).astype(np.float32)
            local = np.ascontiguousarray(local, dtype=np.float32)
            points_attr.Set(Vt.Vec3fArray.FromNumpy(local), code)
            extent_attr.Set(Vt.Vec3fArray.FromNumpy(np.stack([local.min(axis=0), local.max(axis=0)])), code)
            width_pv.Set(Vt.FloatArray.FromNumpy(f.clump_width.astype(np.float32)), code)
            radius_pv.Set(Vt.FloatArray.FromNumpy(f.clump_radius.astype(np.float32)), code)
        stage.GetRootLayer().Save()
        del stage
        os.replace(temp, path)
    except (GroomFileError, GroomError):
        raise
    except Exception as exc:  # noqa: BLE001  (pxr raises Tf.ErrorException, OSError, ...)
        raise GroomFileError(f"{path}: could not write USD: {exc}") from None
    finally:
        if os.path.exists(temp):
            os.remove(temp)


def extract_animated(path: str | os.PathLike | None, output: str | os.PathLike | None = None, *,
                     frames: Sequence[str | os.PathLike] | None = None, params: ClumpParams | None = None,
                     rest_frame: float | None = None, prim: str | None = None,
                     device: str = "cpu", clump_ids: Any = None,
                     progress: ProgressCallback = None) -> tuple[RestDecision, list[FrameGuides]]:
    """Clumps of an animated USD groom on its rest frame and guides on every frame, in this process.

    :func:`warp_clumps.batch.run_batch` does the same with the frames spread
    over Dask workers in chunks.

    Args:
        path: USD file with time-sampled curve points (None with ``frames``).
        output: Optional USD file to write (see :func:`write_animated_usd`).
        frames: Instead of ``path``: one USD file per frame, named with its frame number.
        params: Clustering and guide parameters.
        rest_frame: Time code the clumps are decided on (default: the first).
        prim: Only this BasisCurves prim.
        device: Warp device.
        clump_ids: As for :func:`warp_clumps.extract_clumps`.
        progress: Optional ``callback(stage, fraction)``; frames report as ``"frames"``.

    Returns:
        The rest frame's decision and the guides of every frame, in time order.

    Raises:
        GroomFileError: Unreadable file, or a frame whose counts differ from the rest frame's.
        GroomError: Bad parameters.
    """
    if output is not None:
        check_animated_output(output, sources=[path] if path is not None else list(frames or ()))
    decision = decide_on_rest(path, frames=frames, params=params, rest_frame=rest_frame, prim=prim, device=device,
                              clump_ids=clump_ids, progress=progress)
    frames: list[FrameGuides] = []
    for i, t in enumerate(decision.times):
        frames.extend(frames_chunk(decision, [t], device=device))
        report(progress, "frames", (i + 1) / len(decision.times))
    if output is not None:
        write_animated_usd(output, decision, frames)
    return decision, frames
