"""Error of the windowed nearest-sample search against the exact search over every segment.

For each synthetic groom kind it prints, per window, the error of the pair distances (windowed
minus exact; never negative, as the window searches a subset) on pairs closer than twice the
default threshold, and how many links (pairs under the threshold) change.

Usage: python benchmarks/window_error.py [--curves 5000]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from common import quiet_warp


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--curves", type=int, default=5000)
    args = parser.parse_args()
    quiet_warp()
    import warp_clumps as wc
    from warp_clumps.clustering import neighbour_distances
    from warp_clumps.device_groom import upload_groom

    threshold = wc.ClumpParams().threshold
    print(f"{'groom':<12} {'window':>6} {'max err':>8} {'p99 err':>8} {'links changed':>14}")
    for kind in wc.synthetic.KINDS:
        dg = upload_groom(wc.synthetic.make_groom(kind, args.curves).groom, "cpu")
        exact = neighbour_distances(dg, wc.ClumpParams(search_window=0), exact=True).distance.numpy()
        close = exact < 2 * threshold
        for window in (1, 2, 3, 4):
            got = neighbour_distances(dg, wc.ClumpParams(search_window=window), exact=True).distance.numpy()
            err = (got - exact)[close]
            changed = int(((got < threshold) != (exact < threshold)).sum())
            print(f"{kind:<12} {window:>6} {err.max():>8.5f} {np.percentile(err, 99):>8.5f} "
                  f"{changed:>6} of {int((exact < threshold).sum())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
