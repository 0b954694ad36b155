"""Grooms handed over in device memory, results kept there, staged host uploads, and the counter
of launches and host reads. The host path (a ``Groom``, numpy results) is the oracle: the device
paths must give the same bytes."""

import time

import numpy as np
import pytest
import warp as wp
from warp_clumps.kernels import device_groom as upload_kernels

import warp_clumps as wc
from warp_clumps import device_groom, synthetic
from warp_clumps.instrument import count_device_work

ARRAY_FIELDS = ("clumpid", "guideid", "is_guide", "clump_width", "clump_radius", "clump_color", "member_distance")


class DLPackOnly:
    """Exposes a numpy array through ``__dlpack__`` alone, as a foreign library's tensor would."""

    def __init__(self, array):
        self._array = array

    def __dlpack__(self, **kwargs):
        return self._array.__dlpack__(**kwargs)

    def __dlpack_device__(self):
        return self._array.__dlpack_device__()


class CudaInterfaceOnly:
    """Claims to be in CUDA memory through ``__cuda_array_interface__`` alone."""

    @property
    def __cuda_array_interface__(self):
        return {"shape": (4, 3), "typestr": "<f4", "data": (0, False), "version": 3}


@pytest.fixture(scope="module")
def groom():
    sg = synthetic.head_hair(600, seed=4)
    g = sg.groom
    ids = np.arange(g.curve_count, dtype=np.int64) // 40
    return wc.Groom(g.points, g.curve_vertex_counts, curve_attributes={"clumpid": ids, "density": ids * 0.5})


@pytest.fixture(scope="module")
def host_results(groom, oracle_device):
    return {mode: wc.extract_clumps(groom, mode=mode, device=oracle_device) for mode in ("select", "generate")}


