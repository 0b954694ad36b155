"""Where the time of one call from host memory goes, with the roots sent first and with the points
first: host timestamps of the upload's phases, the copy thread's fills and waits, the neighbour
search and the first wait for the points (no device syncs added inside the call).

Usage: python benchmarks/roots_first_timeline.py [--device cuda:0] [--curves 1000000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

from common import commit, device_name, quiet_warp, stamp


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--curves", type=int, default=1_000_000)
    parser.add_argument("--points", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    wp = quiet_warp()
    import warp_clumps as wc
    from warp_clumps import clustering, device_groom, neighbours, resample

    print(f"# roots-first timeline, {stamp()}, commit {commit()}, device: {device_name(args.device)}")
    groom = wc.synthetic.head_hair(args.curves, seed=0, points_per_curve=(args.points, args.points)).groom
    events: list[tuple[float, str]] = []
    origin = [0.0]

    def mark(what):
        events.append((time.perf_counter() - origin[0], f"{threading.current_thread().name}: {what}"))

    def timed(owner, name, label=None):
        original = getattr(owner, name)

        def wrapper(*a, **k):
            mark(f"{label or name} start")
            try:
                return original(*a, **k)
            finally:
                mark(f"{label or name} end")

        setattr(owner, name, wrapper)

    timed(device_groom, "_gather_rows")
    timed(device_groom, "_place")
    timed(device_groom, "_fill")
    timed(clustering, "nearest_roots")
    timed(clustering, "resample")
    original_sync = wp.synchronize_event

    def sync_event(e):
        mark("synchronize_event start")
        original_sync(e)
        mark("synchronize_event end")

    wp.synchronize_event = sync_event
    original_finish = device_groom._Transfer.finish

    def finish(self):
        mark("points wait start")
        original_finish(self)
        mark("points wait end")

    device_groom._Transfer.finish = finish
    _ = (neighbours, resample)
    default_interval = sys.getswitchinterval()
    # (the last arm: the interpreter hands its lock between threads 10x as often)
    for roots_first, interval in ((True, default_interval), (False, default_interval), (True, default_interval),
                                  (False, default_interval), (True, default_interval / 10)):
        device_groom.ROOTS_FIRST = roots_first
        sys.setswitchinterval(interval)
        for _ in range(args.repeats):
            events.clear()
            wp.synchronize_device(args.device)
            origin[0] = time.perf_counter()
            wc.extract_clumps(groom, device=args.device)
            wp.synchronize_device(args.device)
            total = time.perf_counter() - origin[0]
        print(f"## roots first: {roots_first}, switch interval {interval * 1e3:g} ms, last of {args.repeats} calls: "
              f"{total * 1e3:.2f} ms")
        fills = [t for t, what in events if what.endswith("_fill end")]
        for t, what in events:
            if "_fill" in what and len(fills) > 12:
                continue
            print(f"  {t * 1e3:8.2f} ms  {what}")
        if len(fills) > 12:
            print(f"  ({len(fills)} fills, the last ending at {fills[-1] * 1e3:.2f} ms)")
    sys.setswitchinterval(default_interval)
    return 0


if __name__ == "__main__":
    sys.exit(main())
