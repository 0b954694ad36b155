"""USD BasisCurves in and out (usd-core)."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from ..errors import GroomError, GroomFileError
from ..groom import Groom

__all__ = ["GUIDES_ROLE_KEY", "read_usd", "write_usd"]

# customData key (a nested dictionary path) marking the guides prim write_usd makes: read_usd skips
# such prims unless one is named with prim=, so reading an output gives back the groom alone
GUIDES_ROLE_KEY = "warp_clumps:role"
# primvars that describe input curves (their guide): not carried onto the guides prim when a groom
# read from an earlier output brings them along as curve attributes
_INPUT_CURVE_RESULTS = ("guideid", "guide", "guide_curve_index")


def _pxr():
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt  # imported lazily: usd-core is heavy to import

    return Gf, Sdf, Usd, UsdGeom, Vt


def _read_prim(UsdGeom, cache, code, p):
    """Points in world space, counts and primvars of one BasisCurves prim (None if it is empty)."""
    constants: dict[str, Any] = {}
    curves = UsdGeom.BasisCurves(p)
    pts = curves.GetPointsAttr().Get(code)
    counts = curves.GetCurveVertexCountsAttr().Get(code)
    if pts is None or counts is None or len(counts) == 0:
        return None
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    counts = np.asarray(counts, dtype=np.int64)
    if int(counts.sum()) != pts.shape[0] or (counts < 1).any():
        raise GroomFileError(f"prim {p.GetPath()}: curveVertexCounts add up to {int(counts.sum())} "
                             f"but it has {pts.shape[0]} points")
    if not np.isfinite(pts).all():
        bad = int(np.flatnonzero(~np.isfinite(pts).all(axis=1))[0])
        raise GroomFileError(f"prim {p.GetPath()}: point {bad} is not finite ({pts[bad].tolist()})")
    matrix = np.asarray(cache.GetLocalToWorldTransform(p), dtype=np.float64)
    if not np.isfinite(matrix).all():
        raise GroomFileError(f"prim {p.GetPath()}: its local-to-world transform is not finite")
    with np.errstate(over="raise", invalid="raise"):
        try:
            world = pts @ matrix[:3, :3] + matrix[3, :3]
        except FloatingPointError:
            world = None
    if world is None or np.abs(world).max() > np.finfo(np.float32).max:
        raise GroomFileError(f"prim {p.GetPath()}: its points overflow float32 once transformed to world space")
    pa: dict[str, np.ndarray] = {}
    ca: dict[str, np.ndarray] = {}
    widths = curves.GetWidthsAttr().Get(code)
    if widths is not None and len(widths) == pts.shape[0]:
        pa["width"] = np.asarray(widths, dtype=np.float32)
    for pv in UsdGeom.PrimvarsAPI(p).GetPrimvars():
        name = pv.GetPrimvarName()
        value = pv.ComputeFlattened(code)
        if value is None:
            continue
        array = np.asarray(value)
        if array.dtype == object:
            array = np.asarray([str(v) for v in value])
        interp = pv.GetInterpolation()
        if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(array) == pts.shape[0]:
            pa[name] = array
        elif interp == UsdGeom.Tokens.uniform and len(array) == counts.size:
            ca[name] = array
        elif interp == UsdGeom.Tokens.constant:
            constants[name] = array.tolist() if array.ndim else array.item()
    return world, counts, pa, ca, constants


def read_usd(path: str, *, prim: str | None = None, time: float | None = None) -> Groom:
    """Read every ``BasisCurves`` prim of a USD file (or the one at ``prim``) as one groom.

    A guides prim that :func:`write_usd` made (marked with the customData
    ``warp_clumps:role = "guides"``) is skipped unless ``prim`` names it, so an
    output reads back as the groom it was made from, with the result's
    primvars (``clumpid``, ``guideid``, ``guide``, ``guide_curve_index``,
    ``displayColor``) as curve attributes. Points are taken in world space (each prim's local-to-world transform
    applied) at ``time`` (default: the default time code). Vertex and varying
    primvars become point attributes, uniform primvars curve attributes
    (kept where every prim has them with the same shape); ``widths`` becomes
    ``width``. Cubic curves are read as their control points. The groom's
    metadata remembers the source file, the up axis, metersPerUnit and which
    curves came from which prim, so :func:`write_usd` writes results back onto
    the same prims.

    Raises:
        GroomFileError: The file does not open, holds no curves, or a prim's
            counts do not match its points.
    """
    Gf, Sdf, Usd, UsdGeom, Vt = _pxr()
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:  # pxr raises Tf.ErrorException
        raise GroomFileError(f"{path}: not a readable USD file: {str(exc).strip().splitlines()[-1] if str(exc).strip() else exc}") from None
    if stage is None:
        raise GroomFileError(f"{path}: not a readable USD file")
    code = Usd.TimeCode.Default() if time is None else Usd.TimeCode(float(time))
    if prim is not None:
        found = stage.GetPrimAtPath(prim)
        if not found or not found.IsA(UsdGeom.BasisCurves):
            raise GroomFileError(f"{path}: no BasisCurves prim at {prim}")
        prims = [found]
    else:
        curve_prims = [p for p in stage.Traverse() if p.IsA(UsdGeom.BasisCurves)]
        prims = [p for p in curve_prims if p.GetCustomDataByKey(GUIDES_ROLE_KEY) != "guides"]
        if curve_prims and not prims:
            names = ", ".join(str(p.GetPath()) for p in curve_prims)
            raise GroomFileError(f"{path}: its only BasisCurves prims are guides written by warp-clumps "
                                 f"({names}); name one with prim= to read it")
    if not prims:
        raise GroomFileError(f"{path}: the stage has no BasisCurves prim")
    cache = UsdGeom.XformCache(code)
    all_points, all_counts, sources = [], [], []
    point_attrs: list[dict[str, np.ndarray]] = []
    curve_attrs: list[dict[str, np.ndarray]] = []
    constants: dict[str, Any] = {}
    curve_start = point_start = 0
    for p in prims:
        try:
            prim_data = _read_prim(UsdGeom, cache, code, p)
        except GroomFileError as exc:
            raise GroomFileError(f"{path}: {exc}") from None
        except Exception as exc:  # a prim whose attributes have unexpected types or shapes
            raise GroomFileError(f"{path}: prim {p.GetPath()}: unreadable curves: {exc}") from None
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
        raise GroomFileError(f"{path}: the stage's BasisCurves prims hold no curves")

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
    try:
        return Groom(np.concatenate(all_points).astype(np.float32), np.concatenate(all_counts),
                     merged(point_attrs), merged(curve_attrs), metadata)
    except GroomFileError:
        raise
    except GroomError as exc:
        raise GroomFileError(f"{path}: {exc}") from None


def _vt_array(values: np.ndarray):
    _, Sdf, _, _, Vt = _pxr()
    values = np.asarray(values)
    if values.dtype.kind in "U":
        return Sdf.ValueTypeNames.StringArray, Vt.StringArray([str(v) for v in values])
    if values.dtype.kind == "b":
        return Sdf.ValueTypeNames.BoolArray, Vt.BoolArray.FromNumpy(values)
    if values.dtype.kind in "iu":
        if values.ndim == 1:
            return Sdf.ValueTypeNames.IntArray, Vt.IntArray.FromNumpy(values.astype(np.int32))
        values = values.astype(np.float32)
    values = values.astype(np.float32)
    if values.ndim == 1:
        return Sdf.ValueTypeNames.FloatArray, Vt.FloatArray.FromNumpy(values)
    width = int(np.prod(values.shape[1:]))
    flat = values.reshape(values.shape[0], width)
    if width == 2:
        return Sdf.ValueTypeNames.Float2Array, Vt.Vec2fArray.FromNumpy(flat)
    if width == 3:
        return Sdf.ValueTypeNames.Float3Array, Vt.Vec3fArray.FromNumpy(flat)
    if width == 4:
        return Sdf.ValueTypeNames.Float4Array, Vt.Vec4fArray.FromNumpy(flat)
    return None, None  # no USD array type for this shape: the attribute is not written


def _set_primvar(curves, name: str, values: np.ndarray, interpolation: str) -> None:
    _, _, _, UsdGeom, _ = _pxr()
    type_name, value = _vt_array(values)
    if type_name is None:
        return
    if name == "displayColor":
        type_name = _pxr()[1].ValueTypeNames.Color3fArray
    pv = UsdGeom.PrimvarsAPI(curves.GetPrim()).CreatePrimvar(name, type_name, interpolation)
    pv.Set(value)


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
            _set_primvar(curves, name, values, UsdGeom.Tokens.uniform)
    return curves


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
    curve prims; a default prim (the curves' root prim), ``upAxis`` and
    ``metersPerUnit`` are added where the source lacks them. Otherwise a new
    stage is made, with all three. The file is written beside the target and renamed over it,
    so a failure leaves no partial file and the input is never touched.

    Raises:
        GroomError: The result does not belong to the groom.
        GroomFileError: The output cannot be written.
    """
    Gf, Sdf, Usd, UsdGeom, Vt = _pxr()
    path = os.fspath(path)
    if result.clumpid.shape[0] != groom.curve_count:
        raise GroomError(f"the result has {result.clumpid.shape[0]} clump ids but the groom has "
                         f"{groom.curve_count} curves: it belongs to another groom")
    directory, base = os.path.split(os.path.abspath(path))
    stem, ext = os.path.splitext(base)
    if ext.lower() not in (".usd", ".usda", ".usdc"):
        raise GroomFileError(f"{path}: a USD output must end in .usd, .usda or .usdc")
    if not os.path.isdir(directory):
        raise GroomFileError(f"{path}: the folder {directory} does not exist")
    temp = os.path.join(directory, f".{stem}.{os.getpid()}.partial{ext}")
    meta = groom.metadata
    try:
        if meta.get("source_format") == "usd" and os.path.exists(meta.get("source", "")):
            source = Usd.Stage.Open(meta["source"])
            source.Flatten().Export(temp)
            stage = Usd.Stage.Open(temp)
            for info in meta["prims"]:
                curves = UsdGeom.BasisCurves(stage.GetPrimAtPath(info["path"]))
                _result_primvars(curves, result, info["curve_start"], info["curve_start"] + info["curve_count"])
            default = stage.GetDefaultPrim()
            if not default:  # a stage without a default prim fails validation: name the curves' root prim
                default = stage.GetPrimAtPath(Sdf.Path(meta["prims"][0]["path"]).GetPrefixes()[0])
                stage.SetDefaultPrim(default)
            # the guides go under the default prim, unless it is itself a gprim (gprims do not nest)
            parent = "" if default.IsA(UsdGeom.Gprim) else str(default.GetPath())
        else:
            stage = Usd.Stage.CreateNew(temp)
            UsdGeom.SetStageUpAxis(stage, meta.get("up_axis", "Y"))
            UsdGeom.SetStageMetersPerUnit(stage, float(meta.get("meters_per_unit", 0.01)))
            root = UsdGeom.Xform.Define(stage, "/groom")
            stage.SetDefaultPrim(root.GetPrim())
            curves = _define_curves(stage, "/groom/curves", groom)
            _result_primvars(curves, result, 0, groom.curve_count)
            parent = "/groom"
        if not stage.HasAuthoredMetadata("upAxis"):
            UsdGeom.SetStageUpAxis(stage, meta.get("up_axis", "Y"))
        if not stage.HasAuthoredMetadata("metersPerUnit"):
            UsdGeom.SetStageMetersPerUnit(stage, float(meta.get("meters_per_unit", 0.01)))
        guides_path = f"{parent}/guides"
        n = 1
        while stage.GetPrimAtPath(guides_path):
            guides_path = f"{parent}/guides{n}"
            n += 1
        # guides are in world space, as the groom was read; their parent may carry a transform
        world_to_local = None
        if parent:
            matrix = UsdGeom.XformCache().GetLocalToWorldTransform(stage.GetPrimAtPath(parent))
            world_to_local = np.asarray(matrix.GetInverse(), dtype=np.float64)
        guide_prim = _define_curves(stage, guides_path, result.guides, world_to_local, skip=_INPUT_CURVE_RESULTS)
        _set_primvar(guide_prim, "displayColor", result.clump_color, UsdGeom.Tokens.uniform)
        guide_prim.GetPrim().SetCustomDataByKey(GUIDES_ROLE_KEY, "guides")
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
