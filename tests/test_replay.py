"""Whole-call replay (warp_clumps.replay): a warm call on a resident groom replays the recording of
the same call and reads once, with the results of a call run from the host."""

import numpy as np
import pytest
import warp as wp

import warp_clumps as wc
from warp_clumps import replay, synthetic
from warp_clumps.instrument import count_device_work

FIELDS = ("clumpid", "guideid", "is_guide", "clump_width", "clump_radius", "member_distance")


def assert_same(got, want):
    got, want = got.to_host(), want.to_host()
    assert got.clump_count == want.clump_count
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    np.testing.assert_array_equal(got.guides.points, want.guides.points)
    np.testing.assert_array_equal(got.guides.curve_vertex_counts, want.guides.curve_vertex_counts)
    for key in ("mean_member_distance", "max_member_distance", "rounds", "threshold_used", "clumps_under_min_size"):
        assert got.stats[key] == want.stats[key], key


def kept_calls(resident):
    return resident.derived.get("recorded calls", {})


@pytest.fixture(scope="module")
def groom():
    return synthetic.head_hair(1500, seed=7).groom


@pytest.mark.parametrize("read_edge_counts", [True, False], ids=["cpu_path", "device_counts"])
@pytest.mark.parametrize("mode", ["select", "generate"])
@pytest.mark.parametrize("device_arrays", [False, True])
@pytest.mark.parametrize("budget", [None, 40], ids=["threshold", "budget"])
def test_warm_calls_replay_one_recording_and_read_once(monkeypatch, groom, read_edge_counts, mode, device_arrays,
                                                       budget):
    """The first call runs from the host, the second records the call and replays it, every later
    one replays it: one graph launch, no kernel launch, one read; each gives the results of the
    same call on the host groom (the path with no recording) to the bit. With a guide budget too
    (its splits and last round read the device from the host: each read is checked on replay)."""
    from warp_clumps import agglomerate

    monkeypatch.setattr(agglomerate, "READ_EDGE_COUNTS_ON_CPU", read_edge_counts)
    # (device results sum the member-distance mean on the device: compared with the same option)
    options = {"mode": mode, "device_arrays": device_arrays}
    if budget:
        options["curves_per_guide"] = budget
    want = wc.extract_clumps(groom, **options)
    resident = wc.upload_groom(groom)
    for call in range(4):
        with count_device_work() as work:
            got = wc.extract_clumps(resident, **options)
        assert_same(got, want)
        kept = kept_calls(resident)
        assert len(kept) == 1
        recording = next(iter(kept.values())).graph
        if call == 0:
            assert recording is None and work.graph_launches >= 1 and work.reads >= 3
        else:
            assert recording not in (None, False)
            assert work.graph_launches == 1 and work.reads == 1
            if call > 1:
                assert work.launches == 0 and work.library_calls == 0
    assert_same(wc.extract_clumps(resident, capture=False, **options), want)


def test_replayed_device_results_are_copies(groom):
    """A replay's device arrays are copies: a later replay does not overwrite an earlier result."""
    resident = wc.upload_groom(groom)
    results = [wc.extract_clumps(resident, device_arrays=True) for _ in range(4)]
    for name in FIELDS:
        pointers = {getattr(result, name).ptr for result in results}
        assert len(pointers) == len(results), name
    first = results[2].clumpid.numpy().copy()
    results[3].clumpid.fill_(-1)
    np.testing.assert_array_equal(results[2].clumpid.numpy(), first)


