"""Bad input, edge cases, property tests, reader fuzzing and output safety."""

import os
import random
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import warp_clumps as wc
from warp_clumps import ClumpParams, Groom, GroomError, GroomFileError, extract_clumps, read_groom, synthetic, write_usd

DATA = Path(__file__).resolve().parent / "data"
EXAMPLES = int(os.environ.get("WARP_CLUMPS_PROPERTY_EXAMPLES", "40"))


# ---- bad groom data -------------------------------------------------------------------------

@pytest.mark.parametrize("points, counts, match", [
    (np.array([[0, 0, np.nan], [0, 0, 1]], np.float32), [2], "curve 0 has a non-finite point"),
    (np.array([[0, 0, 0], [0, 0, np.inf], [1, 1, 1]], np.float32), [1, 2], "curve 1 has a non-finite point"),
    (np.zeros((4, 3), np.float32), [2, 1], "add up to 3 points but 4"),
    (np.zeros((4, 3), np.float32), [2, 0, 2], "curve 1 has 0 vertices"),
    (np.zeros((4, 3), np.float32), [5, -1], "curve 1 has -1 vertices"),
    (np.zeros((4, 2), np.float32), [4], r"shape \(4, 2\)"),
    (np.zeros((4, 3), np.float32), [[4]], "curve_vertex_counts has shape"),
    (np.zeros((4, 3), np.float32), np.array([2.5, 1.5]), "curve 0 has 2.5 vertices; a vertex count is a whole number"),
    (np.array([["a", "b", "c"]]), [1], "dtype <U1"),
    (np.zeros((0, 3), np.float32), [], "no curves"),
])
def test_bad_groom_data_names_the_fault(points, counts, match):
    with pytest.raises(GroomError, match=match):
        Groom(points, counts)


def test_bad_attributes_name_the_attribute():
    pts = np.zeros((3, 3), np.float32)
    with pytest.raises(GroomError, match="point attribute 'width' has length 2; expected 3"):
        Groom(pts, [3], point_attributes={"width": np.ones(2)})
    with pytest.raises(GroomError, match="curve attribute 'density' has length 3; expected 1"):
        Groom(pts, [3], curve_attributes={"density": np.ones(3)})
    with pytest.raises(GroomError, match="point attribute 'width' has a value of magnitude 1e\\+300 at point 2"):
        Groom(pts, [3], point_attributes={"width": np.array([0.0, np.inf, 1e300])})
    with pytest.raises(GroomError, match="clump_ids has dtype"):
        extract_clumps(Groom(pts, [1, 1, 1]), clump_ids=np.array(["a", "b", "c"]))
    with pytest.raises(GroomError, match="non-integer id"):
        extract_clumps(Groom(pts, [1, 1, 1]), clump_ids=np.array([0.0, 1.5, 2.0]))
    with pytest.raises(GroomError, match="expects a warp_clumps.Groom"):
        extract_clumps(pts)


# ---- edge cases real grooms contain -----------------------------------------------------------

def test_a_nan_in_an_attribute_refuses_nothing_but_its_average(caplog):
    """A primvar with a NaN (a sim's velocities, say) must not refuse the groom: selected guides
    copy their own curve's values; generated ones leave that attribute out and say so, and keep
    the others as if it were not there."""
    sg = synthetic.head_hair(300, seed=2)
    points, counts = sg.groom.points, sg.groom.curve_vertex_counts
    curve_of_point = np.repeat(np.arange(len(counts)), counts)
    good = {"Cd": np.tile(curve_of_point[:, None] % 7, (1, 3)).astype(np.float32)}
    velocity = np.zeros((len(points), 3), np.float32)
    velocity[5, 1] = np.nan
    density = np.ones(len(counts), np.float32)
    density[3] = np.inf
    plain = Groom(points, counts, point_attributes=good)
    with_nan = Groom(points, counts, point_attributes={**good, "v": velocity}, curve_attributes={"density": density})
    for mode in ("select", "generate"):
        want = extract_clumps(plain, mode=mode)
        with caplog.at_level("WARNING", logger="warp_clumps"):
            got = extract_clumps(with_nan, mode=mode)
        np.testing.assert_array_equal(got.clumpid, want.clumpid)
        np.testing.assert_array_equal(got.guides.point_attributes["Cd"], want.guides.point_attributes["Cd"])
        left_out = [w for w in got.stats["warnings"] if "NaN or infinite" in w]
        if mode == "select":
            assert not left_out
            rows = got.guides.point_attributes["v"]
            assert rows.shape == (got.guides.point_count, 3)
            assert np.isnan(rows).sum() == (1 if got.is_guide[curve_of_point[5]] else 0)
        else:
            assert "v" not in got.guides.point_attributes and "density" not in got.guides.curve_attributes
            assert left_out == ["point attribute 'v' has a NaN or infinite value: the generated guides have no 'v'",
                                "curve attribute 'density' has a NaN or infinite value: the generated guides "
                                "have no 'density'"]
            assert all(message in caplog.text for message in left_out)

