"""Make the hand-made TressFX fixtures beside this script (run: python make_tressfx_fixtures.py).

They copy the layouts of files made by other projects, with small curves whose points follow
``expected_points`` so tests can check every value:

- ``tressfx_v4_strand_uv.tfx``: binary version 4 with a strand-UV block right after the vertices,
  the layout of AMD's Ratboy mohawk sample (there 2,226 strands x 32 vertices).
- ``tressfx_v4_all_blocks.tfx``: version 4 with every optional block the header can name (strand
  UV, vertex UV, strand thickness, vertex colour), stored in another order than the header's.
- ``tressfx_2_ascii.tfx``: the ASCII format of TressFX 2.0 as TressFXUnity's sample heads and AMD's
  2.0 SDK store it (CRLF lines, the SDK exporter's header, strands of different vertex counts).
"""

from __future__ import annotations

import struct
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
V4_UV = (12, 8)  # strands x vertices per strand
V4_ALL = (5, 4)
ASCII_COUNTS = (6, 9, 7, 8, 6, 9, 7, 8, 6, 9)


def expected_points(strand: int, count: int) -> np.ndarray:
    """Points of one fixture strand: a root on a row along x, then a curve rising in y and bending in z."""
    v = np.arange(count, dtype=np.float64)
    return np.stack([np.full(count, 0.5 * strand) + 0.01 * v, 0.25 * v, 0.02 * v * v - 0.1 * strand], axis=1)


def _header_v4(strands: int, per_strand: int, offsets: dict[str, int]) -> bytes:
    names = ("vertices", "strand_uv", "vertex_uv", "thickness", "colour")
    head = struct.pack("<fII", 4.0, strands, per_strand) + struct.pack("<5I", *(offsets.get(n, 0) for n in names))
    return head + bytes(160 - len(head))


def _vertices(strands: int, per_strand: int) -> np.ndarray:
    rows = []
    for s in range(strands):
        p = expected_points(s, per_strand)
        inverse_mass = np.where(np.arange(per_strand) < 2, 0.0, 1.0)  # the two root vertices are pinned
        rows.append(np.concatenate([p, inverse_mass[:, None]], axis=1))
    return np.concatenate(rows).astype("<f4")


def strand_uv(strands: int) -> np.ndarray:
    return np.stack([np.arange(strands) / strands, 1.0 - np.arange(strands) / strands], axis=1).astype("<f4")


def build() -> dict[str, bytes]:
    files = {}
    s, n = V4_UV
    vertices = _vertices(s, n).tobytes()
    files["tressfx_v4_strand_uv.tfx"] = (_header_v4(s, n, {"vertices": 160, "strand_uv": 160 + len(vertices)})
                                         + vertices + strand_uv(s).tobytes())
    s, n = V4_ALL
    vertices = _vertices(s, n).tobytes()
    colour = np.tile(np.array([0.1, 0.2, 0.3, 0.9], "<f4"), (s * n, 1)).tobytes()
    uv = strand_uv(s).tobytes()
    thickness = np.linspace(0.5, 1.0, s).astype("<f4").tobytes()
    vertex_uv = np.stack([np.zeros(s * n), np.tile(np.linspace(0, 1, n), s)], axis=1).astype("<f4").tobytes()
    at = 160
    offsets = {}
    body = b""
    for key, block in (("vertices", vertices), ("colour", colour), ("strand_uv", uv), ("thickness", thickness),
                       ("vertex_uv", vertex_uv)):
        offsets[key] = at + len(body)
        body += block
    files["tressfx_v4_all_blocks.tfx"] = _header_v4(s, n, offsets) + body
    lines = ["version 2.0", "scale 1.0", "rotation 0 0 0", "translation 0 0 0", "bothEndsImmovable 0",
             f"maxNumVerticesInStrand {max(ASCII_COUNTS)}", "numFollowHairsPerGuideHair 4",
             "maxRadiusAroundGuideHair 0.5", f"numStrands {len(ASCII_COUNTS)}", "is sorted 1"]
    for i, count in enumerate(ASCII_COUNTS):
        lines.append(f"strand {i} numVerts {count} texcoord {i / len(ASCII_COUNTS):f} 000000")
        lines += [f"{x:f} {y:f} {z:f}" for x, y, z in expected_points(i, count)]
    files["tressfx_2_ascii.tfx"] = ("\r\n".join(lines) + "\r\n").encode("ascii")
    return files


if __name__ == "__main__":
    for file_name, payload in build().items():
        (HERE / file_name).write_bytes(payload)
        sys.stdout.write(f"{file_name}: {len(payload)} bytes\n")
