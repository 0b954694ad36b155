"""USD BasisCurves in and out (usd-core)."""

from __future__ import annotations

import atexit
import contextlib
import logging
import os
import struct
import threading

import numpy as np

from ..errors import GroomError, GroomFileError
from ..groom import Groom
from . import usd_stage
from .usd_stage import ELEMENT_SHAPE_KEY, GUIDES_ROLE_KEY, READ_MEMORY_PER_FILE_BYTE, StageError, read_stage

_log = logging.getLogger("warp_clumps")

__all__ = ["GUIDES_ROLE_KEY", "read_usd", "write_usd"]

# primvars that describe input curves (their guide): not carried onto the guides prim when a groom
# read from an earlier output brings them along as curve attributes
_INPUT_CURVE_RESULTS = ("guideid", "guide", "guide_curve_index")


def _check_layer_file(path: str) -> bool:
    """What can be checked before usd-core opens the file: text layers must be UTF-8, and a crate
    file's table of contents and sections must lie inside the file. Returns whether it is text."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        head = f.read(88)
        if head.startswith(b"PXR-USDC"):
            if size < 24:
                raise GroomFileError(f"{path}: byte 0: a USD crate file needs a 24-byte header; "
                                     f"the file is {size} bytes")
            (toc,) = struct.unpack_from("<Q", head, 16)
            if toc + 8 > size:
                raise GroomFileError(f"{path}: byte 16: table of contents at byte {toc} lies outside the "
                                     f"{size}-byte file")
            f.seek(toc)
            (sections,) = struct.unpack("<Q", f.read(8))
            if sections * 32 > size - toc - 8:
                raise GroomFileError(f"{path}: byte {toc}: {sections} sections do not fit in the file")
            table = f.read(32 * sections)
            for i in range(sections):
                name = table[32 * i:32 * i + 16].split(b"\0")[0].decode("ascii", "replace")
                start, length = struct.unpack_from("<qq", table, 32 * i + 16)
                if start < 0 or length < 0 or start + length > size:
                    raise GroomFileError(f"{path}: byte {toc + 8 + 32 * i}: section {name!r} ({length} bytes at "
                                         f"byte {start}) lies outside the {size}-byte file")
        elif head.startswith(b"#usda"):
            f.seek(0)
            try:
                f.read().decode("utf-8")
            except UnicodeDecodeError as exc:
                raise GroomFileError(f"{path}: byte {exc.start}: a .usda text layer must be UTF-8; "
                                     f"found byte 0x{exc.object[exc.start]:02x}") from None
            return True
        elif not head.startswith(b"PK\x03\x04"):
            raise GroomFileError(f"{path}: byte 0: expected a USD layer ('#usda' text, 'PXR-USDC' crate or a .usdz "
                                 f"zip), found {head[:8]!r}")
    return False


def _pxr():
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt  # imported lazily: usd-core is heavy to import

    return Gf, Sdf, Usd, UsdGeom, Vt


def read_usd(path: str, *, prim: str | None = None, time: float | None = None) -> Groom:
    """Read every ``BasisCurves`` prim of a USD file (or the one at ``prim``) as one groom.

    A guides prim that :func:`write_usd` made (marked with the customData
    ``warp_clumps:role = "guides"``) is skipped unless ``prim`` names it, so an
    output reads back as the groom it was made from, with the result's
    primvars (``clumpid``, ``guideid``, ``guide``, ``guide_curve_index``,
    ``displayColor``) as curve attributes. Points are taken in world space
    (each prim's local-to-world transform applied) at ``time`` (default: the default time code). Vertex and varying
    primvars become point attributes, uniform primvars curve attributes
    (kept where every prim has them with the same shape); ``widths`` becomes
    ``width``. Cubic curves are read as their control points. The groom's
    metadata remembers the source file, the up axis, metersPerUnit and which
    curves came from which prim, so :func:`write_usd` writes results back onto
    the same prims.

    A text layer is read in this process; a crate (binary) layer, whose
    corrupt counts usd-core trusts, in a child process of its own (forked from
    a server that imported usd-core once) under an address-space cap of
    ``READ_MEMORY_PER_FILE_BYTE`` bytes per byte of file (at least 512 MiB).

    Raises:
        GroomFileError: The file does not open, holds no curves, or a prim's
            counts do not match its points; a crate file that crashes usd-core
            or needs more memory than the cap.
    """
    path = os.fspath(path)
    is_text = _check_layer_file(path)
    too_big = (f"{path}: reading it needs more memory than a file of its size can describe "
               f"({READ_MEMORY_PER_FILE_BYTE} bytes per byte): a count in it is corrupt")
    if is_text:
        try:
            points, counts, pa, ca, metadata = read_stage(path, prim, time)
        except StageError as exc:
            raise GroomFileError(str(exc)) from None
        except MemoryError:
            raise GroomFileError(too_big) from None
        except Exception as exc:  # noqa: BLE001 - usd-core's errors (Tf.ErrorException) from a layer it composes
            raise GroomFileError(f"{path}: usd-core failed reading it (a layer it composes may be corrupt): "
                                 f"{usd_stage.describe(exc)}") from None
    else:
        points, counts, pa, ca, metadata = _read_in_child(path, prim, time, too_big)
    try:
        return Groom(points, counts, pa, ca, metadata)
    except GroomFileError:
        raise
    except GroomError as exc:
        raise GroomFileError(f"{path}: {exc}") from None


# peak RSS in bytes of the last reader child (where it could say), for benchmarks/attack.py
last_reader_peak_rss = 0


class _ReaderServer:
    """A fresh interpreter running ``usd_stage.py --serve`` (usd-core imported once, a fork per
    read, so each read starts in milliseconds); started on first use, restarted if it died."""

    def __init__(self) -> None:
        self._process = None
        self._lock = threading.Lock()

    def _start(self):
        import subprocess
        import sys

        if os.name != "posix":
            return None
        self._process = subprocess.Popen([sys.executable, usd_stage.__file__, "--serve"], stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, bufsize=1)
        return self._process

    def forget(self) -> None:
        """In a forked child: let go of the parent's server without touching it."""
        process, self._process = self._process, None
        self._lock = threading.Lock()
        if process is not None:
            for pipe in (process.stdin, process.stdout):
                with contextlib.suppress(OSError, ValueError):
                    os.close(pipe.fileno())
            # the child must not wait for or kill its parent's server when it exits
            process.returncode = 0

    def close(self, wait: bool = True) -> None:
        """End the server (its loop ends when its input closes; ``wait=False`` kills it)."""
        process, self._process = self._process, None
        if process is None:
            return
        if wait:
            try:
                process.stdin.close()
                process.wait(timeout=5)
                return
            except Exception:  # noqa: BLE001 - at exit, whatever state it is in: it is killed below
                pass
        process.kill()
        process.wait()

    def read(self, path: str, prim: str | None, time: float | None, out: str) -> int | None:
        """Exit code of the read (negative: a signal), or None when no server could run it."""
        import json

        with self._lock:
            for _ in range(2):  # a server that died (a crashed child cannot take it down) starts again
                process = self._process if self._process is not None and self._process.poll() is None else None
                try:
                    process = process or self._start()
                    if process is None:
                        return None
                    process.stdin.write(json.dumps([path, prim, time, out, os.getcwd()]) + "\n")
                    process.stdin.flush()
                    reply = process.stdout.readline()
                    if reply:
                        return int(reply)
                except (OSError, ValueError):
                    pass
                except BaseException:
                    # interrupted (Ctrl-C, a signal handler) between a request and its reply: the
                    # reply would be taken as the next request's, so this server is ended
                    self.close(wait=False)
                    raise
                self._process = None
            return None


_reader_server = _ReaderServer()
atexit.register(_reader_server.close)
if hasattr(os, "register_at_fork"):
    # a forked child must not share the parent's server (their requests and replies would cross),
    # nor hold its pipe open (the server would not see the parent's end): it starts its own
    os.register_at_fork(after_in_child=_reader_server.forget)


def _read_in_child(path: str, prim: str | None, time: float | None, too_big: str):
    """Crate (binary) and other non-text layers are read in a child process of their own, under a
    memory cap: usd-core trusts counts in them and can crash on a corrupt one."""
    import json
    import tempfile

    global last_reader_peak_rss
    with tempfile.TemporaryDirectory(prefix="warp_clumps_usd_") as tmp:
        out = os.path.join(tmp, "stage.npz")
        code = _run_reader(path, prim, time, out)
        try:
            with open(out + ".rss") as f:
                last_reader_peak_rss = int(f.read())
        except (OSError, ValueError):
            last_reader_peak_rss = 0
        if code == usd_stage.EXIT_STAGE_ERROR:
            with open(out + ".txt") as f:
                raise GroomFileError(f.read().strip())
        if code == usd_stage.EXIT_MEMORY:
            raise GroomFileError(too_big)
        if code != 0 or not os.path.isfile(out):
            how = f"signal {-code}" if code < 0 else f"exit {code}"
            raise GroomFileError(f"{path}: usd-core failed reading it ({how}): the file is corrupt")
        with np.load(out, allow_pickle=False) as data:
            pa = {k[len("point:"):]: data[k] for k in data.files if k.startswith("point:")}
            ca = {k[len("curve:"):]: data[k] for k in data.files if k.startswith("curve:")}
            metadata = json.loads(bytes(data["metadata_json"]).decode())
            return data["points"], data["counts"], pa, ca, metadata


def _run_reader(path: str, prim: str | None, time: float | None, out: str) -> int:
    """Exit code of a reader child (negative: the signal that ended it)."""
    code = _reader_server.read(path, prim, time, out)
    if code is not None:
        return code
    import subprocess
    import sys

    command = [sys.executable, usd_stage.__file__, path, prim or "", "" if time is None else repr(float(time)), out]
    try:
        return subprocess.run(command, capture_output=True, check=False).returncode
    except OSError as exc:
        raise GroomFileError(f"{path}: could not start the USD reader process: {exc}") from None


def _vt_array(values: np.ndarray):
    """USD's type and value for an attribute, and its element size: ``values`` ``[N, ...]`` is
    one element a point or curve. Floats of 2 to 4 values an element are a vector type (size 1);
    any other element of more than one value (ints, bools and strings of any width too, so they
    keep their kind) is a flat array with ``elementSize``."""
    _, Sdf, _, _, Vt = _pxr()
    values = np.asarray(values)
    width = int(np.prod(values.shape[1:])) if values.ndim > 1 else 1
    flat = values.reshape(-1) if values.ndim > 1 else values
    if values.dtype.kind == "U":
        return Sdf.ValueTypeNames.StringArray, Vt.StringArray([str(v) for v in flat]), width
    if values.dtype.kind == "b":
        return Sdf.ValueTypeNames.BoolArray, Vt.BoolArray.FromNumpy(np.ascontiguousarray(flat)), width
    if values.dtype.kind in "iu":
        info = np.iinfo(np.int32)
        if flat.size and (flat.min() < info.min or flat.max() > info.max):
            if values.dtype.kind == "u" and flat.max() > np.iinfo(np.int64).max:
                raise GroomFileError(f"an integer attribute holds {flat.max()}, past the int64 range of USD")
            return Sdf.ValueTypeNames.Int64Array, Vt.Int64Array.FromNumpy(flat.astype(np.int64)), width
        return Sdf.ValueTypeNames.IntArray, Vt.IntArray.FromNumpy(flat.astype(np.int32)), width
    values = values.astype(np.float32)
    if values.ndim == 1:
        return Sdf.ValueTypeNames.FloatArray, Vt.FloatArray.FromNumpy(values), 1
    rows = values.reshape(values.shape[0], width)
    if width == 2:
        return Sdf.ValueTypeNames.Float2Array, Vt.Vec2fArray.FromNumpy(rows), 1
    if width == 3:
        return Sdf.ValueTypeNames.Float3Array, Vt.Vec3fArray.FromNumpy(rows), 1
    if width == 4:
        return Sdf.ValueTypeNames.Float4Array, Vt.Vec4fArray.FromNumpy(rows), 1
    # no USD vector type this wide: a float primvar of ``width`` values an element (elementSize)
    return Sdf.ValueTypeNames.FloatArray, Vt.FloatArray.FromNumpy(np.ascontiguousarray(rows).reshape(-1)), width


def _set_primvar(curves, name: str, values: np.ndarray, interpolation: str) -> None:
    _, _, _, UsdGeom, _ = _pxr()
    type_name, value, element = _vt_array(values)
    values = np.asarray(values)
    if name == "displayColor" and type_name == _pxr()[1].ValueTypeNames.Float3Array:
        type_name = _pxr()[1].ValueTypeNames.Color3fArray
    api = UsdGeom.PrimvarsAPI(curves.GetPrim())
    old = api.GetPrimvar(name)
    if old and (old.GetTypeName() != type_name or old.GetInterpolation() != interpolation):
        # a primvar of that name and another type (float ids read from a file, a groom attribute
        # that a result replaces): the new values replace it whole
        api.RemovePrimvar(name)
    pv = api.CreatePrimvar(name, type_name, interpolation, element if element > 1 else -1)
    pv.Set(value)
    if values.ndim > 2:
        # an element of more than one axis ((P, 3, 3) frames): USD holds it flat, the shape says how
        # to fold it back (read_groom does)
        pv.GetAttr().SetCustomDataByKey(ELEMENT_SHAPE_KEY, _pxr()[4].IntArray([int(n) for n in values.shape[1:]]))


def _define_curves(stage, path: str, groom: Groom, world_to_local: np.ndarray | None = None,
                   skip: tuple[str, ...] = ()):
    """A linear BasisCurves prim with the groom's curves and primvars; ``world_to_local`` (a
    row-vector 4x4, as USD's) brings world-space points into the prim's parent space."""
    _, _, _, UsdGeom, _ = _pxr()
    from pxr import Vt

    curves = UsdGeom.BasisCurves.Define(stage, path)
    curves.CreateTypeAttr(UsdGeom.Tokens.linear)
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(groom.curve_vertex_counts.astype(np.int32)))
    points = groom.points
    if world_to_local is not None:
        points = (points.astype(np.float64) @ world_to_local[:3, :3] + world_to_local[3, :3]).astype(np.float32)
    curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points, dtype=np.float32)))
    lo, hi = points.min(axis=0), points.max(axis=0)
    curves.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
    if "width" in groom.point_attributes and groom.point_attributes["width"].ndim == 1:
        curves.CreateWidthsAttr(Vt.FloatArray.FromNumpy(groom.point_attributes["width"].astype(np.float32)))
        curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    for name, values in groom.point_attributes.items():
        if name != "width":
            _set_primvar(curves, name, values, UsdGeom.Tokens.vertex)
    for name, values in groom.curve_attributes.items():
        if name not in skip:
            if name in groom.point_attributes:
                # one primvar namespace a prim: the second would replace the first
                raise GroomError(f"attribute '{name}' is both a point and a curve attribute; a USD prim has one "
                                 f"primvar of a name: rename one of them before writing")
            _set_primvar(curves, name, values, UsdGeom.Tokens.uniform)
    return curves