def assert_same_result(got, want):
    got = got.to_host()
    assert got.clump_count == want.clump_count
    for name in ARRAY_FIELDS:
        a, b = getattr(got, name), getattr(want, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    np.testing.assert_array_equal(got.guides.points, want.guides.points)
    np.testing.assert_array_equal(got.guides.curve_vertex_counts, want.guides.curve_vertex_counts)
    for name, values in want.guides.point_attributes.items():
        np.testing.assert_array_equal(got.guides.point_attributes[name], values, err_msg=name)
    np.testing.assert_array_equal(got.stats["clump_sizes"], want.stats["clump_sizes"])
    for key in ("smallest_clump", "largest_clump", "mean_clump_size", "clumps_under_min_size", "max_member_distance",
                "threshold_used", "root_spacing", "warnings"):
        assert got.stats.get(key) == want.stats.get(key), key
    assert got.stats["mean_member_distance"] == pytest.approx(want.stats["mean_member_distance"], rel=1e-6)


def assert_same_device_groom(got, want):
    for name in ("points", "curve_offsets", "curve_order", "curve_rank", "roots"):
        np.testing.assert_array_equal(getattr(got, name).numpy(), getattr(want, name).numpy(), err_msg=name)
    np.testing.assert_array_equal(got.origin, want.origin)
    np.testing.assert_array_equal(got.roots_extent, want.roots_extent)
    assert got.inv_quantum == want.inv_quantum
    assert (got.curve_count, got.point_count) == (want.curve_count, want.point_count)


def device_inputs(groom):
    """The groom's points and curves in the shapes a pipeline may hold them, on the CPU device."""
    points, counts, offsets = groom.points, groom.curve_vertex_counts, groom.curve_offsets
    yield "warp [P,3] + int32 counts", wp.array(points, dtype=wp.float32), {
        "curve_vertex_counts": wp.array(counts, dtype=wp.int32)}
    yield "warp vec3 + int64 offsets", wp.array(points, dtype=wp.vec3), {
        "curve_offsets": wp.array(offsets.astype(np.int64), dtype=wp.int64)}
    yield "numpy via __dlpack__ + int64 counts", points.copy(), {"curve_vertex_counts": counts.astype(np.int64)}
    yield "__dlpack__ only + int32 offsets", DLPackOnly(points.copy()), {"curve_offsets": DLPackOnly(offsets.copy())}


def test_device_input_gives_the_host_paths_device_groom(groom):
    want = wc.upload_groom(groom, "cpu")
    for label, points, curves in device_inputs(groom):
        got = wc.upload_groom(points, **curves)
        assert got.groom is None, label
        assert_same_device_groom(got, want)


def test_device_points_are_not_copied(groom):
    points = groom.points.copy()
    got = wc.upload_groom(points, curve_vertex_counts=groom.curve_vertex_counts)
    assert got.points.ptr == points.ctypes.data
    warp_points = wp.array(groom.points, dtype=wp.vec3)
    assert wc.upload_groom(warp_points, curve_offsets=groom.curve_offsets).points.ptr == warp_points.ptr


@pytest.mark.parametrize("mode", ["select", "generate"])
@pytest.mark.parametrize("device_arrays", [False, True])
def test_device_input_gives_the_host_paths_result(groom, host_results, mode, device_arrays, device):
    # the host path (on the CPU where it compiles) is the oracle on every device
    want = host_results[mode]
    resident = wc.upload_groom(wp.array(groom.points, dtype=wp.vec3, device=device),
                               curve_vertex_counts=wp.array(groom.curve_vertex_counts, dtype=wp.int32, device=device))
    assert str(resident.device) == device
    got = wc.extract_clumps(resident, mode=mode, device_arrays=device_arrays)
    assert got.on_device == device_arrays
    if device_arrays:
        for name in ARRAY_FIELDS:
            assert isinstance(getattr(got, name), wp.array), name
            assert getattr(got, name).device == resident.device
    assert_same_result(got, want)


@pytest.mark.parametrize("mode", ["select", "generate"])
def test_device_results_from_a_host_groom(groom, host_results, mode):
    got = wc.extract_clumps(groom, mode=mode, device_arrays=True)
    assert isinstance(got.clumpid, wp.array) and isinstance(got.stats["clump_sizes"], wp.array)
    assert_same_result(got, host_results[mode])
    host = got.to_host()
    assert host.to_host() is host  # a host result converts to itself


def test_device_groom_with_host_curve_attributes(groom):
    resident = wc.upload_groom(groom.points.copy(), curve_vertex_counts=groom.curve_vertex_counts,
                               curve_attributes=groom.curve_attributes)
    for ids in (True, "clumpid"):
        assert_same_result(wc.extract_clumps(resident, clump_ids=ids, device_arrays=True),
                           wc.extract_clumps(groom, clump_ids=ids))
    # generate mode averages the float curve attribute and takes the most common integer id
    got = wc.extract_clumps(resident, mode="generate", device_arrays=True)
    want = wc.extract_clumps(groom, mode="generate")
    for name in ("density", "clumpid", "clumpradius"):
        np.testing.assert_array_equal(got.guides.curve_attributes[name], want.guides.curve_attributes[name])
    np.testing.assert_array_equal(got.guides.curve_attributes["density"],
                                  want.guides.curve_attributes["density"])
    with pytest.raises(wc.GroomError, match="curve attribute 'bad' has length 3"):
        wc.upload_groom(groom.points, curve_vertex_counts=groom.curve_vertex_counts,
                        curve_attributes={"bad": [1, 2, 3]})


def test_strided_device_points_are_read_as_their_rows():
    # every other row of a bigger buffer: the view is made contiguous on the device
    g = synthetic.head_hair(200, seed=2, points_per_curve=(8, 8)).groom
    wide = np.zeros((2 * g.point_count, 3), np.float32)
    wide[::2] = g.points
    got = wc.upload_groom(wide[::2], curve_vertex_counts=g.curve_vertex_counts)
    assert_same_device_groom(got, wc.upload_groom(g))
    np.testing.assert_array_equal(wc.extract_clumps(got).clumpid, wc.extract_clumps(g).clumpid)


def host_error(points, counts):
    with pytest.raises(wc.GroomError) as info:
        wc.Groom(points, counts)
    return str(info.value)


def test_bad_device_input_is_refused_with_the_host_paths_message():
    points, counts = synthetic.head_hair(30, seed=1, points_per_curve=(5, 5)).groom.points, np.full(30, 5)
    cases = []
    zero = counts.copy()
    zero[7], zero[8] = 0, 10  # curve 7 has no vertex
    cases.append((points, zero))
    cases.append((points, counts[:-1]))  # the counts do not add up
    nan = points.copy()
    nan[23, 1] = np.nan  # point 23 is on curve 4
    cases.append((nan, counts))
    inf = points.copy()
    inf[-1, 2] = -np.inf  # the very last point
    cases.append((inf, counts))
    for pts, cts in cases:
        want = host_error(pts, cts)
        for wrap in (lambda a: a, lambda a: wp.from_dlpack(a)):
            with pytest.raises(wc.GroomError) as info:
                wc.upload_groom(wrap(pts.astype(np.float32)), curve_vertex_counts=wrap(cts.astype(np.int32)))
            assert str(info.value) == want


@pytest.mark.parametrize("offsets, message", [
    ([1, 5, 10], r"curve_offsets\[0\] is 1; expected 0"),
    ([0, 5, 5, 10], "curve 1 has 0 vertices"),
    ([0, 7, 5, 10], "curve 1 has -2 vertices"),
    ([0, 5, 9], "curve_offsets end at 9 points but 10 points were given"),
    ([0], "no curves"),
])
def test_bad_device_offsets_name_the_curve(offsets, message):
    points = np.zeros((10, 3), np.float32)
    for dtype in (np.int32, np.int64):
        with pytest.raises(wc.GroomError, match=message):
            wc.upload_groom(points, curve_offsets=np.array(offsets, dtype))


def test_device_input_of_the_wrong_kind_is_refused():
    points, counts = np.zeros((4, 3), np.float32), np.array([2, 2], np.int32)
    refusals = [
        ((points.astype(np.float64),), {"curve_vertex_counts": counts}, "dtype float64; expected"),
        ((points[:, :2].copy(),), {"curve_vertex_counts": counts}, r"shape \(4, 2\)"),
        ((points,), {"curve_vertex_counts": counts.astype(np.float32)}, "expected a 1-d array of int32 or int64"),
        ((points,), {"curve_vertex_counts": counts, "curve_offsets": [0, 2, 4]}, "exactly one of"),
        ((points,), {}, "expects a warp_clumps.Groom"),
        (([[0.0, 0.0, 0.0]],), {"curve_vertex_counts": [1]}, "expects a warp_clumps.Groom"),
        (("points",), {"curve_vertex_counts": counts}, "expects a warp_clumps.Groom"),
        ((object(),), {"curve_vertex_counts": counts}, "object; expected a Warp array"),
        ((points,), {"curve_vertex_counts": [2, 2]}, "list; expected a Warp array"),
        ((np.zeros((0, 3), np.float32),), {"curve_vertex_counts": counts}, "no points"),
        ((points, "cuda:7"), {"curve_vertex_counts": counts}, "not available"),
        ((points,), {"curve_vertex_counts": counts, "staged": True}, "staged is for a Groom"),
        ((CudaInterfaceOnly(),), {"curve_vertex_counts": counts}, "not available|CUDA memory"),
    ]
    for args, kwargs, message in refusals:
        with pytest.raises(wc.GroomError, match=message):
            wc.upload_groom(*args, **kwargs)
    g = wc.Groom(points, counts)
    with pytest.raises(wc.GroomError, match="a Groom carries its own"):
        wc.upload_groom(g, curve_vertex_counts=counts)


def test_staged_copy_moves_every_byte(monkeypatch):
    rng = np.random.default_rng(0)
    source = rng.standard_normal((1001, 3)).astype(np.float32)
    source[5] = [-0.0, np.finfo(np.float32).tiny / 2, np.finfo(np.float32).max]  # signed zero, subnormal
    for chunk_rows in (1, 7, 1000, 1001, 5000):
        dest = wp.empty(source.shape[0], dtype=wp.vec3, device="cpu")
        device_groom._staged_copy(source, dest, chunk_rows)
        np.testing.assert_array_equal(dest.numpy().view(np.uint32), source.view(np.uint32))
    # a chunk large enough to be filled by several host threads
    big = rng.standard_normal((700_000, 3)).astype(np.float32)
    monkeypatch.setattr(device_groom, "_STAGING_THREADS", 2)
    dest = wp.empty(big.shape[0], dtype=wp.vec3, device="cpu")
    device_groom._staged_copy(big, dest)
    np.testing.assert_array_equal(dest.numpy().view(np.uint32), big.view(np.uint32))


def test_staged_chunks_start_short_and_double(monkeypatch):
    """A staged copy's chunks tile the rows in order, the first of the first chunk's rows and each
    later one twice the one before up to the chunk's rows; every byte arrives."""
    assert device_groom._chunk_bounds(100, 40, 5) == [(0, 5), (5, 15), (15, 35), (35, 75), (75, 100)]
    assert device_groom._chunk_bounds(100, 40, 80) == [(0, 40), (40, 80), (80, 100)]  # capped at the chunk
    assert device_groom._chunk_bounds(3, 40, 5) == [(0, 3)]
    assert device_groom._chunk_bounds(0, 40, 5) == []
    monkeypatch.setattr(device_groom, "_STAGING_BYTES", 12 * 1000)
    monkeypatch.setattr(device_groom, "_FIRST_CHUNK_BYTES", 12 * 30)
    source = np.random.default_rng(1).standard_normal((4321, 3)).astype(np.float32)
    dest = wp.empty(source.shape[0], dtype=wp.vec3, device="cpu")
    device_groom._staged_copy(source, dest)
    np.testing.assert_array_equal(dest.numpy().view(np.uint32), source.view(np.uint32))


def test_staged_upload_gives_the_same_result(groom, host_results, monkeypatch, device):
    monkeypatch.setattr(device_groom, "_STAGING_BYTES", 12 * 1000)  # many chunks and a short last one
    staged = wc.upload_groom(groom, device, staged=True)
    assert staged.points.ptr != groom.points.ctypes.data  # copied, not shared
    assert_same_device_groom(staged, wc.upload_groom(groom, device, staged=False))
    assert_same_result(wc.extract_clumps(staged), host_results["select"])
    # again, with the staging buffers kept from the first upload
    assert_same_device_groom(wc.upload_groom(groom, device), staged)
    if device == "cpu":
        plain = wc.upload_groom(groom, "cpu", staged=False)
        assert plain.points.ptr == groom.points.ctypes.data  # on the CPU the plain path shares the buffer


def test_released_upload_buffers_are_made_again(groom, monkeypatch, device):
    """The staging buffers kept for later uploads can be freed (their bytes are returned); the
    next staged upload makes them again and gives the same device groom."""
    monkeypatch.setattr(device_groom, "_STAGING_BYTES", 12 * 1000)
    wc.release_upload_buffers()  # (earlier uploads may have left larger ones, which later ones reuse)
    first = wc.upload_groom(groom, device, staged=True)
    assert wc.release_upload_buffers() == 2 * 12 * 1000  # two buffers of 1,000 points
    assert device_groom._staging == {} and wc.release_upload_buffers() == 0
    assert_same_device_groom(wc.upload_groom(groom, device, staged=True), first)
    assert wc.release_upload_buffers() > 0


def roots_first(groom, device):
    """The upload extract_clumps makes on CUDA (roots first, the points copied from a host
    thread), asked for on any device."""
    return device_groom._upload_host_groom(groom, wp.get_device(device), True, roots_first=True)


def test_roots_first_upload_gives_the_same_device_groom_and_result(groom, host_results, monkeypatch, device):
    """The roots go first and the points follow from a host thread: the groom holds its points in
    flight (the fixed-point scale waits for them) and ends up the same as a plain upload's, with
    the same result."""
    monkeypatch.setattr(device_groom, "_STAGING_BYTES", 12 * 1000)  # many chunks
    early = roots_first(groom, device)
    assert early._arriving is not None and early._inv_quantum is None
    plain = wc.upload_groom(groom, device, staged=False)
    # the frame and the roots' order come from the roots alone, before the points are asked for
    np.testing.assert_array_equal(early.curve_order.numpy(), plain.curve_order.numpy())
    np.testing.assert_array_equal(early.roots.numpy(), plain.roots.numpy())
    assert early._arriving is not None
    assert_same_device_groom(early, plain)
    assert early._arriving is None
    assert_same_result(wc.extract_clumps(roots_first(groom, device)), host_results["select"])
    assert_same_result(wc.extract_clumps(roots_first(groom, device), mode="generate"), host_results["generate"])


def test_the_roots_buffer_is_kept_reused_and_released(groom, device):
    """The roots sent first go through one pinned buffer kept between uploads: a smaller groom
    reuses it, a larger one makes a larger one, each upload's roots are its own, and
    release_upload_buffers() frees it with the others."""
    wc.release_upload_buffers()
    small = wc.Groom(groom.points[: groom.curve_offsets[50]], groom.curve_vertex_counts[:50])
    for g in (groom, small, groom):
        early = roots_first(g, device)
        np.testing.assert_array_equal(early.roots.numpy(), wc.upload_groom(g, device, staged=False).roots.numpy())
        early.settle_upload()
    assert device_groom._roots_staging[str(wp.get_device(device))].view.shape[0] == groom.curve_count
    assert wc.release_upload_buffers() >= 12 * groom.curve_count
    assert device_groom._roots_staging == {}


def test_extract_clumps_on_a_host_groom_settles_its_copy_in_flight(groom, host_results, monkeypatch, device):
    """extract_clumps's own upload of a host groom (roots first) gives the host path's result; a
    call that fails while the points are on their way has stopped reading the groom's memory
    when it returns."""
    from warp_clumps import extract as extract_module
    from warp_clumps import neighbours as neighbour_module

    monkeypatch.setattr(device_groom, "_STAGING_BYTES", 12 * 1000)
    monkeypatch.setattr(extract_module, "upload_for_call", lambda g, dev: roots_first(g, dev))
    assert_same_result(wc.extract_clumps(groom, device=device), host_results["select"])
    fills = []

    def slow_fill(dest, source):
        time.sleep(0.01)
        fills.append(source.shape[0])
        np.copyto(dest, source)

    def failing_search(dg, k, progress=None):
        raise wc.GroomError("the search failed")

    monkeypatch.setattr(device_groom, "_fill", slow_fill)
    monkeypatch.setattr(neighbour_module, "nearest_roots", failing_search)
    from warp_clumps import clustering
    monkeypatch.setattr(clustering, "nearest_roots", failing_search)
    with pytest.raises(wc.GroomError, match="the search failed"):
        wc.extract_clumps(groom, device=device)
    staging = device_groom._staging[str(wp.get_device(device))]
    assert staging.transfer is None  # joined and let go before the call returned
    assert sum(fills) == groom.point_count  # every chunk filled


def test_a_copy_that_fails_in_flight_is_raised_where_the_points_are_asked_for(groom, monkeypatch):
    def broken_fill(dest, source):
        raise MemoryError("no staging memory")

    monkeypatch.setattr(device_groom, "_fill", broken_fill)
    early = roots_first(groom, "cpu")
    for _ in range(2):  # every time: the points were never all copied
        with pytest.raises(MemoryError, match="no staging memory"):
            early.points  # noqa: B018 - the property waits for the copy
    monkeypatch.undo()
    assert_same_device_groom(roots_first(groom, "cpu"), wc.upload_groom(groom, "cpu", staged=False))


def test_uploads_in_flight_of_different_grooms_do_not_mix(groom, monkeypatch, device):
    """Two uploads in flight share the staging buffers: the second waits for the first's host
    thread before filling them, and each groom ends up with its own points (fails without the wait)."""
    other = wc.Groom(groom.points + np.float32(1.0), groom.curve_vertex_counts)
    monkeypatch.setattr(device_groom, "_STAGING_BYTES", 12 * 1000)
    real_fill = device_groom._fill

    def slow_fill(dest, source):
        real_fill(dest, source)
        time.sleep(0.003)  # (widens the window between a fill and its copy)

    monkeypatch.setattr(device_groom, "_fill", slow_fill)
    first, second = roots_first(groom, device), roots_first(other, device)
    third = wc.upload_groom(groom, device, staged=True)
    np.testing.assert_array_equal(first.points.numpy().reshape(-1, 3), groom.points)
    np.testing.assert_array_equal(second.points.numpy().reshape(-1, 3), other.points)
    np.testing.assert_array_equal(third.points.numpy().reshape(-1, 3), groom.points)


def test_a_call_lets_go_of_the_groom_it_copied(groom, monkeypatch, device):
    """Once extract_clumps returns, nothing of the library keeps the caller's points or the
    call's device copy of them (the staging buffers are kept, not the transfer)."""
    import gc
    import weakref

    from warp_clumps import extract as extract_module

    monkeypatch.setattr(extract_module, "upload_for_call", lambda g, dev: roots_first(g, dev))
    copy = wc.Groom(groom.points.copy(), groom.curve_vertex_counts)
    alive = weakref.ref(copy.points)
    wc.extract_clumps(copy, device=device)
    del copy
    gc.collect()
    assert alive() is None
    assert device_groom._staging[str(wp.get_device(device))].transfer is None


def test_counter_counts_launches_and_reads():
    values = wp.array(np.array([2, 0, 1], np.int32))
    rank = wp.empty(3, dtype=wp.int32)
    original_launch, original_numpy = wp.launch, wp.array.numpy
    with count_device_work() as work:
        wp.launch(upload_kernels.invert_order, dim=3, inputs=[values, rank])
        assert work.launches == 1 and work.reads == 0
        np.testing.assert_array_equal(rank.numpy(), [1, 2, 0])
        assert work.reads == 1 and work.read_bytes == 12
        wp.utils.array_scan(values, rank)
        assert work.library_calls == 1
    assert work.kernels[upload_kernels.invert_order.key] == 1
    assert [site.split(":")[0] for site in work.read_sites] == ["test_device_input.py"]
    assert wp.launch is original_launch and wp.array.numpy is original_numpy  # patches undone
    rank.numpy()
    assert work.reads == 1  # nothing counted outside the block


@pytest.fixture
def cuda_read_path(monkeypatch):
    """On the CPU, the clump graphs as CUDA runs them: edge counts left on the device (the CPU
    otherwise reads them, which waits for nothing there, to launch a thread per edge)."""
    from warp_clumps import agglomerate

    monkeypatch.setattr(agglomerate, "READ_EDGE_COUNTS_ON_CPU", False)


def test_reads_and_launches_of_one_warm_call(record_property, monkeypatch):
    """One warm call on a resident groom, its clump graphs as CUDA runs them, reads back to the host
    at most 3 times, whatever the groom's size and the loops' rounds: the minimum-size rounds' end
    (it sizes the second clump graph), the merge rounds' end (the clump count) and every result
    together; the results are those of the CPU's own path (which also reads the graphs' edge
    counts). So in both modes, with the results on the host or on the device, at 2k and 20k curves;
    the counts and launches are printed with ``-s``."""
    from warp_clumps import agglomerate

    counts = {}
    for curves in (2000, 20000):
        resident = wc.upload_groom(synthetic.head_hair(curves, seed=1).groom)
        for mode in ("select", "generate"):
            for device_arrays in (False, True):
                monkeypatch.setattr(agglomerate, "READ_EDGE_COUNTS_ON_CPU", True)
                want = wc.extract_clumps(resident, mode=mode).to_host()
                monkeypatch.setattr(agglomerate, "READ_EDGE_COUNTS_ON_CPU", False)
                wc.extract_clumps(resident, mode=mode, device_arrays=device_arrays)  # warm: kernels, kept data
                with count_device_work() as work:
                    result = wc.extract_clumps(resident, mode=mode, device_arrays=device_arrays)
                assert result.clump_count > curves // 100
                assert_same_result(result, want)
                counts[curves, mode, device_arrays] = work
                assert work.reads <= 3, (curves, mode, device_arrays, work.read_sites)
                assert sum(work.read_sites.values()) == work.reads and sum(work.kernels.values()) == work.launches
                record_property(f"{curves} {mode} device_arrays={device_arrays}", work.summary())
                print(f"\n{curves} curves, {mode}, warm, device_arrays={device_arrays}: {work.summary()}")
    # keeping the results on the device reads fewer bytes: nothing per curve comes back after the clustering
    assert counts[2000, "select", True].read_bytes < counts[2000, "select", False].read_bytes


@pytest.mark.parametrize("read_edge_counts", [True, False], ids=["cpu_path", "device_counts"])
def test_a_resident_groom_replays_its_recorded_loops(monkeypatch, read_edge_counts):
    """A later call on a resident groom with the same sizes replays the loops the first recorded
    (no new recording) and gives the same bytes as a fresh upload; other parameters record what they
    need and the first ones still replay; with ``capture=False`` the same decisions. Both with the
    CPU's edge-count reads and with the counts left on the device, as on CUDA."""
    from warp_clumps import agglomerate

    g = synthetic.head_hair(3000, seed=4).groom
    want = {th: wc.extract_clumps(g, threshold=th) for th in (0.03, 0.06)}
    monkeypatch.setattr(agglomerate, "READ_EDGE_COUNTS_ON_CPU", read_edge_counts)
    resident = wc.upload_groom(g)
    recordings = []
    original = wp.ScopedCapture

    class Counted(original):
        def __enter__(self):
            recordings.append(1)
            return super().__enter__()

    monkeypatch.setattr(wp, "ScopedCapture", Counted)
    # (the second call of a parameter set records the whole call, and later ones replay it: see
    # warp_clumps.replay; a new parameter set's first call replays the loops it shares)
    for threshold, recorded in ((0.03, 2), (0.03, 1), (0.06, 1), (0.03, 0), (0.06, 1), (0.06, 0), (0.03, 0)):
        recordings.clear()
        got = wc.extract_clumps(resident, threshold=threshold)
        assert len(recordings) == recorded, threshold
        assert_same_result(got, want[threshold])
    assert_same_result(wc.extract_clumps(resident, capture=False), want[0.03])
    # a budget's graphs come from the same pool: afterwards the threshold's still match a fresh upload
    assert_same_result(wc.extract_clumps(resident, curves_per_guide=30), wc.extract_clumps(g, curves_per_guide=30))
    assert_same_result(wc.extract_clumps(resident, threshold=0.03), want[0.03])
    resident.forget_derived()
    recordings.clear()
    assert_same_result(wc.extract_clumps(resident, threshold=0.03), want[0.03])
    assert len(recordings) == 2


def test_both_edge_count_paths_give_the_same_stats_on_unconnected_islands(monkeypatch):
    """Islands of curves that no root neighbour joins leave the merge graph without an edge: both
    edge-count paths report the same rounds and level (no round ran, no level)."""
    from warp_clumps import agglomerate

    rng = np.random.default_rng(0)
    points, counts = [], []
    for island in range(12):
        centre = np.array([island * 10.0, 0.0, (island % 3) * 7.0])
        for _ in range(5):
            k = int(rng.integers(2, 12))
            root = centre + rng.uniform(-0.1, 0.1, 3) * [1, 0, 1]
            points.append(root + np.linspace(0, 1, k)[:, None] * [0.1 * rng.standard_normal(), 1.0, 0.0])
            counts.append(k)
    g = wc.Groom(np.concatenate(points).astype(np.float32), np.array(counts, np.int32))
    results = {}
    for read in (True, False):
        monkeypatch.setattr(agglomerate, "READ_EDGE_COUNTS_ON_CPU", read)
        results[read] = wc.extract_clumps(g, min_clump_size=3, neighbours=4)
    assert results[True].stats["rounds"] == results[False].stats["rounds"]
    assert results[True].stats["rounds"]["merge"] == 0 and results[True].stats["rounds"]["level"] == 0.0
    assert_same_result(results[False], results[True])


def test_guide_point_bound_is_the_points_of_the_longest_curves():
    """For every k, the points of the k longest curves: the sorted counts' sum (brute force), for
    counts of many lengths, all of one length, and a groom handed over in device memory."""
    rng = np.random.default_rng(3)
    for counts in (rng.integers(2, 40, 500), np.full(64, 7), np.r_[np.full(9, 2), [1000]]):
        counts = counts.astype(np.int32)
        points = rng.standard_normal((int(counts.sum()), 3)).astype(np.float32)
        want = np.concatenate([[0], np.cumsum(np.sort(counts.astype(np.int64))[::-1])])
        host = wc.upload_groom(wc.Groom(points, counts))
        handed = wc.upload_groom(wp.array(points, dtype=wp.vec3), curve_vertex_counts=counts)
        for k in (-1, 0, 1, 2, 7, counts.size - 1, counts.size, counts.size + 5):
            assert host.guide_point_bound(k) == want[min(max(k, 0), counts.size)], (counts.size, k)
            assert handed.guide_point_bound(k) == host.guide_point_bound(k)


def test_a_few_very_long_curves_do_not_size_every_guide_buffer():
    """The guide points' buffers are sized for the groom's K longest curves; where a few curves are
    far longer than the rest, the exact count is read instead, and the guides are the same."""
    rng = np.random.default_rng(0)
    counts = np.r_[np.full(3000, 4), np.full(40, 600)].astype(np.int32)
    rng.shuffle(counts)
    roots = np.c_[rng.uniform(0, 6, counts.size), np.zeros(counts.size), rng.uniform(0, 6, counts.size)]
    points = np.concatenate([r + np.linspace(0, 1, c)[:, None] * [0.0, 1.0, 0.0] for r, c in zip(roots, counts)])
    g = wc.Groom(points.astype(np.float32), counts)
    resident = wc.upload_groom(g)
    assert resident.guide_point_bound(200) == 40 * 600 + 160 * 4
    result = wc.extract_clumps(resident, clump_count=200)
    chosen = np.flatnonzero(result.is_guide)
    want = g.subset(chosen[np.argsort(result.clumpid[chosen], kind="stable")])
    np.testing.assert_array_equal(result.guides.points, want.points)
    assert result.clump_width.shape == (want.point_count,)


def test_a_groom_in_device_memory_reads_as_few_times_when_warm(cuda_read_path):
    g = synthetic.head_hair(2000, seed=2).groom
    points = wp.array(g.points, dtype=wp.vec3)
    resident = wc.upload_groom(points, curve_offsets=wp.array(g.curve_offsets, dtype=wp.int32))
    want = wc.extract_clumps(g)
    first = wc.extract_clumps(resident)
    with count_device_work() as work:
        again = wc.extract_clumps(resident)
    assert work.reads <= 3, work.read_sites
    for result in (first, again):
        np.testing.assert_array_equal(result.clumpid, want.clumpid)
        np.testing.assert_array_equal(result.guides.points, want.guides.points)
        np.testing.assert_array_equal(result.guides.curve_vertex_counts, want.guides.curve_vertex_counts)
        np.testing.assert_array_equal(result.clump_width, want.clump_width)


def test_resident_groom_keeps_its_trajectories_and_gives_the_same_result(groom, host_results):
    """A second call on a resident groom takes the resampled curves, root neighbours and scales
    that the first kept, with no neighbour search and fewer reads, and gives the same bytes as a
    fresh upload; other samples or neighbours compute them again, and only the last pair is kept."""
    resident = wc.upload_groom(groom)
    assert resident.derived == {}
    with count_device_work() as first:
        assert_same_result(wc.extract_clumps(resident), host_results["select"])
    assert [k for k in resident.derived if k[0] == "trajectories"] == [("trajectories", 16, 16)]
    with count_device_work() as work:
        again = wc.extract_clumps(resident)
    assert_same_result(again, host_results["select"])
    assert any(site.startswith("neighbours.py") for site in first.read_sites)
    assert not any(site.startswith("neighbours.py") for site in work.read_sites)
    assert "nearest_grouped_roots" not in work.kernels and first.kernels["nearest_grouped_roots"] > 0
    # the clump slices still resample once; the two resamplings of the trajectories are kept
    assert work.kernels["resample_curves"] == first.kernels["resample_curves"] - 2
    assert work.reads < first.reads
    other = wc.extract_clumps(resident, samples=12, neighbours=8)
    assert_same_result(other, wc.extract_clumps(groom, samples=12, neighbours=8))
    assert [k for k in resident.derived if k[0] == "trajectories"] == [("trajectories", 12, 8)]
    resident.forget_derived()
    assert resident.derived == {}
    assert_same_result(wc.extract_clumps(resident, mode="generate"), host_results["generate"])


@pytest.mark.skipif(wp.get_cuda_device_count() == 0, reason="needs a CUDA device")
def test_torch_tensors_on_cuda(groom, host_results):
    torch = pytest.importorskip("torch")
    points = torch.from_numpy(groom.points).to("cuda:0")
    counts = torch.from_numpy(groom.curve_vertex_counts.astype(np.int64)).to("cuda:0")  # torch's default int
    resident = wc.upload_groom(points, curve_vertex_counts=counts)
    assert str(resident.device) == "cuda:0" and resident.points.ptr == points.data_ptr()
    assert_same_result(wc.extract_clumps(resident, device_arrays=True), host_results["select"])

    class CudaArray:  # __cuda_array_interface__ alone, as Numba's device arrays
        def __init__(self, tensor):
            self.__cuda_array_interface__ = tensor.__cuda_array_interface__

    resident = wc.upload_groom(CudaArray(points), curve_offsets=CudaArray(torch.from_numpy(groom.curve_offsets).cuda()))
    assert_same_result(wc.extract_clumps(resident), host_results["select"])


def test_read_together_gives_each_array_as_numpy_would_in_one_read():
    from warp_clumps.readback import read_together

    rng = np.random.default_rng(5)
    arrays = [wp.array(np.arange(5, dtype=np.int32)), wp.array(rng.random((7, 3)).astype(np.float32), dtype=wp.vec3),
              wp.array(np.array([True, False, True])), wp.array(rng.random((4, 2))), wp.empty(0, dtype=wp.float32),
              wp.array(rng.random((3, 4)).astype(np.float32)), wp.array(np.array([2**40, -3], dtype=np.int64))]
    with count_device_work() as work:
        got = read_together(*arrays)
    assert work.reads == 1
    for array, host in zip(arrays, got):
        want = array.numpy()
        assert host.dtype == want.dtype and host.shape == want.shape
        np.testing.assert_array_equal(host, want)
    assert read_together() == []
    with pytest.raises(ValueError, match="contiguous"):
        read_together(wp.array(np.arange(12, dtype=np.float32).reshape(3, 4))[:, 1])


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda:0", marks=pytest.mark.skipif(
    wp.get_cuda_device_count() == 0, reason="needs a CUDA device"))])
