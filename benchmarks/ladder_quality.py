"""Clump quality at one setting of the merge rounds (``warp_clumps.agglomerate.LADDER_STEPS``, or
any module setting by ``--set NAME=VALUE``, as round_ab.py's arms name them): on every family of
``clump_quality.py`` the threshold mode's ARI, clump count and rounds and the budget's ARI at the
true clump count; on the real grooms of shared/data the clump count, mean member distance and
clumps under the minimum size. With ``--million``, head hair of 1M curves too.

Usage: python benchmarks/ladder_quality.py --ladder-steps 2 [--set MIN_SIZE_CHAIN=1] [--million]
"""

from __future__ import annotations

import argparse
import ast
import time

import numpy as np
from clump_quality import FAMILIES, family_groom
from common import commit, device_name, quiet_warp, real_grooms, stamp
from profile_stages import setting_owner


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--ladder-steps", type=int, default=None)
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="a module setting (agglomerate's, or module.NAME), a Python literal")
    parser.add_argument("--million", action="store_true", help="also head hair of 1M curves")
    args = parser.parse_args()
    quiet_warp()
    import warp_clumps as wc
    from warp_clumps import agglomerate, synthetic
    from warp_clumps.metrics import adjusted_rand_index

    if args.ladder_steps is not None:
        agglomerate.LADDER_STEPS = args.ladder_steps
    for assignment in args.set:
        name, value = assignment.split("=", 1)
        module, attribute = setting_owner(name)
        setattr(module, attribute, ast.literal_eval(value))
    print(f"# ladder quality, {stamp()}, commit {commit()}, device: {device_name(args.device)}, "
          f"LADDER_STEPS {agglomerate.LADDER_STEPS}{''.join(' ' + a for a in args.set)}")
    families = list(FAMILIES) + ([("head_hair", 1000000)] if args.million else [])
    for kind, curves in families:
        made = family_groom(kind, curves) if curves < 1000000 else synthetic.head_hair(curves, seed=0)
        truth = made.truth_labels()
        start = time.perf_counter()
        result = wc.extract_clumps(made.groom, device=args.device)
        seconds = time.perf_counter() - start
        line = (f"{kind} {curves}: threshold ARI {adjusted_rand_index(truth, result.clumpid):.4f}, "
                f"{result.clump_count} clumps, rounds {result.stats['rounds']}, {seconds:.1f} s")
        if curves < 1000000:
            k = len(np.unique(truth))
            budget = wc.extract_clumps(made.groom, device=args.device, clump_count=k)
            line += f"; budget at K={k} ARI {adjusted_rand_index(truth, budget.clumpid):.4f}"
        print(line, flush=True)
    for name, groom in real_grooms():
        s = wc.extract_clumps(groom, device=args.device).stats
        print(f"{name}: {s['clump_count']} clumps, mean member distance {s['mean_member_distance']:.4f}, "
              f"under the minimum {s['clumps_under_min_size']}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