def _added_primvars(curves, groom: Groom, info: dict) -> None:
    """The groom's attributes that a prim copied from the source stage lacks (added in memory after
    reading), on that prim's share of the curves and points; the source's own primvars stay as
    the source wrote them."""
    _, _, _, UsdGeom, _ = _pxr()
    api = UsdGeom.PrimvarsAPI(curves.GetPrim())
    c0, c1 = info["curve_start"], info["curve_start"] + info["curve_count"]
    p0, p1 = info["point_start"], info["point_start"] + info["point_count"]
    for name, values in groom.point_attributes.items():
        if name != "width" and not api.HasPrimvar(name):
            _set_primvar(curves, name, values[p0:p1], UsdGeom.Tokens.vertex)
    for name, values in groom.curve_attributes.items():
        if not api.HasPrimvar(name):
            if name in groom.point_attributes:
                raise GroomError(f"attribute '{name}' is both a point and a curve attribute; a USD prim has one "
                                 f"primvar of a name: rename one of them before writing")
            _set_primvar(curves, name, values[c0:c1], UsdGeom.Tokens.uniform)


def _result_primvars(curves, result, start: int, stop: int) -> None:
    _, _, _, UsdGeom, _ = _pxr()
    clump = result.clumpid[start:stop]
    name = result.params.clump_attribute
    _set_primvar(curves, name, clump, UsdGeom.Tokens.uniform)
    if name != "clumpid":
        _set_primvar(curves, "clumpid", clump, UsdGeom.Tokens.uniform)
    _set_primvar(curves, "guideid", result.guideid[start:stop], UsdGeom.Tokens.uniform)
    _set_primvar(curves, "guide", result.is_guide[start:stop].astype(np.int32), UsdGeom.Tokens.uniform)
    # index of the curve's guide in the guides prim: the clump id, in both modes
    _set_primvar(curves, "guide_curve_index", clump, UsdGeom.Tokens.uniform)
    _set_primvar(curves, "displayColor", result.clump_color[clump], UsdGeom.Tokens.uniform)