def test_one_point_and_zero_length_curves():
    pts = np.array([[0, 0, 0], [0.01, 0, 0], [0.01, 0, 0], [0.01, 0, 0], [1, 0, 0], [1, 0, 1]], np.float32)
    for mode in ("select", "generate"):
        result = extract_clumps(Groom(pts, [1, 3, 2]), mode=mode)
        assert result.clumpid.shape == (3,)
        assert np.isfinite(result.clump_width).all() and np.isfinite(result.clump_radius).all()


def test_duplicate_curves_share_a_clump():
    pts, counts = np.tile(np.array([[0, 0, 0], [0, 0, 1]], np.float32), (6, 1)), [2] * 6
    result = extract_clumps(Groom(pts, counts), min_clump_size=1)
    assert result.clump_count == 1 and result.is_guide.sum() == 1 and result.is_guide[0]


@pytest.mark.parametrize("copies", [2, 5, 20])
def test_a_groom_of_copies_clumps_its_strands_together_and_says_so(copies):
    """Every curve of a groom present several times (instanced, or merged in twice): the 4th
    nearest root was a copy (spacing 0 from 4 copies on), and the 16 nearest roots were copies
    of three or four places, so clumps were single strands (ponytail_side x10: 2516 clumps of
    1.2 strands). Now the spacing is the groom's own, every copy set sits in one clump with
    other strands, and a warning names the shared roots."""
    from pathlib import Path

    from warp_clumps import read_groom

    groom = read_groom(Path(__file__).parent / "data" / "tressfx" / "ponytail_side.tfx")
    once = extract_clumps(groom)
    c = groom.curve_count
    tiled = Groom(np.tile(groom.points, (copies, 1)), np.tile(groom.curve_vertex_counts, copies))
    result = extract_clumps(tiled)
    assert result.stats["root_spacing"] == pytest.approx(once.stats["root_spacing"], rel=1e-6)
    ids = result.clumpid.reshape(copies, c)
    assert (ids == ids[0]).all()  # a strand's copies share its clump
    strands = np.array([np.unique(np.flatnonzero(ids[0] == k)).size for k in range(result.clump_count)])
    assert strands.mean() > 2.5
    assert sum("have their root where another curve's is" in w for w in result.stats["warnings"]) == 1
    assert not any("root where another" in w for w in once.stats["warnings"])


def test_single_curve_and_min_size_larger_than_groom():
    one = extract_clumps(Groom(np.array([[0, 0, 0], [0, 0, 1]], np.float32), [2]))
    assert one.clump_count == 1 and one.guideid.tolist() == [0]
    sg = synthetic.head_hair(300, seed=2)
    big = extract_clumps(sg.groom, min_clump_size=10000)
    assert 1 <= big.clump_count <= 300
    np.testing.assert_array_equal(np.unique(big.clumpid), np.arange(big.clump_count))


