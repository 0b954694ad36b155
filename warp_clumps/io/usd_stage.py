"""Reading USD BasisCurves into arrays, in this process or in a child process of its own.

This module imports nothing from warp_clumps (only numpy, usd-core and the standard library), so
``python usd_stage.py IN PRIM TIME OUT CAP`` reads a file in a fresh process quickly: a crate
file that crashes usd-core, or makes it allocate what a corrupt count says, then takes only that
process, under an address-space cap, and the caller reports a StageError.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import sys
from typing import Any

import numpy as np

__all__ = ["ELEMENT_SHAPE_KEY", "GUIDES_ROLE_KEY", "READ_MEMORY_PER_FILE_BYTE", "StageError", "bounded_memory",
           "read_stage"]


# customData key (a nested dictionary path) marking the guides prim write_usd makes: read_usd skips
# such prims unless one is named with prim=, so reading an output gives back the groom alone
GUIDES_ROLE_KEY = "warp_clumps:role"
# the customData key of a primvar whose elements have more than one axis ((P, 3, 3) frames, which
# USD holds flat, elementSize 9): their shape, to fold them back
ELEMENT_SHAPE_KEY = "warp_clumps:elementShape"


class StageError(Exception):
    """A file that usd-core cannot read as curves; the message names the file and the prim."""


# memory a USD read may take beyond what the process holds before it: this many bytes per byte of
# file, and at least _READ_MEMORY_FLOOR (usd-core allocates arrays from counts in the file, so a
# corrupt count would otherwise allocate whatever it says)
READ_MEMORY_PER_FILE_BYTE = 64
_READ_MEMORY_FLOOR = 512 << 20


def describe(exc: BaseException) -> str:
    """The last line of an exception's message, even when the message itself fails to format
    (usd-core's errors can hold bytes that are not UTF-8); of a usd-core error, only what it
    says, not where in usd-core's C++ it was raised."""
    try:
        text = str(exc).strip()
    except Exception:  # noqa: BLE001 - formatting the message is what failed
        text = " ".join(repr(a) for a in getattr(exc, "args", ()))[:300]
    # usd-core: "Error in 'pxrInternal_...::Function' at line N in file F : 'message'", one or more
    said = re.findall(r"Error in '[^']*' at line \d+ in file [^:]* : '(.*?)'\s*(?=Error in|$)", text, re.DOTALL)
    if said:
        text = said[-1].strip()
    line = text.splitlines()[-1].strip() if text.strip() else type(exc).__name__
    return re.sub(r"pxrInternal_v\w+?__pxrReserved__::", "", line)


@contextlib.contextmanager
def bounded_memory(file_size: int):
    """Caps the process's address space while usd-core reads (Linux): a corrupt array count then
    fails its allocation, which usd-core reports as a corrupt value, instead of taking memory."""
    try:
        import resource

        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        with open("/proc/self/status") as status:
            held = next(int(line.split()[1]) * 1024 for line in status if line.startswith("VmSize:"))
    except (ImportError, OSError, StopIteration, ValueError):
        yield
        return
    cap = held + max(_READ_MEMORY_FLOOR, READ_MEMORY_PER_FILE_BYTE * file_size)
    if soft != resource.RLIM_INFINITY:
        cap = min(cap, soft)
    if hard != resource.RLIM_INFINITY:
        cap = min(cap, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def _read_prim(UsdGeom, cache, code, p):
    """Points in world space, counts and primvars of one BasisCurves prim (None if it is empty)."""
    constants: dict[str, Any] = {}
    curves = UsdGeom.BasisCurves(p)
    pts = curves.GetPointsAttr().Get(code)
    counts = curves.GetCurveVertexCountsAttr().Get(code)
    if counts is not None and len(counts) > 0 and (pts is None or len(pts) == 0):
        raise StageError(f"prim {p.GetPath()}: it has {len(counts)} curveVertexCounts but no points")
    if pts is None or counts is None or len(counts) == 0:
        return None
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    counts = np.asarray(counts)
    if counts.dtype.kind not in "iu":
        whole = np.isfinite(counts) & (counts == np.round(counts))
        if not whole.all():
            bad = int(np.flatnonzero(~whole)[0])
            raise StageError(f"prim {p.GetPath()}: curveVertexCounts[{bad}] is {float(counts[bad])!r}, not a whole "
                             f"number")
    counts = counts.astype(np.int64)
    if (counts < 1).any():
        bad = int(np.flatnonzero(counts < 1)[0])
        raise StageError(f"prim {p.GetPath()}: curveVertexCounts[{bad}] is {int(counts[bad])}; every curve needs "
                         f"a vertex")
    if int(counts.sum()) != pts.shape[0]:
        raise StageError(f"prim {p.GetPath()}: curveVertexCounts add up to {int(counts.sum())} "
                         f"but it has {pts.shape[0]} points")
    if not np.isfinite(pts).all():
        bad = int(np.flatnonzero(~np.isfinite(pts).all(axis=1))[0])
        raise StageError(f"prim {p.GetPath()}: point {bad} is not finite ({pts[bad].tolist()})")
    matrix = np.asarray(cache.GetLocalToWorldTransform(p), dtype=np.float64)
    if not np.isfinite(matrix).all():
        raise StageError(f"prim {p.GetPath()}: its local-to-world transform is not finite")
    with np.errstate(over="raise", invalid="raise"):
        try:
            world = pts @ matrix[:3, :3] + matrix[3, :3]
        except FloatingPointError:
            world = None
    if world is None or np.abs(world).max() > np.finfo(np.float32).max:
        raise StageError(f"prim {p.GetPath()}: its points overflow float32 once transformed to world space")
    pa: dict[str, np.ndarray] = {}
    ca: dict[str, np.ndarray] = {}
    widths = curves.GetWidthsAttr().Get(code)
    if widths is not None and len(widths) == pts.shape[0]:
        pa["width"] = np.asarray(widths, dtype=np.float32)
    for pv in UsdGeom.PrimvarsAPI(p).GetPrimvars():
        name = pv.GetPrimvarName()
        value = pv.Get(code)
        if value is None:
            continue
        array = np.asarray(value)
        if array.dtype == object:
            array = np.asarray([str(v) for v in value])
        if pv.IsIndexed():
            # flattened here, not by ComputeFlattened: that leaves out a primvar whose index is out
            # of range, with a warning on stderr, and the job would go on without it
            indices = np.asarray(pv.GetIndices(code), dtype=np.int64)
            outside = np.flatnonzero((indices < 0) | (indices >= len(array)))
            if outside.size:
                at = int(outside[0])
                raise StageError(f"prim {p.GetPath()}: primvar '{name}' has index {int(indices[at])} at position "
                                 f"{at} of its indices; it has {len(array)} values")
            array = array[indices]
        interp = pv.GetInterpolation()
        element = max(int(pv.GetElementSize()), 1)
        if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying, UsdGeom.Tokens.uniform) and element > 1:
            # elementSize values per point or curve, flattened
            if array.ndim == 1 and array.size % element == 0:
                array = array.reshape(-1, element)
        array = _element_shaped(array, pv.GetAttr().GetCustomDataByKey(ELEMENT_SHAPE_KEY))
        if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(array) == pts.shape[0]:
            pa[name] = array
        elif interp == UsdGeom.Tokens.uniform and len(array) == counts.size:
            ca[name] = array
        elif interp == UsdGeom.Tokens.constant:
            constants[name] = array.tolist() if array.ndim else array.item()
        elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.uniform):
            per = "point" if interp == UsdGeom.Tokens.vertex else "curve"
            want = pts.shape[0] if interp == UsdGeom.Tokens.vertex else counts.size
            raise StageError(f"prim {p.GetPath()}: primvar '{name}' ({interp}) has {len(array)} values; it needs one "
                             f"per {per}, {want}")
        # (varying values of cubic curves, one per segment end, do not map to points: left out)
    return world, counts, pa, ca, constants


