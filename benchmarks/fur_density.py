"""Fur at two densities: the same 1,000 clumps on a sphere grown with 10k and 100k curves, with
the defaults, with a larger threshold and spread guard, and with a budget of 1,000 clumps.

Threshold mode scales its threshold from the root spacing (``max(threshold, 2 x spacing)``), so
a denser fur gets a finer threshold and clumps of about as many curves, not of one size on the
skin; this script shows by how much.

Usage: python fur_density.py
"""

from __future__ import annotations

import numpy as np
from common import commit, device_name, quiet_warp, stamp


def sphere_fur(curves: int, clumps: int = 1000, seed: int = 0, radius: float = 10.0, length: float = 1.5):
    """Fur on a sphere: roots uniform, each curve in the clump of its nearest of ``clumps``
    Fibonacci centres; strands rise along the normal and their tips gather at the clump's tip."""
    from warp_clumps import Groom

    rng = np.random.default_rng(seed)
    i = np.arange(clumps) + 0.5
    polar = np.arccos(1 - 2 * i / clumps)
    azimuth = np.pi * (1 + 5**0.5) * i
    centre = np.stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], 1)
    normal = rng.normal(size=(curves, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    truth = np.argmax(normal @ centre.T, axis=1)
    lean = rng.normal(0, 0.3, (clumps, 3))
    tip = centre * (radius + length) + lean * length
    s = np.linspace(0.0, 1.0, 8)[None, :, None]
    root = normal * radius
    # each strand rises along its own normal, then bends to its clump's tip
    rise = normal * length * 0.4
    path = root[:, None] + rise[:, None] * s + (tip[truth] - root - rise)[:, None] * s**2
    path += rng.normal(0, 0.005, path.shape)
    return Groom(path.reshape(-1, 3).astype(np.float32), np.full(curves, 8, np.int32)), truth


def main() -> int:
    quiet_warp()
    from warp_clumps import extract_clumps
    from warp_clumps.metrics import adjusted_rand_index

    print(f"# fur at two densities, {stamp()}, commit {commit()}, device: {device_name('cpu')}")
    print(f"{'curves':>7} | {'run':<40} | {'clumps':>6} {'ARI':>6} {'threshold used':>14} {'warnings':>8}")
    for curves in (10000, 100000):
        groom, truth = sphere_fur(curves)
        for name, params in (("defaults", {}), ("threshold 0.3, max_member_distance 0.3",
                                                {"threshold": 0.3, "max_member_distance": 0.3}),
                             ("clump_count=1000", {"clump_count": 1000})):
            r = extract_clumps(groom, **params)
            print(f"{curves:>7} | {name:<40} | {r.clump_count:>6} {adjusted_rand_index(truth, r.clumpid):>6.3f} "
                  f"{r.stats['threshold_used']:>14.3f} {len(r.stats['warnings']):>8}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