def check_result(groom: Groom, result):
    """``result`` with its arrays on the host (a result of ``device_arrays=True`` is copied there);
    GroomError unless ``groom`` is a Groom and ``result`` a ClumpResult of as many curves."""
    if not isinstance(groom, Groom):
        raise GroomError(f"expected a warp_clumps.Groom to write, got {type(groom).__name__}")
    missing = [name for name in ("clumpid", "guideid", "is_guide", "guides", "clump_color", "params")
               if not hasattr(result, name)]
    if result is None or missing:
        raise GroomError(f"expected a warp_clumps.ClumpResult to write, got {type(result).__name__}")
    if getattr(result, "on_device", False):
        result = result.to_host()
    if np.shape(result.clumpid) != (groom.curve_count,):
        raise GroomError(f"the result has {np.shape(result.clumpid)} clump ids but the groom has "
                         f"{groom.curve_count} curves: it belongs to another groom")
    return result


def check_usd_names(groom: Groom, path: str) -> None:
    """Raise GroomFileError, naming it, for an attribute of ``groom`` whose name cannot be a USD
    primvar's (USD would refuse it only once the whole job had run, in a message about a temporary file)."""
    _, Sdf, _, _, _ = _pxr()
    for kind, attributes in (("point", groom.point_attributes), ("curve", groom.curve_attributes)):
        for name, values in attributes.items():
            if not Sdf.Path.IsValidNamespacedIdentifier(name):
                raise GroomFileError(f"{path}: {kind} attribute {name!r} cannot be written to USD: a primvar name "
                                     f"is letters, digits and _ (not first a digit), in parts joined by ':'; "
                                     f"rename it, or write .npz")
            shape = np.shape(values)
            if len(shape) > 1 and int(np.prod(shape[1:])) == 0:
                raise GroomFileError(f"{path}: {kind} attribute {name!r} has no value a {kind} (shape {shape}); "
                                     f"USD cannot hold it: leave it out, or write .npz")