def test_read_now_gives_each_array_as_numpy_would_in_one_read(device):
    """The reads of a call run from the host copy on the device's own stream (read_now): the
    same arrays as numpy(), one counted read each."""
    from warp_clumps.readback import read_now

    rng = np.random.default_rng(6)
    with wp.ScopedDevice(device):
        arrays = [wp.array(np.arange(5, dtype=np.int32)),
                  wp.array(rng.random((7, 3)).astype(np.float32), dtype=wp.vec3),
                  wp.array(np.array([True, False, True])), wp.array(rng.random((4, 2))),
                  wp.array(rng.random((3, 4)).astype(np.float32)), wp.array(np.array([2**40, -3], dtype=np.int64)),
                  wp.array(np.arange(12, dtype=np.float32).reshape(3, 4))[:, 1]]  # not contiguous
    for array in arrays:
        with count_device_work() as work:
            got = read_now(array)
        assert work.reads == 1, array
        want = array.numpy()
        assert got.dtype == want.dtype and got.shape == want.shape
        np.testing.assert_array_equal(got, want)
    assert read_now(wp.empty(0, dtype=wp.float32, device=device)).shape == (0,)


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda:0", marks=pytest.mark.skipif(
    wp.get_cuda_device_count() == 0, reason="needs a CUDA device"))])