def test_replayed_host_results_stay_the_callers(groom, device):
    """A replay's host arrays are views of a read buffer that no later read writes while any of
    them lives (no copy out of it): results kept from many calls, two changed in place, stay as
    they were through more replays, past the buffers a recording hands out (then reads copy);
    and a buffer no result holds any more is read into again."""
    from warp_clumps.readback import PinnedReads

    resident = wc.upload_groom(groom, device)
    want = wc.extract_clumps(resident).to_host()
    results = [wc.extract_clumps(resident) for _ in range(PinnedReads.SHARED + 3)]
    results[2].clumpid[:] = -1
    results[-1].member_distance[:] = 7.0
    # (the guides' points and offsets are gathered once for the replays: each result has its own)
    results[3].guides.points[:] = 0.0
    results[3].guides.curve_offsets[:] = 0
    results += [wc.extract_clumps(resident) for _ in range(3)]
    for result in results[4:]:
        np.testing.assert_array_equal(result.guides.points, want.guides.points)
        np.testing.assert_array_equal(result.guides.curve_offsets, want.guides.curve_offsets)
    for i, result in enumerate(results):
        for name in FIELDS:
            got = getattr(result, name)
            if (i, name) == (2, "clumpid"):
                assert (got == -1).all()
            elif (i, name) == (PinnedReads.SHARED + 2, "member_distance"):
                assert (got == 7.0).all()
            else:
                np.testing.assert_array_equal(got, getattr(want, name), err_msg=f"call {i}, {name}")
    reads = next(iter(kept_calls(resident).values())).pinned
    assert len(reads.shared) == PinnedReads.SHARED and reads.private is not None
    del results, result, got
    buffers = {array.ptr for array, _ in reads.shared}
    again = wc.extract_clumps(resident)
    assert again.clumpid.base is not None
    np.testing.assert_array_equal(again.clumpid, want.clumpid)
    assert {array.ptr for array, _ in reads.shared} == buffers


def test_parameter_sets_keep_their_own_recordings(groom):
    """Each of the last few parameter sets keeps its recording; alternating between them replays
    both, and the oldest is dropped past the limit."""
    want = {th: wc.extract_clumps(groom, threshold=th) for th in (0.03, 0.05)}
    resident = wc.upload_groom(groom)
    for threshold in (0.03, 0.05, 0.03, 0.05, 0.03, 0.05):
        assert_same(wc.extract_clumps(resident, threshold=threshold), want[threshold])
    assert all(call.graph not in (None, False) for call in kept_calls(resident).values())
    for threshold in np.linspace(0.031, 0.04, replay.KEPT_CALLS):
        wc.extract_clumps(resident, threshold=float(threshold))
    assert len(kept_calls(resident)) == replay.KEPT_CALLS
    assert_same(wc.extract_clumps(resident, threshold=0.05), want[0.05])
    resident.forget_derived()
    assert kept_calls(resident) == {}


def test_a_replay_whose_reads_differ_runs_the_call_from_the_host(groom):
    """When the device's values at the recorded reads differ from the recording's, the replay's
    results are dropped and the call runs from the host (here the recording is tampered with)."""
    want = wc.extract_clumps(groom)
    resident = wc.upload_groom(groom)
    wc.extract_clumps(resident)
    wc.extract_clumps(resident)
    (call,) = kept_calls(resident).values()
    reads = call.keep[0]
    assert isinstance(reads, replay.CallReads)
    reads.kept_on_device[0].fill_(255)
    assert_same(wc.extract_clumps(resident), want)
    (call,) = kept_calls(resident).values()
    assert call.graph is None  # the values read again, to be recorded by the next call
    wc.extract_clumps(resident)
    with count_device_work() as work:
        assert_same(wc.extract_clumps(resident), want)
    assert work.reads == 1 and work.launches == 0


def test_a_call_that_cannot_be_recorded_runs_from_the_host(monkeypatch, groom):
    """A call whose recording meets work that a recording cannot take (here a library scan that the
    CPU would run at once) is run from the host, now and later, with the same results."""
    from warp_clumps import select

    def unrouted_scan(source, out):
        wp.utils.array_scan(source, out, inclusive=True)

    want = wc.extract_clumps(groom)
    monkeypatch.setattr(select.replay, "inclusive_scan", unrouted_scan)
    resident = wc.upload_groom(groom)
    for _ in range(3):
        assert_same(wc.extract_clumps(resident), want)
    (call,) = kept_calls(resident).values()
    assert call.graph is False