def refuse_source(path: str, groom: Groom) -> None:
    """Raise GroomFileError if ``path`` is the file ``groom`` was read from: it is never replaced."""
    refuse_sources(path, [groom.metadata.get("source")])


def _composed_files(source: str) -> list[str]:
    """``source`` and, for a USD file, every layer its stage is composed from (sublayers,
    references, payloads, value clips)."""
    files = [source]
    if source.lower().endswith((".usd", ".usda", ".usdc")):
        _, _, Usd, _, _ = _pxr()
        try:
            stage = Usd.Stage.Open(source)
        except Exception:  # noqa: BLE001 - unreadable: the reader says so
            return files
        files += [layer.realPath for layer in stage.GetUsedLayers() if layer.realPath]
    return files


def refuse_sources(path: str, sources) -> None:
    """Raise GroomFileError if ``path`` is one of the files ``sources`` (paths or None), or a layer
    a USD source is composed from: inputs are never replaced."""
    if not os.path.exists(path):
        return
    for source in sources:
        if not (isinstance(source, str) and os.path.exists(source)):
            continue
        for used in _composed_files(source):
            if os.path.exists(used) and os.path.samefile(path, used):
                what = "the file the groom was read from" if used == source else f"a layer of {source}"
                raise GroomFileError(f"{path}: is {what}; the input is never replaced")


