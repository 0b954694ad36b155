"""Clump quality: ARI on synthetic grooms with known clumps, and clump count and member distance
on the real grooms in shared/data, with the defaults and with the spec's plain union-find.

Usage: python benchmarks/quality.py [--device cpu|cuda:0] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from common import commit, device_name, quiet_warp, real_grooms, stamp

SYNTHETIC = [("head_hair", 20000), ("head_hair", 100000), ("flat_fur", 20000), ("curly_hair", 20000)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", help="write the figures here")
    parser.add_argument("--skip-large", action="store_true", help="leave out the 100k groom")
    args = parser.parse_args()
    quiet_warp()
    from warp_clumps import extract_clumps, synthetic
    from warp_clumps.metrics import adjusted_rand_index

    print(f"# clump quality, {stamp()}, commit {commit()}, device: {device_name(args.device)}")
    rows = {"device": device_name(args.device), "date": stamp(), "commit": commit(), "synthetic": [], "real": []}
    print("\n## synthetic grooms, defaults (ARI against the known clumps)")
    print(f"{'groom':<12} {'curves':>8} {'true':>6} {'found':>6} {'ARI':>7} {'seconds':>8}")
    for kind, curves in SYNTHETIC:
        if args.skip_large and curves > 50000:
            continue
        sg = synthetic.make_groom(kind, curves, seed=0)
        start = time.perf_counter()
        result = extract_clumps(sg.groom, device=args.device)
        seconds = time.perf_counter() - start
        truth = sg.truth_labels()
        ari = adjusted_rand_index(truth, result.clumpid)
        print(f"{kind:<12} {curves:>8} {len(np.unique(truth)):>6} {result.clump_count:>6} {ari:>7.4f} {seconds:>8.2f}")
        rows["synthetic"].append({"kind": kind, "curves": curves, "true_clumps": int(len(np.unique(truth))),
                                  "clumps": result.clump_count, "ari": ari, "seconds": seconds})
    print("\n## real grooms: clump count and member-to-centroid distance (relative to length)")
    print(f"{'groom':<24} {'curves':>6} {'setting':<26} {'clumps':>6} {'largest':>7} {'mean d':>7} {'max d':>7}")
    settings = [("defaults (guard on)", {}), ("plain union-find 0.03", {"max_member_distance": 0.0}),
                ("plain union-find 0.05", {"max_member_distance": 0.0, "threshold": 0.05}),
                ("plain union-find 0.08", {"max_member_distance": 0.0, "threshold": 0.08}),
                ("guard, threshold 0.08", {"threshold": 0.08})]
    for name, groom in real_grooms():
        for label, overrides in settings:
            result = extract_clumps(groom, device=args.device, **overrides)
            s = result.stats
            print(f"{name:<24} {groom.curve_count:>6} {label:<26} {s['clump_count']:>6} {s['largest_clump']:>7} "
                  f"{s['mean_member_distance']:>7.4f} {s['max_member_distance']:>7.4f}")
            rows["real"].append({"groom": name, "curves": groom.curve_count, "setting": label, **s})
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
