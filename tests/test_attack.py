"""Attacks from issue 12 and more: out-of-range indices, inputs overwritten, memory bombs, bad text,
coincident roots. Each case raises a GroomError naming the culprit or gives a correct result."""

import json
import os
import random
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import warp_clumps as wc
from warp_clumps import ClumpParams, Groom, GroomError, GroomFileError, extract_clumps, read_groom, synthetic, write_usd
from warp_clumps.cli import main

EXAMPLES = int(os.environ.get("WARP_CLUMPS_PROPERTY_EXAMPLES", "40"))


@pytest.fixture(scope="module")
def small():
    groom = synthetic.head_hair(200, seed=3).groom
    return groom, extract_clumps(groom)


def guides_in_range(groom, result):
    assert result.guideid.min() >= 0 and result.guideid.max() < groom.curve_count
    np.testing.assert_array_equal(result.clumpid[result.guideid], result.clumpid)


# ---- indices that feed kernels ----------------------------------------------------------------

@pytest.mark.parametrize("scale", [1e20, 1e21, 1e-22, 1e-30])
def test_coordinates_out_of_float32_range_are_refused_by_name(scale):
    pts = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0], [1, 0, 1]], np.float64) * scale
    with pytest.raises(GroomError, match=r"span .* supported is 1e-15 to 1e\+15"):
        Groom(pts.astype(np.float32), [2, 2])


@pytest.mark.parametrize("scale", [2e-15, 1e-14, 1e-12, 1e14])
def test_coordinates_at_the_range_ends_give_the_rescaled_partition(scale):
    groom = synthetic.head_hair(600, seed=2).groom
    extent = float((groom.points.max(0) - groom.points.min(0)).max())
    factor = scale / extent
    scaled = Groom((groom.points.astype(np.float64) * factor).astype(np.float32), groom.curve_vertex_counts)
    for mode in ("select", "generate"):
        base, got = extract_clumps(groom, mode=mode), extract_clumps(scaled, mode=mode)
        np.testing.assert_array_equal(got.clumpid, base.clumpid)
        # widths and radii scale with the groom (below 1e-12 units the squares' fixed-point scale
        # overflowed float32 and every radius was 0)
        np.testing.assert_allclose(got.clump_radius / factor, base.clump_radius, rtol=1e-4)
        np.testing.assert_allclose(got.clump_width / factor, base.clump_width, rtol=1e-4,
                                   atol=1e-4 * float(base.clump_width.max()))
        if mode == "select":
            np.testing.assert_array_equal(got.guideid, base.guideid)
            guides_in_range(scaled, got)


def test_points_all_at_one_place_are_accepted():
    result = extract_clumps(Groom(np.full((12, 3), 7.0, np.float32), [2] * 6), min_clump_size=1)
    assert result.clump_count == 1 and result.is_guide.sum() == 1


@pytest.mark.parametrize("name, value", [("straightness_bias", 1e39), ("length_bias", 1e300),
                                         ("length_bias", float("inf")), ("straightness_bias", float("nan")),
                                         ("length_bias", -1.0)])
def test_score_weights_out_of_range_are_refused(name, value):
    with pytest.raises(GroomError, match=name):
        ClumpParams(**{name: value})


def test_largest_score_weights_still_give_a_guide_per_clump(small):
    groom, _ = small
    result = extract_clumps(groom, straightness_bias=1e6, length_bias=1e6)
    guides_in_range(groom, result)
    assert result.is_guide.sum() == result.clump_count


@pytest.mark.parametrize("counts, match", [
    ([2**63 - 1, 2**63 - 1, 10], "curve 0 has 9223372036854775807 vertices, more than the 8 points"),
    (np.array([2**64 - 1, 1, 1], np.uint64), "curve 0 has 18446744073709551615 vertices"),
    ([2**31, 4, 4], "curve 0 has 2147483648 vertices"),
    (np.array([1e19, 4.0, 4.0]), "curve 0 has 1e\\+19 vertices"),
    ([True, True], "dtype bool"),
])
def test_vertex_counts_that_overflow_are_refused(counts, match):
    with pytest.raises(GroomError, match=match):
        Groom(np.zeros((8, 3), np.float32), counts)