def check_usd_output(path: str, what: str = "a USD output") -> str:
    """Raise GroomFileError unless ``path`` can be a USD output (its extension, an existing folder);
    returns the partial file's path beside it, to be renamed over ``path`` once written."""
    directory, base = os.path.split(os.path.abspath(path))
    stem, ext = os.path.splitext(base)
    if ext.lower() not in (".usd", ".usda", ".usdc"):
        raise GroomFileError(f"{path}: {what} must end in .usd, .usda or .usdc")
    if not os.path.isdir(directory):
        raise GroomFileError(f"{path}: the folder {directory} does not exist")
    return os.path.join(directory, f".{stem}.{os.getpid()}.partial{ext}")


def prepare_copied_stage(stage, meta: dict) -> str:
    """On a stage copied whole from the source: a default prim (the curves' root prim), ``upAxis``
    and ``metersPerUnit`` where the source lacks them (a stage without them fails validation).
    Returns the path the guides go under: the default prim, unless it is itself a gprim (gprims do
    not nest), then the root (``""``)."""
    _, Sdf, _, UsdGeom, _ = _pxr()
    default = stage.GetDefaultPrim()
    if not default:
        default = stage.GetPrimAtPath(Sdf.Path(meta["prims"][0]["path"]).GetPrefixes()[0])
        stage.SetDefaultPrim(default)
    set_stage_units(stage, meta)
    return "" if default.IsA(UsdGeom.Gprim) else str(default.GetPath())