def test_staged_reads_through_a_kept_host_buffer_give_the_same_arrays(device):
    """A replayed call reads its staged results through one host buffer kept for it (pinned on
    CUDA): the same arrays as a read into fresh memory, again after the device values change, in
    one read on CUDA."""
    from warp_clumps.readback import stage_together

    rng = np.random.default_rng(9)
    values = wp.array(rng.random((6, 3)).astype(np.float32), dtype=wp.vec3, device=device)
    ids = wp.array(np.arange(11, dtype=np.int32), device=device)
    staged = stage_together(values, ids)
    host_buffer = staged.pinned_host_buffer()
    for _ in range(2):
        with count_device_work() as work:
            got = staged.fetch(host_buffer)
        if device != "cpu":
            assert work.reads == 1
        for array, host in zip((values, ids), got):
            np.testing.assert_array_equal(host, array.numpy())
        # the same layout staged again from changed values, read through the same buffer
        ids.fill_(4)
        staged = stage_together(values, ids)


def test_a_call_made_inside_a_call_on_the_same_resident_groom_makes_its_own_graphs():
    """A progress callback that calls extract_clumps on the groom being clumped: the inner call
    does not reuse the kept clump graphs the outer call is using, and both decide as alone."""
    g = synthetic.head_hair(2000, seed=3).groom
    want = wc.extract_clumps(g)
    other = {"min_clump_size": 9, "threshold": 0.05}
    want_other = wc.extract_clumps(g, **other)
    resident = wc.upload_groom(g)
    wc.extract_clumps(resident)  # keeps its graphs
    inner = []

    def progress(stage, fraction):
        if stage in ("min size", "merge") and len(inner) < 3:
            inner.append(wc.extract_clumps(resident, **other))

    outer = wc.extract_clumps(resident, progress=progress)
    assert len(inner) == 3
    for result in (outer, wc.extract_clumps(resident)):
        assert_same_result(result, want)
    for result in inner:
        assert_same_result(result, want_other)


