"""Clump quality: ARI on synthetic grooms with known clumps, and clump count and member distance
on the real grooms in shared/data, with the defaults and with the spec's plain union-find; then
guide quality on both (``--guides-only`` runs just that section).

Guide quality, measured in numpy against each found clump's centre (the mean of its members'
positions at the same arc length, at 64 slices of its longest member):

- selection rank: among the clump's long members (>= 85 % of its longest), the share more central
  than the selected guide by mean distance to the centre at the same arc length (0 = the most
  central, 0.5 = a member at random); median over clumps with 3 or more long members;
- guide length ratio: selected guide's length / the clump's longest;
- generated guide's centre distance: mean nearest distance of its points to the centre line,
  divided by the median long member's (its 64 arc samples to the same line); median over clumps,
  for straight clumps (centre line chord / arc >= 0.95) and bent ones separately, per binning.

Usage: python benchmarks/quality.py [--device cpu|cuda:0] [--json OUT] [--guides-only]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from common import commit, device_name, quiet_warp, real_grooms, stamp

SYNTHETIC = [("head_hair", 20000), ("head_hair", 100000), ("flat_fur", 20000), ("curly_hair", 20000),
             ("partial_fur", 20000), ("sparse_guides", 300)]
BINNINGS = ("arc", "planes")

SLICES = 64
LONG_MEMBER = 0.85


def _arc_positions(groom, arc: np.ndarray) -> np.ndarray:
    """Positions float64 ``[C, N, 3]`` of every curve at arc lengths ``arc [C, N]`` from its root
    (clamped to the curve), by exact linear interpolation; also returns the curve lengths."""
    points = groom.points.astype(np.float64)
    counts = groom.curve_vertex_counts.astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    curve = np.repeat(np.arange(counts.size), counts)
    step = np.zeros(points.shape[0])
    step[1:] = np.linalg.norm(points[1:] - points[:-1], axis=1)
    step[starts] = 0.0
    total = np.cumsum(step)
    arc_along = total - total[starts][curve]
    length = arc_along[starts + counts - 1]
    big = float(length.max(initial=0.0)) * 2.0 + 1.0
    key = curve * big + arc_along
    t = np.clip(arc, 0.0, length[:, None])
    rows = np.arange(counts.size)[:, None]
    i = np.searchsorted(key, rows * big + t, side="right") - 1
    i = np.clip(i, starts[:, None], np.maximum(starts + counts - 2, starts)[:, None])
    j = np.minimum(i + 1, (starts + counts - 1)[:, None])
    seg = arc_along[j] - arc_along[i]
    frac = np.where(seg > 0, (t - arc_along[i]) / np.where(seg > 0, seg, 1.0), 0.0)
    return points[i] + np.clip(frac, 0.0, 1.0)[..., None] * (points[j] - points[i]), length


def _distance_to_polylines(p: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """Nearest distance of points ``p [M, Q, 3]`` to polylines ``lines [M, N, 3]`` (row by row)."""
    a, b = lines[:, None, :-1], lines[:, None, 1:]
    ab = b - a
    ap = p[:, :, None] - a
    denom = np.maximum((ab * ab).sum(-1), 1e-30)
    u = np.clip((ap * ab).sum(-1) / denom, 0.0, 1.0)
    return np.linalg.norm(ap - u[..., None] * ab, axis=-1).min(-1)


def _chunked_distance(p: np.ndarray, lines: np.ndarray, chunk: int = 512) -> np.ndarray:
    return np.concatenate([_distance_to_polylines(p[i:i + chunk], lines[i:i + chunk])
                           for i in range(0, p.shape[0], chunk)]) if p.shape[0] else np.zeros((0, p.shape[1]))


def clump_centres(groom, clumpid: np.ndarray, clump_count: int):
    """Each clump's centre at ``SLICES`` arc slices of its longest member (members averaged over the
    slices they reach), each curve's mean distance to it at the same arc length, the lengths."""
    _, length = _arc_positions(groom, np.zeros((groom.curve_count, 1)))
    longest = np.zeros(clump_count)
    np.maximum.at(longest, clumpid, length)
    arc = longest[clumpid][:, None] * np.linspace(0.0, 1.0, SLICES)[None]
    pos, _ = _arc_positions(groom, arc)
    reached = arc <= length[:, None] * (1 + 1e-6) + 1e-9
    reached[:, 0] = True
    total = np.zeros((clump_count, SLICES, 3))
    hits = np.zeros((clump_count, SLICES))
    np.add.at(total, clumpid, pos * reached[..., None])
    np.add.at(hits, clumpid, reached)
    centre = total / np.maximum(hits, 1)[..., None]
    # a slice no member reaches (float noise at the very tip) repeats the one before
    for j in range(1, SLICES):
        empty = hits[:, j] == 0
        centre[empty, j] = centre[empty, j - 1]
    gap = np.linalg.norm(pos - centre[clumpid], axis=-1)
    same_arc = (gap * reached).sum(1) / reached.sum(1)
    return centre, same_arc, length, longest


