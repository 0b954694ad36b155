"""A/B of two of ``profile_stages.ROUND_VARIANTS`` (``warp_clumps.agglomerate`` round settings) on
resident head-hair grooms: warm calls (best of ``--repeats``), the two taken in turn several times
so that drift on the machine falls on both, and their clump ids compared.

Usage: python benchmarks/round_ab.py --device cuda:0 --sizes 100000,1000000 [--turns 3]
"""

from __future__ import annotations

import argparse

import numpy as np
from common import commit, device_name, quiet_warp, stamp
from profile_stages import ROUND_VARIANTS, setting_owner, warm_calls


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--sizes", default="100000,1000000")
    parser.add_argument("--turns", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--arms", default="defaults,hooks and folds and proposals in the recosts",
                        help="two ROUND_VARIANTS names, comma-separated")
    args = parser.parse_args()
    wp = quiet_warp()
    import warp_clumps as wc

    variants = dict(ROUND_VARIANTS)
    arms = [(name, variants[name]) for name in args.arms.split(",")]
    kept = {name: getattr(*setting_owner(name)) for _, arm in arms for name in arm}
    print(f"# round A/B, {stamp()}, commit {commit()}, device: {device_name(args.device)}")
    try:
        for curves in (int(s) for s in args.sizes.split(",")):
            groom = wc.synthetic.head_hair(curves, seed=0, points_per_curve=(32, 32)).groom
            best = {name: float("inf") for name, _ in arms}
            ids = {}
            for _ in range(args.turns):
                for name, arm in arms:
                    for setting, value in kept.items():
                        setattr(*setting_owner(setting), arm.get(setting, value))
                    seconds, ids[name], _ = warm_calls(wc, wp, groom, args.device, args.repeats)
                    best[name] = min(best[name], seconds)
            same = all(np.array_equal(ids[name], ids[arms[0][0]]) for name, _ in arms)
            print(f"{curves} curves: " + ", ".join(f"{name} {best[name] * 1000:.2f} ms" for name, _ in arms)
                  + f" (best of {args.turns} x {args.repeats}); clump ids equal: {same}")
    finally:
        for setting, value in kept.items():
            setattr(*setting_owner(setting), value)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
