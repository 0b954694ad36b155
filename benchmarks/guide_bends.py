"""How sharply generated guides bend, beside the curves they stand for, on the real grooms.

For every groom of ``shared/data`` (defaults, ``mode="generate"``, both binnings): the largest
angle between consecutive segments of each input curve and of each generated guide, as the
median and 95th percentile over curves, the largest, and how many guides turn by more than 90
degrees somewhere (a guide folding back on itself, which a simulation cannot use).

    python guide_bends.py [--device cpu]
"""

from __future__ import annotations

import argparse
import logging

import numpy as np
from common import commit, device_name, quiet_warp, real_grooms, stamp


def sharpest_turns(points: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The largest turn (degrees) between consecutive segments of each curve."""
    out, at = [], 0
    for n in counts:
        d = np.diff(points[at : at + n].astype(np.float64), axis=0)
        at += n
        d = d[np.linalg.norm(d, axis=1) > 0]
        if len(d) < 2:
            out.append(0.0)
            continue
        d /= np.linalg.norm(d, axis=1)[:, None]
        out.append(float(np.degrees(np.arccos(np.clip((d[:-1] * d[1:]).sum(1), -1, 1))).max()))
    return np.array(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    quiet_warp()
    logging.disable(logging.WARNING)
    from warp_clumps import extract_clumps

    print(f"# generated guide bends, {stamp()}, commit {commit()}, device: {device_name(args.device)}")
    print(f"{'groom':24s} {'input p50/p95/max':>18s}  {'arc guides p50/p95/max':>23s} {'>90':>4s}  "
          f"{'planes p50/p95/max':>19s} {'>90':>4s}")
    for name, groom in real_grooms():
        row = sharpest_turns(groom.points, groom.curve_vertex_counts)
        line = f"{name:24s} {np.median(row):5.0f} {np.percentile(row, 95):5.0f} {row.max():5.0f}   "
        for binning in ("arc", "planes"):
            guides = extract_clumps(groom, device=args.device, mode="generate", generate_binning=binning).guides
            turn = sharpest_turns(guides.points, guides.curve_vertex_counts)
            line += (f"{np.median(turn):7.0f} {np.percentile(turn, 95):5.0f} {turn.max():5.0f} "
                     f"{int((turn > 90).sum()):3d}/{len(turn):<4d}")
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
