"""What one node of a replayed CUDA graph costs: graphs of ``--nodes`` kernel launches that do
almost nothing (each thread past a device count of 0 returns at once; one kernel of a few dependent
reads), of 1 to 2^20 threads, and of as many small memsets, each graph replayed and timed by
events. The rounds of the clustering loops are chains of such launches (a late round's work is a
few thousand clumps in launches sized for the whole graph), so their floor is this per node.

Usage: python benchmarks/graph_floor.py --device cuda:0 [--nodes 200] [--repeats 20]
"""

from __future__ import annotations

import argparse

import warp as wp
from common import commit, device_name, quiet_warp, stamp


@wp.kernel
def walk_count(count: wp.array(dtype=wp.int32), values: wp.array(dtype=wp.int32)):
    t = wp.tid()
    for i in range(t, count[0], 1 << 20):
        values[i] = values[i] + 1


@wp.kernel
def chained_reads(links: wp.array(dtype=wp.int32), values: wp.array(dtype=wp.int32)):
    # five dependent loads, as a round's kernel reads a count, a list entry, a parent, ...
    k = links[0]
    k = links[k]
    k = links[k]
    k = links[k]
    k = links[k]
    values[wp.tid()] = k


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--nodes", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    quiet_warp()
    if not wp.get_device(args.device).is_cuda:
        print("graph_floor.py times CUDA graphs: pass a CUDA device")
        return 2

    device = wp.get_device(args.device)
    count = wp.zeros(1, dtype=wp.int32, device=device)
    values = wp.zeros(1 << 20, dtype=wp.int32, device=device)
    links = wp.zeros(64, dtype=wp.int32, device=device)
    small = [wp.zeros(4, dtype=wp.int32, device=device) for _ in range(args.nodes)]

    def timed(body) -> float:
        with wp.ScopedCapture(device=device) as capture:
            body()
        wp.capture_launch(capture.graph)
        wp.synchronize_device(device)
        best = float("inf")
        for _ in range(args.repeats):
            start = wp.Event(device, enable_timing=True)
            end = wp.Event(device, enable_timing=True)
            wp.record_event(start)
            wp.capture_launch(capture.graph)
            wp.record_event(end)
            wp.synchronize_event(end)
            best = min(best, wp.get_event_elapsed_time(start, end))
        return best * 1000.0 / args.nodes

    print(f"# graph floor, {stamp()}, commit {commit()}, device: {device_name(args.device)}, "
          f"{args.nodes} nodes a graph, best of {args.repeats} replays")
    for threads in (1, 256, 1 << 12, 1 << 15, 1 << 18, 1 << 20):
        per = timed(lambda: [wp.launch(walk_count, dim=threads, inputs=[count, values], device=device)
                             for _ in range(args.nodes)])
        print(f"kernel of {threads:>8} threads (each returns at once): {per:6.2f} us a node")
    per = timed(lambda: [wp.launch(chained_reads, dim=1, inputs=[links, values], device=device)
                         for _ in range(args.nodes)])
    print(f"kernel of 1 thread, 5 dependent reads:         {per:6.2f} us a node")
    per = timed(lambda: [array.zero_() for array in small])
    print(f"memset of 16 bytes:                            {per:6.2f} us a node")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
