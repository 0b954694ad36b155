"""Attack session 20: failing tests for reliability bugs found by hostile input and API use.

Each test states the expected behaviour of the project's rules (bad input raises GroomError naming
the fault, counts are checked before they are trusted, nothing is silently lost or wrapped, no
quadratic blow-up); they fail on the code they were written against.
"""

from __future__ import annotations

import struct
import subprocess
import sys
import tracemalloc

import numpy as np
import pytest

from warp_clumps import Groom, GroomError, extract_clumps
from warp_clumps.errors import GroomFileError
from warp_clumps.io import read_groom, write_npz, write_usd
from warp_clumps.synthetic import make_groom


@pytest.fixture(scope="module")
def small():
    return make_groom("flat_fur", 60).groom


# ---- .hair: strand count trusted before it is checked --------------------------------------------

def test_hair_strand_count_is_checked_before_allocating(tmp_path):
    # no segments array (flags bit 1 unset): the counts come from default_segments, one per strand;
    # 2**32 - 1 strands in a 152-byte file must be refused, not allocated (32 GiB of int64)
    header = (b"HAIR" + struct.pack("<IIII", 0xFFFFFFFF, 2, 2, 1) + struct.pack("<ff", 1, 0)
              + struct.pack("<fff", 0, 0, 0)).ljust(128, b"\0")
    path = tmp_path / "bomb.hair"
    path.write_bytes(header + np.zeros(6, "<f4").tobytes())
    tracemalloc.start()
    try:
        with pytest.raises(GroomFileError, match="strand"):
            read_groom(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 << 20  # numpy's allocations are traced: nothing near the 32 GiB the count says


# ---- USD -------------------------------------------------------------------------------------------

_CURVES = """
    int[] curveVertexCounts = [2, 2]
    point3f[] points = [(0,0,0),(0,1,0),(1,0,0),(1,1,0)]
    uniform token type = "linear"
"""


def test_usd_curves_under_instances_are_not_silently_dropped(tmp_path):
    # two instances of a prototype holding 2 curves each, plus 2 curves of its own: 6 curves; the
    # reader's Traverse() skips instance proxies and returns 2 without a word
    path = tmp_path / "instanced.usda"
    path.write_text('#usda 1.0\n(\n    defaultPrim = "root"\n)\n'
                    'class Xform "proto" {\n  def BasisCurves "c" {' + _CURVES + '  }\n}\n'
                    'def Xform "root" {\n'
                    '  def Xform "a" (\n    instanceable = true\n    references = </proto>\n  ) {}\n'
                    '  def Xform "b" (\n    instanceable = true\n    references = </proto>\n  ) {\n'
                    '    double3 xformOp:translate = (5, 0, 0)\n'
                    '    uniform token[] xformOpOrder = ["xformOp:translate"]\n  }\n'
                    '  def BasisCurves "own" {' + _CURVES + '  }\n}\n')
    try:
        groom = read_groom(path)
    except GroomFileError as exc:  # refusing, naming the instance, is acceptable too
        assert "instance" in str(exc)
        return
    assert groom.curve_count == 6


def test_usd_negative_vertex_count_message_names_it(tmp_path):
    path = tmp_path / "neg.usda"
    path.write_text('#usda 1.0\ndef BasisCurves "c" {\n    int[] curveVertexCounts = [5, -1]\n'
                    '    point3f[] points = [(0,0,0),(0,1,0),(1,0,0),(1,1,0)]\n}\n')
    with pytest.raises(GroomFileError) as info:
        read_groom(path)
    # today: "curveVertexCounts add up to 4 but it has 4 points", which is true and not the fault
    message = str(info.value).replace(str(path), "FILE")
    assert "-1" in message, message


def test_usda_sublayering_a_corrupt_crate_raises_groom_file_error(tmp_path):
    from pxr import Usd, UsdGeom, Vt

    crate = tmp_path / "inner.usdc"
    stage = Usd.Stage.CreateNew(str(crate))
    curves = UsdGeom.BasisCurves.Define(stage, "/hair")
    curves.CreateCurveVertexCountsAttr(Vt.IntArray([2, 2]))
    curves.CreatePointsAttr(Vt.Vec3fArray([(0, 0, 0), (0, 0, 1), (1, 0, 0), (1, 0, 1)]))
    curves.GetPrim().SetCustomDataByKey("note", "x")
    stage.GetRootLayer().Save()
    data = bytearray(crate.read_bytes())
    data[116] = 0xFD  # a value's type enum (usd-core 26.11): "unsupported type enum value"
    crate.write_bytes(bytes(data))
    wrapper = tmp_path / "wrap.usda"
    wrapper.write_text("#usda 1.0\n(\n    subLayers = [@./inner.usdc@]\n)\n")
    # the crate read alone is a GroomFileError (child process); through a text layer it is read in
    # this process and pxr's Tf.ErrorException escapes from read_stage (GetCustomDataByKey)
    with pytest.raises(GroomFileError):
        read_groom(crate)
    with pytest.raises(GroomFileError):
        read_groom(wrapper)


# ---- parameters and determinism-safe scale ----------------------------------------------------------

def test_huge_threshold_is_refused_or_works(small):
    # ClumpParams accepts any finite threshold >= 0; 1e12 overflows int64 fixed point in merge_rounds
    try:
        result = extract_clumps(small, threshold=1e12)
    except GroomError:
        return
    assert result.clump_count >= 1


def _identical_curves(count: int) -> Groom:
    t = np.linspace(0, 1, 8, dtype=np.float32)
    one = np.stack([0.1 * np.sin(3 * t), t, 0 * t], 1)
    return Groom(np.tile(one, (count, 1)), np.full(count, 8))


@pytest.mark.parametrize("budget", [{}, {"clump_count": 100}])
def test_identical_curves_settle_in_few_rounds(budget):
    # ordinary grooms of 2k-8k curves settle in ~10 minimum-size and <100 merge rounds; identical
    # curves take C/32 (default) or 0.8*C (with a budget) minimum-size rounds: quadratic time
    # (50k identical curves with clump_count=100 ran past 4 minutes on 2 cores)
    result = extract_clumps(_identical_curves(4000), **budget)
    rounds = result.stats["rounds"]
    assert rounds["min_size"] < 64 and rounds["merge"] < 200, rounds


def test_a_budgets_split_rounds_are_counted():
    """Identical curves under a budget of 7 a guide: the minimum-size rounds leave fewer clumps than
    asked, and the cuts that make up the count are counted in the stats (0 without a budget)."""
    groom = _identical_curves(1000)
    assert extract_clumps(groom, curves_per_guide=7).stats["rounds"]["splits"] > 0
    assert extract_clumps(groom).stats["rounds"]["splits"] == 0


# ---- Groom.subset -----------------------------------------------------------------------------------

@pytest.mark.parametrize("curves", [["a"], [[0, 1]], [2**70], None])
def test_subset_bad_indices_raise_groom_error(curves):
    groom = Groom(np.random.default_rng(0).random((10, 3)), [5, 5])
    with pytest.raises(GroomError):
        groom.subset(curves)


def test_subset_bool_mask_of_wrong_length_is_refused():
    groom = Groom(np.random.default_rng(0).random((10, 3)), [5, 5])
    with pytest.raises(GroomError):
        groom.subset([True])  # a mask of length 1 for 2 curves; today it is taken as index [0]


# ---- writers ----------------------------------------------------------------------------------------

def test_usd_write_keeps_int_attributes_beyond_int32_or_refuses(tmp_path, small):
    big = np.full(small.curve_count, 2**40, dtype=np.int64)
    groom = Groom(small.points, small.curve_vertex_counts, {}, {"big": big})
    result = extract_clumps(groom, min_clump_size=1)
    path = tmp_path / "o.usda"
    try:
        write_usd(path, groom, result)
    except GroomFileError as exc:
        assert "big" in str(exc)
        return
    # today the values are cast to int32 and come back as 0: silent corruption
    np.testing.assert_array_equal(read_groom(path).curve_attributes["big"], big)


def test_float_external_ids_attribute_writes_usd(tmp_path, small):
    # float ids with integer values are accepted as external clump ids; the USD output then fails
    # after the whole job (a float primvars:clumpid is set with ints), in a two-line message that
    # names the partial file
    ids = (np.arange(small.curve_count) // 6).astype(np.float32)
    npz = tmp_path / "ids.npz"
    np.savez(npz, points=small.points, curve_vertex_counts=small.curve_vertex_counts, **{"curve:clumpid": ids})
    out = tmp_path / "out.usda"
    done = subprocess.run([sys.executable, "-m", "warp_clumps", "extract", str(npz), "-o", str(out),
                           "--clump-attribute", "clumpid", "-q"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert out.exists()


def test_write_npz_with_non_utf8_attribute_name_raises_groom_error(tmp_path, small):
    groom = Groom(small.points, small.curve_vertex_counts, {}, {"\udcff": np.zeros(small.curve_count)})
    with pytest.raises(GroomError):
        write_npz(tmp_path / "o.npz", groom)
    assert not list(tmp_path.iterdir())


# ---- ASCII PLY ----------------------------------------------------------------------------------

_PLY_HEADER = (b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
               b"element strand 2\nproperty int nsegs\nend_header\n0 0 0\n0 0 1\n1 0 0\n1 0 1\n")


@pytest.mark.parametrize("strands, says", [(b"1.5\n0.5\n", "nsegs 1.5"), (b"nan\n1\n", "nsegs nan"),
                                           (b"1\n1\n7\n", "1 values follow the last element")])
def test_ascii_ply_refuses_fractional_counts_and_trailing_values(tmp_path, strands, says):
    path = tmp_path / "bad.ply"
    path.write_bytes(_PLY_HEADER + strands)
    with pytest.raises(GroomFileError, match=says):
        read_groom(path)
    path.write_bytes(_PLY_HEADER + b"1\n1\n")
    assert read_groom(path).curve_count == 2


def test_usd_fractional_vertex_counts_are_refused(tmp_path):
    path = tmp_path / "fractional.usda"
    path.write_text('#usda 1.0\ndef BasisCurves "c" {\n    float[] curveVertexCounts = [2.5, 1.5]\n'
                    '    point3f[] points = [(0,0,0),(0,1,0),(1,0,0),(1,1,0)]\n}\n')
    with pytest.raises(GroomFileError, match=r"curveVertexCounts\[0\] is 2.5"):
        read_groom(path)


def test_truncated_usda_names_the_parse_error_not_usd_internals(tmp_path, small):
    full = tmp_path / "full.usda"
    write_usd(str(full), small, extract_clumps(small))
    cut = tmp_path / "cut.usda"
    cut.write_bytes(full.read_bytes()[:1500])
    with pytest.raises(GroomFileError) as info:
        read_groom(cut)
    message = str(info.value)
    assert "parse error" in message and f"{cut}:" in message and "pxrInternal" not in message, message
    assert len(message.splitlines()) == 1
