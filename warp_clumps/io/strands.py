"""Readers for strand files: cyHair .hair, USC-HairSalon .data, CT2Hair .bin, TressFX .tfx, PLY."""

from __future__ import annotations

import io
import itertools
import logging
import struct
from typing import Any

import numpy as np

from ..errors import GroomFileError
from ..groom import Groom
from .reader import ByteReader

__all__ = ["read_ct2hair_bin", "read_data", "read_hair", "read_ply", "read_tfx", "read_tfx_ascii"]

_log = logging.getLogger(__name__)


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
        # every strand has the default count: check what it adds up to before making the array
        if strands * (default_segments + 1) != point_count:
            raise r.fail(f"{strands} strands of the default {default_segments} segments make "
                         f"{strands * (default_segments + 1)} points, the header says {point_count} points", 4)
        counts = np.full(strands, default_segments + 1, dtype=np.int64)
    if int(counts.sum()) != point_count:
        raise r.fail(f"strand point counts add up to {int(counts.sum())}, the header says {point_count} points", 8)
    points = r.array("<f4", point_count * 3, "points array").reshape(point_count, 3)
    attributes = {}
    attributes["width"] = (r.array("<f4", point_count, "thickness array") if flags & 4
                           else np.full(point_count, default_thickness, np.float32))
    opacity = 1.0 - (r.array("<f4", point_count, "transparency array") if flags & 8
                     else np.full(point_count, default_transparency, np.float32))
    attributes["opacity"] = opacity.astype(np.float32)
    attributes["Cd"] = (r.array("<f4", point_count * 3, "colour array").reshape(point_count, 3) if flags & 16
                        else np.tile(default_color, (point_count, 1)))
    r.expect_end()
    return Groom(points, counts, attributes)


# version-4 blocks besides the vertices: (header byte of the offset, name, float32 per element,
# one element per vertex (else per strand), attribute kind, attribute name)
_TFX4_BLOCKS = (
    (16, "strand UV", 2, False, "curve", "root_uv"),
    (20, "vertex UV", 2, True, "point", "uv"),
    (24, "strand thickness", 1, False, "curve", "thickness"),
    (28, "vertex colour", 4, True, "point", "Cd"),
)


def read_tfx(data: bytes, name: str) -> Groom:
    """AMD TressFX ``.tfx``: binary version 3 or 4, or the ASCII format of TressFX 2.0.

    Version 3 has a 296-byte header and float3 vertices. Version 4 has a 160-byte header
    and float4 vertices whose w, the inverse mass, becomes the point attribute ``invmass``;
    the header may name further blocks (offsets at bytes 16 to 28, 0 when absent): strand UV
    (curve attribute ``root_uv``), vertex UV (point ``uv``), strand thickness (curve
    ``thickness``) and vertex colour (point ``Cd``, its alpha ``opacity``). Every block must
    lie inside the file, past the header, overlapping no other; bytes after the last block are
    refused. A file whose first word is ``version`` or ``numStrands`` is read as ASCII
    (:func:`read_tfx_ascii`).
    """
    head = data[:64].lstrip()
    if head.startswith((b"version", b"numStrands")):
        return read_tfx_ascii(data, name)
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
        raise r.fail(f"expected TressFX version 3.0 or 4.0 (or an ASCII file starting 'version'), found {version!r}", 0)
    if strands == 0 or per_strand == 0:
        raise r.fail(f"{strands} strands of {per_strand} vertices: the file holds no curve", 4)
    if vertex_offset < header:
        raise r.fail(f"vertex offset {vertex_offset} lies inside the {header}-byte header",
                     12 if version == 4.0 else 144)
    r.seek(vertex_offset, "the vertex offset")
    needed = strands * per_strand * stride * 4
    if needed > r.remaining:
        raise r.fail(f"{strands} strands x {per_strand} vertices need {needed} bytes; {r.remaining} remain", 4)
    vertices = r.array("<f4", strands * per_strand * stride, "vertices").reshape(-1, stride)
    point_attributes: dict[str, np.ndarray] = {}
    curve_attributes: dict[str, np.ndarray] = {}
    if stride == 4:
        point_attributes["invmass"] = vertices[:, 3].copy()
        blocks = [(vertex_offset, vertex_offset + needed, "vertices", 12)]
        wanted = []
        for at, what, width, per_vertex, kind, attribute in _TFX4_BLOCKS:
            offset = int(np.frombuffer(data, "<u4", 1, at)[0])
            if offset == 0:
                continue
            count = strands * per_strand if per_vertex else strands
            size = count * width * 4
            if offset < header:
                raise r.fail(f"{what} offset {offset} lies inside the {header}-byte header", at)
            if offset + size > len(data):
                raise r.fail(f"{what} block ({count} x {width} float32, {size} bytes at byte {offset}) runs past "
                             f"the end of the file ({len(data)} bytes)", at)
            blocks.append((offset, offset + size, what, at))
            wanted.append((offset, count, width, kind, attribute))
        blocks.sort()
        for (start_a, end_a, what_a, _), (start_b, _, what_b, at_b) in itertools.pairwise(blocks):
            if start_b < end_a:
                raise r.fail(f"the {what_b} block at byte {start_b} overlaps the {what_a} block "
                             f"(bytes {start_a} to {end_a})", at_b)
        last_end = blocks[-1][1]
        if last_end < len(data):
            raise r.fail(f"{len(data) - last_end} trailing bytes after the last block the header names "
                         f"({blocks[-1][2]}, ending at byte {last_end})", last_end)
        for offset, count, width, kind, attribute in wanted:
            values = np.frombuffer(data, "<f4", count * width, offset).reshape(count, width) if width > 1 \
                else np.frombuffer(data, "<f4", count, offset).copy()
            target = point_attributes if kind == "point" else curve_attributes
            if attribute == "Cd":
                target["Cd"] = values[:, :3].copy()
                target["opacity"] = values[:, 3].copy()
            else:
                target[attribute] = values.copy()
    else:
        r.expect_end()
    return Groom(vertices[:, :3], np.full(strands, per_strand, np.int64), point_attributes, curve_attributes)


