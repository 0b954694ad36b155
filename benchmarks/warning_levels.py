"""Where the quality warnings' levels come from: mean member distance (relative to the clump's
longest curve) with the defaults and with budgets of 5, 20 and 100 curves a guide, on the real
grooms of shared/data, the synthetic families and fur whose strands go random ways ("D": the
"clumps are small" warning fired).

Usage: python warning_levels.py
"""

import numpy as np
import warp as wp
from common import commit, real_grooms, stamp

from warp_clumps import Groom, extract_clumps, synthetic

wp.config.quiet = True


def random_fur(n: int, seed: int = 0) -> Groom:
    """Fur on a sphere of radius 10, strands 1 unit long in random directions off the normal."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    roots = u * 10
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d + u
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    s = np.linspace(0, 1, 8)
    p = roots[:, None] + d[:, None] * s[None, :, None] * 1.0
    return Groom(p.reshape(-1, 3).astype(np.float32), np.full(n, 8, np.int32))


print(f"# warning levels, {stamp()}, commit {commit()}, device: cpu")
grooms = list(real_grooms())
for kind, c in [("head_hair", 20000), ("flat_fur", 20000), ("curly_hair", 20000), ("partial_fur", 20000),
                ("sparse_guides", 300)]:
    grooms.append((kind, synthetic.make_groom(kind, c, seed=0).groom))
grooms.append(("random_fur", random_fur(20000)))
for name, g in grooms:
    row = [name[:22].ljust(22), str(g.curve_count).rjust(6)]
    r = extract_clumps(g, device="cpu")
    row.append(f"def {r.stats['mean_member_distance']:.3f}/{r.clump_count}")
    for cpg in (5, 20, 100):
        r = extract_clumps(g, device="cpu", curves_per_guide=cpg)
        w = "D" if any("clumps are small" in x for x in r.stats["warnings"]) else "-"
        row.append(f"cpg{cpg} {r.stats['mean_member_distance']:.3f}{w}")
    print(" ".join(row), flush=True)
