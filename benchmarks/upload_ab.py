"""Staging settings of a host upload in turn (``warp_clumps.device_groom``: fill threads, chunk
bytes, the first chunk's bytes), on one 1M-curve head-hair groom: ``upload_groom`` alone, best of ``--repeats``, each
setting taken ``--turns`` times in turn, and the device points checked equal to the host's.

Usage (a machine with CUDA): python benchmarks/upload_ab.py --device cuda:0 [--curves 1000000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from common import commit, device_name, quiet_warp, stamp

# (name, fill threads, chunk bytes, first chunk bytes: later chunks double up to the chunk bytes)
SETTINGS = (
    ("defaults", None, None, None),
    ("a first chunk of 16 MiB, doubling to 128", None, 128 << 20, 16 << 20),
    ("a first chunk of 32 MiB, doubling to 128", None, 128 << 20, 32 << 20),
    ("chunks of 128 MiB from the first", None, 128 << 20, 128 << 20),
    ("64 MiB chunks", None, 64 << 20, 64 << 20),
    ("8 fill threads", 8, None, None),
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--curves", type=int, default=1000000)
    parser.add_argument("--turns", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    wp = quiet_warp()
    import warp_clumps as wc
    from warp_clumps import device_groom

    kept = (device_groom._STAGING_THREADS, device_groom._STAGING_BYTES, device_groom._FIRST_CHUNK_BYTES)
    groom = wc.synthetic.head_hair(args.curves, seed=0, points_per_curve=(32, 32)).groom
    print(f"# upload A/B, {stamp()}, commit {commit()}, device: {device_name(args.device)}, "
          f"{args.curves} curves, {groom.points.nbytes / 2**20:.0f} MiB of points")
    best = {name: float("inf") for name, *_ in SETTINGS}
    try:
        for _ in range(args.turns):
            for name, threads, chunk, first_chunk in SETTINGS:
                device_groom._STAGING_THREADS = threads or kept[0]
                device_groom._STAGING_BYTES = chunk or kept[1]
                device_groom._FIRST_CHUNK_BYTES = first_chunk or kept[2]
                device_groom._fill_pool = None  # a pool of the setting's threads
                for _ in range(args.repeats):
                    wp.synchronize_device(args.device)
                    start = time.perf_counter()
                    uploaded = wc.upload_groom(groom, args.device)
                    wp.synchronize_device(args.device)
                    best[name] = min(best[name], time.perf_counter() - start)
                assert np.array_equal(uploaded.points.numpy().reshape(-1, 3), groom.points)
                del uploaded
    finally:
        device_groom._STAGING_THREADS, device_groom._STAGING_BYTES, device_groom._FIRST_CHUNK_BYTES = kept
        device_groom._fill_pool = None
    for name, *_ in SETTINGS:
        print(f"{name}: upload_groom {best[name] * 1000:.2f} ms (best of {args.turns} x {args.repeats})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
