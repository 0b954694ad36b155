"""Reading grooms from files and writing results."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ..errors import GroomError, GroomFileError
from ..groom import Groom
from . import strands
from .usd import check_result, read_usd, refuse_source, write_usd

__all__ = ["read_groom", "write_usd", "write_npz", "READERS"]

# largest file the binary readers load into memory at once
_MAX_FILE_BYTES = 8 << 30
# an .npz's arrays may hold at most this many bytes per byte of file, plus _NPZ_SLACK_BYTES:
# floats hardly compress, so a larger claim is a zip bomb or a corrupt header
NPZ_BYTES_PER_FILE_BYTE = 64
_NPZ_SLACK_BYTES = 256 << 20

READERS = {
    ".hair": strands.read_hair,
    ".data": strands.read_data,
    ".bin": strands.read_ct2hair_bin,
    ".tfx": strands.read_tfx,
    ".ply": strands.read_ply,
}


def _check_npz_directory(path: str) -> None:
    """Refuse an .npz whose arrays, by its zip directory and by each array's own header, hold more
    than the file can honestly describe, before anything is inflated or allocated."""
    import zipfile

    size = os.path.getsize(path)
    limit = NPZ_BYTES_PER_FILE_BYTE * size + _NPZ_SLACK_BYTES
    try:
        with zipfile.ZipFile(path) as archive:
            entries = archive.infolist()
            declared = sum(entry.file_size for entry in entries)
            if declared > limit:
                raise GroomFileError(f"{path}: its zip directory declares {declared} bytes of arrays in a {size}-byte "
                                     f"file; at most {limit} are read")
            for entry in entries:
                if not entry.filename.endswith(".npy"):
                    continue
                with archive.open(entry) as member:
                    try:
                        version = np.lib.format.read_magic(member)
                        header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                                  else np.lib.format.read_array_header_2_0)
                        shape, _, dtype = header(member)
                    except Exception as exc:  # noqa: BLE001 - numpy's header parser raises several types
                        raise GroomFileError(f"{path}: array {entry.filename!r} has a bad .npy header: "
                                             f"{_first_line(exc)}") from None
                need = int(np.prod(shape, dtype=object)) * dtype.itemsize
                if need > entry.file_size:
                    raise GroomFileError(f"{path}: array {entry.filename!r} claims shape {shape} of {dtype} "
                                         f"({need} bytes) but its entry holds {entry.file_size} bytes")
    except GroomFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - zipfile and numpy raise many types for a bad archive
        raise GroomFileError(f"{path}: not a readable .npz groom: {_first_line(exc)}") from None


def _first_line(exc: Exception) -> str:
    """An exception's message as one line (numpy's run to several, with advice that is not ours)."""
    lines = str(exc).strip().splitlines()
    return lines[0].strip() if lines else type(exc).__name__


def _read_npz(path: str) -> Groom:
    _check_npz_directory(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            if "points" not in data or "curve_vertex_counts" not in data:
                raise GroomFileError(f"{path}: expected arrays 'points' and 'curve_vertex_counts'; "
                                     f"found {sorted(data.files)}")
            point_attrs = {k[len("point:"):]: data[k] for k in data.files if k.startswith("point:")}
            curve_attrs = {k[len("curve:"):]: data[k] for k in data.files if k.startswith("curve:")}
            return Groom(data["points"], data["curve_vertex_counts"], point_attrs, curve_attrs,
                         {"source": path, "source_format": "npz"})
    except GroomFileError:
        raise
    except GroomError as exc:  # the file parsed but holds impossible curves
        raise GroomFileError(f"{path}: {exc}") from None
    except Exception as exc:
        raise GroomFileError(f"{path}: not a readable .npz groom: {_first_line(exc)}") from None


def read_groom(path: str | os.PathLike, *, prim: str | None = None, time: float | None = None) -> Groom:
    """Read a groom from a file, by its extension.

    Formats: USD (``.usd``, ``.usda``, ``.usdc``, and ``.usdz`` packages to read; ``prim`` and
    ``time`` apply), cyHair ``.hair``, USC-HairSalon ``.data``, CT2Hair ``.bin``,
    TressFX ``.tfx``, hairutil's PLY strands ``.ply``, and ``.npz`` in the
    library's own layout (``points``, ``curve_vertex_counts``,
    ``point:NAME``, ``curve:NAME``).

    Raises:
        GroomFileError: Unknown extension, missing file, or a file that does
            not match its format (the message names the byte offset or field).
    """
    path = os.fspath(path)
    ext = Path(path).suffix.lower()
    if os.path.isdir(path):
        raise GroomFileError(f"{path}: is a folder, not a groom file")
    if not os.path.isfile(path):
        raise GroomFileError(f"{path}: no such file")
    if time is not None:
        try:
            finite = math.isfinite(float(time))
        except (TypeError, ValueError):
            finite = False
        if not finite:
            raise GroomFileError(f"{path}: time {time!r} is not a finite time code")
    if ext in (".usd", ".usda", ".usdc", ".usdz"):
        return read_usd(path, prim=prim, time=time)
    if ext == ".npz":
        return _read_npz(path)
    if ext not in READERS:
        raise GroomFileError(f"{path}: unknown groom format '{ext}'; expected one of "
                             f".usd .usda .usdc .usdz .npz {' '.join(READERS)}")
    size = os.path.getsize(path)
    if size > _MAX_FILE_BYTES:
        raise GroomFileError(f"{path}: {size} bytes is larger than the {_MAX_FILE_BYTES}-byte limit")
    with open(path, "rb") as f:
        data = f.read()
    try:
        groom = READERS[ext](data, path)
    except GroomFileError:
        raise
    except GroomError as exc:  # the file parsed but holds impossible curves (NaN points, bad counts)
        raise GroomFileError(f"{path}: {exc}") from None
    groom.metadata.update({"source": path, "source_format": ext[1:]})
    return groom


def write_npz(path: str | os.PathLike, groom: Groom, result=None) -> None:
    """Write a groom (and a result's clump ids, guide ids, colours and guides) as ``.npz``, atomically.

    The groom in the layout :func:`read_groom` reads (``points``, ``curve_vertex_counts``,
    ``point:NAME``, ``curve:NAME``); with a result, the curve arrays ``clumpid``, ``guideid``,
    ``guide``, ``guide_curve_index`` and the clump colour ``displayColor`` (USD's name, so a
    groom's own vertex colour ``Cd`` keeps its name), and the guides in the same layout under
    ``guides:`` (``guides:points``, ``guides:curve_vertex_counts``, ``guides:point:clumpwidth``,
    ``guides:curve:clumpradius``, ``guides:curve:displayColor``, ...). Reading the file back gives
    the groom.
    """
    path = os.fspath(path)
    if result is not None:
        result = check_result(groom, result)
    elif not isinstance(groom, Groom):
        raise GroomError(f"expected a warp_clumps.Groom to write, got {type(groom).__name__}")
    refuse_source(path, groom)
    if not path.lower().endswith(".npz"):
        raise GroomFileError(f"{path}: an .npz output must end in .npz")
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise GroomFileError(f"{path}: the folder {directory} does not exist")
    arrays = {"points": groom.points, "curve_vertex_counts": groom.curve_vertex_counts}
    arrays.update({f"point:{k}": v for k, v in groom.point_attributes.items()})
    arrays.update({f"curve:{k}": v for k, v in groom.curve_attributes.items()})
    if result is not None:
        arrays["curve:clumpid"] = result.clumpid
        arrays["curve:guideid"] = result.guideid
        arrays["curve:guide"] = result.is_guide.astype(np.int32)
        arrays["curve:guide_curve_index"] = result.clumpid
        arrays["curve:displayColor"] = result.clump_color[result.clumpid]
        # the guides, one curve per clump in clump order, in the same layout under "guides:"
        guides = result.guides
        arrays["guides:points"] = guides.points
        arrays["guides:curve_vertex_counts"] = guides.curve_vertex_counts
        arrays.update({f"guides:point:{k}": v for k, v in guides.point_attributes.items()})
        arrays.update({f"guides:curve:{k}": v for k, v in guides.curve_attributes.items()})
        arrays["guides:curve:displayColor"] = result.clump_color
    for name in arrays:
        try:
            name.encode("utf-8")
        except UnicodeEncodeError:
            raise GroomError(f"{path}: attribute name {name.split(':', 1)[-1]!r} is not valid UTF-8; an .npz "
                             f"member name must be") from None
    temp = f"{path}.{os.getpid()}.partial.npz"
    try:
        np.savez_compressed(temp, **arrays)
        os.replace(temp, path)
    except OSError as exc:
        raise GroomFileError(f"{path}: could not write: {exc}") from None
    finally:
        if os.path.exists(temp):
            os.remove(temp)
