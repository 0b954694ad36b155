"""Clump widths on the real grooms and on a coil: guide points whose width is 0 (no member reaches
their slab) and the median width, at the defaults, in both modes; and a coil of 6 turns with 12
members 0.1 around it (one clump), whose width is the tube's only if the other turns are left out.

Usage: python benchmarks/width_survey.py [--label NAME]   (from the repository root)
"""

from __future__ import annotations

import argparse
import glob
import os
import sys

import numpy as np
from common import quiet_warp

DATA = os.environ.get("WARP_CLUMPS_DATA", os.path.join(os.path.dirname(__file__), "..", "tests", "data"))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--label", default="")
    args = parser.parse_args()
    quiet_warp()
    from test_guides import ONE_CLUMP, helix_tube

    import warp_clumps as wc

    files = sorted(glob.glob(os.path.join(DATA, "tressfx", "*.tfx"))) + [
        os.path.join(DATA, "ct2hair_samples", "Bangs_100.hair"), os.path.join(DATA, "ct2hair_samples", "Curly_100.ply")]
    for mode in ("select", "generate"):
        shown = []
        for path in files:
            result = wc.extract_clumps(wc.read_groom(path), mode=mode)
            name = os.path.basename(path).split(".")[0]
            shown.append(f"{name} {int((result.clump_width == 0).sum())}/{result.clump_width.size} "
                         f"med {np.median(result.clump_width):.4g}")
        print(args.label, mode, "zero widths / guide points:", "; ".join(shown))
    coil = helix_tube()
    for mode in ("select", "generate"):
        result = wc.extract_clumps(coil, mode=mode, guide_points=64, **ONE_CLUMP)
        print(args.label, mode, f"coil: width median {np.median(result.clump_width):.3f}, "
                                f"radius {result.clump_radius[0]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
