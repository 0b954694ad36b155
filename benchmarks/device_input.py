"""Warm calls on a groom already on the device, calls from host memory, and a PyTorch groom.

For each size (synthetic head hair, 32 points a curve): the groom is uploaded once, then the
best of ``--repeats`` warm calls of ``extract_clumps`` on it, with numpy results and with
``device_arrays=True`` (later calls take the trajectories and root neighbours the first kept on
the ``DeviceGroom``), the same with device results as a first call (those forgotten before each
call), and the host reads and launches of one warm call
(``warp_clumps.instrument``). At ``--host-sizes``: the whole call from a groom in host memory,
through pinned staging (the default on CUDA), the same with the roots sent first
(``device_groom.ROOTS_FIRST``, with all and with 3/4 of the fill threads), and from pageable
memory in one copy (``staged=False``), and ``upload_groom`` alone both ways. With PyTorch present: the groom as
CUDA tensors through DLPack (``upload_groom(points, curve_vertex_counts=...)``), its upload and
its warm calls. Every variant's clump ids are checked equal to the host path's.

Usage: python benchmarks/device_input.py [--device cuda:0] [--sizes 10000,100000,1000000]
                                         [--host-sizes 1000000] [--repeats 5] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from common import commit, device_name, quiet_warp, stamp


def best_of(repeats, call, wp, device):
    """Best wall time of ``repeats`` calls of ``call()``, each ended by a device sync; and its result."""
    best, result = None, None
    for _ in range(repeats):
        wp.synchronize_device(device)
        start = time.perf_counter()
        result = call()
        wp.synchronize_device(device)
        elapsed = time.perf_counter() - start
        best = elapsed if best is None else min(best, elapsed)
    return best, result


def host_ids(result):
    return result.to_host().clumpid


def measure_resident(wc, wp, groom, device, repeats, row):
    """Warm calls on the groom uploaded once; the host reads and launches of one of them."""
    from warp_clumps.instrument import count_device_work

    resident = wc.upload_groom(groom, device)
    want = wc.extract_clumps(resident)  # compiles and warms up
    wc.extract_clumps(resident, device_arrays=True)
    row["resident_s"], again = best_of(repeats, lambda: wc.extract_clumps(resident), wp, device)
    # the warm calls replay the second one's recording (warp_clumps.replay): the same results to the bit
    for name in ("clumpid", "guideid", "is_guide", "clump_width", "clump_radius", "member_distance"):
        assert np.array_equal(getattr(again, name), getattr(want, name)), name
    assert np.array_equal(again.guides.points, want.guides.points)
    kept = resident.derived.get("recorded calls", {})
    row["replayed"] = any(call.graph not in (None, False) for call in kept.values())
    row["resident_device_arrays_s"], kept = best_of(
        repeats, lambda: wc.extract_clumps(resident, device_arrays=True), wp, device)
    assert np.array_equal(host_ids(kept), want.clumpid)

    def first_call():
        # as the first call on a freshly uploaded groom: its trajectories and neighbours made again
        resident.forget_derived()
        return wc.extract_clumps(resident, device_arrays=True)

    row["resident_first_call_s"], first = best_of(repeats, first_call, wp, device)
    assert np.array_equal(host_ids(first), want.clumpid)
    for device_arrays in (False, True):
        # (the first call forgot the recordings: two calls run and record the call again)
        wc.extract_clumps(resident, device_arrays=device_arrays)
        wc.extract_clumps(resident, device_arrays=device_arrays)
        with count_device_work() as work:
            wc.extract_clumps(resident, device_arrays=device_arrays)
        key = "device_arrays" if device_arrays else "numpy"
        row[f"reads_{key}"], row[f"read_bytes_{key}"] = work.reads, work.read_bytes
        row[f"launches_{key}"], row[f"library_calls_{key}"] = work.launches, work.library_calls
        row[f"top_read_sites_{key}"] = work.read_sites.most_common(8)
    print(f"resident {row['curves']:>8} curves: {row['resident_s'] * 1e3:8.2f} ms numpy results, "
          f"{row['resident_device_arrays_s'] * 1e3:8.2f} ms device results "
          f"({row['resident_first_call_s'] * 1e3:.2f} ms as a first call, no kept trajectories); one warm call: "
          f"{row['reads_numpy']} / {row['reads_device_arrays']} host reads, "
          f"{row['launches_numpy']} launches + {row['library_calls_numpy']} library calls; warm calls replayed "
          f"a recording: {row['replayed']} (results identical to the first call's)", flush=True)
    print("    most reads at: " + ", ".join(f"{site} x{n}" for site, n in row["top_read_sites_device_arrays"][:5]))
    return want


def measure_from_host(wc, wp, groom, device, repeats, row, want):
    """The whole call from host memory (``extract_clumps(groom, device=...)``; then with its upload
    sending the roots first and copying the points from a host thread while the neighbours are
    found, ``device_groom.ROOTS_FIRST``, in turn), a call on
    ``upload_groom(staged=False)`` (one copy from pageable memory), and ``upload_groom`` alone
    both ways."""
    from warp_clumps import device_groom

    threads = device_groom._STAGING_THREADS

    default = device_groom.ROOTS_FIRST

    def from_host(roots_first, fill_threads):
        device_groom.ROOTS_FIRST, device_groom._STAGING_THREADS = roots_first, fill_threads
        try:
            return wc.extract_clumps(groom, device=device)
        finally:
            device_groom.ROOTS_FIRST, device_groom._STAGING_THREADS = default, threads

    # (fewer fill threads leave host cores to the thread that queues the neighbour search)
    arms = ((False, threads, "from_host_staged_s"), (True, threads, "from_host_roots_first_s"),
            (True, max(1, threads * 3 // 4), "from_host_fewer_fill_threads_s"))
    for turn in range(2):  # each arm twice, in turn, so that drift on the host falls on all
        for roots_first, fill_threads, key in arms:
            elapsed, result = best_of(repeats, lambda a=roots_first, b=fill_threads: from_host(a, b), wp, device)
            assert np.array_equal(result.clumpid, want.clumpid)
            row[key] = elapsed if turn == 0 else min(row[key], elapsed)
    row["from_host_pageable_s"], result = best_of(
        repeats, lambda: wc.extract_clumps(wc.upload_groom(groom, device, staged=False)), wp, device)
    assert np.array_equal(result.clumpid, want.clumpid)
    for staged in (True, False):
        key = "staged" if staged else "pageable"
        row[f"upload_{key}_s"], uploaded = best_of(
            repeats, lambda staged=staged: wc.upload_groom(groom, device, staged=staged), wp, device)
        np.testing.assert_array_equal(uploaded.points.numpy().reshape(-1, 3), groom.points)
        del uploaded
    print(f"from host {row['curves']:>7} curves: whole call {row['from_host_staged_s'] * 1e3:8.2f} ms staged "
          f"(the points first), {row['from_host_roots_first_s'] * 1e3:8.2f} ms with the roots first "
          f"({row['from_host_fewer_fill_threads_s'] * 1e3:.2f} with {max(1, threads * 3 // 4)} fill threads, not "
          f"{threads}), "
          f"{row['from_host_pageable_s'] * 1e3:8.2f} ms pageable; upload alone "
          f"{row['upload_staged_s'] * 1e3:8.2f} / {row['upload_pageable_s'] * 1e3:8.2f} ms", flush=True)


def measure_torch(wc, wp, groom, device, repeats, row, want):
    """The groom as PyTorch CUDA tensors, handed over through DLPack."""
    try:
        import torch
    except ImportError:
        print("torch: not installed, DLPack input not measured")
        return
    points = torch.from_numpy(groom.points).to(device)
    counts = torch.from_numpy(groom.curve_vertex_counts.astype(np.int64)).to(device)  # torch's default int
    torch.cuda.synchronize()
    row["torch_upload_s"], from_torch = best_of(
        repeats, lambda: wc.upload_groom(points, curve_vertex_counts=counts), wp, device)
    assert from_torch.points.ptr == points.data_ptr()  # no copy of the points
    wc.extract_clumps(from_torch, device_arrays=True)
    row["torch_resident_device_arrays_s"], kept = best_of(
        repeats, lambda: wc.extract_clumps(from_torch, device_arrays=True), wp, device)
    assert np.array_equal(host_ids(kept), want.clumpid)
    print(f"torch    {row['curves']:>8} curves: upload_groom (checks, Morton order) "
          f"{row['torch_upload_s'] * 1e3:8.2f} ms, warm call with device results "
          f"{row['torch_resident_device_arrays_s'] * 1e3:8.2f} ms; clump ids equal the host path's", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--sizes", default="10000,100000,1000000")
    parser.add_argument("--host-sizes", default="1000000")
    parser.add_argument("--points", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    wp = quiet_warp()
    import warp_clumps as wc

    device = args.device
    sizes = [int(s) for s in args.sizes.split(",") if s]
    host_sizes = {int(s) for s in args.host_sizes.split(",") if s}
    print(f"# device input, {stamp()}, commit {commit()}, device: {device_name(device)}")
    rows = []
    for curves in sorted(set(sizes) | host_sizes):
        groom = wc.synthetic.head_hair(curves, seed=0, points_per_curve=(args.points, args.points)).groom
        row = {"curves": curves, "points": groom.point_count}
        want = measure_resident(wc, wp, groom, device, args.repeats, row)
        if curves in host_sizes:
            measure_from_host(wc, wp, groom, device, args.repeats, row, want)
        if curves == max(sizes) and device.startswith("cuda"):
            measure_torch(wc, wp, groom, device, args.repeats, row, want)
        rows.append(row)
        if args.json:  # after every size, so a time-boxed run keeps what it measured
            with open(args.json, "w") as f:
                json.dump({"device": device_name(device), "commit": commit(), "date": stamp(), "rows": rows}, f,
                          indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