def set_stage_units(stage, meta: dict) -> None:
    """``upAxis`` and ``metersPerUnit`` from the groom's metadata where the stage has none."""
    _, _, _, UsdGeom, _ = _pxr()
    if not stage.HasAuthoredMetadata("upAxis"):
        UsdGeom.SetStageUpAxis(stage, meta.get("up_axis", "Y"))
    if not stage.HasAuthoredMetadata("metersPerUnit"):
        UsdGeom.SetStageMetersPerUnit(stage, float(meta.get("meters_per_unit", 0.01)))


def free_guides_path(stage, parent: str) -> str:
    """Where a copied stage's new guides go: ``{parent}/guides``, or ``guides1``, ``guides2``, ...
    where the stage has a prim there of its own. Guides an earlier run wrote (prims tagged
    ``warp_clumps:role = "guides"``) are removed first: the curves' clump primvars are written
    anew, so those guides no longer match them (an output clumped again kept its old
    ``/groom/guides`` beside the new ``guides1``, both tagged)."""
    stale = [prim.GetPath() for prim in stage.Traverse()
             if prim.GetCustomDataByKey(GUIDES_ROLE_KEY) == "guides"]
    for prim_path in stale:
        stage.RemovePrim(prim_path)
    if stale:
        _log.info("replaced the guides an earlier run wrote: %s", ", ".join(str(p) for p in stale))
    guides_path = f"{parent}/guides"
    n = 1
    while stage.GetPrimAtPath(guides_path):
        guides_path = f"{parent}/guides{n}"
        n += 1
    return guides_path