# header keys of the ASCII format whose values are read; others (bothEndsImmovable,
# maxNumVerticesInStrand, numFollowHairsPerGuideHair, maxRadiusAroundGuideHair) are kept as metadata
_TFX_ASCII_VALUES = {"version": 1, "scale": 1, "rotation": 3, "translation": 3}


def _ascii_numbers(words: list[str], count: int, line: int, name: str, what: str) -> list[float]:
    try:
        values = [float(w) for w in words[:count]]
    except ValueError:
        values = []
    if len(values) != count or not np.isfinite(values).all():
        raise GroomFileError(f"{name}: line {line}: {what} needs {count} finite number(s), found {' '.join(words)!r}")
    return values


def _roll_pitch_yaw(pitch: float, yaw: float, roll: float) -> np.ndarray:
    """The rotation TressFX 2.0 applies (DirectX's RotationRollPitchYaw: roll about z, then
    pitch about x, then yaw about y), as a matrix acting on column vectors."""
    cx, sx, cy, sy, cz, sz = np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw), np.cos(roll), np.sin(roll)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return ry @ rx @ rz


def _ascii_vertices(lines: list[str], starts: np.ndarray, counts: np.ndarray, name: str) -> np.ndarray:
    """float64 ``[sum(counts), 3]`` from the vertex lines of every strand; NaN rows for the lines
    to drop (blank, or a non-finite value, which MSVC spells 1.#INF, -1.#IND, 1.#QNAN)."""
    total = int(counts.sum())
    chunks = [lines[start:start + n] for start, n in zip(starts.tolist(), counts.tolist())]
    joined = "\n".join(itertools.chain.from_iterable(chunks)).replace(",", " ")
    try:  # one C pass over every vertex line; a file with a line to drop or refuse takes the path below
        points = np.loadtxt(io.StringIO(joined), dtype=np.float64, ndmin=2, comments=None)
        if points.shape == (total, 3):
            return points
    except ValueError:
        pass
    line_index = np.repeat(starts - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts) + np.arange(total)
    points = np.full((total, 3), np.nan)
    for k, j in enumerate(line_index.tolist()):
        words = lines[j].replace(",", " ").split()
        if not words:
            continue
        try:
            values = [float(word) for word in words]
        except ValueError:
            values = None
        if values is not None and len(values) == 3:
            points[k] = values
        elif not any("#" in word for word in words):
            raise GroomFileError(f"{name}: line {j + 1}: expected three numbers x y z, found {lines[j].strip()[:40]!r}")
    return points