@pytest.mark.parametrize("read_edge_counts", [True, False], ids=["cpu_path", "device_counts"])
def test_a_resident_groom_keeps_its_first_edges(monkeypatch, read_edge_counts):
    """Later calls on a resident groom copy the first clump graph's edges and first costs in place
    of sorting the root-neighbour pairs again (no first-graph sort, no slice-to-slice costing), for
    the ``sample_start`` they were made at, and decide as a fresh upload does; another
    ``sample_start`` or ``min_clump_size`` builds them again."""
    from warp_clumps import agglomerate

    monkeypatch.setattr(agglomerate, "READ_EDGE_COUNTS_ON_CPU", read_edge_counts)
    g = synthetic.head_hair(2500, seed=9).groom
    resident = wc.upload_groom(g)
    for options in ({}, {"threshold": 0.05}, {"sample_start": 0.2}, {"sample_start": 0.2, "min_clump_size": 8}, {}):
        with count_device_work() as work:
            got = wc.extract_clumps(resident, capture=True, **options)
        assert_same_result(got, wc.extract_clumps(g, **options))
        if options.get("threshold"):
            # a host-run call on the kept graphs: the second graph's build alone sorts
            assert work.kernels["same_slice_costs"] == 0 and work.kernels["curve_edge_keys"] == 1