def test_one_outlier_point_does_not_move_the_neighbour_radius():
    from warp_clumps.device_groom import upload_groom
    from warp_clumps.neighbours import RootGroups, _initial_radius

    groom = synthetic.head_hair(3000, seed=1).groom
    moved_points = groom.points.copy()
    moved_points[0] = [1e4, 1e4, 1e4]  # the root of curve 0
    moved = Groom(moved_points, groom.curve_vertex_counts)
    radii = [_initial_radius(RootGroups(upload_groom(g)).position, 16) for g in (groom, moved)]
    assert radii[1] == pytest.approx(radii[0], rel=0.05)
    base, got = extract_clumps(groom).clumpid, extract_clumps(moved).clumpid
    from warp_clumps.metrics import adjusted_rand_index

    assert adjusted_rand_index(base[1:], got[1:]) > 0.98


@pytest.mark.parametrize("layout", ["one_root", "every_root_twice", "half_at_one_root"])
def test_coincident_roots_never_join_separated_curves(layout):
    """Curves that share roots: two fans of directions, 300 curves; a clump never mixes them."""
    n = 300
    rng = np.random.default_rng(4)
    direction = np.where(np.arange(n)[:, None] < n // 2, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    direction = direction + rng.normal(0, 0.002, (n, 3))
    if layout == "one_root":
        roots = np.zeros((n, 3))
    elif layout == "every_root_twice":
        roots = np.repeat(rng.random((n // 2, 3)) * 0.01, 2, axis=0)
    else:
        roots = np.concatenate([np.zeros((n // 2, 3)), rng.random((n - n // 2, 3)) * 0.01])
    steps = np.linspace(0, 1, 6)
    pts = (roots[:, None] + steps[None, :, None] * direction[:, None]).reshape(-1, 3)
    groom = Groom(pts.astype(np.float32), np.full(n, 6))
    result = extract_clumps(groom, min_clump_size=1, max_member_distance=0)
    guides_in_range(groom, result)
    # no clump mixes the fans
    assert not set(result.clumpid[: n // 2]) & set(result.clumpid[n // 2:])
    if layout == "one_root":  # each curve links to the ones that follow it: each fan is one clump
        assert result.clump_count == 2


# ---- point 6: everything foreign is a GroomError ---------------------------------------------

def test_foreign_inputs_raise_groom_error(small, tmp_path):
    groom, result = small
    with pytest.raises(GroomError, match="points cannot be read"):
        Groom([[0, 0, 0], [1, 1]], [2])
    with pytest.raises(GroomError, match="point_attributes must be a mapping"):
        Groom(np.zeros((2, 3)), [2], point_attributes=[1, 2])
    with pytest.raises(GroomError, match="curve attribute 'w' cannot be read"):
        Groom(np.zeros((2, 3)), [1, 1], curve_attributes={"w": [[1], [1, 2]]})
    with pytest.raises(GroomError, match="params must be a warp_clumps.ClumpParams"):
        extract_clumps(groom, params={"threshold": 0.1})
    with pytest.raises(GroomError, match="expected a warp_clumps.ClumpResult"):
        write_usd(tmp_path / "x.usda", groom, object())
    with pytest.raises(GroomError, match="expected a warp_clumps.Groom"):
        write_usd(tmp_path / "x.usda", object(), result)
    for ids in (np.full(groom.curve_count, 2**64 - 1, np.uint64), np.full(groom.curve_count, 1e19)):
        with pytest.raises(GroomError, match="outside the int64 range"):
            extract_clumps(groom, clump_ids=ids)
    assert not list(tmp_path.iterdir())


def test_ply_with_duplicate_property_or_element(tmp_path):
    base = (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
            b"%selement strand 1\nproperty int nsegs\nend_header\n0 0 0\n0 0 1\n1\n")
    for extra, match in ((b"property float x\n", "property 'x' of element 'vertex' is declared twice"),
                         (b"element vertex 1\nproperty float x\n", "element 'vertex' is declared twice")):
        path = tmp_path / "dup.ply"
        path.write_bytes(base.replace(b"%s", extra))
        with pytest.raises(GroomFileError, match=match):
            read_groom(path)
    path.write_bytes(base.replace(b"%s", b""))
    assert read_groom(path).curve_count == 1


def test_npz_with_impossible_groom_names_the_file(tmp_path):
    path = tmp_path / "bad.npz"
    np.savez(path, points=np.zeros((3, 3), np.float32), curve_vertex_counts=np.array([5]))
    with pytest.raises(GroomFileError, match=r"bad.npz: curve 0 has 5 vertices"):
        read_groom(path)


# ---- memory bombs ------------------------------------------------------------------------------

def test_npz_zip_bomb_is_refused_before_inflating(tmp_path):
    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        with archive.open("points.npy", "w", force_zip64=True) as member:
            np.lib.format.write_array_header_1_0(member, {"descr": "<f4", "fortran_order": False,
                                                          "shape": (30_000_000, 3)})
            chunk = bytes(1 << 20)
            for _ in range(344):
                member.write(chunk)
        with archive.open("curve_vertex_counts.npy", "w") as member:
            np.lib.format.write_array(member, np.array([2]))
    assert path.stat().st_size < 1 << 20
    with pytest.raises(GroomFileError, match="zip directory declares"):
        read_groom(path)


def test_npz_array_header_larger_than_its_entry_is_refused(tmp_path):
    path = tmp_path / "lie.npz"
    with zipfile.ZipFile(path, "w") as archive:
        with archive.open("points.npy", "w") as member:
            np.lib.format.write_array_header_1_0(member, {"descr": "<f4", "fortran_order": False, "shape": (2**40, 3)})
        with archive.open("curve_vertex_counts.npy", "w") as member:
            np.lib.format.write_array(member, np.array([2]))
    with pytest.raises(GroomFileError, match=r"claims shape \(1099511627776, 3\)"):
        read_groom(path)


def usdc_bytes(tmp_path, groom, result):
    path = tmp_path / "seed.usdc"
    write_usd(path, groom, result)
    return path.read_bytes()


def read_in_subprocess(path: Path) -> tuple[str, int]:
    """Read a file in a fresh process (itself under a 4 GiB address-space limit, so that a bomb
    cannot take the machine); return its outcome and its peak RSS in bytes."""
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))

    code = ("import resource, sys, warp_clumps as wc\n"
            "try:\n    wc.read_groom(sys.argv[1]); out = 'read'\n"
            "except wc.GroomFileError: out = 'GroomFileError'\n"
            "except BaseException as exc: out = type(exc).__name__\n"
            "print(out, max(resource.getrusage(w).ru_maxrss for w in (resource.RUSAGE_SELF, "
            "resource.RUSAGE_CHILDREN)) * 1024)\n")
    done = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=300,
                          check=False, preexec_fn=limit)
    if done.returncode != 0 or not done.stdout.split():
        return f"exit {done.returncode}", 0
    outcome, rss = done.stdout.split()[-2:]
    return outcome, int(rss)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the address-space cap is Linux only")
def test_usdc_with_huge_array_count_is_refused_within_a_bounded_memory(tmp_path, small):
    groom, result = small
    data = bytearray(usdc_bytes(tmp_path, groom, result))
    # 8-byte-aligned words that look like array sizes, one at a time, set to 201M: an array of
    # that many vec3f would take 2.4 GB (under the 4 GiB the test allows, over the 1 GB asserted)
    tried = 0
    for at in range(88, len(data) - 8, 8):
        word = int.from_bytes(data[at:at + 8], "little")
        if not 100 <= word <= 100000:
            continue
        bomb = bytearray(data)
        bomb[at:at + 4] = b"\x00\x00\x00\x0c"
        path = tmp_path / "bomb.usdc"
        path.write_bytes(bytes(bomb))
        outcome, rss = read_in_subprocess(path)
        assert outcome in ("read", "GroomFileError"), (at, outcome)
        assert rss < 1 << 30, (at, rss)
        tried += 1
        if tried == 3:
            break
    assert tried


def test_usda_that_is_not_utf8_names_the_byte(tmp_path, small):
    groom, result = small
    path = tmp_path / "bad.usda"
    write_usd(path, groom, result)
    data = bytearray(path.read_bytes())
    data[500] = 0xcb
    path.write_bytes(bytes(data))
    with pytest.raises(GroomFileError, match="byte 500: a .usda text layer must be UTF-8"):
        read_groom(path)


def test_usd_with_points_only_as_time_samples_suggests_time(tmp_path):
    """Points only as time samples: one sample (a frame of a cache) is the groom; with two or more
    a time must be named, inside their range."""
    from pxr import Usd, UsdGeom, Vt

    path = tmp_path / "animated.usda"
    stage = Usd.Stage.CreateNew(str(path))
    curves = UsdGeom.BasisCurves.Define(stage, "/hair")
    curves.CreateCurveVertexCountsAttr(Vt.IntArray([2]))
    curves.CreatePointsAttr().Set(Vt.Vec3fArray([(0, 0, 0), (0, 0, 1)]), 1001.0)
    stage.GetRootLayer().Save()
    np.testing.assert_array_equal(read_groom(path).points, [[0, 0, 0], [0, 0, 1]])
    curves.GetPointsAttr().Set(Vt.Vec3fArray([(0, 0, 0), (0, 0, 2)]), 1002.0)
    stage.GetRootLayer().Save()
    with pytest.raises(GroomFileError,
                       match=r"points of /hair exist only as time samples \(1001 to 1002\): pass a time"):
        read_groom(path)
    assert read_groom(path, time=1002.0).points[1, 2] == 2.0
    # beside it, a prim of one sample is static: it is read at any time, and with no time the
    # animated one is named, not skipped
    still = UsdGeom.BasisCurves.Define(stage, "/still")
    still.CreateCurveVertexCountsAttr(Vt.IntArray([2]))
    still.CreatePointsAttr().Set(Vt.Vec3fArray([(1, 0, 0), (1, 0, 1)]), 5.0)
    stage.GetRootLayer().Save()
    with pytest.raises(GroomFileError, match="points of /hair exist only as time samples"):
        read_groom(path)
    both = read_groom(path, time=1001.5)
    assert both.curve_count == 2 and both.points[2:].tolist() == [[1, 0, 0], [1, 0, 1]]
    with pytest.raises(GroomFileError, match=r"time 99 lies outside the time samples of prim /hair's points "
                                             r"\(1001 to 1002\)"):
        read_groom(path, time=99)


def sampled_curves(path, prim, groom, times):
    """A USD file of one BasisCurves prim whose points are time samples only (moved by ``t``)."""
    from pxr import Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateNew(str(path))
    curves = UsdGeom.BasisCurves.Define(stage, prim)
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(groom.curve_vertex_counts))
    attr = curves.CreatePointsAttr()
    for t in times:
        attr.Set(Vt.Vec3fArray.FromNumpy(groom.points + np.float32(t if len(times) > 1 else 0.0)), t)
    stage.GetRootLayer().Save()


def test_a_one_sample_cache_frame_goes_through_the_batch(tmp_path):

    from warp_clumps.batch import run_batch

    path = tmp_path / "walk.1001.usd"
    sampled_curves(path, "/hair", synthetic.head_hair(300, seed=1).groom, [1001.0])
    summary = run_batch([str(path)], tmp_path / "out", workers=1, device="cpu")
    (entry,) = summary.entries
    assert entry["status"] == "ok", entry
    assert read_groom(tmp_path / "out" / "walk.1001.usd").curve_count == 300


# ---- reader fuzzing for USD (the other readers' are in test_reliability.py) --------------------

def mutate(original: bytes, ext: str, rng: random.Random) -> bytes:
    """Truncation, overwritten bytes, a count word set to 0xffffffff, junk, or (text) bytes that are not UTF-8."""
    data = bytearray(original)
    kind = rng.randrange(5)
    if kind == 0:
        return bytes(data[: rng.randrange(len(data))])
    if kind == 1:
        at = rng.randrange(len(data))
        data[at:at + 8] = bytes(rng.getrandbits(8) for _ in range(8))
    elif kind == 2:
        at = rng.randrange(len(data) - 4)
        data[at:at + 4] = b"\xff\xff\xff\xff"
    elif kind == 3:
        data += bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 64)))
    else:
        for _ in range(rng.randint(1, 8)):
            data[rng.randrange(len(data))] = rng.choice([0x80, 0xc3, 0xff, 0x00, ord("["), ord("9")])
    return bytes(data)


@pytest.mark.parametrize("ext", [".usda", ".usdc"])
def test_mutated_usd_only_raises_groom_file_error(tmp_path, small, ext):
    groom, result = small
    seed_path = tmp_path / f"seed{ext}"
    write_usd(seed_path, groom, result)
    original = seed_path.read_bytes()
    rng = random.Random(ext)
    for _ in range(EXAMPLES):
        path = tmp_path / f"fuzz{ext}"
        path.write_bytes(mutate(original, ext, rng))
        try:
            groom_read = read_groom(path)
        except GroomFileError:
            continue
        assert groom_read.curve_count >= 1


# ---- output safety ------------------------------------------------------------------------------

@pytest.fixture()
def hair_file(tmp_path):
    data = Path(__file__).resolve().parent / "data" / "ct2hair_samples" / "Bangs_100.hair"
    path = tmp_path / "in.hair"
    path.write_bytes(data.read_bytes())
    return path


@pytest.mark.parametrize("flags", [["--preview", "{in}"], ["--report", "{in}"], ["--report", "{out}"],
                                   ["--preview", "{out}"], ["--preview", "{tmp}/missing/p.png"],
                                   ["--report", "{tmp}"]])
def test_cli_refuses_bad_outputs_before_the_job_and_writes_nothing(tmp_path, hair_file, capsys, flags):
    before = hair_file.read_bytes()
    out = tmp_path / "out.usda"
    args = [f.format(**{"in": hair_file, "out": out, "tmp": tmp_path}) for f in flags]
    assert main(["extract", str(hair_file), "-o", str(out), "-q", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warp-clumps: error:")
    assert hair_file.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.hair"]


def test_cli_failure_after_the_job_leaves_no_output(tmp_path, hair_file, capsys, monkeypatch):
    from warp_clumps import preview

    def broken(*args, **kwargs):
        raise GroomError("the preview needs matplotlib")

    monkeypatch.setattr(preview, "write_preview", broken)
    out = tmp_path / "out.usda"
    assert main(["extract", str(hair_file), "-o", str(out), "-q", "--preview", str(tmp_path / "p.png"),
                 "--report", str(tmp_path / "r.json")]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.hair"]


@pytest.mark.parametrize("name", ["a b", "1x", "curve-width"])
def test_attribute_names_usd_cannot_take_are_refused_before_the_job(tmp_path, name, capsys, monkeypatch):
    """USD refused such a primvar name only when the file was written, after the whole job, in two
    lines naming the writer's partial file; .npz takes any name."""
    groom = synthetic.head_hair(60, seed=1).groom
    source = tmp_path / "in.npz"
    np.savez(source, points=groom.points, curve_vertex_counts=groom.curve_vertex_counts,
             **{f"curve:{name}": np.ones(groom.curve_count)})
    ran = []
    monkeypatch.setattr("warp_clumps.extract.extract_clumps", lambda *a, **k: ran.append(1))
    out = tmp_path / "out.usda"
    assert main(["extract", str(source), "-o", str(out), "-q"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"warp-clumps: error: {out}: curve attribute {name!r} cannot be written to USD: a primvar name is "
        f"letters, digits and _ (not first a digit), in parts joined by ':'; rename it, or write .npz"]
    assert not ran and sorted(p.name for p in tmp_path.iterdir()) == ["in.npz"]
    monkeypatch.undo()
    read = read_groom(str(source))
    with pytest.raises(GroomFileError, match=f"curve attribute {name!r} cannot be written to USD"):
        write_usd(str(out), read, extract_clumps(read))
    assert main(["extract", str(source), "-o", str(tmp_path / "out.npz"), "-q"]) == 0
    with pytest.raises(GroomError, match="a curve attribute has an empty name"):
        Groom(groom.points, groom.curve_vertex_counts, curve_attributes={"": np.ones(groom.curve_count)})


def test_a_writers_error_names_the_users_path_not_the_partial_file(tmp_path, hair_file, capsys, monkeypatch):
    from warp_clumps import io

    def refuse(path, groom, result):
        raise GroomFileError(f"{path}: could not write USD: no room")

    monkeypatch.setattr(io, "write_usd", refuse)
    out = tmp_path / "out.usda"
    assert main(["extract", str(hair_file), "-o", str(out), "-q"]) == 2
    assert capsys.readouterr().err.strip() == f"warp-clumps: error: {out}: could not write USD: no room"


def test_results_kept_on_the_device_are_written_as_host_ones(tmp_path):
    from warp_clumps.preview import write_preview

    groom = synthetic.head_hair(200, seed=3).groom
    on_device = extract_clumps(wc.upload_groom(groom, "cpu"), device_arrays=True)
    assert on_device.on_device
    write_usd(str(tmp_path / "d.usda"), groom, on_device)
    wc.write_npz(str(tmp_path / "d.npz"), groom, on_device)
    write_usd(str(tmp_path / "h.usda"), groom, on_device.to_host())
    assert (tmp_path / "d.usda").read_bytes() == (tmp_path / "h.usda").read_bytes()
    np.testing.assert_array_equal(read_groom(str(tmp_path / "d.npz")).curve_attributes["clumpid"],
                                  on_device.to_host().clumpid)
    pytest.importorskip("matplotlib")
    write_preview(str(tmp_path / "d.png"), groom, on_device)
    assert (tmp_path / "d.png").stat().st_size > 0


def test_cli_writes_all_outputs_and_removes_stale_partials(tmp_path, hair_file):
    out = tmp_path / "out.usda"
    # the last: the USD writer's partial name around the CLI's, as a run killed mid-write leaves it
    stale = [tmp_path / ".out.999999999.partial.usda", tmp_path / ".out.usda.999999999.partial.usda",
             tmp_path / "r.json.999999999.partial.json",
             tmp_path / "..out.usda.999999999.partial.999999999.partial.usda"]
    # not ours, or written by a process that runs (this one's parent)
    keep = [tmp_path / ".out.usda.notapid.partial.usda", tmp_path / f".out.usda.{os.getppid()}.partial.usda",
            tmp_path / f"..out.usda.999999999.partial.{os.getppid()}.partial.usda"]
    for path in [*stale, *keep]:
        path.write_text("left by a killed run")
    assert main(["extract", str(hair_file), "-o", str(out), "-q", "--report", str(tmp_path / "r.json")]) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(["in.hair", "out.usda", "r.json", *(p.name for p in keep)])


def test_cli_refuses_prim_and_time_for_non_usd_input_and_empty_demo(tmp_path, hair_file):
    assert main(["extract", str(hair_file), "-o", str(tmp_path / "o.usda"), "-q", "--time", "3"]) == 2
    assert main(["demo", "-o", str(tmp_path / "demo"), "-q", "--curves", "0"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.hair"]


def test_write_usd_refuses_to_replace_its_source(tmp_path, small):
    groom, result = small
    src = tmp_path / "src.usda"
    write_usd(src, groom, result)
    before = src.read_bytes()
    read = read_groom(src)
    with pytest.raises(GroomFileError, match="the file the groom was read from"):
        write_usd(src, read, extract_clumps(read))
    with pytest.raises(GroomFileError, match="the file the groom was read from"):
        wc.write_npz(src, read)
    assert src.read_bytes() == before


# ---- slow: coincident roots at scale -------------------------------------------------------------

@pytest.mark.slow
def test_a_million_curves_at_one_root_match_the_oracle_rows():
    from warp_clumps.device_groom import upload_groom
    from warp_clumps.neighbours import nearest_roots

    n = 1_000_000
    pts = np.zeros((2 * n, 3), np.float32)
    pts[1::2, 2] = 1.0
    dg = upload_groom(Groom(pts, np.full(n, 2)))
    index = nearest_roots(dg, 16).index.numpy()
    # all at distance 0: the 16 rows that follow, wrapping around, listed in row order
    want = np.sort((np.arange(n)[:, None] + np.arange(1, 17)[None, :]) % n, axis=1)
    np.testing.assert_array_equal(index, want)


def test_neighbour_search_reports_progress_between_rounds():
    from warp_clumps.device_groom import upload_groom
    from warp_clumps.neighbours import nearest_roots

    rng = np.random.default_rng(8)
    # a sparse lattice and a dense patch: curves need several rounds (wider and narrower)
    roots = np.concatenate([rng.integers(0, 64, (300, 3)).astype(np.float64),
                            rng.integers(0, 8, (300, 3)) / 1024.0 + 30.0])
    pts = np.repeat(roots, 2, axis=0)
    pts[1::2] += [0, 0, 1]
    seen = []
    nearest_roots(upload_groom(Groom(pts.astype(np.float32), np.full(600, 2))), 9,
                  progress=lambda stage, fraction: seen.append((stage, fraction)))
    assert seen and {stage for stage, _ in seen} == {"neighbours"}
    fractions = [f for _, f in seen]
    assert fractions == sorted(fractions) and 0.0 < fractions[0] and fractions[-1] < 1.0


@pytest.mark.parametrize("flag, name", [("--preview", "p.jpg"), ("--preview", "p"), ("--report", "r.png"),
                                        ("--report", "r.txt")])
def test_cli_refuses_a_preview_or_report_of_another_format(tmp_path, hair_file, flag, name, capsys):
    out = tmp_path / "out.usda"
    assert main(["extract", str(hair_file), "-o", str(out), "-q", flag, str(tmp_path / name)]) == 2
    assert "must end in" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.hair"]


@pytest.mark.parametrize("argv, says", [
    (["extract", "IN", "-o", "OUT/o.usda", "--neighbours", "1.5"], "invalid int value"),
    (["extract", "OUT", "-o", "OUT/o.usda"], "is a folder, not a groom file"),
    (["demo", "-o", "IN"], "is a file; the demo writes into a folder"),
])
def test_cli_usage_and_path_errors_are_one_line(tmp_path, hair_file, argv, says):
    argv = [a.replace("IN", str(hair_file)).replace("OUT", str(tmp_path)) for a in argv]
    done = subprocess.run([sys.executable, "-m", "warp_clumps", *argv], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert says in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_cli_warnings_name_the_flags(tmp_path):
    """The command line's warnings name its flags (``--min-clump-size``), not the Python
    parameters the library's messages name (``min_clump_size``); the report keeps the library's."""
    from warp_clumps.cli import flag_names

    assert flag_names("lower min_clump_size to leave them apart; min_clump_size=5, threshold 0.1") == (
        "lower --min-clump-size to leave them apart; --min-clump-size=5, threshold 0.1")
    assert flag_names("raise threshold (--threshold) and max_member_distance (--max-member-distance, which") == (
        "raise --threshold and --max-member-distance (which")
    # a value out of range names the flag, one-word names too (elsewhere those are ordinary words)
    assert flag_names("parameter threshold=-1.0 must be >= 0.0") == "parameter --threshold=-1.0 must be >= 0.0"
    assert flag_names("parameter min_clump_size=0 must be >= 1") == "parameter --min-clump-size=0 must be >= 1"
    # a parameter's name inside a path or file name stays as it is
    assert flag_names("/runs/min_clump_size/clump_count.tfx: line 3: lower min_clump_size") == (
        "/runs/min_clump_size/clump_count.tfx: line 3: lower --min-clump-size")
    report = tmp_path / "r.json"
    done = subprocess.run([sys.executable, "-m", "warp_clumps", "demo", "-o", str(tmp_path / "out"), "--kind",
                           "sparse_guides", "--curves", "400", "--min-clump-size", "80", "--report", str(report)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    warned = [line for line in done.stderr.splitlines() if line.startswith("WARNING:")]
    assert warned and all("min_clump_size" not in line for line in warned), done.stderr
    assert "--min-clump-size" in warned[0]
    assert any("min_clump_size" in message for message in json.loads(report.read_text())["warnings"])


def test_cli_says_every_file_it_wrote_and_refuses_a_demo_too_large(tmp_path, capsys):
    """The closing line names each output (the report too); a demo larger than the command makes
    is refused in one line with status 2, before anything is made or written."""
    from warp_clumps.cli import DEMO_MAX_CURVES

    out = tmp_path / "out"
    assert main(["demo", "-o", str(out), "--kind", "sparse_guides", "--curves", "300",
                 "--report", str(tmp_path / "r.json")]) == 0
    said = capsys.readouterr()
    wrote = f"wrote {out / 'demo.usda'}, {out / 'demo.png'} and {tmp_path / 'r.json'} ("
    assert wrote in said.out + said.err
    assert main(["demo", "-o", str(tmp_path / "big"), "--curves", str(DEMO_MAX_CURVES + 1)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--curves {DEMO_MAX_CURVES + 1}: the demo makes 1 to" in err
    assert not (tmp_path / "big").exists()


def test_cli_says_when_the_host_runs_out_of_memory(tmp_path, capsys, monkeypatch):
    """Running out of host memory is one line that says so (status 1), not a traceback."""
    from warp_clumps import synthetic as synthetic_module

    def no_memory(*args, **kwargs):
        raise MemoryError("Unable to allocate 74.5 GiB")

    monkeypatch.setattr(synthetic_module, "make_groom", no_memory)
    assert main(["demo", "-o", str(tmp_path / "out"), "--curves", "100"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "out of host memory (Unable to allocate 74.5 GiB)" in err
    assert not (tmp_path / "out").exists()


def test_a_search_far_costlier_than_the_defaults_is_said_before_the_job(caplog):
    """Every sample searched against every segment of many samples (search_window=0 grows as the
    square of samples) is warned of before the job starts and kept once in the result's warnings;
    the defaults and a window over many samples are not."""
    from warp_clumps.extract import search_cost_warning

    assert search_cost_warning(ClumpParams()) is None
    assert search_cost_warning(ClumpParams(samples=64, search_window=0)) is None  # 36x
    assert "a window bounds it (search_window=3 searches 7 segments)" in search_cost_warning(
        ClumpParams(samples=128, search_window=0))
    assert "fewer samples cut it" in search_cost_warning(ClumpParams(samples=1024))
    groom = synthetic.head_hair(300, seed=1).groom
    started = []
    with caplog.at_level("WARNING"):
        result = extract_clumps(groom, samples=128, search_window=0,
                                progress=lambda stage, fraction: started.append(("search_window=0" in caplog.text)))
    assert started and started[0], "warned before the job's first progress report"
    assert sum("search_window=0 with samples=128" in m for m in result.stats["warnings"]) == 1
    assert caplog.text.count("search_window=0 with samples=128") == 1


def test_cli_in_process_leaves_the_callers_logging_as_it_was(tmp_path, capsys):
    """``main()`` called from a script names flags in its own warnings only: the caller's handler
    keeps no filter, and the library's later warnings name its parameters again; errors name flags."""
    import logging

    handler = logging.StreamHandler()
    logging.getLogger().addHandler(handler)
    try:
        assert main(["demo", "-o", str(tmp_path / "out"), "--kind", "sparse_guides", "--curves", "400",
                     "--min-clump-size", "40", "-q"]) == 0
        assert handler.filters == []
        assert main(["demo", "-o", str(tmp_path / "out2"), "--curves", "50", "--min-clump-size", "0", "-q"]) == 2
        assert "--min-clump-size=0" in capsys.readouterr().err
    finally:
        logging.getLogger().removeHandler(handler)


def test_no_writer_replaces_a_layer_the_input_is_composed_from(tmp_path):
    """The output named as a sublayer of the input stage (its data) is refused by both writers."""
    from pxr import Usd

    from warp_clumps import animated

    data = tmp_path / "data.usda"
    sampled_curves(data, "/root/hair", synthetic.head_hair(200, seed=2).groom, [1.0, 2.0, 3.0])
    top = tmp_path / "top.usda"
    layer = Usd.Stage.CreateNew(str(top))
    layer.GetRootLayer().subLayerPaths.append("data.usda")
    layer.GetRootLayer().Save()
    before = data.read_bytes()
    with pytest.raises(GroomFileError, match=r"data\.usda: is a layer of .*top\.usda; the input is never replaced"):
        animated.extract_animated(top, data)
    static = read_groom(top, time=2)
    with pytest.raises(GroomFileError, match="is a layer of"):
        write_usd(data, static, extract_clumps(static))
    # the command line writes through a partial file: it checks before the job
    done = subprocess.run([sys.executable, "-m", "warp_clumps", "extract", str(top), "-o", str(data), "--time", "2"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 2 and "is a layer of" in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert data.read_bytes() == before