@pytest.mark.parametrize("scale, offset", [(1e-6, 0.0), (1.0, 1e6), (1e3, -1e6)])
def test_huge_and_tiny_coordinates_give_the_same_partition(scale, offset):
    from warp_clumps.metrics import adjusted_rand_index

    sg = synthetic.head_hair(800, seed=4)
    base = extract_clumps(sg.groom).clumpid
    moved = Groom((sg.groom.points.astype(np.float64) * scale + offset).astype(np.float32),
                  sg.groom.curve_vertex_counts)
    got = extract_clumps(moved).clumpid
    # float32 keeps about 7 digits: at 1e6 offsets, positions are quantised to 0.06 units
    assert adjusted_rand_index(base, got) > (0.999 if abs(offset) < 1e5 else 0.9)


def test_curves_with_thousands_of_points():
    t = np.linspace(0, 1, 5000)[:, None]
    pts = np.concatenate([np.hstack([0 * t + x, np.sin(t * 20) * 0.01, t]) for x in (0, 0.001, 0.002, 1.0)])
    result = extract_clumps(Groom(pts.astype(np.float32), [5000] * 4), min_clump_size=1)
    assert result.clump_count == 2


# ---- property tests ---------------------------------------------------------------------------

@st.composite
def grooms_and_params(draw):
    curves = draw(st.integers(1, 40))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    counts = rng.integers(1, draw(st.integers(2, 12)) + 1, curves)
    scale = 10.0 ** draw(st.integers(-4, 4))
    offset = rng.normal(0, 1, 3) * 10.0 ** draw(st.integers(0, 5))
    pts = (rng.normal(0, 1, (counts.sum(), 3)) * scale + offset).astype(np.float32)
    if draw(st.booleans()):  # grown curves rather than scattered points
        curve = np.repeat(np.arange(curves), counts)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        steps = rng.normal(0, scale * 0.1, pts.shape)
        steps[starts] = 0
        cum = np.cumsum(steps, axis=0)
        pts = (pts[starts][curve] + cum - cum[starts][curve]).astype(np.float32)
    params = dict(
        neighbours=draw(st.integers(1, 20)), samples=draw(st.integers(2, 20)),
        sample_start=draw(st.floats(0, 0.95)), threshold=draw(st.floats(0, 2)),
        min_clump_size=draw(st.integers(1, 12)), max_member_distance=draw(st.sampled_from([0.0, 0.01, 0.05, 0.5])),
        search_window=draw(st.integers(0, 4)), mode=draw(st.sampled_from(["select", "generate"])),
        guide_points=draw(st.integers(2, 12)), slab_fraction=draw(st.floats(0.01, 1.0)),
    )
    return Groom(pts, counts), params


def check_invariants(groom, result):
    c, k = groom.curve_count, result.clump_count
    assert result.clumpid.shape == (c,) and 1 <= k <= c
    np.testing.assert_array_equal(np.unique(result.clumpid), np.arange(k))
    assert result.guides.curve_count == k
    if result.mode == "select":
        assert result.is_guide.sum() == k
        np.testing.assert_array_equal(result.clumpid[result.guideid], result.clumpid)
    else:
        np.testing.assert_array_equal(result.guideid, result.clumpid)
    assert np.isfinite(result.guides.points).all()
    assert np.isfinite(result.clump_width).all() and (result.clump_width >= 0).all()
    assert np.isfinite(result.clump_radius).all() and (result.clump_radius >= 0).all()


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(grooms_and_params())
def test_random_grooms_keep_invariants(case):
    groom, params = case
    check_invariants(groom, extract_clumps(groom, **params))


@settings(max_examples=EXAMPLES, deadline=None)
@given(st.dictionaries(st.sampled_from(["neighbours", "samples", "sample_start", "threshold", "min_clump_size",
                                        "max_member_distance", "min_length_ratio", "slab_fraction", "guide_points",
                                        "smoothing_strength", "search_window"]),
                       st.one_of(st.integers(-5, 3000), st.floats(allow_nan=True, allow_infinity=True), st.none(),
                                 st.text(max_size=3)), min_size=1, max_size=3))
def test_random_parameters_are_accepted_or_refused_with_groom_error(overrides):
    try:
        ClumpParams(**overrides)
    except GroomError as exc:
        assert any(name in str(exc) for name in overrides)


# ---- reader fuzzing ---------------------------------------------------------------------------

