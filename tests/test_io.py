"""Readers, writers and the command line."""

import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from warp_clumps import Groom, GroomError, GroomFileError, extract_clumps, read_groom, synthetic, write_npz, write_usd

DATA = Path(__file__).resolve().parent / "data"  # third-party grooms and hand-made fixtures (tests/data/README.md)
EXPECTED = {
    "ct2hair_samples/Bangs_100.hair": (100, 1165), "ct2hair_samples/Bangs_100.data": (100, 1165),
    "ct2hair_samples/Bangs_100.bin": (100, 1165), "ct2hair_samples/Bangs_100_ascii.ply": (100, 1165),
    "ct2hair_samples/Bangs_100_binary.ply": (100, 1165), "ct2hair_samples/Curly_100.ply": (100, 2528),
    "tressfx/ponytail_back.tfx": (517, 8272), "tressfx/ponytail_front_top.tfx": (969, 15504),
    "tressfx/ponytail_side.tfx": (3066, 49056), "tressfx/ponytail_tail.tfx": (474, 7584),
    "tressfx/sintel_hair.tfx": (228, 7296),
    "handmade/tressfx_v4_strand_uv.tfx": (12, 96), "handmade/tressfx_v4_all_blocks.tfx": (5, 20),
    "handmade/tressfx_2_ascii.tfx": (10, 75),
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_real_files_read_to_listed_counts(name):
    groom = read_groom(DATA / name)
    assert (groom.curve_count, groom.point_count) == EXPECTED[name]


def test_the_five_bangs_files_give_identical_strands():
    grooms = [read_groom(DATA / n) for n in EXPECTED if "Bangs" in n]
    for g in grooms[1:]:
        np.testing.assert_array_equal(g.curve_vertex_counts, grooms[0].curve_vertex_counts)
        np.testing.assert_allclose(g.points, grooms[0].points, atol=1e-5)


def small_result(tmp_path, mode="select"):
    sg = synthetic.head_hair(600, seed=1)
    groom = Groom(sg.groom.points, sg.groom.curve_vertex_counts,
                  {"width": np.full(sg.groom.point_count, 0.01, np.float32)},
                  {"density": np.linspace(0, 1, sg.groom.curve_count).astype(np.float32)}, sg.groom.metadata)
    return groom, extract_clumps(groom, mode=mode)


def test_usd_round_trip_keeps_points_counts_attributes_and_results(tmp_path):
    groom, result = small_result(tmp_path)
    out = tmp_path / "out.usda"
    write_usd(out, groom, result)
    back = read_groom(out, prim="/groom/curves")
    np.testing.assert_array_equal(back.curve_vertex_counts, groom.curve_vertex_counts)
    np.testing.assert_allclose(back.points, groom.points, atol=1e-6)
    np.testing.assert_allclose(back.point_attributes["width"], 0.01)
    np.testing.assert_allclose(back.curve_attributes["density"], groom.curve_attributes["density"])
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(out))
    curves = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/groom/curves"))
    np.testing.assert_array_equal(np.asarray(curves.GetPrimvar("clumpid").Get()), result.clumpid)
    np.testing.assert_array_equal(np.asarray(curves.GetPrimvar("guideid").Get()), result.guideid)
    np.testing.assert_array_equal(np.asarray(curves.GetPrimvar("guide").Get()), result.is_guide.astype(int))
    assert curves.GetPrimvar("clumpid").GetInterpolation() == "uniform"
    guides = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/groom/guides"))
    np.testing.assert_allclose(np.asarray(guides.GetPrimvar("clumpwidth").Get()), result.clump_width)
    assert guides.GetPrimvar("clumpwidth").GetInterpolation() == "vertex"
    assert UsdGeom.GetStageUpAxis(stage) == "Z"


def test_usd_input_keeps_prim_paths_and_passes_validators(tmp_path):
    groom, result = small_result(tmp_path)
    first = tmp_path / "first.usda"
    write_usd(first, groom, result)
    again = read_groom(first, prim="/groom/curves")
    before = first.read_bytes()
    second = tmp_path / "second.usda"
    write_usd(second, again, extract_clumps(again))
    assert first.read_bytes() == before  # the input is never touched
    from pxr import Usd, UsdValidation

    stage = Usd.Stage.Open(str(second))
    # the first run's guides are replaced, not kept beside the new ones
    assert stage.GetPrimAtPath("/groom/curves") and stage.GetPrimAtPath("/groom/guides")
    assert not stage.GetPrimAtPath("/groom/guides1")
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    errors = [e for e in context.Validate(stage) if e.GetType() == UsdValidation.ValidationErrorType.Error]
    assert not errors, [e.GetMessage() for e in errors]


def test_npz_with_an_oversized_npy_header_is_refused_in_one_line(tmp_path):
    """numpy refuses .npy headers over 10,000 bytes in three lines that advise allow_pickle=True."""
    import io
    import zipfile

    points = np.zeros((16, 3), np.float32)
    header = "{'descr': '<f4', 'fortran_order': False, 'shape': (16, 3), }" + " " * 20000
    header += " " * ((64 - (12 + len(header) + 1) % 64) % 64) + "\n"
    counts = io.BytesIO()
    np.save(counts, np.full(2, 8))
    path = tmp_path / "big_header.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("points.npy", b"\x93NUMPY\x02\x00" + len(header).to_bytes(4, "little") + header.encode()
                         + points.tobytes())
        archive.writestr("curve_vertex_counts.npy", counts.getvalue())
    with pytest.raises(GroomFileError) as raised:
        read_groom(str(path))
    message = str(raised.value)
    assert "\n" not in message and "allow_pickle" not in message
    assert message.startswith(f"{path}: array 'points.npy' has a bad .npy header: Header info length")


def test_npz_round_trip(tmp_path):
    groom, result = small_result(tmp_path)
    with pytest.raises(GroomFileError, match="g.txt: an .npz output must end in .npz"):
        write_npz(tmp_path / "g.txt", groom, result)
    with pytest.raises(GroomFileError, match=r"missing[/\\]g.npz: the folder .*missing does not exist"):
        write_npz(tmp_path / "missing" / "g.npz", groom, result)
    assert not any(tmp_path.glob("g.*"))
    out = tmp_path / "g.npz"
    write_npz(out, groom, result)
    back = read_groom(out)
    np.testing.assert_array_equal(back.points, groom.points)
    np.testing.assert_array_equal(back.curve_attributes["clumpid"], result.clumpid)
    assert back.curve_count == groom.curve_count  # the guides do not join the groom
    with np.load(out) as data:  # the guides are kept, in the same layout under guides:
        guides = Groom(data["guides:points"], data["guides:curve_vertex_counts"])
        np.testing.assert_array_equal(guides.points, result.guides.points)
        np.testing.assert_array_equal(guides.curve_vertex_counts, result.guides.curve_vertex_counts)
        np.testing.assert_array_equal(data["guides:point:clumpwidth"], result.clump_width)
        np.testing.assert_array_equal(data["guides:curve:clumpradius"], result.clump_radius)
        np.testing.assert_array_equal(data["guides:curve:displayColor"], result.clump_color)


