"""Ways to move a groom's points from pageable host memory to the device, timed apart.

The staged upload (``upload_groom``'s default on CUDA) spends most of its time filling the
pinned buffers on the host, not copying. This measures, on the same ``[P, 3]`` float32 array:

* the staged copy (``device_groom._staged_copy``) and one plain copy from pageable memory;
* the host's fill alone: the upload's own fill (``device_groom._fill``) of the array into a pinned
  buffer, on 1, 8 and 16 threads;
* the array's own pages registered with the driver (``cuMemHostRegister``, through ctypes), one
  copy from them, and their unregistration, each timed: if registering costs less than the fill,
  an upload could copy from the caller's memory directly.

Usage: python benchmarks/host_register.py [--device cuda:0] [--curves 1000000] [--points 32]
                                          [--repeats 5]
"""

from __future__ import annotations

import argparse
import ctypes
import time

import numpy as np
from common import commit, device_name, quiet_warp, stamp


def best(repeats, call, sync):
    times = []
    for _ in range(repeats):
        sync()
        start = time.perf_counter()
        call()
        sync()
        times.append(time.perf_counter() - start)
    return min(times) * 1e3, float(np.median(times)) * 1e3


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--curves", type=int, default=1000000)
    parser.add_argument("--points", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    wp = quiet_warp()
    from warp_clumps import device_groom

    dev = wp.get_device(args.device)
    rows = args.curves * args.points
    source = np.random.default_rng(0).random((rows, 3), dtype=np.float32)
    print(f"# host register, {stamp()}, commit {commit()}, device: {device_name(args.device)}, "
          f"{rows} points ({source.nbytes / 2**20:.0f} MiB); best / median of {args.repeats} ms")
    dest = wp.empty(rows, dtype=wp.vec3, device=dev)

    def sync():
        wp.synchronize_device(dev)

    def check():
        np.testing.assert_array_equal(dest.numpy().reshape(-1, 3), source)
        dest.zero_()

    row = best(args.repeats, lambda: device_groom._staged_copy(source, dest), sync)
    check()
    print(f"staged copy (upload_groom's default):   {row[0]:8.2f} / {row[1]:8.2f}")
    host = wp.array(source, dtype=wp.vec3, device="cpu", copy=False)
    row = best(args.repeats, lambda: wp.copy(dest, host), sync)
    check()
    print(f"one copy from pageable memory:           {row[0]:8.2f} / {row[1]:8.2f}")
    pinned = wp.empty(rows, dtype=wp.vec3, device="cpu", pinned=dev.is_cuda)
    view = pinned.numpy()
    kept = device_groom._STAGING_THREADS
    try:
        for threads in (1, 8, 16):
            # the upload's own fill (device_groom._fill), on a pool of this many threads
            device_groom._STAGING_THREADS, device_groom._fill_pool = threads, None
            row = best(args.repeats, lambda: device_groom._fill(view, source), sync)
            print(f"host fill of a pinned buffer, {threads:2d} threads: {row[0]:8.2f} / {row[1]:8.2f}")
    finally:
        device_groom._STAGING_THREADS, device_groom._fill_pool = kept, None
    row = best(args.repeats, lambda: wp.copy(dest, pinned), sync)
    print(f"one copy from a pinned buffer:           {row[0]:8.2f} / {row[1]:8.2f}")
    view = pinned = None  # the pinned buffer freed before the registration
    if not dev.is_cuda:
        return 0
    try:
        cuda = ctypes.CDLL("libcuda.so.1")
    except OSError as exc:
        print(f"driver library not loaded ({exc}): registration not measured")
        return 0
    cuda.cuMemHostRegister_v2.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint]
    cuda.cuMemHostUnregister.argtypes = [ctypes.c_void_p]
    cuda.cuDevicePrimaryCtxRetain.argtypes = [ctypes.POINTER(ctypes.c_void_p), ctypes.c_int]
    cuda.cuCtxSetCurrent.argtypes = [ctypes.c_void_p]
    context = ctypes.c_void_p()
    # Warp runs in the device's primary context: make it current on this thread for the driver calls
    status = cuda.cuDevicePrimaryCtxRetain(ctypes.byref(context), dev.ordinal)
    status = status or cuda.cuCtxSetCurrent(context)
    if status:
        print(f"no current context (CUresult {status}): registration not measured")
        return 0
    pointer = source.ctypes.data
    register, copy, unregister = [], [], []
    for _ in range(args.repeats):
        sync()
        start = time.perf_counter()
        status = cuda.cuMemHostRegister_v2(ctypes.c_void_p(pointer), source.nbytes, 0)
        registered = time.perf_counter()
        if status:
            print(f"cuMemHostRegister failed: CUresult {status}")
            return 0
        wp.copy(dest, host)
        sync()
        copied = time.perf_counter()
        status = cuda.cuMemHostUnregister(ctypes.c_void_p(pointer))
        done = time.perf_counter()
        if status:
            print(f"cuMemHostUnregister failed: CUresult {status}")
            return 0
        register.append(registered - start)
        copy.append(copied - registered)
        unregister.append(done - copied)
        check()
    for name, values in (("register", register), ("copy from registered pages", copy), ("unregister", unregister)):
        print(f"{name + ':':41s}{min(values) * 1e3:8.2f} / {float(np.median(values)) * 1e3:8.2f}")
    total = [a + b + c for a, b, c in zip(register, copy, unregister, strict=True)]
    print(f"{'register + copy + unregister:':41s}{min(total) * 1e3:8.2f} / {float(np.median(total)) * 1e3:8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