SEEDS = {
    ".hair": "ct2hair_samples/Bangs_100.hair", ".data": "ct2hair_samples/Bangs_100.data",
    ".bin": "ct2hair_samples/Bangs_100.bin", ".tfx": "tressfx/sintel_hair.tfx",
    ".ply": "ct2hair_samples/Bangs_100_binary.ply",
}


def read_bytes_as(tmp_path, ext, payload):
    path = tmp_path / f"fuzz{ext}"
    path.write_bytes(payload)
    try:
        groom = read_groom(path)
    except GroomFileError:
        return None
    except GroomError as exc:  # a file that parses but holds impossible data
        raise AssertionError(f"{ext}: GroomError that is not a GroomFileError: {exc}")
    assert groom.curve_count >= 1
    return groom


@pytest.mark.parametrize("ext", sorted(SEEDS) + [".usda"])
def test_random_bytes_only_raise_groom_file_error(tmp_path, ext):
    rng = random.Random(ext)
    for _ in range(EXAMPLES):
        read_bytes_as(tmp_path, ext, bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 400))))


# other layouts a reader takes, fuzzed as the seeds are
MORE_SEEDS = ["handmade/tressfx_v4_strand_uv.tfx", "handmade/tressfx_v4_all_blocks.tfx", "handmade/tressfx_2_ascii.tfx"]


@pytest.mark.parametrize("seed", sorted(SEEDS.values()) + MORE_SEEDS)
def test_mutated_files_only_raise_groom_file_error(tmp_path, seed):
    original = (DATA / seed).read_bytes()
    ext = Path(seed).suffix
    rng = random.Random(seed)
    for _ in range(EXAMPLES):
        data = bytearray(original)
        kind = rng.randrange(3)
        if kind == 0:  # truncate
            data = data[: rng.randrange(len(data))]
        elif kind == 1:  # overwrite a header word or a random byte run
            at = rng.randrange(min(len(data), 300)) if rng.random() < 0.7 else rng.randrange(len(data))
            for i in range(at, min(at + rng.randint(1, 8), len(data))):
                data[i] = rng.getrandbits(8)
        else:  # append junk
            data += bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 64)))
        read_bytes_as(tmp_path, ext, bytes(data))


def test_mutated_ascii_tressfx_only_raises_groom_file_error(tmp_path):
    text = (DATA / "handmade/tressfx_2_ascii.tfx").read_text()
    rng = random.Random(11)
    read = 0
    for _ in range(EXAMPLES):
        chars = list(text)
        for _ in range(rng.randint(1, 6)):
            at = rng.randrange(len(chars))
            if rng.random() < 0.8:
                chars[at] = rng.choice("0123456789 .-e,\r\n#INFabc")
            else:  # drop or repeat a line
                end = text.find("\n", at) + 1 or len(chars)
                chars[at:end] = chars[at:end] * rng.randrange(3)
        read += read_bytes_as(tmp_path, ".tfx", "".join(chars).encode()) is not None
    assert read  # some mutations (a digit changed) still read


def test_mutated_usda_only_raises_groom_file_error(tmp_path):
    sg = synthetic.head_hair(30, seed=1)
    src = tmp_path / "src.usda"
    write_usd(src, sg.groom, extract_clumps(sg.groom))
    text = src.read_text()
    rng = random.Random(7)
    for _ in range(EXAMPLES):
        chars = list(text)
        for _ in range(rng.randint(1, 20)):
            chars[rng.randrange(len(chars))] = rng.choice("0123456789[](),.-e\"= abc{}")
        read_bytes_as(tmp_path, ".usda", "".join(chars).encode())


# ---- output safety ----------------------------------------------------------------------------