@pytest.mark.parametrize("payload, match", [
    (b"HAIX" + bytes(124), "magic"),
    (b"HAIR" + (100).to_bytes(4, "little") + (10**9).to_bytes(4, "little") + (2).to_bytes(4, "little")
     + bytes(112), "need"),
    (b"HAIR" + bytes(20), "128-byte header"),
])
def test_bad_hair_files_raise_groom_file_error(tmp_path, payload, match):
    path = tmp_path / "bad.hair"
    path.write_bytes(payload)
    with pytest.raises(GroomFileError, match=match):
        read_groom(path)


def test_bad_data_and_tfx_files(tmp_path):
    bad = tmp_path / "bad.data"
    bad.write_bytes((2**30).to_bytes(4, "little") + bytes(8))
    with pytest.raises(GroomFileError, match="cannot fit"):
        read_groom(bad)
    trailing = tmp_path / "t.data"
    trailing.write_bytes((1).to_bytes(4, "little") + (1).to_bytes(4, "little") + bytes(12) + b"xx")
    with pytest.raises(GroomFileError, match="trailing"):
        read_groom(trailing)
    tfx = tmp_path / "bad.tfx"
    tfx.write_bytes(np.array([5.0], np.float32).tobytes() + bytes(300))
    with pytest.raises(GroomFileError, match="version"):
        read_groom(tfx)
    with pytest.raises(GroomFileError, match="unknown groom format"):
        (tmp_path / "x.obj").write_bytes(b"")
        read_groom(tmp_path / "x.obj")


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "warp_clumps", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600)


def test_cli_extract_on_usd_and_hair_and_bad_input(tmp_path):
    groom, result = small_result(tmp_path)
    src = tmp_path / "in.usda"
    write_usd(src, groom, result)
    out = tmp_path / "out.usd"
    done = run_cli("extract", str(src), "-o", str(out), "--mode", "generate", "--report", str(tmp_path / "r.json"),
                   "-q", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert out.exists() and (tmp_path / "r.json").exists()
    hair_out = tmp_path / "bangs.usda"
    done = run_cli("extract", str(DATA / "ct2hair_samples/Bangs_100.hair"), "-o", str(hair_out), "-q", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert hair_out.exists()
    bad = tmp_path / "bad.hair"
    bad.write_bytes(b"nothair" * 30)
    target = tmp_path / "never.usda"
    done = run_cli("extract", str(bad), "-o", str(target), cwd=tmp_path)
    assert done.returncode != 0
    assert len(done.stderr.strip().splitlines()) == 1 and "magic" in done.stderr
    assert not target.exists()
    assert not [p for p in os.listdir(tmp_path) if "partial" in p]
    done = run_cli("extract", str(src), "-o", str(target), "--threshold", "-1", cwd=tmp_path)
    assert done.returncode != 0 and "threshold" in done.stderr and not target.exists()


def test_preview_stands_a_groom_without_an_up_axis_the_way_its_curves_run():
    """A .npz, .hair or .ply has no up axis: z-up fur was drawn as seen from above (a sliver).
    Without one in the metadata, up is whichever of y and z the curves run along more."""
    from warp_clumps.preview import _up_axis

    rng = np.random.default_rng(1)
    roots = np.c_[rng.uniform(-20, 20, (400, 2)), np.zeros(400)]  # a patch of skin, fur growing up z
    tilt = np.c_[rng.normal(0, 0.4, (400, 2)), np.ones(400)]
    points = (roots[:, None] + np.linspace(0, 1.5, 5)[None, :, None] * tilt[:, None]).reshape(-1, 3)
    fur = Groom(points.astype(np.float32), np.full(400, 5))
    bare = Groom(fur.points, fur.curve_vertex_counts)
    assert _up_axis(bare) == 2
    hanging = Groom((fur.points[:, [0, 2, 1]] * [1, -1, 1]).astype(np.float32), fur.curve_vertex_counts)
    assert _up_axis(hanging) == 1
    assert _up_axis(Groom(fur.points, fur.curve_vertex_counts, metadata={"up_axis": "Y"})) == 1


def test_cli_demo_writes_usd_and_preview(tmp_path):
    done = run_cli("demo", "-o", str(tmp_path / "demo"), "--curves", "1500", "-q", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "clumps in" not in done.stderr
    # not on a terminal: no progress bar, but the summary lines still reach a log
    done = run_cli("demo", "-o", str(tmp_path / "demo"), "--curves", "1500", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "1500 curves" in done.stderr and "clumps in" in done.stderr and "[" not in done.stderr
    assert (tmp_path / "demo" / "demo.usda").stat().st_size > 0
    assert (tmp_path / "demo" / "demo.png").read_bytes()[:4] == b"\x89PNG"


def test_guides_land_in_world_space_under_a_transformed_default_prim(tmp_path):
    from pxr import Gf, Usd, UsdGeom, Vt

    src = tmp_path / "moved.usda"
    stage = Usd.Stage.CreateNew(str(src))
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    root = UsdGeom.Xform.Define(stage, "/char")
    root.AddTranslateOp().Set(Gf.Vec3d(100.0, 0.0, 0.0))
    stage.SetDefaultPrim(root.GetPrim())
    sg = synthetic.head_hair(300, seed=2)
    curves = UsdGeom.BasisCurves.Define(stage, "/char/hair")
    curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(sg.groom.points))
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(sg.groom.curve_vertex_counts))
    stage.GetRootLayer().Save()
    groom = read_groom(src)
    np.testing.assert_allclose(groom.points, sg.groom.points + [100.0, 0, 0], atol=1e-4)  # world space
    result = extract_clumps(groom)
    out = tmp_path / "out.usda"
    write_usd(out, groom, result)
    # the guides read back in world space sit on the selected curves
    back = read_groom(out, prim="/char/guides")
    np.testing.assert_allclose(back.points, result.guides.points, atol=1e-3)


def test_usd_time_code_and_missing_prim(tmp_path):
    from pxr import Usd, UsdGeom, Vt

    path = tmp_path / "animated.usda"
    stage = Usd.Stage.CreateNew(str(path))
    curves = UsdGeom.BasisCurves.Define(stage, "/hair")
    pts = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0], [1, 0, 1]], np.float32)
    curves.CreateCurveVertexCountsAttr(Vt.IntArray([2, 2]))
    for frame, shift in ((1.0, 0.0), (2.0, 5.0)):
        curves.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts + shift), frame)
    stage.GetRootLayer().Save()
    np.testing.assert_allclose(read_groom(path, time=2.0).points, pts + 5.0)
    np.testing.assert_allclose(read_groom(path, time=1.0).points, pts)
    with pytest.raises(GroomFileError, match="no BasisCurves prim at /nothing"):
        read_groom(path, prim="/nothing")
    empty = tmp_path / "empty.usda"
    empty_stage = Usd.Stage.CreateNew(str(empty))
    empty_stage.GetRootLayer().Save()
    with pytest.raises(GroomFileError, match="no BasisCurves prim"):
        read_groom(empty)