# the loops' round kernels shaped for CUDA, then each change of them undone in turn, then all of
# them (the rounds as at e9f7dae, which the CPU runs by default)
ROUND_VARIANTS = (
    {},
    {"SLICED_RECOSTS": False},
    # the term launch's threads walking the listed edges a few rows apart; and rows too few for a
    # round's list, the rest costed a thread an edge
    {"SLICE_THREAD_ROWS": 5},
    {"SLICE_RECOST_ROWS": 300, "SLICE_THREAD_ROWS": 7},
    # the live edges moved to the front of the list in a recorded minimum-size loop, after its
    # second round, its first, or its first and third
    {"COMPACT_MIN_EDGES": 0, "COMPACT_AFTER_ROUNDS": (2,)},
    {"COMPACT_MIN_EDGES": 0, "COMPACT_AFTER_ROUNDS": (1,)},
    {"COMPACT_MIN_EDGES": 0, "COMPACT_AFTER_ROUNDS": (1, 3)},
    # hooks and folds in one launch, proposals in their own or made by the recost launches
    {"FUSED_HOOKS": True, "PROPOSE_IN_RECOST": False},
    {"FUSED_HOOKS": True},
    {"SLICED_RECOSTS": False, "PROPOSE_IN_RECOST": False, "LIST_RECOSTS": False},
    {"SLICED_RECOSTS": False, "PROPOSE_IN_RECOST": False, "FUSED_HOOKS": False, "LIST_RECOSTS_MIN_THREADS": 0},
    # centroids finished a thread a clump; windows and terms loaded one at a time
    {"FLAT_CENTROID_FINISH": False},
    {"LISTED_THREADS": 1},
    {"MIN_SIZE_STOP_EARLY": False},
    # the pair table's claimed slots released one by one at every round's end; the whole table
    # emptied wherever a round listed any edge
    {"PAIR_TABLE_CLEAR_SHARE": 0},
    {"PAIR_TABLE_CLEAR_SHARE": 1 << 30},
    # the fold in the relabelling launch (the centroids finished and the curves moved by the
    # listing launch), over many threads and over one
    {"FOLD_IN_RELABEL": True},
    {"FOLD_IN_RELABEL": True, "LISTED_THREADS": 1},
    # proposals made in launches of their own, not by the recost launches
    {"PROPOSE_IN_RECOST": False},
    {"LOADS_AT_ONCE": False},
)