def test_failed_write_leaves_existing_output_and_no_partial_file(tmp_path, monkeypatch):
    from warp_clumps.io import usd

    sg = synthetic.head_hair(200, seed=1)
    result = extract_clumps(sg.groom)
    out = tmp_path / "out.usda"
    out.write_text("previous content")
    other = synthetic.head_hair(50, seed=2).groom  # a result that does not belong to this groom
    with pytest.raises(GroomError, match="belongs to another groom"):
        write_usd(out, other, result)

    def fail_midway(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(usd, "_result_primvars", fail_midway)
    with pytest.raises(GroomFileError, match="disk full"):
        write_usd(out, sg.groom, result)
    monkeypatch.undo()
    assert out.read_text() == "previous content"
    assert sorted(os.listdir(tmp_path)) == ["out.usda"]
    write_usd(out, sg.groom, result)  # a good write replaces it whole
    assert out.read_text().startswith("#usda")
    with pytest.raises(GroomFileError, match="must end in"):
        write_usd(tmp_path / "out.txt", sg.groom, result)
    with pytest.raises(GroomFileError, match="does not exist"):
        write_usd(tmp_path / "missing" / "out.usda", sg.groom, result)


def test_repeated_runs_are_identical():
    groom = synthetic.flat_fur(2000, seed=5).groom
    first = extract_clumps(groom, mode="generate")
    second = extract_clumps(groom, mode="generate")
    np.testing.assert_array_equal(first.clumpid, second.clumpid)
    np.testing.assert_array_equal(first.guides.points, second.guides.points)
    np.testing.assert_array_equal(first.clump_width, second.clump_width)


def test_calls_from_several_threads_decide_as_alone():
    """Calls on one device from several threads at once, on a host groom and on one resident groom
    (whose kept clump graphs they would share), give what each gives alone: a graph being recorded
    takes every launch on its device, so the calls take turns."""
    import threading

    g = synthetic.head_hair(3000, seed=1).groom
    thresholds = (0.02, 0.03, 0.05)
    want = {t: wc.extract_clumps(g, threshold=t).clumpid for t in thresholds}
    resident = wc.upload_groom(g)
    wrong, failed = [], []

    def work(threshold):
        try:
            for source in (g, resident, resident):
                if not np.array_equal(wc.extract_clumps(source, threshold=threshold).clumpid, want[threshold]):
                    wrong.append(threshold)
        except Exception as exc:  # noqa: BLE001 - reported below
            failed.append(repr(exc))

    threads = [threading.Thread(target=work, args=(t,)) for t in thresholds]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert failed == [] and wrong == []


def test_an_upload_from_another_thread_waits_for_an_extraction_in_progress():
    """An upload in one thread while another thread's extraction runs (and records its loops) waits
    for it: a graph being recorded would take the upload's copies and launches (they raised, or
    corrupted memory, before uploads took the library's lock too)."""
    import threading

    g = synthetic.head_hair(2000, seed=4).groom
    small = synthetic.flat_fur(300, seed=1).groom
    want = wc.upload_groom(small)
    done, seen, uploads = threading.Event(), {}, []

    def upload():
        uploads.append(wc.upload_groom(small))
        done.set()

    def progress(stage, fraction):
        if stage == "min size" and "waited" not in seen:
            worker = threading.Thread(target=upload)
            seen["worker"] = worker
            worker.start()
            # an upload of 300 curves takes milliseconds; this one must wait for the extraction
            seen["waited"] = not done.wait(0.5)

    result = wc.extract_clumps(g, progress=progress)
    seen["worker"].join()
    assert seen["waited"] and result.clump_count > 10
    got = uploads[0]
    for name in ("points", "roots", "curve_order", "curve_offsets"):
        np.testing.assert_array_equal(getattr(got, name).numpy(), getattr(want, name).numpy(), err_msg=name)


def test_a_curve_far_from_the_rest_is_warned_of():
    """One stray curve 1e8 units from 2k curves 28 units long makes the fixed-point step of the
    position sums 0.05 units: the call says so (with the step and the remedy) instead of
    returning coarse widths in silence; the groom without it gets no such warning."""
    groom = wc.synthetic.head_hair(2000, seed=9).groom
    assert not any("summed in steps" in w for w in wc.extract_clumps(groom).stats["warnings"])
    stray = np.array([[1e8, 0, 0], [1e8, 0, 1], [1e8, 0, 2]], np.float32)
    far = wc.Groom(np.concatenate([groom.points, stray]), np.append(groom.curve_vertex_counts, 3))
    warnings = wc.extract_clumps(far).stats["warnings"]
    assert any("positions are summed in steps of 0.0466 scene units" in w and "remove them" in w for w in warnings)
