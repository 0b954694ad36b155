"""Clumps on any groom (issue: clumps that hold): ARI with the defaults on every synthetic family,
the guide budget against scikit-learn's MiniBatchKMeans given the same K, and the real grooms of
shared/data with the defaults and with a budget of one clump per 20 curves.

Peers see the curves as DIPY and QuickBundles users do: resampled to 16 points at regular arc
fractions (exact linear interpolation), flattened to 48 features.

Member-to-guide distance: each curve's mean distance to its clump's guide at the same 16 arc
fractions, divided by the guide's length; averaged over curves. Our guide is the selected one ("ours d"), and
for the same clumps the member nearest the clump mean ("ours m", k-means's rule);
MiniBatchKMeans's is the member nearest its cluster mean. The "arc" columns compare member and
guide at the same 16 arc lengths over the shorter of the two instead (a short strand following
the first part of its guide is near it there, far from it at the same fractions).

Usage: python clump_quality.py [--device cpu|cuda:0] [--json OUT] [--skip-large]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from common import commit, device_name, quiet_warp, real_grooms, stamp

FAMILIES = [("head_hair", 20000), ("head_hair", 100000), ("layered_hair", 20000), ("flat_fur", 20000),
            ("curly_hair", 20000), ("partial_fur", 20000), ("sparse_guides", 300)]


def family_groom(kind: str, curves: int):
    """A synthetic family's groom; ``layered_hair`` is head hair of 286 clumps whose members are cut
    to 35-100 % of their clump's path (a layered haircut)."""
    from warp_clumps import synthetic

    if kind == "layered_hair":
        return synthetic.head_hair(curves, clumps=286, seed=0, length_spread=0.65)
    return synthetic.make_groom(kind, curves, seed=0)