@pytest.mark.parametrize("read_edge_counts", [True, False], ids=["cpu_path", "device_counts"])
@pytest.mark.parametrize("variant", range(len(ROUND_VARIANTS)))
def test_round_kernel_settings_give_the_same_results(monkeypatch, read_edge_counts, variant):
    """The loops' rounds with their kernels split or fused differently (the changed edges costed a
    term a thread or an edge a thread, listed or where they are found; proposals made in the
    recost launches or in their own; hooks and folds in one launch or two): the same costs and
    hooks, so the same clumps, guides, widths and radii, for a threshold and for a budget
    (Ward-weighted costs, the cheapest edge kept) in both modes, captured and from the host, with
    either edge-count path."""
    from warp_clumps import agglomerate

    monkeypatch.setattr(agglomerate, "READ_EDGE_COUNTS_ON_CPU", read_edge_counts)
    g = synthetic.head_hair(2500, seed=6).groom
    # (a budget's minimum-size rounds pair small clumps first: the rounds without early proposals)
    runs = (dict(mode="select"), dict(mode="generate", capture=False), dict(clump_count=40), dict(min_clump_size=8))
    want = [wc.extract_clumps(g, **kwargs) for kwargs in runs]
    monkeypatch.setattr(agglomerate, "CUDA_ROUNDS_ON_CPU", True)
    for name, value in ROUND_VARIANTS[variant].items():
        monkeypatch.setattr(agglomerate, name, value)
    for kwargs, expected in zip(runs, want):
        got = wc.extract_clumps(g, **kwargs)
        assert got.clump_count > 10
        assert_same_result(got, expected)


@pytest.mark.parametrize("clear_share", [0, 16, 1 << 30])
def test_pair_tables_are_clean_after_the_rounds(monkeypatch, clear_share):
    """Every round's end leaves the pair table empty (each slot free, no edge holding one), whether
    it released the claimed slots one by one or emptied the whole table (a round that listed more
    edges than ``1 / PAIR_TABLE_CLEAR_SHARE`` of the slots): a later round, graph or call relies on
    it. Checked on the pooled graphs after recorded and replayed calls, a threshold and a budget."""
    from warp_clumps import agglomerate
    from warp_clumps.extract import _kept_trajectories

    monkeypatch.setattr(agglomerate, "CUDA_ROUNDS_ON_CPU", True)
    monkeypatch.setattr(agglomerate, "READ_EDGE_COUNTS_ON_CPU", False)
    monkeypatch.setattr(agglomerate, "PAIR_TABLE_CLEAR_SHARE", clear_share)
    resident = device_groom.upload_groom(synthetic.head_hair(2500, seed=6).groom, "cpu")
    for kwargs in ({}, {}, {"clump_count": 40}):
        wc.extract_clumps(resident, **kwargs)
        graphs = [graph for kept in _kept_trajectories(resident) for graph in kept.clump_graphs.values()]
        assert graphs
        for graph in graphs:
            table = graph.pair_table
            assert table is not None
            assert (table.key.numpy() == np.iinfo(np.int64).max).all()
            assert (table.owner.numpy() == np.iinfo(np.int32).max).all()
            edges = int(graph.edge_total.numpy()[0])
            assert (table.edge_slot.numpy()[:edges] == -1).all()


