"""A/B of two round settings of ``warp_clumps.agglomerate`` on resident head-hair grooms: warm
calls (best of ``--repeats``), the two settings taken in turn several times so that drift on the
machine falls on both, and their clump ids compared.

Usage: python benchmarks/round_ab.py --device cuda:0 --sizes 100000,1000000 [--turns 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from common import commit, device_name, quiet_warp, stamp

# (name, settings) of the two arms: the defaults, and the hooks and folds in two launches
ARMS = (("defaults", {}), ("hooks and folds in two launches", {"FUSED_HOOKS": False, "PROPOSE_IN_RECOST": False}))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--sizes", default="100000,1000000")
    parser.add_argument("--turns", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    wp = quiet_warp()
    import warp_clumps as wc
    from warp_clumps import agglomerate

    kept = {name: getattr(agglomerate, name) for _, arm in ARMS for name in arm}
    print(f"# round A/B, {stamp()}, commit {commit()}, device: {device_name(args.device)}")
    for curves in (int(s) for s in args.sizes.split(",")):
        groom = wc.synthetic.head_hair(curves, seed=0, points_per_curve=(32, 32)).groom
        best = {name: float("inf") for name, _ in ARMS}
        ids = {}
        for _ in range(args.turns):
            for name, arm in ARMS:
                for setting, value in kept.items():
                    setattr(agglomerate, setting, arm.get(setting, value))
                resident = wc.upload_groom(groom, args.device)
                for _ in range(3):  # from the host, recorded, replayed
                    result = wc.extract_clumps(resident)
                for _ in range(args.repeats):
                    wp.synchronize_device(args.device)
                    start = time.perf_counter()
                    wc.extract_clumps(resident)
                    wp.synchronize_device(args.device)
                    best[name] = min(best[name], time.perf_counter() - start)
                ids[name] = result.clumpid
        for setting, value in kept.items():
            setattr(agglomerate, setting, value)
        same = all(np.array_equal(ids[name], ids[ARMS[0][0]]) for name, _ in ARMS)
        print(f"{curves} curves: " + ", ".join(f"{name} {best[name] * 1000:.2f} ms" for name, _ in ARMS)
              + f" (best of {args.turns} x {args.repeats}); clump ids equal: {same}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
