"""Readers for strand files: cyHair .hair, USC-HairSalon .data, CT2Hair .bin, TressFX .tfx, PLY."""

from __future__ import annotations

import struct

import numpy as np

from ..errors import GroomFileError
from ..groom import Groom
from .reader import ByteReader

__all__ = ["read_hair", "read_data", "read_ct2hair_bin", "read_tfx", "read_ply"]


def _counted_strands(r: ByteReader, floats_per_vertex: int) -> Groom:
    """``int32 strand count``, then per strand ``int32 n`` and ``n * floats_per_vertex`` float32.

    The layout interleaves counts and data, so the counts are walked first (integers only, each
    checked against the bytes left), then every vertex is gathered in one numpy operation.
    """
    data = r.data
    strands = r.scalar("<i4", "strand count")
    if strands < 0:
        raise r.fail(f"strand count {strands} is negative", 0)
    # every strand needs at least its 4-byte count: a larger claimed count cannot fit
    if strands * 4 > r.remaining:
        raise r.fail(f"strand count {strands} cannot fit in the {r.remaining} bytes that follow", 0)
    stride = 4 * floats_per_vertex
    counts = np.empty(strands, dtype=np.int64)
    starts = np.empty(strands, dtype=np.int64)
    unpack = struct.Struct("<i").unpack_from
    position = r.offset
    size = len(data)
    for s in range(strands):  # integers only: the layout interleaves counts and vertex data
        if position + 4 > size:
            raise r.fail(f"vertex count of strand {s} needs 4 bytes but only {size - position} remain", position)
        n = unpack(data, position)[0]
        if n < 0:
            raise r.fail(f"strand {s} has a negative vertex count {n}", position)
        if n * stride > size - position - 4:
            raise r.fail(f"strand {s} ({n} vertices) needs {n * stride} bytes but only {size - position - 4} remain",
                         position)
        counts[s] = n
        starts[s] = position + 4
        position += 4 + n * stride
    r.offset = position
    r.expect_end()
    keep = counts > 0
    if not keep.any():
        raise GroomFileError(f"{r.name}: no strand has a vertex")
    words = np.frombuffer(data, dtype="<f4", count=(size - 4) // 4, offset=4)
    per_strand = counts * floats_per_vertex
    first_word = (starts - 4) // 4
    word_index = np.repeat(first_word - np.concatenate([[0], np.cumsum(per_strand)[:-1]]), per_strand) \
        + np.arange(int(per_strand.sum()))
    points = words[word_index].reshape(-1, floats_per_vertex)[:, :3]
    # strands with no vertex carry nothing; single-vertex strands (a root with no hair) are kept
    return Groom(np.ascontiguousarray(points), counts[keep])


def read_data(data: bytes, name: str) -> Groom:
    """USC-HairSalon ``.data``: int32 strand count, then per strand int32 n and n float32 xyz.

    Strands with zero vertices are dropped; single-vertex strands are kept as
    one-point curves (they cluster on their own and are documented as such).
    """
    return _counted_strands(ByteReader(data, name), 3)


def read_ct2hair_bin(data: bytes, name: str) -> Groom:
    """CT2Hair ``.bin``: the ``.data`` layout with 7 float32 per vertex (xyz and 4 more, dropped)."""
    return _counted_strands(ByteReader(data, name), 7)


def read_hair(data: bytes, name: str) -> Groom:
    """Cem Yuksel's cyHair ``.hair`` (128-byte header; optional segments, points, thickness,
    transparency and colour arrays). Thickness becomes the point attribute ``width``, colour
    ``Cd`` and transparency ``opacity`` (1 - transparency)."""
    r = ByteReader(data, name)
    r.require(128, "the 128-byte header")
    magic = data[:4]
    if magic != b"HAIR":
        raise r.fail(f"expected magic 'HAIR', found {magic!r}", 0)
    r.offset = 4
    strands = r.scalar("<u4", "strand count")
    point_count = r.scalar("<u4", "point count")
    flags = r.scalar("<u4", "flags")
    default_segments = r.scalar("<u4", "default segment count")
    default_thickness = r.scalar("<f4", "default thickness")
    default_transparency = r.scalar("<f4", "default transparency")
    default_color = r.array("<f4", 3, "default colour")
    r.offset = 128
    if not flags & 2:
        raise r.fail("flags say the file has no points array (bit 2 unset)", 12)
    if strands == 0:
        raise r.fail("strand count is 0", 4)
    per_point = 12 + 4 * bool(flags & 4) + 4 * bool(flags & 8) + 12 * bool(flags & 16)
    needed = 2 * strands * bool(flags & 1) + point_count * per_point
    if needed != r.remaining:
        raise r.fail(f"header counts ({strands} strands, {point_count} points, flags {flags}) need {needed} bytes "
                     f"after the header; the file has {r.remaining}", 4)
    if flags & 1:
        counts = r.array("<u2", strands, "segments array").astype(np.int64) + 1
    else:
        counts = np.full(strands, default_segments + 1, dtype=np.int64)
    if int(counts.sum()) != point_count:
        raise r.fail(f"strand point counts add up to {int(counts.sum())}, the header says {point_count} points", 8)
    points = r.array("<f4", point_count * 3, "points array").reshape(point_count, 3)
    attributes = {}
    attributes["width"] = r.array("<f4", point_count, "thickness array") if flags & 4 else np.full(point_count, default_thickness, np.float32)
    opacity = 1.0 - (r.array("<f4", point_count, "transparency array") if flags & 8 else np.full(point_count, default_transparency, np.float32))
    attributes["opacity"] = opacity.astype(np.float32)
    attributes["Cd"] = r.array("<f4", point_count * 3, "colour array").reshape(point_count, 3) if flags & 16 else np.tile(default_color, (point_count, 1))
    r.expect_end()
    return Groom(points, counts, attributes)


def read_tfx(data: bytes, name: str) -> Groom:
    """AMD TressFX ``.tfx``, version 3 (296-byte header, float3 vertices) or 4 (160-byte header,
    float4 vertices whose w, the inverse mass, becomes the point attribute ``invmass``)."""
    r = ByteReader(data, name)
    r.require(16, "the TressFX header")
    version = r.scalar("<f4", "version")
    strands = r.scalar("<u4", "strand count")
    per_strand = r.scalar("<u4", "vertices per strand")
    if version == 4.0:
        header, stride = 160, 4
        r.require(160 - r.offset, "the 160-byte version-4 header")
        vertex_offset = r.scalar("<u4", "vertex offset (byte 12)")
    elif version == 3.0:
        header, stride = 296, 3
        r.require(296 - r.offset, "the 296-byte version-3 header")
        r.offset = 144
        vertex_offset = r.scalar("<u4", "vertex offset (byte 144)") or header
    else:
        raise r.fail(f"expected TressFX version 3.0 or 4.0, found {version!r}", 0)
    if strands == 0 or per_strand == 0:
        raise r.fail(f"{strands} strands of {per_strand} vertices: the file holds no curve", 4)
    if vertex_offset < header:
        raise r.fail(f"vertex offset {vertex_offset} lies inside the {header}-byte header", 12 if version == 4.0 else 144)
    r.seek(vertex_offset, "the vertex offset")
    needed = strands * per_strand * stride * 4
    if needed > r.remaining:
        raise r.fail(f"{strands} strands x {per_strand} vertices need {needed} bytes; {r.remaining} remain", 4)
    vertices = r.array("<f4", strands * per_strand * stride, "vertices").reshape(-1, stride)
    r.expect_end()
    attributes = {"invmass": vertices[:, 3].copy()} if stride == 4 else {}
    return Groom(vertices[:, :3], np.full(strands, per_strand, np.int64), attributes)


_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def read_ply(data: bytes, name: str) -> Groom:
    """PLY strands as hairutil writes them: a ``vertex`` element with x, y, z (and optional
    red, green, blue, kept as ``Cd``) and a ``strand`` element with ``nsegs`` per strand. ASCII
    and binary, either endianness; list properties are refused."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise GroomFileError(f"{name}: byte 0: expected a PLY header ('ply' ... 'end_header')")
    body_start = data.find(b"\n", end) + 1
    lines = data[:end].decode("ascii", errors="replace").splitlines()
    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for line in lines[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            if any(el == words[1] for el, _, _ in elements):
                raise GroomFileError(f"{name}: PLY header line {line!r}: element '{words[1]}' is declared twice")
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements and len(words) == 3 and words[1] in _PLY_TYPES:
            if any(p == words[2] for p, _ in elements[-1][2]):
                raise GroomFileError(f"{name}: PLY header line {line!r}: property '{words[2]}' of element "
                                     f"'{elements[-1][0]}' is declared twice")
            elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
        else:
            raise GroomFileError(f"{name}: unsupported PLY header line {line!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise GroomFileError(f"{name}: unsupported PLY format {fmt!r}")
    tables: dict[str, np.ndarray] = {}
    if fmt == "ascii":
        tokens = data[body_start:].split()
        at = 0
        for el, count, props in elements:
            need = count * len(props)
            if at + need > len(tokens):
                raise GroomFileError(f"{name}: element '{el}' needs {need} values; {len(tokens) - at} remain")
            try:
                values = np.array(tokens[at:at + need], dtype=np.float64).reshape(count, len(props))
            except ValueError:
                raise GroomFileError(f"{name}: element '{el}' holds a value that is not a number") from None
            tables[el] = np.rec.fromarrays(values.T, names=[p for p, _ in props]) if props else None
            at += need
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        r = ByteReader(data, name)
        r.offset = body_start
        for el, count, props in elements:
            dtype = np.dtype([(p, order + t) for p, t in props])
            r.require(count * dtype.itemsize, f"element '{el}' ({count} x {dtype.itemsize} bytes)")
            tables[el] = np.frombuffer(data, dtype=dtype, count=count, offset=r.offset).copy()
            r.offset += count * dtype.itemsize
        r.expect_end()
    vertex, strand = tables.get("vertex"), tables.get("strand")
    if vertex is None or strand is None or not {"x", "y", "z"} <= set(vertex.dtype.names) or "nsegs" not in strand.dtype.names:
        raise GroomFileError(f"{name}: expected a 'vertex' element with x, y, z and a 'strand' element with nsegs")
    points = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float32)
    counts = strand["nsegs"].astype(np.int64) + 1
    if int(counts.sum()) != points.shape[0]:
        raise GroomFileError(f"{name}: strand nsegs add up to {int(counts.sum())} points; the file has {points.shape[0]}")
    attributes = {}
    if {"red", "green", "blue"} <= set(vertex.dtype.names):
        attributes["Cd"] = (np.stack([vertex["red"], vertex["green"], vertex["blue"]], axis=1) / 255.0).astype(np.float32)
    return Groom(points, counts, attributes)
