"""Warm-call time, host launches and reads, captured and run from the host (``extract_clumps(capture=...)``),
on a resident head-hair groom, with the defaults (threshold: a captured warm call replays the
recording of the whole call) and with a guide budget of one clump per 40 curves (its loops
captured, the call run from the host).

On the CPU each clump graph's edge count is read back too (a read waits for nothing there);
``--cuda-reads`` leaves them on the device as CUDA does, to count CUDA's reads on this machine.

Usage: python capture_reads.py [--device cpu|cuda:0] [--sizes 2000,100000] [--cuda-reads]
"""

from __future__ import annotations

import argparse
import sys
import time

from common import commit, device_name, quiet_warp, stamp


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--sizes", default="2000,100000")
    parser.add_argument("--repeats", type=int, default=3, help="timed warm calls per size and mode (best kept)")
    parser.add_argument("--cuda-reads", action="store_true", help="on the CPU, leave edge counts on the device")
    args = parser.parse_args()
    quiet_warp()
    import warp_clumps as wc
    from warp_clumps import agglomerate

    if args.cuda_reads:
        agglomerate.READ_EDGE_COUNTS_ON_CPU = False
    from warp_clumps import synthetic
    from warp_clumps.instrument import count_device_work

    path = " (edge counts left on the device, as on CUDA)" if args.cuda_reads else ""
    print(f"# capture, {stamp()}, commit {commit()}, device: {device_name(args.device)}{path}")
    for curves in (int(s) for s in args.sizes.split(",")):
        resident = wc.upload_groom(synthetic.make_groom("head_hair", curves, seed=0).groom, args.device)
        # threshold mode (the defaults), then a guide budget of one clump per 40 curves
        for mode, options in (("threshold", {}), ("budget", {"curves_per_guide": 40})):
            for capture in (False, True):
                wc.extract_clumps(resident, capture=capture, **options)  # warm: kernels loaded, graphs exercised
                times = []
                for _ in range(args.repeats):
                    start = time.perf_counter()
                    result = wc.extract_clumps(resident, capture=capture, **options)
                    times.append(time.perf_counter() - start)
                seconds = min(times)
                with count_device_work() as work:
                    wc.extract_clumps(resident, capture=capture, **options)
                rounds = result.stats["rounds"]
                print(f"{curves:>8} {mode:<9} {'captured' if capture else 'host loop':<9} {seconds * 1000:8.2f} ms  "
                      f"rounds {rounds['min_size']} + {rounds['merge']}  {work.summary()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
