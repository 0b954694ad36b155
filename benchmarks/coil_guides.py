"""Guides of curly hair against the true centre paths the generator wound the members around.

``quality.py`` measures guides against each clump's centroid at one arc length, which is biased
on curls: a curl's outer members are longer than its inner ones, so at one arc length they lie at
different places around the turn. Here the reference is the centre path itself
(``synthetic.curly_hair``'s ``centre_lines``, 16,000 points a path), for every found clump whose
members come from one true clump (90 % or more): the mean distance of the guide's points to
that path, divided by the median member's (its points' mean distance to the same path); median
and 90th percentile over clumps, for the selected guide and the generated ones (both binnings).
Same for coils of 3, 6 and 10 turns (12 members 0.1 around a path of radius 1, the tests'
``helix_tube``), in one clump: the guide points' distance to the coil's axis.

    python coil_guides.py [--device cpu] [--curves 20000]
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from common import commit, device_name, quiet_warp, stamp

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))


def distance_to_line(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Nearest distance of each of ``points [M, 3]`` to the polyline ``line [N, 3]`` (to its
    vertices, taken 8 to a segment; scikit-learn's KD-tree)."""
    from sklearn.neighbors import KDTree

    t = np.linspace(0.0, 1.0, 8, endpoint=False)
    fine = (line[:-1, None] + t[None, :, None] * np.diff(line, axis=0)[:, None]).reshape(-1, 3)
    return KDTree(np.concatenate([fine, line[-1:]])).query(points, k=1)[0][:, 0]


def guide_ratios(groom, clumpid, guides, lines, truth) -> np.ndarray:
    """Per pure clump: guide's mean distance to its true centre path / the median member's."""
    ratios = []
    offsets = groom.curve_offsets
    goffsets = guides.curve_offsets
    for k in range(int(clumpid.max()) + 1):
        members = np.flatnonzero(clumpid == k)
        values, counts = np.unique(truth[members], return_counts=True)
        if members.size < 3 or counts.max() < 0.9 * members.size:
            continue
        line = lines[values[np.argmax(counts)]]
        rows = np.concatenate([np.arange(offsets[m], offsets[m + 1]) for m in members])
        d = distance_to_line(groom.points[rows].astype(np.float64), line)
        per_member = np.add.reduceat(d, np.concatenate([[0], np.cumsum(groom.curve_vertex_counts[members])[:-1]]))
        member = np.median(per_member / groom.curve_vertex_counts[members])
        guide = guides.points[goffsets[k]:goffsets[k + 1]].astype(np.float64)
        ratios.append(distance_to_line(guide, line).mean() / max(member, 1e-12))
    return np.asarray(ratios)


def coil(turns: float):
    """The tests' coil (``helix_tube``: 12 members 0.1 around a path of radius 1, 0.6 a turn), 34
    points a turn, and its axis, densely sampled."""
    from test_guides import helix_tube

    points = int(34 * turns)
    dense = np.linspace(0, 2 * np.pi * turns, 20 * points)
    axis = np.stack([np.cos(dense), dense / (2 * np.pi) * 0.6, np.sin(dense)], 1)
    return helix_tube(turns=turns, points=points), axis


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--curves", type=int, default=20000)
    args = parser.parse_args()
    quiet_warp()
    from warp_clumps import extract_clumps, synthetic

    print(f"# coil guides, {stamp()}, commit {commit()}, device: {device_name(args.device)}")
    print("# guide's mean distance to the true centre path / the median member's (median, 90th pct over clumps)")
    made = synthetic.curly_hair(args.curves, seed=0)
    groom = made.groom
    select = extract_clumps(groom, device=args.device)
    rows = {"select": select}
    for binning in ("arc", "planes"):
        rows[f"generate {binning}"] = extract_clumps(groom, device=args.device, clump_ids=select.clumpid,
                                                     mode="generate", generate_binning=binning)
    print(f"curly_hair {args.curves} curves, {select.clump_count} clumps")
    for name, result in rows.items():
        r = guide_ratios(groom, select.clumpid, result.guides, made.centre_lines, made.truth)
        print(f"  {name:<16} {len(r):>4} pure clumps  median {np.median(r):.3f}  p90 {np.percentile(r, 90):.3f}")
    one = {"min_clump_size": 1, "max_member_distance": 0.0, "threshold": 10.0}
    for turns in (3.0, 6.0, 10.0):
        groom, line = coil(turns)
        for mode, binning in (("select", "arc"), ("generate", "arc"), ("generate", "planes")):
            result = extract_clumps(groom, device=args.device, mode=mode, generate_binning=binning, guide_points=64,
                                    **one)
            d = distance_to_line(result.guides.points.astype(np.float64), line)
            name = mode if mode == "select" else f"{mode} {binning}"
            print(f"coil {turns:>4.0f} turns, tube 0.1  {name:<15} guide to axis: median {np.median(d):.3f} "
                  f"max {d.max():.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