def _element_shaped(array: np.ndarray, shape: Any) -> np.ndarray:
    """``array`` ``[N, W]`` with each element folded into ``shape`` (a primvar's
    ``warp_clumps:elementShape``, as write_usd writes it for a ``(P, 3, 3)`` frame), or as it is
    where the shape is missing or does not fit its W values (another tool's customData)."""
    if shape is None or array.ndim != 2:
        return array
    try:
        dims = [int(n) for n in shape]
    except (TypeError, ValueError, OverflowError):
        return array
    # Python integers: a product of huge dimensions must not wrap round to W
    if not 1 < len(dims) <= 32 or min(dims) < 1 or math.prod(dims) != array.shape[1]:
        return array
    return array.reshape(array.shape[0], *dims)


def read_stage(path: str, prim: str | None, time: float | None, cap_open: bool = False):
    """Every BasisCurves prim of a stage (or the one at ``prim``) in world space at ``time``.

    Returns:
        ``(points float32 [P, 3], counts int64 [C], point attributes, curve attributes, metadata)``,
        the attributes kept where every prim has them with one shape and kind.

    Raises:
        StageError: The file does not open or holds no curves (the message names file and prim).
        MemoryError: A value needs more memory than the cap allows.
    """
    from pxr import Usd, UsdGeom

    file_size = os.path.getsize(path)
    # opening is capped only where usd-core may not start threads under the cap (a child process
    # that limited it to one); values are always unpacked under the cap
    with bounded_memory(file_size) if cap_open else contextlib.nullcontext():
        try:
            stage = Usd.Stage.Open(str(path))
        except MemoryError:
            raise
        except Exception as exc:  # pxr raises Tf.ErrorException
            reason = describe(exc)
            try:  # the stage says only that the layer failed to open; the layer says why
                from pxr import Sdf

                Sdf.Layer.FindOrOpen(str(path))
            except Exception as layer_exc:  # noqa: BLE001 - Tf.ErrorException, with the parse error
                reason = describe(layer_exc)
            raise StageError(f"{path}: not a readable USD file: {reason}") from None
    if stage is None:
        raise StageError(f"{path}: not a readable USD file")
    code = Usd.TimeCode.Default() if time is None else Usd.TimeCode(float(time))
    if prim is not None:
        try:
            found = stage.GetPrimAtPath(prim)
        except Exception:  # noqa: BLE001 - pxr raises for a string that is not a prim path
            found = None
        if not found or not found.IsA(UsdGeom.BasisCurves):
            raise StageError(f"{path}: no BasisCurves prim at {prim}")
        prims = [found]
    else:
        curve_prims = [p for p in stage.Traverse() if p.IsA(UsdGeom.BasisCurves)]
        instanced = [p for p in Usd.PrimRange(stage.GetPseudoRoot(), Usd.TraverseInstanceProxies())
                     if p.IsInstanceProxy() and p.IsA(UsdGeom.BasisCurves)]
        if instanced:
            # their prototype is shared: clump ids cannot be written per instance
            raise StageError(f"{path}: {len(instanced)} BasisCurves prims lie under instanceable prims "
                             f"(first: {instanced[0].GetPath()}, an instance of "
                             f"{instanced[0].GetPrimInPrototype().GetPath()}); make those prims not instanceable "
                             f"(instanceable = false) or flatten the stage to clump them")
        prims = [p for p in curve_prims if p.GetCustomDataByKey(GUIDES_ROLE_KEY) != "guides"]
        if curve_prims and not prims:
            names = ", ".join(str(p.GetPath()) for p in curve_prims)
            raise StageError(f"{path}: its only BasisCurves prims are guides written by warp-clumps "
                             f"({names}); name one with prim= to read it")
    if not prims:
        raise StageError(f"{path}: the stage has no BasisCurves prim")
    # a prim whose points are one time sample and no default value (a frame of a cache) is static:
    # that sample is its groom at any time; a time must lie within an animated prim's samples
    sample_times = {p.GetPath(): UsdGeom.BasisCurves(p).GetPointsAttr().GetTimeSamples() for p in prims}
    prim_codes = {}
    for p in prims:
        times = sample_times[p.GetPath()]
        if len(times) == 1 and UsdGeom.BasisCurves(p).GetPointsAttr().Get(Usd.TimeCode.Default()) is None:
            prim_codes[p.GetPath()] = Usd.TimeCode(times[0]) if time is None else code
        elif len(times) > 1 and time is None:
            if UsdGeom.BasisCurves(p).GetPointsAttr().Get(Usd.TimeCode.Default()) is None:
                raise StageError(f"{path}: the points of {p.GetPath()} exist only as time samples "
                                 f"({times[0]:g} to {times[-1]:g}): pass a time (--time)")
        elif len(times) > 1 and not times[0] <= float(time) <= times[-1]:
            raise StageError(f"{path}: time {float(time):g} lies outside the time samples of prim {p.GetPath()}'s "
                             f"points ({times[0]:g} to {times[-1]:g})")
    caches = {}
    all_points, all_counts, sources = [], [], []
    point_attrs: list[dict[str, np.ndarray]] = []
    curve_attrs: list[dict[str, np.ndarray]] = []
    constants: dict[str, Any] = {}
    curve_start = point_start = 0
    for p in prims:
        try:
            # values are unpacked here, from counts in the file: under a memory cap (opening the
            # stage above, which starts usd-core's threads, is not)
            with bounded_memory(file_size):
                prim_code = prim_codes.get(p.GetPath(), code)
                key = (prim_code.IsDefault(), prim_code.GetValue())
                if key not in caches:
                    caches[key] = UsdGeom.XformCache(prim_code)
                cache = caches[key]
                prim_data = _read_prim(UsdGeom, cache, prim_code, p)
        except StageError as exc:
            raise StageError(f"{path}: {exc}") from None
        except MemoryError:
            raise
        except Exception as exc:  # a prim whose attributes have unexpected types or shapes
            raise StageError(f"{path}: prim {p.GetPath()}: unreadable curves: {describe(exc)}") from None
        if prim_data is None:
            continue
        world, counts, pa, ca, prim_constants = prim_data
        constants.update(prim_constants)
        all_points.append(world)
        all_counts.append(counts)
        point_attrs.append(pa)
        curve_attrs.append(ca)
        sources.append({"path": str(p.GetPath()), "curve_start": curve_start, "curve_count": int(counts.size),
                        "point_start": point_start, "point_count": int(world.shape[0])})
        curve_start += int(counts.size)
        point_start += int(world.shape[0])
    if not all_points:
        sampled = [str(p) for p, times in sample_times.items() if len(times) > 1]
        hint = (f"; the points of {sampled[0]} exist only as time samples: pass a time (--time)"
                if sampled and time is None else "")
        raise StageError(f"{path}: the stage's BasisCurves prims hold no curves{hint}")

    def merged(dicts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        names = set(dicts[0]).intersection(*dicts[1:]) if dicts else set()
        out = {}
        for name in sorted(names):
            shapes = {d[name].shape[1:] for d in dicts}
            kinds = {d[name].dtype.kind for d in dicts}
            if len(shapes) == 1 and len(kinds) == 1:
                out[name] = np.concatenate([d[name] for d in dicts])
        return out

    metadata = {
        "source": str(path),
        "source_format": "usd",
        "prims": sources,
        "up_axis": str(UsdGeom.GetStageUpAxis(stage)),
        "meters_per_unit": float(UsdGeom.GetStageMetersPerUnit(stage)),
        "constants": constants,
    }
    return (np.concatenate(all_points).astype(np.float32), np.concatenate(all_counts), merged(point_attrs),
            merged(curve_attrs), metadata)


# exit codes of a reader child beside 0 (read): a StageError (its message in OUT + ".txt"), memory
EXIT_STAGE_ERROR = 3
EXIT_MEMORY = 4


def read_into(path: str, prim: str | None, time: float | None, out: str) -> int:
    """In a child process: read the stage, usd-core on one thread and under the memory cap, into
    the .npz ``out`` (arrays and ``metadata_json``); returns the exit code."""
    from pxr import Work

    Work.SetConcurrencyLimit(1)  # no worker threads to start under the memory cap
    try:
        points, counts, pa, ca, metadata = read_stage(path, prim, time, cap_open=True)
    except StageError as exc:
        with open(out + ".txt", "w") as f:
            f.write(str(exc))
        return EXIT_STAGE_ERROR
    except MemoryError:
        return EXIT_MEMORY
    arrays = {"points": points, "counts": counts}
    arrays.update({f"point:{k}": v for k, v in pa.items()})
    arrays.update({f"curve:{k}": v for k, v in ca.items()})
    arrays["metadata_json"] = np.frombuffer(json.dumps(metadata, default=str).encode(), dtype=np.uint8)
    np.savez(out, **arrays)
    return 0


def child_entry(path: str, prim: str | None, time: float | None, out: str) -> None:
    """Target of a forked reader process: exits with :func:`read_into`'s code, leaving its peak
    RSS in bytes in ``out + ".rss"``."""
    code = read_into(path, prim, time, out)
    with contextlib.suppress(Exception):
        import resource

        with open(out + ".rss", "w") as f:
            f.write(str(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024))
    sys.stdout.flush()
    os._exit(code)


def serve(requests, replies) -> int:
    """``python usd_stage.py --serve``: a reader server. usd-core is imported once; each request
    (a JSON line ``[path, prim, time, out, caller's folder]`` on ``requests``) is read in a child
    forked from this single-threaded process, and its exit code (negative: the signal that ended it) goes back as
    a line on ``replies``. Ends when ``requests`` closes. Unlike a multiprocessing forkserver, it
    never imports the caller's main script."""
    import signal

    # an ignored SIGCHLD is inherited across exec, and would reap the readers before waitpid
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    import pxr.Usd  # noqa: F401 - loaded once, before the forks
    import pxr.UsdGeom  # noqa: F401
    import pxr.Work  # noqa: F401

    for line in requests:
        path, prim, time, out, cwd = json.loads(line)
        pid = os.fork()
        if pid == 0:
            try:
                # the replies' pipe is this server's stdout: nothing the read prints may reach it
                os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
                os.chdir(cwd)  # the caller's folder now, so its relative paths mean what they say
                child_entry(path, prim, time, out)
            finally:
                os._exit(70)
        _, status = os.waitpid(pid, 0)
        code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
        replies.write(f"{code}\n")
        replies.flush()
    return 0


def main(argv: list[str]) -> int:
    """``python usd_stage.py IN PRIM TIME OUT`` ("" for no prim or time): :func:`read_into`;
    ``python usd_stage.py --serve``: :func:`serve` on stdin and stdout."""
    if argv == ["--serve"]:
        return serve(sys.stdin, sys.stdout)
    return read_into(argv[0], argv[1] or None, float(argv[2]) if argv[2] else None, argv[3])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