def test_subset_keeps_curves_and_attributes_in_the_given_order():
    rng = np.random.default_rng(5)
    counts = rng.integers(1, 6, 30)
    points = rng.normal(size=(counts.sum(), 3)).astype(np.float32)
    groom = Groom(points, counts, {"width": rng.uniform(size=counts.sum())}, {"clumpid": np.arange(30) * 7})
    pick = np.array([29, 3, 3, 0, 17])
    sub = groom.subset(pick)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    want = np.concatenate([points[offsets[c]:offsets[c + 1]] for c in pick])
    np.testing.assert_array_equal(sub.points, want)
    np.testing.assert_array_equal(sub.curve_vertex_counts, counts[pick])
    np.testing.assert_array_equal(sub.curve_offsets, np.concatenate([[0], np.cumsum(counts[pick])]))
    np.testing.assert_array_equal(sub.point_attributes["width"],
                                  np.concatenate([groom.point_attributes["width"][offsets[c]:offsets[c + 1]]
                                                  for c in pick]))
    np.testing.assert_array_equal(sub.curve_attributes["clumpid"], pick * 7)
    np.testing.assert_array_equal(groom.subset(np.arange(30) == 4).points, points[offsets[4]:offsets[5]])
    np.testing.assert_array_equal(groom.subset([-1, -30]).points, groom.subset([29, 0]).points)
    np.testing.assert_array_equal(groom.subset([-1]).curve_attributes["clumpid"], [29 * 7])
    with pytest.raises(GroomError, match="curve 30 is out of range"):
        groom.subset([1, 30])
    with pytest.raises(GroomError, match="at least one curve"):
        groom.subset(np.zeros(30, bool))


@pytest.mark.parametrize("fault", ["nan point", "nan transform", "huge scale", "past float32"])
def test_usd_with_non_finite_geometry_names_the_prim(tmp_path, fault):
    import warnings

    from pxr import Gf, Usd, UsdGeom, Vt

    path = tmp_path / "bad.usda"
    stage = Usd.Stage.CreateNew(str(path))
    xform = UsdGeom.Xform.Define(stage, "/groom")
    curves = UsdGeom.BasisCurves.Define(stage, "/groom/hair")
    pts = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0], [1, 0, 1]], np.float32)
    if fault == "nan point":
        pts[2, 1] = np.nan
    curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    curves.CreateCurveVertexCountsAttr(Vt.IntArray([2, 2]))
    if fault == "nan transform":
        xform.AddTranslateOp().Set(Gf.Vec3d(float("nan"), 0, 0))
    if fault in ("huge scale", "past float32"):
        scale = 1e300 if fault == "huge scale" else 1e10
        xform.AddScaleOp().Set(Gf.Vec3d(scale, scale, scale))
        curves.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts + 1e30))
    stage.GetRootLayer().Save()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no floating-point warning on the way to the error
        with pytest.raises(GroomFileError, match="/groom/hair"):
            read_groom(path)


# ---- TressFX as shipped: version 4 with more blocks, ASCII 2.0 -------------------------------