def read_tfx_ascii(data: bytes, name: str) -> Groom:
    """The ASCII ``.tfx`` of TressFX 2.0 (as TressFXUnity's sample heads and the AMD 2.0 SDK).

    Header lines ``version 2.0``, ``scale s``, ``rotation x y z`` (radians),
    ``translation x y z`` and others, then ``numStrands N``, an optional
    ``is sorted 1`` line, then per strand a line ``strand i numVerts M texcoord u v`` and M
    lines ``x y z`` (commas between the numbers are allowed). Points are scaled, rotated
    (roll about z, then pitch about x, then yaw about y, as the SDK does) and translated by
    the header's values; the strand texcoord becomes the curve attribute ``root_uv``. A
    vertex line that is blank or holds a non-finite value (the SDK's exporter wrote
    ``-1.#INF``) is dropped, as the SDK's loader drops it, with a logged warning; a strand
    left with no vertex is dropped. Strands may have different vertex counts. Strands are read
    in the order of the file; a strand line numbered out of sequence is named in a logged
    warning (the SDK's loader does not read the numbers).

    Raises:
        GroomFileError: Naming the line at fault: a missing or impossible ``numStrands``, a
            strand line that is not ``strand i numVerts M``, a count that runs past the end of
            the file, a vertex line that is not three numbers, or text after the last strand.
    """
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError as exc:
        raise GroomFileError(f"{name}: byte {exc.start}: an ASCII TressFX file holds only ASCII text") from None
    # lines end at \n, \r\n or \r only (str.splitlines also splits at \x0b, \x0c and \x1c-\x1e,
    # which would put the lines after one such byte out of step with the file's)
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    if lines and not lines[-1]:
        lines.pop()  # the final line break ends the last line (as str.splitlines counts them)
    header: dict[str, Any] = {}
    values = {"scale": [1.0], "rotation": [0.0, 0.0, 0.0], "translation": [0.0, 0.0, 0.0]}
    strands = None
    i = 0
    while i < len(lines):
        words = lines[i].split()
        i += 1
        if not words:
            continue
        key = words[0]
        if key == "numStrands":
            if len(words) != 2 or not words[1].isdigit():
                raise GroomFileError(f"{name}: line {i}: expected 'numStrands N', found {lines[i - 1].strip()!r}")
            strands = int(words[1])
            break
        if key == "strand":
            raise GroomFileError(f"{name}: line {i}: a strand line comes before 'numStrands'")
        if not key.isidentifier():
            raise GroomFileError(f"{name}: line {i}: expected a header line 'name value', "
                                 f"found {lines[i - 1].strip()!r}")
        if key in _TFX_ASCII_VALUES:
            numbers = _ascii_numbers(words[1:], _TFX_ASCII_VALUES[key], i, name, f"'{key}'")
            values[key] = numbers
            header[key] = numbers[0] if len(numbers) == 1 else numbers
        else:
            header[key] = " ".join(words[1:])
    if strands is None:
        raise GroomFileError(f"{name}: no 'numStrands N' line in its {len(lines)} lines")
    # every strand needs at least its 'strand' line: a larger claimed count cannot fit
    if strands == 0:
        raise GroomFileError(f"{name}: line {i}: numStrands is 0; the file holds no strands")
    if strands > len(lines) - i:
        raise GroomFileError(f"{name}: line {i}: numStrands {strands} cannot fit in the {len(lines) - i} "
                             f"lines that follow")
    if i < len(lines) and lines[i].split()[:1] == ["is"]:
        i += 1  # 'is sorted 1'
    starts = np.empty(strands, dtype=np.int64)
    counts = np.empty(strands, dtype=np.int64)
    root_uv = np.zeros((strands, 2), dtype=np.float32)
    out_of_sequence = None  # (line, strand, its number) of the first strand line numbered out of order
    for s in range(strands):  # strand header lines only; the vertex lines are parsed in one pass below
        while i < len(lines) and not lines[i].strip():
            i += 1
        words = lines[i].split() if i < len(lines) else []
        if (len(words) < 4 or words[0] != "strand" or not words[1].isdigit() or words[2] != "numVerts"
                or not words[3].isdigit()):
            found = repr(lines[i].strip()) if i < len(lines) else "the end of the file"
            raise GroomFileError(f"{name}: line {i + 1}: expected strand {s} as 'strand {s} numVerts M', found {found}")
        n = int(words[3])
        if n > len(lines) - i - 1:
            raise GroomFileError(f"{name}: line {i + 1}: strand {s} has {n} vertices but only {len(lines) - i - 1} "
                                 f"lines follow")
        if len(words) > 4 and words[4] == "texcoord":
            uv = _ascii_numbers(words[5:7], 2, i + 1, name, f"strand {s} texcoord")
            if max(abs(v) for v in uv) > float(np.finfo(np.float32).max):
                raise GroomFileError(f"{name}: line {i + 1}: strand {s} texcoord {' '.join(words[5:7])} lies beyond "
                                     f"float32's range")
            root_uv[s] = uv
        if out_of_sequence is None and int(words[1]) != s:
            out_of_sequence = (i + 1, s, int(words[1]))
        starts[s], counts[s] = i + 1, n
        i += 1 + n
    if out_of_sequence is not None:
        _log.warning("%s: line %d: strand %d is numbered %d (the strand lines are out of sequence from there); "
                     "strands are read in the order of the file, as TressFX's own loader reads them", name,
                     *out_of_sequence)
    extra = next((j for j in range(i, len(lines)) if lines[j].strip()), None)
    if extra is not None:
        raise GroomFileError(f"{name}: line {extra + 1}: unexpected text after the last of {strands} strands: "
                             f"{lines[extra].strip()[:40]!r}")
    total = int(counts.sum())
    points = _ascii_vertices(lines, starts, counts, name)
    keep = np.isfinite(points).all(axis=1)
    strand_of = np.repeat(np.arange(strands), counts)
    kept_counts = np.bincount(strand_of[keep], minlength=strands)
    dropped = total - int(keep.sum())
    empty = int((counts == 0).sum())
    if empty:
        first = int(np.flatnonzero(counts == 0)[0])
        _log.warning("%s: line %d: strand %d has numVerts 0; %d strands with no vertex were dropped", name,
                     int(starts[first]), first, empty)
    if dropped:
        _log.warning("%s: %d vertex lines blank or not finite (e.g. '-1.#INF') were dropped, as TressFX's own "
                     "loader drops them; %d strands were left with no vertex", name, dropped,
                     int((kept_counts == 0).sum()))
    if not keep.any():
        raise GroomFileError(f"{name}: no strand has a finite vertex")
    scale = values["scale"][0]
    rotation = _roll_pitch_yaw(*values["rotation"])
    with np.errstate(over="ignore", invalid="ignore"):
        world = (points[keep] * scale) @ rotation.T + np.asarray(values["translation"])
    limit = np.finfo(np.float32).max
    if not np.isfinite(world).all() or np.abs(world).max() > limit:
        raw = np.abs(points[keep]).max(axis=1) > limit
        if raw.any():  # the vertex itself, not the header's transform
            k = int(np.flatnonzero(keep)[np.flatnonzero(raw)[0]])
            strand = int(strand_of[k])
            line = int(starts[strand] + k - int(counts[:strand].sum())) + 1
            raise GroomFileError(f"{name}: line {line}: vertex {k - int(counts[:strand].sum())} of strand {strand} "
                                 f"lies beyond float32's range ({lines[line - 1].strip()[:40]!r})")
        raise GroomFileError(f"{name}: the header's scale, rotation and translation take points past float32")
    present = kept_counts > 0
    metadata = {"tfx_header": header, "dropped_vertices": dropped}
    return Groom(world.astype(np.float32), kept_counts[present], {}, {"root_uv": root_uv[present]}, metadata)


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
        if at != len(tokens):
            raise GroomFileError(f"{name}: {len(tokens) - at} values follow the last element the header declares")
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
    if (vertex is None or strand is None or not {"x", "y", "z"} <= set(vertex.dtype.names)
            or "nsegs" not in strand.dtype.names):
        raise GroomFileError(f"{name}: expected a 'vertex' element with x, y, z and a 'strand' element with nsegs")
    # (Groom checks the values fit float32 before it casts them)
    points = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1)
    nsegs = np.asarray(strand["nsegs"])
    whole = np.isfinite(nsegs) & (nsegs == np.round(nsegs)) & (nsegs >= 0) & (nsegs < 2**31)
    if not whole.all():
        bad = int(np.flatnonzero(~whole)[0])
        raise GroomFileError(f"{name}: strand {bad} has nsegs {float(nsegs[bad])!r}; a segment count is a whole "
                             f"number >= 0")
    counts = nsegs.astype(np.int64) + 1
    if int(counts.sum()) != points.shape[0]:
        raise GroomFileError(f"{name}: strand nsegs add up to {int(counts.sum())} points; "
                             f"the file has {points.shape[0]}")
    attributes = {}
    if {"red", "green", "blue"} <= set(vertex.dtype.names):
        rgb = np.stack([vertex["red"], vertex["green"], vertex["blue"]], axis=1)
        attributes["Cd"] = (rgb / 255.0).astype(np.float32)
    return Groom(points, counts, attributes)