def test_loop_bodies_allocate_nothing_as_the_gpu_records_them(monkeypatch):
    """CUDA refuses a memory allocation inside a conditional node's body graph (a
    ``wp.capture_while`` or ``wp.capture_if`` body: "Conditional body graph contains an
    unsupported operation"), which the CPU's capture allows: a sort or scan (Warp's allocate their
    scratch on CUDA) or a new array in a loop's body made CUDA's recording fail and the call run
    from the host. The loops' bodies, shaped as on CUDA, are run here with every array made and
    every sort and scan inside a body counted: none, for a threshold, a budget and generate mode,
    recorded and replayed."""
    from warp._src.types import array as warp_array

    from warp_clumps import agglomerate, replay

    monkeypatch.setattr(agglomerate, "CUDA_ROUNDS_ON_CPU", True)
    monkeypatch.setattr(agglomerate, "READ_EDGE_COUNTS_ON_CPU", False)
    monkeypatch.setattr(agglomerate, "COMPACT_MIN_EDGES", 0)  # the live-edge compaction, between the loops
    depth, inside, bodies = [0], [], [0]

    def counted(function):
        if function is None:
            return None

        def body(*args, **kwargs):
            bodies[0] += 1
            depth[0] += 1
            try:
                return function(*args, **kwargs)
            finally:
                depth[0] -= 1
        return body

    real_while, real_if, real_new = wp.capture_while, wp.capture_if, warp_array._init_new
    monkeypatch.setattr(wp, "capture_while", lambda condition, body, **kw: real_while(condition, counted(body), **kw))
    monkeypatch.setattr(wp, "capture_if", lambda condition, on_true=None, on_false=None, **kw: real_if(
        condition, on_true=counted(on_true), on_false=counted(on_false), **kw))

    def new_array(self, *args, **kwargs):
        if depth[0]:
            inside.append("a new array")
        return real_new(self, *args, **kwargs)

    monkeypatch.setattr(warp_array, "_init_new", new_array)
    for name in ("sort_pairs", "inclusive_scan"):
        real = getattr(replay, name)

        def library_call(*args, _real=real, _name=name, **kwargs):
            if depth[0]:
                inside.append(_name)
            return _real(*args, **kwargs)
        monkeypatch.setattr(replay, name, library_call)
    g = synthetic.head_hair(2500, seed=3).groom
    resident = wc.upload_groom(g)
    for options in ({}, {"clump_count": 40}, {"mode": "generate"}, {"min_clump_size": 8}):
        for _ in range(3):  # run from the host, recorded, replayed
            wc.extract_clumps(resident, **options)
        wc.extract_clumps(g, **options)
    assert bodies[0] > 20 and depth[0] == 0
    assert not inside, sorted(set(inside))


def test_parameter_sets_of_two_sample_starts_used_in_turn_both_replay(cuda_read_path):
    """Two parameter sets that differ in ``sample_start``, used in turn on one resident groom, each
    keep the first clump graph's edges for their own ``sample_start`` (``FIRST_EDGES_KEPT``), so
    both record and replay (one read, one graph launch) from their second call on, with the
    results of a host groom; a third ``sample_start`` takes the oldest one's place."""
    g = synthetic.head_hair(1500, seed=2).groom
    resident = wc.upload_groom(g)
    sets = [{}, {"sample_start": 0.5}]
    want = [wc.extract_clumps(g, **options) for options in sets]
    for call in range(6):
        with count_device_work() as work:
            got = wc.extract_clumps(resident, **sets[call % 2])
        assert_same_result(got, want[call % 2])
        if call >= 2:
            assert (work.reads, work.graph_launches) == (1, 1), (call, work.read_sites)
    third = {"sample_start": 0.25}
    assert_same_result(wc.extract_clumps(resident, **third), wc.extract_clumps(g, **third))
    graph = next(graph for trajectories in resident.derived.values() if hasattr(trajectories, "clump_graphs")
                 for graph in trajectories.clump_graphs.values() if graph.first_edges)
    assert sorted(graph.first_edges) == [0.25, 0.5]


@pytest.mark.parametrize("stranded", [False, True])
def test_minimum_size_loop_stops_where_no_small_clump_proposed(monkeypatch, stranded):
    """The CUDA-shaped minimum-size loop, whose recost launches make the next round's proposals,
    stops after the round where no small clump proposed (the next would hook nothing) where the
    CPU's loop runs that empty round: one round launch fewer, the same results; with a tight trio
    of curves far from the rest that its root neighbours leave isolated (stranded small clumps,
    counted after the loop and given edges on the host), too."""
    from warp_clumps import agglomerate

    groom = synthetic.head_hair(2000, seed=3).groom
    kwargs = {}
    if stranded:
        trio = groom.points[:groom.curve_vertex_counts[0]]
        far = [trio + np.float32(50.0) + np.float32(0.001 * i) for i in range(3)]
        groom = wc.Groom(np.concatenate([groom.points, *far]),
                         np.concatenate([groom.curve_vertex_counts, [len(trio)] * 3]))
        kwargs = {"neighbours": 2}
    real_launch = wp.launch
    ends = []

    def launch(kernel, *args, **kw):
        if kernel.key == "finish_min_size_round":
            ends.append(kernel.key)
        return real_launch(kernel, *args, **kw)

    monkeypatch.setattr(wp, "launch", launch)
    want = wc.extract_clumps(groom, capture=False, **kwargs)
    cpu_rounds = len(ends)
    ends.clear()
    monkeypatch.setattr(agglomerate, "CUDA_ROUNDS_ON_CPU", True)
    got = wc.extract_clumps(groom, capture=False, **kwargs)
    assert_same_result(got, want)
    assert got.stats["rounds"] == want.stats["rounds"] and got.stats["clumps_under_min_size"] == 0
    assert len(ends) == cpu_rounds - 1 and cpu_rounds > 3


def test_the_memory_pool_keeps_what_calls_free_and_gives_it_back_when_asked(monkeypatch):
    """On CUDA the first upload to a device raises its memory pool's release threshold (CUDA's
    default of 0 hands freed blocks back at every synchronisation, and a call from host memory
    allocates its arrays anew), never lowers one set higher, and release_upload_buffers() hands
    the kept blocks back with the threshold left as it was; on the CPU there is no pool to set."""
    from warp_clumps import device_groom

    monkeypatch.setattr(device_groom, "_pool_kept", set())
    device_groom.keep_pool_memory(wp.get_device("cpu"))  # no pool: nothing to set, no error
    assert device_groom._pool_kept == set()
    if wp.get_cuda_device_count() == 0 or not wp.is_mempool_enabled("cuda:0"):
        return
    dev = wp.get_device("cuda:0")
    before = wp.get_mempool_release_threshold(dev)
    try:
        wp.set_mempool_release_threshold(dev, 0)
        wc.upload_groom(wc.Groom(np.arange(12, dtype=np.float32).reshape(4, 3), [2, 2]), dev)
        kept = wp.get_mempool_release_threshold(dev)
        assert kept == min(device_groom.POOL_KEPT_BYTES, dev.total_memory // 4)
        device_groom.release_upload_buffers()
        assert wp.get_mempool_release_threshold(dev) == kept
        monkeypatch.setattr(device_groom, "_pool_kept", set())
        wp.set_mempool_release_threshold(dev, kept * 2)
        device_groom.keep_pool_memory(dev)
        assert wp.get_mempool_release_threshold(dev) == kept * 2  # a higher setting stays
    finally:
        wp.set_mempool_release_threshold(dev, before)