def fixture_script():
    import importlib.util

    script = DATA / "handmade" / "make_tressfx_fixtures.py"
    spec = importlib.util.spec_from_file_location("make_tressfx_fixtures", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_handmade_tressfx_fixtures_are_what_their_script_makes():
    for name, payload in fixture_script().build().items():
        assert (DATA / "handmade" / name).read_bytes() == payload, name


def test_tressfx_v4_with_a_strand_uv_block_after_the_vertices():
    make = fixture_script()
    strands, per_strand = make.V4_UV
    groom = read_groom(DATA / "handmade/tressfx_v4_strand_uv.tfx")
    want = np.concatenate([make.expected_points(s, per_strand) for s in range(strands)])
    np.testing.assert_allclose(groom.points, want, atol=1e-6)
    np.testing.assert_array_equal(groom.curve_vertex_counts, per_strand)
    np.testing.assert_array_equal(groom.curve_attributes["root_uv"], make.strand_uv(strands))
    np.testing.assert_array_equal(groom.point_attributes["invmass"], np.tile([0, 0] + [1] * (per_strand - 2), strands))


def test_tressfx_v4_with_every_block_in_another_order():
    make = fixture_script()
    strands, per_strand = make.V4_ALL
    groom = read_groom(DATA / "handmade/tressfx_v4_all_blocks.tfx")
    want = np.concatenate([make.expected_points(s, per_strand) for s in range(strands)])
    np.testing.assert_allclose(groom.points, want, atol=1e-6)
    np.testing.assert_allclose(groom.point_attributes["Cd"], np.tile([0.1, 0.2, 0.3], (strands * per_strand, 1)))
    np.testing.assert_allclose(groom.point_attributes["opacity"], 0.9)
    np.testing.assert_allclose(groom.curve_attributes["thickness"], np.linspace(0.5, 1.0, strands))
    np.testing.assert_allclose(groom.point_attributes["uv"][:per_strand, 1], np.linspace(0, 1, per_strand))
    np.testing.assert_array_equal(groom.curve_attributes["root_uv"], make.strand_uv(strands))


def v4_file(strands=2, per_strand=4, blocks=(), size_extra=0):
    """A version-4 file: vertices at 160, then ``blocks`` (header byte, offset, bytes) as given."""
    head = bytearray(struct.pack("<fIII", 4.0, strands, per_strand, 160) + bytes(144))
    body = bytearray(np.arange(strands * per_strand * 4, dtype="<f4").tobytes())
    for at, offset, payload in blocks:
        struct.pack_into("<I", head, at, offset)
        end = offset - 160 + len(payload)
        body.extend(bytes(max(0, end - len(body))))
        body[offset - 160:end] = payload
    return bytes(head + body) + bytes(size_extra)


@pytest.mark.parametrize("blocks, extra, match", [
    ([(16, 160 + 128, bytes(8))], 0, r"strand UV block \(2 x 2 float32, 16 bytes at byte 288\) runs past"),
    ([(16, 100, bytes(16))], 0, "strand UV offset 100 lies inside the 160-byte header"),
    ([(24, 160 + 120, bytes(8))], 0, "strand thickness block at byte 280 overlaps the vertices"),
    ([(16, 160 + 128, bytes(16)), (24, 160 + 136, bytes(8))], 0, "overlaps the strand UV block"),
    ([(16, 160 + 128, bytes(16))], 4, r"byte 304: 4 trailing bytes after the last block the header names \(strand UV"),
    ([], 8, "8 trailing bytes after the last block the header names"),
])
def test_tressfx_v4_blocks_must_fit_and_not_overlap(tmp_path, blocks, extra, match):
    path = tmp_path / "bad.tfx"
    data = v4_file(blocks=blocks, size_extra=extra)
    if "runs past" in match:
        data = data[:160 + 128 + 8]
    path.write_bytes(data)
    with pytest.raises(GroomFileError, match=match):
        read_groom(path)


def test_tressfx_ascii_fixture_reads_every_strand_and_texcoord():
    make = fixture_script()
    groom = read_groom(DATA / "handmade/tressfx_2_ascii.tfx")
    np.testing.assert_array_equal(groom.curve_vertex_counts, make.ASCII_COUNTS)
    want = np.concatenate([make.expected_points(s, n) for s, n in enumerate(make.ASCII_COUNTS)])
    np.testing.assert_allclose(groom.points, want, atol=1e-6)
    np.testing.assert_allclose(groom.curve_attributes["root_uv"][:, 0], np.arange(10) / 10, atol=1e-6)
    assert groom.metadata["tfx_header"]["maxNumVerticesInStrand"] == "9"


def ascii_tfx(strand_lines, header="version 2.0\nscale 1.0\nrotation 0 0 0\ntranslation 0 0 0\n", strands=None):
    count = sum(line.startswith("strand") for line in strand_lines) if strands is None else strands
    return (header + f"numStrands {count}\nis sorted 1\n" + "\n".join(strand_lines) + "\n").encode()


def test_tressfx_ascii_applies_scale_then_roll_pitch_yaw_then_translation(tmp_path):
    # roll (z) pi/2 takes x to y, then pitch (x) pi/2 takes y to z; scale 2, then translate
    header = f"version 2.0\nscale 2.0\nrotation {np.pi / 2!r} 0 {np.pi / 2!r}\ntranslation 10 20 30\n"
    path = tmp_path / "turned.tfx"
    path.write_bytes(ascii_tfx(["strand 0 numVerts 2 texcoord 0.5 0.25", "0 0 0", "1, 0, 0"], header))
    groom = read_groom(path)
    np.testing.assert_allclose(groom.points, [[10, 20, 30], [10, 20, 32]], atol=1e-5)
    np.testing.assert_allclose(groom.curve_attributes["root_uv"], [[0.5, 0.25]])


def test_tressfx_ascii_drops_non_finite_vertex_lines_as_the_sdk_does(tmp_path, caplog):
    path = tmp_path / "inf.tfx"
    path.write_bytes(ascii_tfx(["strand 0 numVerts 3 texcoord 0 0", "0 0 0", "-1.#INF -1.#INF -1.#INF", "0 0 1",
                                "strand 1 numVerts 1 texcoord 0 0", "-1.#IND 0 0",
                                "strand 2 numVerts 2 texcoord 0 0", "1 0 0", "1 0 1"]))
    with caplog.at_level("WARNING"):
        groom = read_groom(path)
    np.testing.assert_array_equal(groom.curve_vertex_counts, [2, 2])
    np.testing.assert_allclose(groom.points, [[0, 0, 0], [0, 0, 1], [1, 0, 0], [1, 0, 1]])
    assert groom.metadata["dropped_vertices"] == 2 and "2 vertex lines" in caplog.text


def test_tressfx_ascii_strands_numbered_out_of_sequence_are_read_in_file_order_and_named(tmp_path, caplog):
    path = tmp_path / "numbered.tfx"
    path.write_bytes(ascii_tfx(["strand 0 numVerts 1", "0 0 0", "strand 7 numVerts 2", "1 0 0", "1 0 1",
                                "strand 2 numVerts 1", "2 0 0"]))
    with caplog.at_level("WARNING"):
        groom = read_groom(path)
    np.testing.assert_array_equal(groom.curve_vertex_counts, [1, 2, 1])
    np.testing.assert_allclose(groom.points[:, 0], [0, 1, 1, 2])
    assert "line 9: strand 1 is numbered 7" in caplog.text
    caplog.clear()
    path.write_bytes(ascii_tfx(["strand 0 numVerts 1", "0 0 0", "strand 1 numVerts 1", "1 0 0"]))
    with caplog.at_level("WARNING"):
        read_groom(path)
    assert "numbered" not in caplog.text
    path.write_bytes(ascii_tfx(["strand 0 numVerts 0", "strand 1 numVerts 1", "1 0 0"]))
    with caplog.at_level("WARNING"):
        assert read_groom(path).curve_count == 1
    assert "line 7: strand 0 has numVerts 0; 1 strands with no vertex were dropped" in caplog.text


@pytest.mark.parametrize("text, match", [
    (b"version 2.0\nscale 1\n", "no 'numStrands N' line in its 2 lines"),
    (b"version 2.0\nnumStrands 1\nstrand a numVerts 1\n0 0 0\n", "line 3: expected strand 0 as 'strand 0 numVerts M'"),
    (b"version 2.0\nnumStrands 1\nstrand 0 numVerts 1 texcoord 1e39 0\n0 0 0\n",
     "line 3: strand 0 texcoord 1e39 0 lies beyond float32's range"),
    (b"version 2.0\nnumStrands 1\nstrand 0 numVerts 1 texcoord 0.5\n0 0 0\n",
     "line 3: strand 0 texcoord needs 2 finite number"),
    # (a vertical tab inside a line is whitespace, not a line break: the fault is still named at line 5)
    (b"version 2.0\nnumStrands 1\nstrand 0 numVerts 2\n0 0\x0b 0\n0 x 0\n", "line 5: expected three numbers"),
    (b"version 2.0\nnumStrands 5\nstrand 0 numVerts 1\n0 0 0\n", "numStrands 5 cannot fit in the 2 lines"),
    (b"version 2.0\nnumStrands 1\nstrand 0 numVerts 9\n0 0 0\n", "line 3: strand 0 has 9 vertices but only 1"),
    (b"version 2.0\nnumStrands 1\nstrand zero\n0 0 0\n", "line 3: expected strand 0 as 'strand 0 numVerts M'"),
    (b"version 2.0\nnumStrands 1\nstrand 0 numVerts 1\n0 x 0\n", "line 4: expected three numbers"),
    (b"version 2.0\nnumStrands 1\nstrand 0 numVerts 1\n0 0\n", "line 4: expected three numbers"),
    (b"version 2.0\nnumStrands 1\nstrand 0 numVerts 1\n0 0 0\nstrand 1 numVerts 1\n", "line 5: unexpected text"),
    (b"version two\nnumStrands 1\n", "line 1: 'version' needs 1 finite number"),
    (b"version 2.0\nscale 1e39\nnumStrands 1\nstrand 0 numVerts 1\n1e38 0 0\n", "past float32"),
    (b"version 2.0\nscale 1\nnumStrands 1\nstrand 0 numVerts 2\n0 0 0\n1e39 0 0\n",
     r"line 6: vertex 1 of strand 0 lies beyond float32's range \('1e39 0 0'\)"),
    (b"version 2.0\nnumStrands 0\n", "line 2: numStrands is 0; the file holds no strands"),
    (b"version 2.0\nnumStrands 1\nstrand 0 numVerts 1\n\xff\n", "only ASCII text"),
])
def test_bad_ascii_tressfx_names_the_line(tmp_path, text, match):
    path = tmp_path / "bad.tfx"
    path.write_bytes(text)
    with pytest.raises(GroomFileError, match=match):
        read_groom(path)


# ---- USD: read-back of our own output, the guides prim, valid stages ------------------------

def usd_errors(path):
    from pxr import Usd, UsdValidation

    stage = Usd.Stage.Open(str(path))
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    return [e.GetMessage() for e in context.Validate(stage) if e.GetType() == UsdValidation.ValidationErrorType.Error]


def bare_usd_source(path, root_level):
    """A stage as other tools write it: no default prim, no upAxis, no metersPerUnit."""
    from pxr import Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateNew(str(path))
    if not root_level:
        UsdGeom.Xform.Define(stage, "/World")
    sg = synthetic.head_hair(300, seed=4)
    curves = UsdGeom.BasisCurves.Define(stage, "/hair" if root_level else "/World/hair")
    curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(sg.groom.points))
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(sg.groom.curve_vertex_counts))
    stage.GetRootLayer().Save()
    assert not stage.GetDefaultPrim() and not stage.HasAuthoredMetadata("upAxis")
    return sg.groom


@pytest.mark.parametrize("case", ["new select", "new generate", "new external ids", "copy of our output",
                                  "copy without default prim", "copy of root-level curves"])
