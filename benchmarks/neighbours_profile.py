"""The root-neighbour search of one groom, launch by launch: each device activity of a warm
``nearest_roots`` call in the order it ran, and where each level's queries went (the stage's
debug log). The neighbour search runs once per upload, so it counts in a first call and in a
call from host memory, not in warm calls on a resident groom.

Usage: python benchmarks/neighbours_profile.py --device cuda:0 [--curves 1000000] [--k 16]
"""

from __future__ import annotations

import argparse
import logging
import time

from common import commit, device_name, quiet_warp, stamp


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--curves", type=int, default=1000000)
    parser.add_argument("--k", type=int, default=16)
    parser.add_argument("--dense-jump", type=int, default=None, help="levels a dense query falls (module default)")
    parser.add_argument("--grid-dim", type=int, default=None, help="largest hash grid cells an axis (module default)")
    parser.add_argument("--cells-per-radius", type=int, default=None,
                        help="hash cells across a query's radius (module default)")
    parser.add_argument("--budget-per-neighbour", type=int, default=None,
                        help="groups a query may meet per neighbour wanted before it is dense (module default)")
    parser.add_argument("--held-lists", choices=("on", "off"), default=None,
                        help="the queries' lists held by their threads (module default: neighbours.HELD_LISTS)")
    args = parser.parse_args()
    wp = quiet_warp()
    import warp_clumps as wc
    from warp_clumps import neighbours
    from warp_clumps.neighbours import nearest_roots

    if args.dense_jump is not None:
        neighbours._DENSE_JUMP = args.dense_jump
    if args.grid_dim is not None:
        neighbours._GRID_DIM = args.grid_dim
    if args.cells_per_radius is not None:
        neighbours._CELLS_PER_RADIUS = args.cells_per_radius
    if args.budget_per_neighbour is not None:
        neighbours._BUDGET_PER_NEIGHBOUR = args.budget_per_neighbour
    if args.held_lists is not None:
        neighbours.HELD_LISTS = args.held_lists == "on"

    groom = wc.synthetic.head_hair(args.curves, seed=0, points_per_curve=(32, 32)).groom
    dg = wc.upload_groom(groom, args.device)
    print(f"# neighbours, {stamp()}, commit {commit()}, device: {device_name(args.device)}, {args.curves} curves, "
          f"k {args.k}, dense queries fall {neighbours._DENSE_JUMP} levels, grid of at most "
          f"{neighbours._GRID_DIM} cells an axis, {getattr(neighbours, '_CELLS_PER_RADIUS', 1)} a radius, a budget of "
          f"{neighbours._BUDGET_PER_NEIGHBOUR} groups a neighbour, lists "
          f"{'held by the threads' if neighbours.HELD_LISTS else 'in the rows'}")
    nearest_roots(dg, args.k)
    wp.synchronize_device(args.device)
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        nearest_roots(dg, args.k)
        wp.synchronize_device(args.device)
        best = min(best, time.perf_counter() - start)
    print(f"warm nearest_roots: {best * 1000:.2f} ms (best of 3)")
    logging.basicConfig(format="%(message)s")
    logging.getLogger("warp_clumps.neighbours").setLevel(logging.DEBUG)
    wp.timing_begin(cuda_filter=wp.TIMING_ALL)
    nearest_roots(dg, args.k)
    results = wp.timing_end()
    logging.getLogger("warp_clumps.neighbours").setLevel(logging.WARNING)
    print(f"## device activities in order: {sum(r.elapsed for r in results):.2f} ms in {len(results)}")
    for r in results:
        if r.elapsed >= 0.01:
            print(f"{r.elapsed:9.3f} ms  {r.name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