def resampled(groom, points: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Curves at ``points`` regular arc fractions ``[C, points, 3]`` and their lengths."""
    from quality import _arc_positions

    _, length = _arc_positions(groom, np.zeros((groom.curve_count, 1)))
    arc = length[:, None] * np.linspace(0.0, 1.0, points)[None]
    samples, _ = _arc_positions(groom, arc)
    return samples, length


def member_to_guide(samples: np.ndarray, length: np.ndarray, label: np.ndarray, guide: np.ndarray) -> float:
    """Mean over curves of the mean distance to their guide at the same arc fractions / guide length."""
    g = guide[label]
    d = np.linalg.norm(samples - samples[g], axis=2).mean(axis=1) / np.maximum(length[g], 1e-30)
    return float(d.mean())


def member_to_guide_arc(groom, length: np.ndarray, label: np.ndarray, guide: np.ndarray, points: int = 16) -> float:
    """As :func:`member_to_guide`, but member and guide compared at the same arc *lengths*, over the
    shorter of the two (16 regular steps of ``min(member, guide)`` length from the root): a short
    member that follows the first part of its guide's path is near it."""
    from quality import _arc_positions

    from warp_clumps import Groom

    g = guide[label]
    arc = np.minimum(length, length[g])[:, None] * np.linspace(0.0, 1.0, points)[None]
    member, _ = _arc_positions(groom, arc)
    counts = groom.curve_vertex_counts.astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rows = np.concatenate([np.arange(starts[k], starts[k] + counts[k]) for k in g])
    along_guide, _ = _arc_positions(Groom(groom.points[rows], counts[g]), arc)
    d = np.linalg.norm(member - along_guide, axis=2).mean(axis=1) / np.maximum(length[g], 1e-30)
    return float(d.mean())


def nearest_to_mean(samples: np.ndarray, label: np.ndarray, centres: np.ndarray | None = None) -> np.ndarray:
    """Per cluster, the member nearest its mean at the 16 arc fractions (``centres``: the means,
    computed from the members when not given); ties to the lower curve index."""
    features = samples.reshape(samples.shape[0], -1)
    k = int(label.max()) + 1
    if centres is None:
        centres = np.zeros((k, features.shape[1]))
        np.add.at(centres, label, features)
        centres /= np.maximum(np.bincount(label, minlength=k), 1)[:, None]
    d2 = ((features - centres[label]) ** 2).sum(axis=1)
    order = np.lexsort((d2, label))
    first = np.ones(order.size, dtype=bool)
    first[1:] = label[order][1:] != label[order][:-1]
    guide = np.full(k, -1, dtype=np.int64)
    guide[label[order][first]] = order[first]
    return guide


def kmeans(samples: np.ndarray, k: int, seed: int = 0):
    """MiniBatchKMeans labels and, per cluster, the member nearest the cluster mean."""
    from sklearn.cluster import MiniBatchKMeans

    features = samples.reshape(samples.shape[0], -1)
    model = MiniBatchKMeans(n_clusters=k, random_state=seed, n_init=3, batch_size=4096).fit(features)
    label = model.labels_
    return label, nearest_to_mean(samples, label, model.cluster_centers_)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", help="write the figures here")
    parser.add_argument("--skip-large", action="store_true", help="leave out the 100k groom")
    args = parser.parse_args()
    quiet_warp()
    from warp_clumps import extract_clumps
    from warp_clumps.metrics import adjusted_rand_index

    print(f"# clumps on any groom, {stamp()}, commit {commit()}, device: {device_name(args.device)}")
    rows = {"device": device_name(args.device), "date": stamp(), "commit": commit(), "synthetic": [], "real": []}
    print("\n## synthetic families: ARI against the known clumps")
    print(f"{'family':<14} {'curves':>7} {'true':>6} | {'defaults':>8} {'clumps':>6} {'s':>6} | "
          f"{'K=true':>7} {'s':>6} | {'MBKMeans':>8} {'s':>6}")
    for kind, curves in FAMILIES:
        if args.skip_large and curves > 50000:
            continue
        sg = family_groom(kind, curves)
        truth = sg.truth_labels()
        true_k = int(np.unique(truth).size)
        start = time.perf_counter()
        default = extract_clumps(sg.groom, device=args.device)
        t_default = time.perf_counter() - start
        start = time.perf_counter()
        budget = extract_clumps(sg.groom, device=args.device, clump_count=true_k)
        t_budget = time.perf_counter() - start
        samples, _ = resampled(sg.groom)
        start = time.perf_counter()
        km_label, _ = kmeans(samples, true_k)
        t_km = time.perf_counter() - start
        row = {"kind": kind, "curves": curves, "true_clumps": true_k,
               "ari_defaults": adjusted_rand_index(truth, default.clumpid), "clumps_defaults": default.clump_count,
               "seconds_defaults": t_default, "ari_budget": adjusted_rand_index(truth, budget.clumpid),
               "clumps_budget": budget.clump_count, "seconds_budget": t_budget,
               "ari_minibatch_kmeans": adjusted_rand_index(truth, km_label), "seconds_minibatch_kmeans": t_km,
               "smallest_clump_defaults": int(np.bincount(default.clumpid).min())}
        rows["synthetic"].append(row)
        print(f"{kind:<14} {curves:>7} {true_k:>6} | {row['ari_defaults']:>8.4f} {default.clump_count:>6} "
              f"{t_default:>6.2f} | {row['ari_budget']:>7.4f} {t_budget:>6.2f} | "
              f"{row['ari_minibatch_kmeans']:>8.4f} {t_km:>6.2f}")
    print("\n## real grooms (shared/data)")
    print(f"{'groom':<24} {'curves':>6} | {'clumps':>6} {'mean size':>9} {'smallest':>8} {'warn':>4} | "
          f"{'K=C/20':>6} {'ours d':>7} {'ours m':>7} {'MBKM d':>7} | {'ours arc':>8} {'MBKM arc':>8}")
    for name, groom in real_grooms():
        default = extract_clumps(groom, device=args.device)
        sizes = np.bincount(default.clumpid)
        k = max(1, groom.curve_count // 20)
        budget = extract_clumps(groom, device=args.device, clump_count=k)
        samples, length = resampled(groom)
        our_guide = budget.guideid[np.unique(budget.clumpid, return_index=True)[1]]
        ours = member_to_guide(samples, length, budget.clumpid, our_guide)
        # the same clumps judged with k-means's guide rule (the member nearest the clump mean)
        ours_mean_rule = member_to_guide(samples, length, budget.clumpid, nearest_to_mean(samples, budget.clumpid))
        km_label, km_guide = kmeans(samples, k)
        theirs = member_to_guide(samples, length, km_label, km_guide)
        ours_arc = member_to_guide_arc(groom, length, budget.clumpid, our_guide)
        theirs_arc = member_to_guide_arc(groom, length, km_label, km_guide)
        row = {"groom": name, "curves": groom.curve_count, "clumps_defaults": default.clump_count,
               "mean_clump_size": float(sizes.mean()), "smallest_clump": int(sizes.min()),
               "warnings": default.stats["warnings"], "budget_k": k, "budget_clumps": budget.clump_count,
               "member_to_guide_ours": ours, "member_to_guide_ours_nearest_mean_guide": ours_mean_rule,
               "member_to_guide_minibatch_kmeans": theirs,
               "member_to_guide_arc_ours": ours_arc, "member_to_guide_arc_minibatch_kmeans": theirs_arc}
        rows["real"].append(row)
        print(f"{name:<24} {groom.curve_count:>6} | {default.clump_count:>6} {sizes.mean():>9.1f} {sizes.min():>8} "
              f"{len(default.stats['warnings']):>4} | {budget.clump_count:>6} {ours:>7.4f} {ours_mean_rule:>7.4f} "
              f"{theirs:>7.4f} | "
              f"{ours_arc:>8.4f} {theirs_arc:>8.4f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
            f.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
