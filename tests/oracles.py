"""Independent numpy oracles for the kernels."""

import numpy as np


def resample_exact(points, counts, samples):
    """Exact linear interpolation at regular arc fractions, one curve at a time."""
    out, lengths = [], []
    offsets = np.concatenate([[0], np.cumsum(counts)])
    for c in range(len(counts)):
        p = points[offsets[c]:offsets[c + 1]].astype(np.float64)
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        arc = np.concatenate([[0], np.cumsum(seg)])
        target = np.linspace(0, arc[-1], samples)
        out.append(np.stack([np.interp(target, arc, p[:, i]) for i in range(3)], axis=1)
                   if len(p) > 1 else np.repeat(p, samples, 0))
        lengths.append(arc[-1])
    return np.array(out), np.array(lengths)


def point_polyline_distance(p, poly):
    a, b = poly[:-1], poly[1:]
    ab = b - a
    denom = (ab * ab).sum(1)
    u = np.clip(((p - a) * ab).sum(1) / np.where(denom > 0, denom, 1), 0, 1)
    return np.sqrt((((a + u[:, None] * ab) - p) ** 2).sum(1)).min()


def relative_distance(sa, sb, la, lb, first):
    def directed(x, y):
        return np.mean([point_polyline_distance(x[j], y) for j in range(first, len(x))])

    d = min(directed(sa, sb), directed(sb, sa))
    if max(la, lb) == 0:
        return 0.0 if d == 0 else 3.0e38
    return d / max(la, lb)