def test_external_ids_and_progress_calls_are_not_recorded(groom):
    """External clump ids and a progress callback run from the host each time."""
    resident = wc.upload_groom(groom)
    seen = []
    for _ in range(2):
        wc.extract_clumps(resident, clump_ids=np.arange(groom.curve_count) // 50)
        wc.extract_clumps(resident, progress=lambda stage, fraction: seen.append(stage))
    assert kept_calls(resident) == {}
    assert seen


def test_a_replay_computes_again_from_the_groom_on_the_device(groom):
    """A replay runs the work again, it does not hand back the last results: with the device
    groom's points moved in place (its kept trajectories unchanged, so the recording's reads still
    hold), a replay gives what the same call run from the host gives, not the earlier widths."""
    resident = wc.upload_groom(groom)
    before = [wc.extract_clumps(resident) for _ in range(3)][-1]
    points = resident.points.numpy()
    centre = points.mean(axis=0)
    resident.points.assign(((points - centre) * 1.05 + centre).astype(np.float32))
    with count_device_work() as work:
        replayed = wc.extract_clumps(resident)
    assert work.reads == 1 and work.launches == 0
    assert_same(replayed, wc.extract_clumps(resident, capture=False))
    assert not np.array_equal(replayed.clump_width, before.clump_width)


@pytest.mark.parametrize("mode", ["select", "generate"])
def test_parameter_sets_that_replace_the_kept_clump_graphs(mode):
    """Parameter sets of other sizes (``min_clump_size``) replace the kept clump graphs between a
    set's calls: nothing kept for later calls is made inside a recording (there its contents would
    exist only once the recording replays), so every call decides as on the host groom. With a
    point attribute (generate mode copies it from the host: not recorded) too."""
    sg = synthetic.make_groom("head_hair", 800, seed=1).groom
    grooms = [sg]
    if mode == "generate":
        grooms.append(wc.Groom(sg.points, sg.curve_vertex_counts,
                               {"w": np.linspace(0, 1, sg.point_count, dtype=np.float32)}, {}))
    a = dict(mode=mode, threshold=0.05, max_member_distance=0.1)
    b = dict(a, min_clump_size=2)
    for groom in grooms:
        want = {"a": wc.extract_clumps(groom, **a), "b": wc.extract_clumps(groom, **b)}
        resident = wc.upload_groom(groom)
        for name in ("a", "b", "a", "a", "b", "b", "a", "b", "a"):
            assert_same(wc.extract_clumps(resident, **(a if name == "a" else b)), want[name])


def test_generated_attributes_are_not_shared_between_results():
    """Each result's guide attributes are its own arrays (a replayed call finishes the same
    recording each time)."""
    sg = synthetic.make_groom("head_hair", 600, seed=2).groom
    groom = wc.Groom(sg.points, sg.curve_vertex_counts, {}, {"tag": (np.arange(sg.curve_count) % 7).astype(np.int32)})
    resident = wc.upload_groom(groom)
    results = [wc.extract_clumps(resident, mode="generate") for _ in range(4)]
    assert results[2].guides.curve_attributes["tag"] is not results[3].guides.curve_attributes["tag"]
    results[2].guides.curve_attributes["tag"][:] = -1
    assert (wc.extract_clumps(resident, mode="generate").guides.curve_attributes["tag"] >= 0).all()


def test_new_trajectories_drop_the_recordings(groom):
    """Other ``samples`` replace the kept trajectories, and the recordings made on the old ones go
    with them (only the last trajectories are kept); the old parameters record again later."""
    want = wc.extract_clumps(groom)
    resident = wc.upload_groom(groom)
    for _ in range(3):
        wc.extract_clumps(resident)
    wc.extract_clumps(resident, samples=8)
    assert list(kept_calls(resident)) == [next(iter(kept_calls(resident)))]  # only the samples=8 call
    for _ in range(3):
        assert_same(wc.extract_clumps(resident), want)
    assert any(call.graph not in (None, False) for call in kept_calls(resident).values())


def test_other_threads_read_while_a_call_is_recorded(groom):
    """A recording refuses unrouted reads only in its own thread: another thread reading Warp
    arrays meanwhile is not refused."""
    import threading

    resident = wc.upload_groom(groom)
    wc.extract_clumps(resident)
    values = wp.array(np.arange(8, dtype=np.int32), device="cpu")
    errors, done = [], threading.Event()

    def read_until_done():
        while not done.is_set():
            try:
                assert values.numpy()[3] == 3
            except Exception as exc:  # noqa: BLE001 - the test collects what the reads raise
                errors.append(exc)

    reader = threading.Thread(target=read_until_done)
    reader.start()
    try:
        wc.extract_clumps(resident)  # records
    finally:
        done.set()
        reader.join()
    assert not errors, errors[:3]
    assert next(iter(kept_calls(resident).values())).graph not in (None, False)


def test_a_call_that_keeps_deferring_its_recording_runs_from_the_host(monkeypatch, groom):
    """A parameter set whose recordings keep meeting something to be made for later calls
    (``RecordLater``) stops trying after ``DEFERRALS`` and runs from the host, with the same
    results throughout."""
    from warp_clumps import clustering

    trajectories = clustering.groom_trajectories

    def always_deferring(*args, **kwargs):
        replay.refuse_while_recording("a test's kept object")
        return trajectories(*args, **kwargs)

    want = wc.extract_clumps(groom)
    monkeypatch.setattr(clustering, "groom_trajectories", always_deferring)
    resident = wc.upload_groom(groom)
    for _ in range(replay.DEFERRALS + 3):
        assert_same(wc.extract_clumps(resident), want)
    (call,) = kept_calls(resident).values()
    assert call.graph is False


def test_a_call_from_a_progress_callback_does_not_replay_into_the_running_call():
    """A call made from another call's progress callback runs from the host on graphs of its own:
    a replay there would write the clump graphs the running call is using."""
    g = synthetic.make_groom("head_hair", 800, seed=1).groom
    a = dict(min_clump_size=40)
    b = dict(min_clump_size=2, threshold=0.01, max_member_distance=0.01)
    want = {"a": wc.extract_clumps(g, **a), "b": wc.extract_clumps(g, **b)}
    for stage in ("min size", "merge"):
        resident = wc.upload_groom(g)
        for _ in range(3):
            wc.extract_clumps(resident, **a)
        nested = []

        def progress(name, fraction, stage=stage, resident=resident, nested=nested):
            if name == stage and 0 < fraction < 1 and not nested:
                nested.append(wc.extract_clumps(resident, **a))

        assert_same(wc.extract_clumps(resident, progress=progress, **b), want["b"])
        assert nested, stage
        assert_same(nested[0], want["a"])


def test_generate_mode_with_attributes_reads_them_at_every_call():
    """Generate mode makes the guides' attributes on the host from the groom's: with attributes,
    its calls are not recorded, so a change to them shows in the next call."""
    sg = synthetic.make_groom("head_hair", 600, seed=2).groom
    tags = (np.arange(sg.curve_count) % 7).astype(np.int32)
    groom = wc.Groom(sg.points, sg.curve_vertex_counts, {}, {"tag": tags})
    resident = wc.upload_groom(groom)
    for _ in range(3):
        wc.extract_clumps(resident, mode="generate")
    groom.curve_attributes["tag"][:] = 42
    assert (wc.extract_clumps(resident, mode="generate").guides.curve_attributes["tag"] == 42).all()


def test_a_dropped_device_groom_is_freed_without_the_cycle_collector(groom):
    """Nothing a recording or a kept clump graph holds refers back to its device groom, so the
    last reference dropped frees it (and its device memory) at once."""
    import gc
    import weakref

    resident = wc.upload_groom(groom)
    for _ in range(3):
        wc.extract_clumps(resident)
    assert any(call.graph not in (None, False) for call in kept_calls(resident).values())
    gone = weakref.ref(resident)
    gc.disable()
    try:
        del resident
        assert gone() is None
    finally:
        gc.enable()


def test_the_union_find_start_replays_too(groom):
    """``max_member_distance=0`` starts from the union-find over neighbour pairs, whose passes the
    host counts by reads: recorded and replayed alike, with the host groom's results."""
    want = wc.extract_clumps(groom, max_member_distance=0.0, threshold=0.05)
    resident = wc.upload_groom(groom)
    for _ in range(3):
        with count_device_work() as work:
            assert_same(wc.extract_clumps(resident, max_member_distance=0.0, threshold=0.05), want)
    assert work.reads == 1 and work.launches == 0


@pytest.mark.parametrize("other", [{"threshold": 0.05}, {"min_clump_size": 10}], ids=["threshold", "min_size"])
def test_parameter_sets_of_other_sizes_used_in_turn_both_replay(groom, other):
    """Two parameter sets whose clump graphs differ in size (a budget and a threshold, or two
    minimum sizes), used in turn, each keep their graphs and both replay from their third calls."""
    first = {"clump_count": 30} if "threshold" in other else {}
    want = [wc.extract_clumps(groom, **first), wc.extract_clumps(groom, **other)]
    resident = wc.upload_groom(groom)
    for call in range(8):
        with count_device_work() as work:
            assert_same(wc.extract_clumps(resident, **(first if call % 2 == 0 else other)), want[call % 2])
        if call >= 4:
            assert work.reads == 1 and work.launches == 0, call


needs_cuda = pytest.mark.skipif(wp.get_cuda_device_count() == 0, reason="needs a CUDA device")


@needs_cuda
@pytest.mark.parametrize("device_arrays", [False, True])
@pytest.mark.parametrize("budget", [None, 40], ids=["threshold", "budget"])
def test_cuda_warm_calls_replay_with_the_host_groom_results(groom, device_arrays, budget):
    """On CUDA: the second call records, later ones replay it with one read, and every call gives
    the results of the same call on the host groom to the bit."""
    options = {"device_arrays": device_arrays}
    if budget:
        options["curves_per_guide"] = budget
    want = wc.extract_clumps(groom, device="cuda:0", **options)
    resident = wc.upload_groom(groom, "cuda:0")
    for call in range(4):
        with count_device_work() as work:
            got = wc.extract_clumps(resident, **options)
        assert_same(got, want)
        if call > 0:
            assert next(iter(kept_calls(resident).values())).graph not in (None, False)
            assert work.graph_launches == 1 and work.reads == 1


@needs_cuda
def test_cuda_replays_after_a_larger_sort_keep_other_arrays_whole(groom):
    """Warp's radix sort keeps one scratch buffer per stream and frees it when a larger sort on
    that stream needs more. A recording made on the device's stream would keep the freed address
    and its replays would write into memory given to other arrays: after recording, a far larger
    sort on the device's stream and new arrays filled with a pattern; the replays still give the
    host groom's results and the new arrays keep their pattern."""
    device = "cuda:0"
    want = wc.extract_clumps(groom, device=device)
    resident = wc.upload_groom(groom, device)
    wc.extract_clumps(resident)
    wc.extract_clumps(resident)  # records
    assert next(iter(kept_calls(resident).values())).graph not in (None, False)
    count = 4_000_000
    keys = wp.array(np.random.default_rng(0).integers(0, 2**62, 2 * count), dtype=wp.int64, device=device)
    values = wp.zeros(2 * count, dtype=wp.int32, device=device)
    wp.utils.radix_sort_pairs(keys, values, count)
    del keys, values
    patterns = [wp.full(1 << 20, 7, dtype=wp.int32, device=device) for _ in range(32)]
    for _ in range(3):
        with count_device_work() as work:
            got = wc.extract_clumps(resident)
        assert work.graph_launches == 1 and work.reads == 1
        assert_same(got, want)
    for array in patterns:
        assert np.all(array.numpy() == 7)


@needs_cuda
def test_cuda_recordings_dropped_give_their_streams_to_later_ones(groom):
    """Each CUDA recording has a stream of its own while it is kept; once dropped (here pushed out
    by other parameter sets) its stream serves a later recording, whose replays still give the
    host groom's results."""
    import gc

    device = "cuda:0"
    resident = wc.upload_groom(groom, device)
    sets = [{"threshold": t} for t in (0.02, 0.03, 0.04, 0.05)]
    wants = [wc.extract_clumps(groom, device=device, **options) for options in sets]
    waiting = {id(stream): stream for stream in replay._FREE_STREAMS.get(device, [])}
    used = {}  # the streams this test's recordings were made on (kept here, so no id is reused)
    for options, want in [*zip(sets, wants), (sets[0], wants[0])]:
        for _ in range(3):
            assert_same(wc.extract_clumps(resident, **options), want)
            gc.collect()
            used.update((id(kept.stream), kept.stream) for kept in kept_calls(resident).values()
                        if kept.stream is not None)
    recorded = kept_calls(resident)[next(reversed(kept_calls(resident)))]
    assert recorded.graph not in (None, False)
    # five recordings, at most two kept at once (each pushed out before the next records): the
    # streams of dropped ones served later ones, so no more were made than are kept
    assert len(set(used) - set(waiting)) <= replay.KEPT_CALLS
