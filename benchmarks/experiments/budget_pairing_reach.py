"""Measure budget_pairing_reach.patch: budget ARI at the true clump count, and clumps that cross a
centre part. Apply the patch, then run with WC_PAIR_REACH=1e30 (the code on main), 4 or 8, each in
its own process (the constant is compiled into the kernel module).

Usage: WC_PAIR_REACH=4 python budget_pairing_reach.py
"""

import json
import time

import numpy as np
import warp as wp

from warp_clumps import Groom, extract_clumps, synthetic
from warp_clumps.metrics import adjusted_rand_index

wp.config.quiet = True


def part_groom(n: int, seed: int = 0) -> tuple[Groom, np.ndarray]:
    """Roots on a 4 x 4 patch, combed 3 units to the side their root lies on, then 8 down."""
    rng = np.random.default_rng(seed)
    roots = np.c_[rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), np.zeros(n)]
    side = np.where(roots[:, 0] < 0, -1.0, 1.0)
    pts = 16
    s = np.linspace(0, 1, pts)
    d = np.stack([side[:, None] * 3 * (1 - np.exp(-4 * s))[None], np.zeros((n, pts)),
                  np.broadcast_to(-8 * s[None] ** 1.3, (n, pts))], axis=2)
    p = roots[:, None] + d + rng.normal(0, 0.01, (n, pts, 3))
    return Groom(p.reshape(-1, 3).astype(np.float32), np.full(n, pts, np.int32)), side


out = {}
for kind, curves in [("head_hair", 20000), ("head_hair", 100000), ("sparse_guides", 300), ("flat_fur", 20000),
                     ("partial_fur", 20000), ("curly_hair", 20000)]:
    sg = synthetic.make_groom(kind, curves, seed=0)
    truth = sg.truth_labels()
    k = int(np.unique(truth).size)
    t = time.perf_counter()
    r = extract_clumps(sg.groom, device="cpu", clump_count=k)
    out[f"{kind}{curves}"] = round(adjusted_rand_index(truth, r.clumpid), 4)
    print(kind, curves, k, out[f"{kind}{curves}"], r.clump_count, round(time.perf_counter() - t, 1), flush=True)
for n, k in [(4000, 200), (4000, 50), (20000, 1000), (20000, 100)]:
    g, side = part_groom(n)
    r = extract_clumps(g, device="cpu", clump_count=k)
    lo = np.full(r.clump_count, 2.0)
    hi = np.full(r.clump_count, -2.0)
    np.minimum.at(lo, r.clumpid, side)
    np.maximum.at(hi, r.clumpid, side)
    out[f"part{n}/{k}"] = int((lo != hi).sum())
    print("part", n, k, "clumps on both sides", out[f"part{n}/{k}"], "of", r.clump_count, flush=True)
print(json.dumps(out))
