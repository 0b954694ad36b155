"""Where a warm call on a resident groom spends its wall time on the host: before the graph's
launch (parameters, the recording's lookup), the launch itself, the wait for the device and the
read (the staged read's fetch), and the result's making after it; beside the graph's device time.

The host parts are timed by wrapping ``wp.capture_launch``, ``StagedRead.fetch`` and the call;
the graph's device time by Warp's activity timing (CUDA only).

Usage: python benchmarks/call_overhead.py --device cuda:0 --sizes 10000,100000 [--repeats 20]
"""

from __future__ import annotations

import argparse
import time

from common import commit, device_name, quiet_warp, stamp


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--sizes", default="10000,100000")
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    wp = quiet_warp()
    import warp_clumps as wc
    from warp_clumps import readback
    from warp_clumps.device_groom import upload_groom

    marks: dict[str, float] = {}
    real_launch, real_fetch = wp.capture_launch, readback.StagedRead.fetch

    def launch(*a, **k):
        marks["launch"] = time.perf_counter()
        real_launch(*a, **k)
        marks["launched"] = time.perf_counter()

    def fetch(self, *a, **k):
        marks["fetch"] = time.perf_counter()
        try:
            return real_fetch(self, *a, **k)
        finally:
            marks["fetched"] = time.perf_counter()

    print(f"# call overhead, {stamp()}, commit {commit()}, device: {device_name(args.device)}")
    wp.capture_launch, readback.StagedRead.fetch = launch, fetch
    try:
        for curves in (int(s) for s in args.sizes.split(",")):
            groom = wc.synthetic.head_hair(curves, seed=0, points_per_curve=(32, 32)).groom
            resident = upload_groom(groom, args.device)
            for _ in range(3):
                wc.extract_clumps(resident)
            parts = {"before the launch": [], "the launch": [], "launch to fetch": [], "the fetch (wait, read)": [],
                     "after the fetch": [], "call": []}
            for _ in range(args.repeats):
                wp.synchronize_device(args.device)
                marks.clear()
                start = time.perf_counter()
                wc.extract_clumps(resident)
                end = time.perf_counter()
                parts["before the launch"].append(marks["launch"] - start)
                parts["the launch"].append(marks["launched"] - marks["launch"])
                parts["launch to fetch"].append(marks["fetch"] - marks["launched"])
                parts["the fetch (wait, read)"].append(marks["fetched"] - marks["fetch"])
                parts["after the fetch"].append(end - marks["fetched"])
                parts["call"].append(end - start)
            graph_ms = float("nan")
            if wp.get_device(args.device).is_cuda:
                wp.synchronize_device(args.device)
                wp.timing_begin(cuda_filter=wp.TIMING_ALL)
                wc.extract_clumps(resident)
                results = wp.timing_end()
                graph_ms = sum(r.elapsed for r in results if r.name == "graph")
            median = {name: sorted(values)[len(values) // 2] * 1000 for name, values in parts.items()}
            print(f"{curves} curves (medians of {args.repeats} warm calls, ms): "
                  + ", ".join(f"{name} {value:.3f}" for name, value in median.items())
                  + f"; the graph on the device {graph_ms:.3f}")
    finally:
        wp.capture_launch, readback.StagedRead.fetch = real_launch, real_fetch
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