def guide_quality(groom, select, generated: dict) -> dict:
    """Guide-quality figures of one groom (see the module docstring).

    Args:
        groom: The groom.
        select: ``extract_clumps`` result in select mode.
        generated: ``{binning: result}`` of generate-mode runs with the same clumps.
    """
    k = select.clump_count
    centre, same_arc, length, longest = clump_centres(groom, select.clumpid, k)
    long_member = length >= LONG_MEMBER * longest[select.clumpid]
    n_long = np.bincount(select.clumpid, long_member, k)
    guide = np.full(k, -1)
    guide[select.clumpid[select.is_guide]] = np.flatnonzero(select.is_guide)
    g_dist = same_arc[guide][select.clumpid]
    better = np.bincount(select.clumpid, long_member & (same_arc < g_dist), k)
    guide_long = long_member[guide]
    rated = n_long >= 3
    rank = better[rated] / (n_long[rated] - guide_long[rated])
    ratio = length[guide] / np.where(longest > 0, longest, 1.0)
    out = {"clumps": k, "rated_clumps": int(rated.sum()), "median_rank": float(np.median(rank)) if rank.size else None,
           "mean_rank": float(rank.mean()) if rank.size else None,
           "median_length_ratio": float(np.median(ratio[rated])) if rank.size else None}
    # centre-line distance of every long member (its arc samples) and of the generated guides
    members = np.flatnonzero(long_member & rated[select.clumpid])
    fractions = np.linspace(0.0, 1.0, SLICES)[None]
    pos, _ = _arc_positions(groom, length[:, None] * fractions)
    member_line = _chunked_distance(pos[members], centre[select.clumpid[members]]).mean(1)
    median_member = np.full(k, np.nan)
    order = np.argsort(select.clumpid[members], kind="stable")
    sorted_k = select.clumpid[members][order]
    bounds = np.searchsorted(sorted_k, np.arange(k + 1))
    values = member_line[order]
    for c in np.flatnonzero(rated):
        median_member[c] = np.median(values[bounds[c]:bounds[c + 1]])
    chord = np.linalg.norm(centre[:, -1] - centre[:, 0], axis=1)
    arc_len = np.linalg.norm(np.diff(centre, axis=1), axis=2).sum(1)
    straight = chord >= 0.95 * np.maximum(arc_len, 1e-30)
    out["straight_clumps"] = int((straight & rated).sum())
    out["bent_clumps"] = int((~straight & rated).sum())
    for binning, result in generated.items():
        g = result.guides
        n = int(g.curve_vertex_counts[0])
        pts = g.points.astype(np.float64).reshape(k, n, 3)
        line = _chunked_distance(pts, centre).mean(1)
        rel = line / np.where(median_member > 0, median_member, np.nan)
        for name, mask in (("straight", straight & rated), ("bent", ~straight & rated)):
            picked = rel[mask]
            picked = picked[np.isfinite(picked)]
            out[f"{binning}_{name}_centre_ratio"] = float(np.median(picked)) if picked.size else None
    return out


def _binning(binning: str) -> dict:
    from warp_clumps import ClumpParams

    return {"generate_binning": binning} if hasattr(ClumpParams, "generate_binning") else {}


def guide_grooms(curves: int = 20000):
    """(name, groom) of the synthetic families the guide section runs on."""
    import inspect

    from warp_clumps import synthetic

    out = [(kind, synthetic.make_groom(kind, curves, seed=0).groom) for kind in synthetic.KINDS]
    if "length_spread" in inspect.signature(synthetic.head_hair).parameters:
        out.insert(1, ("head_hair layered", synthetic.head_hair(curves, seed=0, length_spread=0.65).groom))
    return out


def _fmt(value) -> str:
    return "      -" if value is None else f"{value:>7.3f}"


def guide_section(device: str, rows: dict, synthetic_grooms, real) -> None:
    from warp_clumps import extract_clumps

    print("\n## guide quality, defaults (rank 0 = most central long member; centre ratio = generated guide's"
          " distance to the centre line / the median long member's)")
    print(f"{'groom':<26} {'curves':>7} {'clumps':>6} {'rated':>5} {'rank':>7} {'len':>7} "
          f"{'arc str':>7} {'arc bent':>8} {'pln str':>7} {'pln bent':>8} {'#str':>5} {'#bent':>5}")
    rows["guides"] = []
    for name, groom in list(synthetic_grooms) + list(real):
        select = extract_clumps(groom, device=device)
        ids = select.clumpid
        generated = {b: extract_clumps(groom, device=device, clump_ids=ids, mode="generate", **_binning(b))
                     for b in BINNINGS}
        q = guide_quality(groom, select, generated)
        print(f"{name:<26} {groom.curve_count:>7} {q['clumps']:>6} {q['rated_clumps']:>5} {_fmt(q['median_rank'])} "
              f"{_fmt(q['median_length_ratio'])} {_fmt(q.get('arc_straight_centre_ratio'))} "
              f"{_fmt(q.get('arc_bent_centre_ratio')):>8} {_fmt(q.get('planes_straight_centre_ratio'))} "
              f"{_fmt(q.get('planes_bent_centre_ratio')):>8} {q['straight_clumps']:>5} {q['bent_clumps']:>5}")
        rows["guides"].append({"groom": name, "curves": groom.curve_count, **q})



def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", help="write the figures here")
    parser.add_argument("--skip-large", action="store_true", help="leave out the 100k groom")
    parser.add_argument("--guides-only", action="store_true", help="run only the guide-quality section")
    args = parser.parse_args()
    quiet_warp()
    from warp_clumps import extract_clumps, synthetic
    from warp_clumps.metrics import adjusted_rand_index

    print(f"# clump quality, {stamp()}, commit {commit()}, device: {device_name(args.device)}")
    rows = {"device": device_name(args.device), "date": stamp(), "commit": commit(), "synthetic": [], "real": []}
    if args.guides_only:
        guide_section(args.device, rows, guide_grooms(), real_grooms())
        if args.json:
            with open(args.json, "w") as f:
                json.dump(rows, f, indent=2)
        return 0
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
            rows["real"].append({"groom": name, "curves": groom.curve_count, "setting": label,
                                 **{k: v for k, v in s.items() if k != "clump_sizes"}})
    guide_section(args.device, rows, guide_grooms(), real_grooms())
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