def mark_guides(guide_prim, result) -> None:
    """The guides prim's clump colours and its ``warp_clumps:role`` tag, which :func:`read_usd` skips."""
    _, _, _, UsdGeom, _ = _pxr()
    _set_primvar(guide_prim, "displayColor", result.clump_color, UsdGeom.Tokens.uniform)
    guide_prim.GetPrim().SetCustomDataByKey(GUIDES_ROLE_KEY, "guides")


def write_usd(path: str, groom: Groom, result) -> None:
    """Write the groom with its clumps, and the guides beside it, as USD.

    On every input curve: uniform primvars ``clumpid`` (or the configured
    clump attribute), ``guideid``, ``guide`` (1 on selected guides),
    ``guide_curve_index`` (the curve's guide in the guides prim) and
    ``displayColor`` (the clump colour). The guides prim (``guides``, beside
    the curves) carries vertex ``clumpwidth`` and uniform ``clumpradius``,
    ``clumpid`` and the averaged attributes, marked with the customData
    ``warp_clumps:role = "guides"`` (which :func:`read_usd` skips). When the
    groom was read from USD, the source stage is copied whole (prim paths,
    transforms, up axis and units kept) and the primvars are added to its
    curve prims, with the groom's attributes that they lack (added after
    reading; the source's own primvars stay as it wrote them); a default prim (the curves' root prim), ``upAxis`` and
    ``metersPerUnit`` are added where the source lacks them. Otherwise a new
    stage is made, with all three. The file is written beside the target and renamed over it,
    so a failure leaves no partial file and the input is never touched.

    Raises:
        GroomError: The groom is not a Groom, the result not a ClumpResult, or
            it does not belong to the groom.
        GroomFileError: The output cannot be written, or it is the file the
            groom was read from.
    """
    path = os.fspath(path)
    result = check_result(groom, result)
    refuse_source(path, groom)
    check_usd_names(groom, path)
    Gf, Sdf, Usd, UsdGeom, Vt = _pxr()
    if result.clumpid.shape[0] != groom.curve_count:
        raise GroomError(f"the result has {result.clumpid.shape[0]} clump ids but the groom has "
                         f"{groom.curve_count} curves: it belongs to another groom")
    temp = check_usd_output(path)
    meta = groom.metadata
    try:
        if meta.get("source_format") == "usd" and os.path.exists(meta.get("source", "")):
            source = Usd.Stage.Open(meta["source"])
            source.Flatten().Export(temp)
            stage = Usd.Stage.Open(temp)
            for info in meta["prims"]:
                curves = UsdGeom.BasisCurves(stage.GetPrimAtPath(info["path"]))
                _added_primvars(curves, groom, info)
                _result_primvars(curves, result, info["curve_start"], info["curve_start"] + info["curve_count"])
            parent = prepare_copied_stage(stage, meta)
        else:
            stage = Usd.Stage.CreateNew(temp)
            UsdGeom.SetStageUpAxis(stage, meta.get("up_axis", "Y"))
            UsdGeom.SetStageMetersPerUnit(stage, float(meta.get("meters_per_unit", 0.01)))
            root = UsdGeom.Xform.Define(stage, "/groom")
            stage.SetDefaultPrim(root.GetPrim())
            curves = _define_curves(stage, "/groom/curves", groom)
            _result_primvars(curves, result, 0, groom.curve_count)
            parent = "/groom"
        guides_path = free_guides_path(stage, parent)
        # guides are in world space, as the groom was read; their parent may carry a transform
        world_to_local = None
        if parent:
            matrix = UsdGeom.XformCache().GetLocalToWorldTransform(stage.GetPrimAtPath(parent))
            world_to_local = np.asarray(matrix.GetInverse(), dtype=np.float64)
        guide_prim = _define_curves(stage, guides_path, result.guides, world_to_local, skip=_INPUT_CURVE_RESULTS)
        mark_guides(guide_prim, result)
        stage.GetRootLayer().Save()
        del stage
        os.replace(temp, path)
    except GroomFileError:
        raise
    except Exception as exc:
        raise GroomFileError(f"{path}: could not write USD: {exc}") from None
    finally:
        if os.path.exists(temp):
            os.remove(temp)
