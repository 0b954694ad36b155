"""Synthetic grooms with known clumps, for the demo, the tests and the benchmarks.

Five kinds, all vectorised (a million curves in seconds):

- ``head_hair``: long hair on a scalp cap. Members converge on their clump's
  centre path within the first third of their length. Some clumps spread
  their roots wider than the gaps between clumps; some pairs of clumps share
  a root patch and diverge further along (what ``sample_start`` is for);
  members are cut to different lengths; about 1% of curves are strays.
- ``flat_fur``: short fur combed flat along a body, 4 to 8 points a curve,
  each curve passing over its neighbours' roots, tips gathering per clump.
- ``curly_hair``: long curly hair whose members wind around their clump's
  helical centre path.
- ``partial_fur``: short fur whose tips close in only partly, with neighbouring
  clumps of different lengths (what real fur looks like, and what failed).
- ``sparse_guides``: a few hundred strands in small groups, spaced wide.

Every kind has uneven vertex counts and uneven vertex spacing along each curve.
Scene units are centimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import GroomError
from .groom import Groom

__all__ = ["KINDS", "SyntheticGroom", "curly_hair", "flat_fur", "head_hair", "make_groom", "partial_fur",
           "sparse_guides"]


@dataclass
class SyntheticGroom:
    """A groom and its known clumps.

    Attributes:
        groom: The curves.
        truth: int ``[C]`` true clump per curve; -1 for stray curves.
        kind: Which generator made it.
        centre_lines: float64 ``[K, N, 3]`` each true clump's centre path, densely sampled, where
            the generator knows it (``curly_hair``); None elsewhere.
    """

    groom: Groom
    truth: np.ndarray
    kind: str
    centre_lines: np.ndarray | None = None

    def truth_labels(self) -> np.ndarray:
        """True labels with every stray curve in a clump of its own (for scoring)."""
        labels = self.truth.astype(np.int64).copy()
        strays = np.flatnonzero(labels < 0)
        labels[strays] = labels.max(initial=-1) + 1 + np.arange(strays.size)
        return labels


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _tangent_frame(normal: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    helper = np.where(np.abs(normal[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = _unit(np.cross(normal, helper))
    e2 = np.cross(normal, e1)
    angle = rng.uniform(0, 2 * np.pi, (normal.shape[0], 1))
    return np.cos(angle) * e1 + np.sin(angle) * e2, -np.sin(angle) * e1 + np.cos(angle) * e2


def _check(curves: int, clumps: int) -> None:
    if curves < 1:
        raise GroomError(f"curves={curves} must be >= 1")
    if clumps < 1:
        raise GroomError(f"clumps={clumps} must be >= 1")


def _parameters(counts: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Per point: its curve and its parameter u in [0, 1], spaced unevenly (a power per curve)."""
    curve = np.repeat(np.arange(counts.size), counts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    local = np.arange(curve.size) - starts[curve]
    gamma = rng.uniform(0.75, 1.35, counts.size)
    u = (local / np.maximum(counts[curve] - 1, 1)) ** gamma[curve]
    return curve, u


def _scalp_roots(count: int, rng: np.random.Generator, radius: float, max_polar: float) -> np.ndarray:
    """Evenly spread points on a sphere cap (Fibonacci lattice), jittered."""
    i = np.arange(count) + 0.5
    z = 1.0 - (1.0 - np.cos(max_polar)) * i / count
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    p = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    return _unit(p + rng.normal(0, 0.15 / np.sqrt(count), p.shape)) * radius


def _assign_members(curves: int, clumps: int, stray_fraction: float, rng: np.random.Generator) -> np.ndarray:
    truth = rng.integers(0, clumps, curves)
    truth[: min(clumps, curves)] = np.arange(min(clumps, curves))  # no empty clump
    strays = rng.random(curves) < stray_fraction
    strays[: min(clumps, curves)] = False
    truth[strays] = -1
    return truth[rng.permutation(curves)]


def head_hair(curves: int = 20000, *, clumps: int | None = None, seed: int = 0,
              points_per_curve: tuple[int, int] = (8, 24), length_spread: float | None = None) -> SyntheticGroom:
    """Long head hair on a scalp cap of radius 10 cm, hair about 25 cm long.

    Args:
        curves: Number of curves.
        clumps: Number of clumps; by default ``curves / 70`` for grooms up to
            20k curves, then the same 286 clumps on the scalp as curves grow
            (denser clumps, as a denser groom of the same style has).
        seed: Random seed.
        points_per_curve: Inclusive range of vertex counts per curve.
        length_spread: Layered lengths: every member is cut to a uniform
            fraction in ``[1 - length_spread, 1]`` of its clump's path (0.65
            gives 35-100 %). By default 30 % of curves are cut to 55-100 %.

    Returns:
        A ``SyntheticGroom``.
    """
    clumps = clumps if clumps is not None else max(1, min(curves // 70, 286))
    _check(curves, clumps)
    rng = np.random.default_rng(seed)
    scalp, length = 10.0, 25.0
    max_polar = np.radians(100.0)
    centre = _scalp_roots(clumps, rng, scalp, max_polar)
    normal = _unit(centre)
    gap = scalp * np.sqrt(2 * np.pi * (1 - np.cos(max_polar)) / clumps)
    e1, e2 = _tangent_frame(normal, rng)
    spread = np.where(rng.random(clumps) < 0.15, 0.9, 0.45) * gap  # some clumps spread wider than the gaps
    sway = rng.normal(0, 0.08, (clumps, 3)) * length
    # pairs of clumps that share a root patch and diverge further along
    twins = np.flatnonzero(rng.random(clumps) < 0.1)
    twins = twins[twins > 0]
    centre[twins] = centre[twins - 1]
    normal[twins] = normal[twins - 1]
    diverge = np.zeros((clumps, 3))
    diverge[twins] = _unit(rng.normal(0, 1, (twins.size, 3))) * 0.25 * length

    truth = _assign_members(curves, clumps, 0.01, rng)
    stray = truth < 0
    k = np.where(stray, rng.integers(0, clumps, curves), truth)
    counts = rng.integers(points_per_curve[0], points_per_curve[1] + 1, curves)
    cut = np.where(rng.random(curves) < 0.3, rng.uniform(0.55, 1.0, curves), 1.0)
    if length_spread is not None:  # its own stream, so the default groom stays the same
        cut = 1.0 - np.clip(length_spread, 0.0, 1.0) * np.random.default_rng([seed, 1]).random(curves)
    radial = np.sqrt(rng.random(curves)) * spread[k]
    angle = rng.uniform(0, 2 * np.pi, curves)
    offset = radial[:, None] * (np.cos(angle)[:, None] * e1[k] + np.sin(angle)[:, None] * e2[k])
    stray_dir = _unit(rng.normal(0, 1, (curves, 3)))

    curve, u = _parameters(counts, rng)
    s = (u * cut[curve])[:, None]
    kk = k[curve]
    down = np.array([0.0, 0.0, -1.0])
    path = (centre[kk] + normal[kk] * length * 0.3 * (1 - np.exp(-5 * s)) + down * length * 0.85 * s**1.4
            + sway[kk] * s**2 + diverge[kk] * np.clip((s - 0.15) / 0.35, 0, 1) ** 2)
    converge = (1 - np.clip(s / 0.35, 0, 1)) ** 2
    points = path + offset[curve] * converge + rng.normal(0, 0.02, path.shape)
    stray_path = centre[kk] + offset[curve] + stray_dir[curve] * length * 0.6 * s
    points = np.where(stray[curve][:, None], stray_path, points)
    return SyntheticGroom(Groom(points.astype(np.float32), counts, metadata=_METADATA), truth, "head_hair")


def _nearest_lattice_centre(theta: np.ndarray, x: np.ndarray, theta_c: np.ndarray, x_c: np.ndarray,
                            around: int, cell_theta: float, cell_x: float, radius: float) -> np.ndarray:
    """Nearest clump centre of every root; centres are jittered lattice cells, so the nearest
    lies in the 3 x 3 cells around the root's own."""
    clumps = theta_c.size
    i_theta = np.floor(theta / cell_theta).astype(np.int64)
    i_x = np.floor(x / cell_x).astype(np.int64)
    best = np.zeros(theta.size, dtype=np.int64)
    best_d2 = np.full(theta.size, np.inf)
    for dt in (-1, 0, 1):
        for dx in (-1, 0, 1):
            cand = (i_x + dx) * around + (i_theta + dt) % around
            ok = (i_x + dx >= 0) & (cand < clumps) & (cand >= 0)
            cand = np.where(ok, cand, 0)
            d_theta = np.angle(np.exp(1j * (theta - theta_c[cand])))
            d2 = np.where(ok, (radius * d_theta) ** 2 + (x - x_c[cand]) ** 2, np.inf)
            closer = d2 < best_d2
            best[closer], best_d2[closer] = cand[closer], d2[closer]
    return best


def flat_fur(curves: int = 20000, *, clumps: int | None = None, seed: int = 0) -> SyntheticGroom:
    """Short fur combed flat along a body (a cylinder of radius 5 cm and length 40 cm).

    Each curve has 4 to 8 points and runs over several neighbours' roots
    before its tip gathers with its clump's.

    Args:
        curves: Number of curves.
        clumps: Number of clumps; by default ``curves / 30``.
        seed: Random seed.

    Returns:
        A ``SyntheticGroom``.
    """
    clumps = clumps if clumps is not None else max(1, curves // 30)
    _check(curves, clumps)
    rng = np.random.default_rng(seed)
    body_r, body_len = 5.0, 40.0
    area = 2 * np.pi * body_r * body_len
    gap = np.sqrt(area / clumps)
    length = 2.5 * gap
    # clump centres on a jittered lattice over the body; every root joins its nearest centre
    around = max(1, int(round(np.sqrt(clumps * 2 * np.pi * body_r / body_len))))
    along = max(1, int(np.ceil(clumps / around)))
    cell = np.arange(clumps)
    theta_c = (cell % around + 0.5 + rng.uniform(-0.2, 0.2, clumps)) * 2 * np.pi / around
    x_c = (cell // around + 0.5 + rng.uniform(-0.2, 0.2, clumps)) * body_len / along
    theta = rng.uniform(0, 2 * np.pi, curves)
    x = rng.uniform(0, body_len, curves)
    theta[:clumps], x[:clumps] = theta_c[: min(clumps, curves)], x_c[: min(clumps, curves)]
    truth = _nearest_lattice_centre(theta, x, theta_c, x_c, around, 2 * np.pi / around, body_len / along, body_r)
    counts = rng.integers(4, 9, curves)
    curve, u = _parameters(counts, rng)

    def surface(th: np.ndarray, xx: np.ndarray, lift: np.ndarray) -> np.ndarray:
        return np.stack([xx, (body_r + lift) * np.cos(th), (body_r + lift) * np.sin(th)], axis=1)

    s = u
    kk = truth[curve]
    gather = 1 - (1 - np.clip(s / 0.6, 0, 1)) ** 2  # tips gather on the clump's centre line
    th = theta[curve] + np.angle(np.exp(1j * (theta_c[kk] - theta[curve]))) * gather
    xx = x[curve] + (x_c[kk] - x[curve]) * gather + length * s  # combed along +x
    lift = length * 0.12 * np.sin(np.pi * s * 0.5)
    points = surface(th, xx, lift) + rng.normal(0, 0.005 * length, (curve.size, 3))
    return SyntheticGroom(Groom(points.astype(np.float32), counts, metadata=_METADATA), truth, "flat_fur")


def curly_hair(curves: int = 20000, *, clumps: int | None = None, seed: int = 0) -> SyntheticGroom:
    """Long curly hair: each clump's centre path is a helix, and its members wind around it.

    Args:
        curves: Number of curves.
        clumps: Number of clumps; by default ``curves / 70``, at most 286.
        seed: Random seed.

    Returns:
        A ``SyntheticGroom``.
    """
    clumps = clumps if clumps is not None else max(1, min(curves // 70, 286))
    _check(curves, clumps)
    rng = np.random.default_rng(seed)
    scalp, length = 10.0, 30.0
    max_polar = np.radians(100.0)
    centre = _scalp_roots(clumps, rng, scalp, max_polar)
    normal = _unit(centre)
    gap = scalp * np.sqrt(2 * np.pi * (1 - np.cos(max_polar)) / clumps)
    down = np.array([0.0, 0.0, -1.0])
    e1 = _unit(np.cross(normal, [0.0, 0.0, 1.0]) + 1e-3)
    e2 = np.cross(normal, e1)
    helix_r = 0.3 * gap
    turns = rng.uniform(3.0, 5.0, clumps)
    phase = rng.uniform(0, 2 * np.pi, clumps)
    truth = _assign_members(curves, clumps, 0.0, rng)
    counts = rng.integers(30, 61, curves)
    cut = np.where(rng.random(curves) < 0.3, rng.uniform(0.6, 1.0, curves), 1.0)
    member_r = np.sqrt(rng.random(curves)) * 0.4 * gap
    member_phase = rng.uniform(0, 2 * np.pi, curves)
    curve, u = _parameters(counts, rng)
    s = (u * cut[curve])
    kk = truth[curve]

    def centre_path(kk, s):
        angle = phase[kk] + 2 * np.pi * turns[kk] * s
        ramp = np.clip(s / 0.15, 0, 1)[:, None]
        axis = (centre[kk] + normal[kk] * (length * 0.25 * (1 - np.exp(-5 * s)))[:, None]
                + down * (length * 0.8 * s)[:, None])
        return axis + helix_r * ramp * (np.cos(angle)[:, None] * e1[kk] + np.sin(angle)[:, None] * e2[kk])

    # members wind around the clump's centre path, closing in on it
    m_angle = member_phase[curve] + 2 * np.pi * turns[kk] * s
    m_r = (member_r[curve] * (0.25 + 0.75 * (1 - np.clip(s / 0.3, 0, 1)) ** 2))[:, None]
    wind = m_r * (np.cos(m_angle)[:, None] * e1[kk] + np.sin(m_angle)[:, None] * e2[kk])
    points = centre_path(kk, s) + wind + rng.normal(0, 0.02, wind.shape)
    dense = np.linspace(0.0, 1.0, 2000)
    lines = centre_path(np.repeat(np.arange(clumps), dense.size), np.tile(dense, clumps)).reshape(clumps, -1, 3)
    return SyntheticGroom(Groom(points.astype(np.float32), counts, metadata=_METADATA), truth, "curly_hair",
                          centre_lines=lines)


def partial_fur(curves: int = 20000, *, clumps: int | None = None, seed: int = 0) -> SyntheticGroom:
    """Short fur whose clumps only partly converge: the family that plain trajectory linking misses.

    Clumps of 8 to 25 strands (on average) over a 40 x 40 cm patch of skin; member roots spread up to
    a quarter of the strand length around the clump's centre, tips close in to 15 % of that spread,
    not onto a line; neighbouring clumps differ in length (0.7-1.3x) and direction; each strand is
    70-100 % of its clump's length, with 4 to 7 points.

    Args:
        curves: Number of curves.
        clumps: Number of clumps; by default ``curves / 16``.
        seed: Random seed.

    Returns:
        A ``SyntheticGroom``.
    """
    clumps = clumps if clumps is not None else max(1, curves // 16)
    _check(curves, clumps)
    rng = np.random.default_rng(seed)
    side = 40.0
    gap = side / np.sqrt(clumps)
    base_length = gap / (2 * 0.25 * 0.8)  # root discs of neighbouring clumps just touch
    grid = int(np.ceil(np.sqrt(clumps)))
    cell = np.arange(clumps)
    centre = np.stack([(cell % grid + 0.5 + rng.uniform(-0.25, 0.25, clumps)) * side / grid,
                       (cell // grid + 0.5 + rng.uniform(-0.25, 0.25, clumps)) * side / grid,
                       np.zeros(clumps)], axis=1)
    clump_length = base_length * rng.uniform(0.7, 1.3, clumps)
    spread = 0.25 * clump_length * rng.uniform(0.6, 1.0, clumps)
    comb = np.array([1.0, 0.0, 0.0])
    tilt = rng.uniform(np.radians(30), np.radians(60), clumps)
    yaw = rng.normal(0, np.radians(20), clumps)
    direction = np.stack([np.cos(tilt) * np.cos(yaw), np.cos(tilt) * np.sin(yaw), np.sin(tilt)], axis=1)
    truth = _assign_members(curves, clumps, 0.0, rng)
    k = truth
    radial = np.sqrt(rng.random(curves)) * spread[k]
    angle = rng.uniform(0, 2 * np.pi, curves)
    offset = np.stack([radial * np.cos(angle), radial * np.sin(angle), np.zeros(curves)], axis=1)
    strand_length = clump_length[k] * rng.uniform(0.7, 1.0, curves)
    counts = rng.integers(4, 8, curves)
    curve, u = _parameters(counts, rng)
    kk = k[curve]
    s = u[:, None]
    close_in = 1.0 - 0.85 * np.clip(u / 0.8, 0, 1)[:, None] ** 1.5
    droop = 0.15 * strand_length[curve, None] * s**2 * comb
    points = (centre[kk] + offset[curve] * close_in + direction[kk] * strand_length[curve, None] * s + droop
              + rng.normal(0, 0.01 * base_length, (curve.size, 3)))
    del clumps
    return SyntheticGroom(Groom(points.astype(np.float32), counts, metadata=_METADATA), truth, "partial_fur")


def sparse_guides(curves: int = 300, *, seed: int = 0) -> SyntheticGroom:
    """A sparse, guide-like set: a few hundred long strands on a scalp in groups of about six,
    the strands spaced wider apart than a dense groom's clumps (like TressFX guide strands).

    Args:
        curves: Number of curves.
        seed: Random seed.

    Returns:
        A ``SyntheticGroom``.
    """
    sg = head_hair(curves, clumps=max(1, curves // 6), seed=seed, points_per_curve=(12, 32))
    return SyntheticGroom(sg.groom, sg.truth, "sparse_guides")


# synthetic grooms are in centimetres with Z up
_METADATA = {"up_axis": "Z", "meters_per_unit": 0.01}

KINDS = {"head_hair": head_hair, "flat_fur": flat_fur, "curly_hair": curly_hair, "partial_fur": partial_fur,
         "sparse_guides": sparse_guides}


def make_groom(kind: str, curves: int, *, seed: int = 0) -> SyntheticGroom:
    """Make a synthetic groom of one of :data:`KINDS`."""
    if kind not in KINDS:
        raise GroomError(f"unknown synthetic groom kind {kind!r}; expected one of {', '.join(KINDS)}")
    return KINDS[kind](curves, seed=seed)