def test_every_usd_writer_path_passes_usd_validators(tmp_path, case):
    from pxr import Usd, UsdGeom

    if case.startswith("new"):
        groom, result = small_result(tmp_path, "generate" if "generate" in case else "select")
        if "external" in case:
            result = extract_clumps(groom, clump_ids=np.arange(groom.curve_count) // 7)
    else:
        src = tmp_path / "src.usda"
        if case == "copy of our output":
            write_usd(src, *small_result(tmp_path))
        else:
            bare_usd_source(src, root_level="root-level" in case)
        groom = read_groom(src)
        result = extract_clumps(groom)
    out = tmp_path / "out.usda"
    write_usd(out, groom, result)
    assert not usd_errors(out), usd_errors(out)
    stage = Usd.Stage.Open(str(out))
    assert stage.GetDefaultPrim() and stage.HasAuthoredMetadata("upAxis") and stage.HasAuthoredMetadata("metersPerUnit")
    guides = [p for p in stage.Traverse() if p.GetCustomDataByKey("warp_clumps:role") == "guides"]
    assert len(guides) == 1  # an earlier run's guides prim is replaced
    assert len(UsdGeom.BasisCurves(guides[-1]).GetCurveVertexCountsAttr().Get()) == result.clump_count
    assert not guides[-1].GetParent().IsA(UsdGeom.Gprim)


def test_usd_output_reads_back_as_the_groom_with_every_result_primvar(tmp_path):
    groom, result = small_result(tmp_path)
    out = tmp_path / "out.usda"
    write_usd(out, groom, result)
    back = read_groom(out)  # no prim=: the guides prim is skipped
    assert back.curve_count == groom.curve_count and back.point_count == groom.point_count
    ca = back.curve_attributes
    np.testing.assert_array_equal(ca["clumpid"], result.clumpid)
    np.testing.assert_array_equal(ca["guideid"], result.guideid)
    np.testing.assert_array_equal(ca["guide"], result.is_guide.astype(np.int32))
    np.testing.assert_array_equal(ca["guide_curve_index"], result.clumpid)
    np.testing.assert_allclose(ca["displayColor"], result.clump_color[result.clumpid])
    guides = read_groom(out, prim="/groom/guides")  # named, the guides prim reads
    assert guides.curve_count == result.clump_count
    np.testing.assert_allclose(guides.point_attributes["clumpwidth"], result.clump_width)
    only_guides = tmp_path / "only_guides.usda"
    from pxr import Usd

    stage = Usd.Stage.Open(str(out))
    stage.RemovePrim("/groom/curves")
    stage.GetRootLayer().Export(str(only_guides))
    with pytest.raises(GroomFileError, match="only BasisCurves prims are guides written by warp-clumps"):
        read_groom(only_guides)


def test_an_output_clumped_again_has_only_the_new_guides(tmp_path):
    """Clumping an output again kept its old ``/groom/guides`` (the old clumps) beside the new
    ``guides1``, both tagged as guides: a pipeline reading ``/groom/guides`` got guides that do
    not match the curves' clump ids. The earlier run's guides are replaced; a prim of the
    user's own named ``guides`` is not."""
    from pxr import Usd, UsdGeom

    groom = synthetic.head_hair(300, seed=4).groom
    first = tmp_path / "first.usda"
    write_usd(first, groom, extract_clumps(groom))
    again = read_groom(first)
    result = extract_clumps(again, clump_count=7)
    second = tmp_path / "second.usda"
    write_usd(second, again, result)
    stage = Usd.Stage.Open(str(second))
    tagged = [p for p in stage.Traverse() if p.GetCustomDataByKey("warp_clumps:role") == "guides"]
    assert [str(p.GetPath()) for p in tagged] == ["/groom/guides"]
    assert len(UsdGeom.BasisCurves(tagged[0]).GetCurveVertexCountsAttr().Get()) == result.clump_count == 7
    own = tmp_path / "own.usda"
    stage = Usd.Stage.Open(str(first))
    stage.GetPrimAtPath("/groom/guides").SetCustomData({})  # the user's own prim now
    stage.GetRootLayer().Export(str(own))
    mine = read_groom(own, prim="/groom/curves")
    third = tmp_path / "third.usda"
    write_usd(third, mine, extract_clumps(mine, clump_count=7))
    stage = Usd.Stage.Open(str(third))
    assert stage.GetPrimAtPath("/groom/guides") and stage.GetPrimAtPath("/groom/guides1")
    assert stage.GetPrimAtPath("/groom/guides1").GetCustomDataByKey("warp_clumps:role") == "guides"


@pytest.mark.parametrize("mode", ["select", "generate"])
def test_cli_output_clumpids_as_external_ids_give_the_same_clumps(tmp_path, mode):
    src = tmp_path / "src.usda"
    bare_usd_source(src, root_level=False)
    first = tmp_path / "first.usda"
    done = run_cli("extract", str(src), "-o", str(first), "--mode", mode, "-q", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    back = read_groom(first)
    assert back.curve_count == 300 and "clumpid" in back.curve_attributes
    again = extract_clumps(back, clump_ids=True, mode=mode)
    np.testing.assert_array_equal(again.clumpid, back.curve_attributes["clumpid"])
    np.testing.assert_array_equal(again.guideid, back.curve_attributes["guideid"])
    second = tmp_path / "second.usda"
    done = run_cli("extract", str(first), "-o", str(second), "--mode", mode, "--clump-attribute", "clumpid", "-q",
                   cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    np.testing.assert_array_equal(read_groom(second).curve_attributes["clumpid"], back.curve_attributes["clumpid"])
    # the guides prim describes guides only, not the input curves' guide of an earlier run
    guides = read_groom(second, prim="/World/guides")
    assert guides.curve_count == again.clump_count and "guideid" not in guides.curve_attributes


# ---- the command line as a new user meets it ------------------------------------------------

def test_cli_version_and_demo_kind_help(tmp_path):
    import warp_clumps

    done = run_cli("--version", cwd=tmp_path)
    assert done.returncode == 0 and done.stdout.startswith(f"warp-clumps {warp_clumps.__version__} (Warp ")
    done = run_cli("demo", "--help", cwd=tmp_path)
    assert "flat_fur (short fur" in done.stdout


@pytest.mark.parametrize("where", ["output", "report", "preview"])
def test_cli_refuses_a_missing_output_folder_before_reading_the_groom(tmp_path, where):
    # the input is not a groom at all: an error about it would mean it was read first
    bad_input = tmp_path / "not_a_groom.hair"
    bad_input.write_bytes(b"junk")
    paths = {"output": tmp_path / "out.usda", "report": tmp_path / "r.json", "preview": tmp_path / "p.png"}
    paths[where] = tmp_path / "missing" / paths[where].name
    done = run_cli("extract", str(bad_input), "-o", str(paths["output"]), "--report", str(paths["report"]),
                   "--preview", str(paths["preview"]), cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [(f"warp-clumps: error: {paths[where]}: the folder "
                                                 f"{tmp_path / 'missing'} does not exist")]


def test_cli_refuses_a_missing_device_before_reading_the_groom(tmp_path):
    import warp as wp

    if wp.get_cuda_device_count() > 0:
        pytest.skip("this machine has a CUDA device")
    bad_input = tmp_path / "not_a_groom.hair"
    bad_input.write_bytes(b"junk")
    done = run_cli("extract", str(bad_input), "-o", str(tmp_path / "out.usda"), "--device", "cuda:0", cwd=tmp_path)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "device 'cuda:0' is not available" in lines[0] and "--device cpu" in lines[0]


def test_cli_is_quiet_by_default_and_verbose_shows_warp(tmp_path):
    args = ("extract", str(DATA / "ct2hair_samples/Bangs_100.hair"), "-o", str(tmp_path / "out.usda"))
    done = run_cli(*args, "-q", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "" and done.stderr == ""  # no banner, no module loads, no CUDA driver warning
    done = run_cli(*args, "-q", "--verbose", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "Warp " in done.stdout and "initialized" in done.stdout


def test_library_calls_leave_stdout_alone(tmp_path):
    code = ("import warp_clumps as wc; g = wc.synthetic.head_hair(300, seed=1).groom; "
            "r = wc.extract_clumps(g); d = wc.upload_groom(g); wc.extract_clumps(d, mode='generate')")
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                          check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "" and "CUDA driver" not in done.stderr
    shown_code = code.replace("import warp_clumps as wc; ", "import warp_clumps as wc; wc.show_warp_output(); ", 1)
    shown = subprocess.run([sys.executable, "-c", shown_code],
                           cwd=tmp_path, capture_output=True, text=True, timeout=600, check=False)
    assert shown.returncode == 0, shown.stderr
    assert "initialized" in shown.stdout


def test_cli_report_holds_sizes_parameters_and_warnings(tmp_path):
    import json

    report = tmp_path / "r.json"
    done = run_cli("extract", str(DATA / "tressfx/ponytail_tail.tfx"), "-o", str(tmp_path / "out.usda"),
                   "--report", str(report), "--min-clump-size", "8", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    text = report.read_text()
    assert text.endswith("}\n")
    data = json.loads(text)
    back = read_groom(tmp_path / "out.usda")
    sizes = np.bincount(back.curve_attributes["clumpid"])
    values, counts = np.unique(sizes, return_counts=True)
    assert data["clump_size_histogram"] == {"size": values.tolist(), "clumps": counts.tolist()}
    assert data["clumps_under_min_size"] == int((sizes < 8).sum()) and data["min_clump_size"] == 8
    assert data["params"]["min_clump_size"] == 8 and data["curves"] == 474 == sizes.sum()
    assert isinstance(data["warnings"], list)
    assert f"{len(sizes)} clumps in " in done.stderr and f"s (sizes {sizes.min()} to {sizes.max()}, " in done.stderr


def test_reading_a_crate_file_runs_the_callers_script_once(tmp_path):
    """The crate reader's child process must not import the caller's main module: a script with
    no ``if __name__ == "__main__"`` guard ran twice under a multiprocessing forkserver."""
    g = synthetic.head_hair(40, seed=2).groom
    crate = tmp_path / "groom.usdc"
    write_usd(str(crate), g, extract_clumps(g))
    script = tmp_path / "unguarded.py"
    script.write_text("import os\nimport warp_clumps as wc\nprint('start', os.getpid())\n"
                      f"g = wc.read_groom({str(crate)!r})\nprint('curves', g.curve_count)\n"
                      f"g = wc.read_groom({str(crate)!r})\nprint('curves', g.curve_count)\n")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120,
                          cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.split()
    assert lines.count("start") == 1 and lines.count("curves") == 2, done.stdout


def test_the_crate_reader_server_starts_again_after_it_died(tmp_path):
    import signal

    from warp_clumps.io import usd

    g = synthetic.head_hair(30, seed=3).groom
    crate = tmp_path / "groom.usdc"
    write_usd(str(crate), g, extract_clumps(g))
    assert read_groom(crate).curve_count == 30
    server = usd._reader_server._process
    assert server is not None and server.poll() is None
    os.kill(server.pid, signal.SIGKILL)
    server.wait(timeout=30)
    assert read_groom(crate).curve_count == 30
    assert usd._reader_server._process.pid != server.pid


def _crate(path, curves, seed=3):
    g = synthetic.head_hair(curves, seed=seed).groom
    write_usd(str(path), g, extract_clumps(g))
    return path


def test_crate_reads_take_relative_paths_from_the_callers_folder_now(tmp_path, monkeypatch):
    """The reader server starts in the caller's folder of the first read; later relative paths are
    the caller's, after a chdir too (it read the old folder's file)."""
    for name, curves in (("a", 20), ("b", 30)):
        (tmp_path / name).mkdir()
        _crate(tmp_path / name / "x.usdc", curves)
    monkeypatch.chdir(tmp_path / "a")
    assert read_groom("x.usdc").curve_count == 20
    monkeypatch.chdir(tmp_path / "b")
    assert read_groom("x.usdc").curve_count == 30


def test_an_interrupted_crate_read_leaves_later_reads_right(tmp_path):
    """Ctrl-C between a request and its reply left the reply in the pipe, and every later read took
    the one before's (and failed): the server is ended instead, and the next read starts another."""
    from warp_clumps.io import usd

    first, second = _crate(tmp_path / "a.usdc", 20), _crate(tmp_path / "b.usdc", 30)
    assert read_groom(first).curve_count == 20
    server = usd._reader_server._process

    class InterruptedOnce:
        def __init__(self, pipe):
            self.pipe = pipe

        def readline(self):
            server.stdout = self.pipe
            raise KeyboardInterrupt

        def __getattr__(self, name):
            return getattr(self.pipe, name)

    server.stdout = InterruptedOnce(server.stdout)
    with pytest.raises(KeyboardInterrupt):
        read_groom(second)
    assert read_groom(second).curve_count == 30
    assert read_groom(first).curve_count == 20


def test_a_forked_child_reads_with_a_server_of_its_own(tmp_path):
    from warp_clumps.io import usd

    first, second = _crate(tmp_path / "a.usdc", 20), _crate(tmp_path / "b.usdc", 30)
    assert read_groom(first).curve_count == 20
    parent_server = usd._reader_server._process.pid
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child reports through the pipe
        try:
            ok = usd._reader_server._process is None and read_groom(second).curve_count == 30
            os.write(write_end, b"1" if ok and usd._reader_server._process.pid != parent_server else b"0")
        finally:
            os._exit(0)
    os.close(write_end)
    os.waitpid(pid, 0)
    assert os.read(read_end, 1) == b"1"
    assert read_groom(first).curve_count == 20 and usd._reader_server._process.pid == parent_server


def test_crate_reads_keep_their_server_when_the_caller_ignores_sigchld(tmp_path):
    """An ignored SIGCHLD is inherited by the server, whose readers were then reaped before it could
    wait for them: it died on every read, and each read fell back to a fresh interpreter."""
    crate = _crate(tmp_path / "a.usdc", 20)
    script = tmp_path / "ignore_sigchld.py"
    script.write_text("import signal\nimport warp_clumps as wc\nfrom warp_clumps.io import usd\n"
                      "signal.signal(signal.SIGCHLD, signal.SIG_IGN)\n"
                      f"wc.read_groom({str(crate)!r})\npid = usd._reader_server._process.pid\n"
                      f"assert wc.read_groom({str(crate)!r}).curve_count == 20\n"
                      "print('same server', usd._reader_server._process.pid == pid)\n")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "same server True" in done.stdout


def test_usd_curves_with_counts_but_no_points_are_named(tmp_path):
    path = tmp_path / "no_points.usda"
    path.write_text("""#usda 1.0
def BasisCurves "c" {
    uniform token type = "linear"
    int[] curveVertexCounts = [2, 2]
}
""")
    with pytest.raises(GroomError, match="prim /c: it has 2 curveVertexCounts but no points"):
        read_groom(str(path))


@pytest.mark.parametrize("indices, want", [("[1, 0]", {"w": [9, 7], "tag": ["b", "a"]}),
                                            ("[0, -3]", "primvar 'w' has index -3 at position 1 of its indices; "
                                                        "it has 2 values"),
                                            ("[0, 2]", "primvar 'w' has index 2 at position 1")])
def test_usd_indexed_primvars_are_flattened_or_their_bad_index_named(tmp_path, indices, want):
    """Indexed primvars read as their values at the indices; an index out of range is refused by
    position (usd-core's flattening left the primvar out with a warning, and the job went on)."""
    path = tmp_path / "indexed.usda"
    path.write_text(f"""#usda 1.0
def BasisCurves "c" {{
    uniform token type = "linear"
    int[] curveVertexCounts = [2, 2]
    point3f[] points = [(0, 0, 0), (0, 0, 1), (1, 0, 0), (1, 0, 1)]
    int[] primvars:w = [7, 9] (interpolation = "uniform")
    int[] primvars:w:indices = {indices}
    string[] primvars:tag = ["a", "b"] (interpolation = "uniform")
    int[] primvars:tag:indices = [1, 0]
}}
""")
    if isinstance(want, str):
        with pytest.raises(GroomError, match=f"prim /c: {want}"):
            read_groom(str(path))
    else:
        groom = read_groom(str(path))
        assert {name: groom.curve_attributes[name].tolist() for name in want} == want


@pytest.mark.parametrize("interpolation,values,per", [("vertex", "[1, 2, 3]", "point, 4"),
                                                       ("uniform", "[1, 2, 3]", "curve, 2")])
def test_usd_primvar_of_the_wrong_length_names_it(tmp_path, interpolation, values, per):
    """A vertex or uniform primvar whose length is not the points' or the curves' is refused,
    named, not dropped; one with ``elementSize`` values a point reads as ``[P, elementSize]``."""
    path = tmp_path / "bad.usda"
    path.write_text(f"""#usda 1.0
def BasisCurves "c" {{
    uniform token type = "linear"
    int[] curveVertexCounts = [2, 2]
    point3f[] points = [(0, 0, 0), (0, 0, 1), (1, 0, 0), (1, 0, 1)]
    float[] primvars:w = {values} (interpolation = "{interpolation}")
}}
""")
    with pytest.raises(GroomError, match=f"prim /c: primvar 'w' \\({interpolation}\\) has 3 values; it needs "
                                         f"one per {per}"):
        read_groom(str(path))
    path.write_text("""#usda 1.0
def BasisCurves "c" {
    uniform token type = "linear"
    int[] curveVertexCounts = [2, 2]
    point3f[] points = [(0, 0, 0), (0, 0, 1), (1, 0, 0), (1, 0, 1)]
    float[] primvars:uv2 = [0, 1, 2, 3, 4, 5, 6, 7] (interpolation = "vertex"
                                                     elementSize = 2)
}
""")
    groom = read_groom(str(path))
    np.testing.assert_array_equal(groom.point_attributes["uv2"], np.arange(8, dtype=np.float32).reshape(4, 2))


def test_values_past_float32_are_refused_before_the_cast():
    """Float64 points or attributes that float32 cannot hold are refused, naming the point, with
    no numpy overflow warning on the way (a cast would make them infinities)."""
    import warnings

    points = np.zeros((4, 3))
    points[:, 2] = [0.0, 1.0, 0.0, 1.0]
    points[:2, 0] = 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        big = points.copy()
        big[3, 1] = 1e300
        with pytest.raises(GroomError, match=r"point 3 \(.*\) lies beyond float32's range"):
            Groom(big, [2, 2])
        with pytest.raises(GroomError, match="point attribute 'd' has a value of magnitude 1e\\+300 at point 1, "
                                             "beyond float32's range"):
            Groom(points, [2, 2], point_attributes={"d": np.array([0.0, 1e300, 0.0, 0.0])})
        with pytest.raises(GroomError, match="curve attribute 'e' has a value of magnitude 1e\\+40 at curve 0"):
            Groom(points, [2, 2], curve_attributes={"e": np.array([[1e40, 0.0], [0.0, 0.0]])})
    assert Groom(points, [2, 2], point_attributes={"d": np.full(4, 3e38)}).point_attributes["d"].max() == 3e38


def test_usd_keeps_wide_attributes_and_refuses_a_name_on_points_and_curves(tmp_path):
    """An attribute of more than 4 values a curve is written as a primvar with ``elementSize``
    and reads back as it was; a name that is both a point and a curve attribute (one primvar
    namespace a prim) is refused, naming it, and no file is left; the npz writer's clump colour
    (``displayColor``) leaves a groom's own vertex colour ``Cd`` as it was, through USD too."""
    rng = np.random.default_rng(0)
    points = rng.random((40, 3)).astype(np.float32)
    wide = rng.random((10, 5)).astype(np.float32)
    groom = Groom(points, np.full(10, 4, np.int32), point_attributes={"Cd": rng.random((40, 3)).astype(np.float32)},
                  curve_attributes={"v5": wide, "ids6": np.arange(60).reshape(10, 6)})
    result = extract_clumps(groom, min_clump_size=1)
    write_usd(str(tmp_path / "wide.usda"), groom, result)
    back = read_groom(str(tmp_path / "wide.usda"))
    np.testing.assert_array_equal(back.curve_attributes["v5"], wide)
    np.testing.assert_array_equal(back.curve_attributes["ids6"], np.arange(60).reshape(10, 6))
    np.testing.assert_array_equal(back.point_attributes["Cd"], groom.point_attributes["Cd"])

    write_npz(str(tmp_path / "step1.npz"), groom, result)
    step1 = read_groom(str(tmp_path / "step1.npz"))
    np.testing.assert_array_equal(step1.point_attributes["Cd"], groom.point_attributes["Cd"])
    write_usd(str(tmp_path / "step2.usda"), step1, extract_clumps(step1, min_clump_size=1))
    np.testing.assert_array_equal(read_groom(str(tmp_path / "step2.usda")).point_attributes["Cd"],
                                  groom.point_attributes["Cd"])

    clash = Groom(points, np.full(10, 4, np.int32), point_attributes={"foo": np.ones(40, np.float32)},
                  curve_attributes={"foo": np.arange(10, dtype=np.float32)})
    with pytest.raises(GroomError, match="attribute 'foo' is both a point and a curve attribute"):
        write_usd(str(tmp_path / "clash.usda"), clash, extract_clumps(clash, min_clump_size=1))
    assert sorted(os.listdir(tmp_path)) == ["step1.npz", "step2.usda", "wide.usda"]


@pytest.mark.parametrize("suffix", ["usda", "usdc"])
def test_usd_keeps_attributes_of_more_than_one_axis(tmp_path, suffix):
    """A ``(P, 3, 3)`` frame a point and a ``(C, 2, 4)`` value a curve read back in their shapes
    (USD holds them flat; the primvar's customData keeps the shape); a stage of another tool whose
    shape does not fit its values keeps them flat, and one without the shape reads as before."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    rng = np.random.default_rng(1)
    points = rng.random((40, 3)).astype(np.float32)
    frames = rng.random((40, 3, 3)).astype(np.float32)
    blocks = rng.random((10, 2, 4)).astype(np.float32)
    groom = Groom(points, np.full(10, 4, np.int32), point_attributes={"frame": frames},
                  curve_attributes={"block": blocks})
    path = str(tmp_path / f"frames.{suffix}")
    write_usd(path, groom, extract_clumps(groom, min_clump_size=1))
    back = read_groom(path)
    np.testing.assert_array_equal(back.point_attributes["frame"], frames)
    np.testing.assert_array_equal(back.curve_attributes["block"], blocks)

    other = str(tmp_path / f"other.{suffix}")
    stage = Usd.Stage.CreateNew(other)
    curves = UsdGeom.BasisCurves.Define(stage, "/hair")
    curves.CreateCurveVertexCountsAttr(Vt.IntArray([4] * 10))
    curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
    api = UsdGeom.PrimvarsAPI(curves.GetPrim())
    bad = api.CreatePrimvar("bad", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform, 6)
    bad.Set(Vt.FloatArray.FromNumpy(np.arange(60, dtype=np.float32)))
    bad.GetAttr().SetCustomDataByKey("warp_clumps:elementShape", Vt.IntArray([4, 4]))
    flat = api.CreatePrimvar("flat", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform, 9)
    flat.Set(Vt.FloatArray.FromNumpy(np.arange(90, dtype=np.float32)))
    huge = api.CreatePrimvar("huge", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform, 9)
    huge.Set(Vt.FloatArray.FromNumpy(np.arange(90, dtype=np.float32)))
    # (a product that wraps round to 9 in 64-bit integers)
    huge.GetAttr().SetCustomDataByKey("warp_clumps:elementShape", Vt.Int64Array([3, 5, 7378697629483820647]))
    stage.Save()
    back = read_groom(other)
    assert back.curve_attributes["bad"].shape == (10, 6) and back.curve_attributes["flat"].shape == (10, 9)
    assert back.curve_attributes["huge"].shape == (10, 9)


@pytest.mark.parametrize("suffix", ["usda", "usdc"])
def test_usd_keeps_the_kind_of_integer_bool_and_string_attributes_of_any_width(tmp_path, suffix):
    """Integers of more than one value an element stay integers (2**30 + 1 kept exactly: as
    float32 it was not), bools and strings of more than one stay whole (a bool (C, 2) was written
    flat without its element size and refused on reading; strings were written as their repr), and
    an attribute with no value an element is refused before anything is written."""
    rng = np.random.default_rng(2)
    points = rng.random((40, 3)).astype(np.float32)
    attributes = {"big": np.full((10, 3, 3), 2**30 + 1, np.int32), "pair": np.arange(20).reshape(10, 2),
                  "mask": rng.random((10, 2)) > 0.5, "names": np.array([["a", "bc"]] * 10),
                  "wide64": np.full((10, 2), 2**40, np.int64)}
    groom = Groom(points, np.full(10, 4, np.int32), curve_attributes=attributes)
    path = str(tmp_path / f"kinds.{suffix}")
    write_usd(path, groom, extract_clumps(groom, min_clump_size=1))
    back = read_groom(path).curve_attributes
    for name, values in attributes.items():
        np.testing.assert_array_equal(back[name], values)
        assert back[name].dtype.kind == values.dtype.kind, name
    empty = Groom(points, np.full(10, 4, np.int32), curve_attributes={"none": np.zeros((10, 0, 3), np.float32)})
    with pytest.raises(GroomFileError, match=r"curve attribute 'none' has no value a curve \(shape \(10, 0, 3\)\)"):
        write_usd(str(tmp_path / f"empty.{suffix}"), empty, extract_clumps(empty, min_clump_size=1))
    assert not (tmp_path / f"empty.{suffix}").exists()


def test_usdz_packages_read_and_time_codes_must_be_finite(tmp_path):
    """A ``.usdz`` package reads as the layer inside it; a time code that is not finite is
    refused, naming it, before the stage opens."""
    from pxr import Usd, UsdUtils

    groom = synthetic.head_hair(40, seed=0).groom
    write_usd(str(tmp_path / "g.usdc"), groom, extract_clumps(groom, min_clump_size=1))
    assert UsdUtils.CreateNewUsdzPackage(str(tmp_path / "g.usdc"), str(tmp_path / "g.usdz"))
    assert Usd.Stage.Open(str(tmp_path / "g.usdz"))
    np.testing.assert_array_equal(read_groom(str(tmp_path / "g.usdz")).points, groom.points)
    for bad in (float("nan"), float("inf"), "soon"):
        with pytest.raises(GroomFileError, match="is not a finite time code"):
            read_groom(str(tmp_path / "g.usdz"), time=bad)


def test_attributes_added_after_reading_usd_are_written_on_its_prims(tmp_path):
    """A groom read from USD and given new attributes in memory keeps them on the copied source
    prims (each prim its share of the curves and points), beside the source's own primvars."""
    groom = synthetic.head_hair(60, seed=1).groom
    write_usd(str(tmp_path / "src.usda"), groom, extract_clumps(groom, min_clump_size=1))
    read = read_groom(str(tmp_path / "src.usda"))
    read.curve_attributes["newattr"] = np.arange(read.curve_count, dtype=np.float32)
    read.point_attributes["pnew"] = np.arange(read.point_count, dtype=np.int32)
    write_usd(str(tmp_path / "out.usda"), read, extract_clumps(read, min_clump_size=1))
    back = read_groom(str(tmp_path / "out.usda"))
    np.testing.assert_array_equal(back.curve_attributes["newattr"], read.curve_attributes["newattr"])
    np.testing.assert_array_equal(back.point_attributes["pnew"], read.point_attributes["pnew"])
    np.testing.assert_array_equal(back.points, read.points)


def test_cli_refusals_are_one_line_before_anything_is_written(tmp_path):
    """A missing id attribute, a batch of no workers and (on a machine without CUDA) a CUDA batch
    are each one line on stderr, exit 2, and no output or folder."""
    import warp as wp

    src = tmp_path / "g.npz"
    write_npz(src, synthetic.head_hair(100, seed=1).groom)
    cases = [("extract", str(src), "-o", str(tmp_path / "out.usda"), "--clump-attribute", "clumpid"),
             ("batch", str(src), "-o", str(tmp_path / "o1"), "--workers", "0")]
    if not wp.get_cuda_device_count():
        cases.append(("batch", str(src), "-o", str(tmp_path / "o2"), "--device", "cuda:0"))
    for args in cases:
        done = run_cli(*args, cwd=tmp_path)
        assert done.returncode == 2 and done.stdout == "", (args, done.stdout)
        assert len(done.stderr.strip().splitlines()) == 1, (args, done.stderr)
    assert sorted(os.listdir(tmp_path)) == ["g.npz"]
