"""Parameters of the clump extraction, validated in one place.

The CLI, the Python API and the USD reader all take their defaults from
:class:`ClumpParams`. Distances the spec calls relative are fractions of curve
length; ``slab_fraction`` is a fraction of the guide's arc length.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from .errors import GroomError

__all__ = ["ClumpParams", "MODES", "BINNINGS"]

MODES = ("select", "generate")
BINNINGS = ("arc", "planes")
# largest straightness_bias and length_bias
MAX_SCORE_WEIGHT = 1e6


@dataclass(frozen=True)
class ClumpParams:
    """All parameters of :func:`warp_clumps.extract_clumps`.

    Attributes:
        neighbours: K, the number of nearest roots each curve is compared with.
        samples: S, arc-length samples per curve (at regular arc fractions).
        sample_start: Arc fraction in [0, 1) before which samples are ignored
            when comparing trajectories, so curves that share a base but
            diverge are kept apart.
        threshold: Relative trajectory distance (mean nearest-point distance
            divided by the longer curve's length) under which two neighbouring
            curves are linked.
        min_clump_size: Clumps with fewer curves are dissolved into the
            nearest larger clump. 1 keeps every clump.
        max_member_distance: Chaining guard: a merge must keep the merged
            clump's members, on average over their arc, within this of its
            centroid trajectory (relative to the clump's longest curve), a
            bound on merges that splits nothing. 0 turns the guard off and
            gives the spec's plain union-find (then the minimum size).
        search_window: Pair distance: each sample is compared with the other
            curve's segments within this many of the one at the same arc
            length from the root; 0 compares with every segment (exact,
            ``S`` times the work).
        mode: ``"select"`` picks an existing curve per clump as its guide;
            ``"generate"`` builds a centroid curve per clump.
        straightness_bias: Selection: weight of ``1 - straightness`` in the
            score (higher prefers straighter curves), in [0, 1e6].
        length_bias: Selection: weight of ``1 - length / longest`` in the score
            (higher prefers longer curves), in [0, 1e6].
        min_length_ratio: Selection: members shorter than this fraction of the
            clump's longest curve are not eligible as guide.
        guide_points: Generation: points (bins) per generated guide.
        generate_binning: Generation: ``"arc"`` bins members by arc length along
            the clump (the guide is its centroid trajectory); ``"planes"`` cuts
            the clump with planes perpendicular to its overall direction.
        smoothing_iterations: Generation: Laplacian smoothing passes.
        smoothing_strength: Generation: step of each smoothing pass, in [0, 1] (0: none).
        slab_fraction: Clump width: slab thickness as a fraction of the
            guide's arc length.
        clump_attribute: Name of the curve attribute read as external clump
            ids when ``clump_ids`` is ``True``, and written on output.
        clump_count: Guide budget: exactly this many clumps (whenever the
            groom has enough curves), in place of the threshold cut. 0: off.
        curves_per_guide: Guide budget as curves per clump: ``round(C / M)``
            clumps (``C // M`` where rounding up would leave too few curves
            for clumps of ``min_clump_size``). 0: off. At most one of the two
            budgets may be set.
    """

    neighbours: int = 16
    samples: int = 16
    sample_start: float = 0.2
    threshold: float = 0.03
    min_clump_size: int = 5
    max_member_distance: float = 0.035
    search_window: int = 3
    mode: str = "select"
    straightness_bias: float = 0.5
    length_bias: float = 0.5
    min_length_ratio: float = 0.5
    guide_points: int = 16
    generate_binning: str = "arc"
    smoothing_iterations: int = 4
    smoothing_strength: float = 0.5
    slab_fraction: float = 0.05
    clump_attribute: str = "clumpid"
    clump_count: int = 0
    curves_per_guide: int = 0

    def __post_init__(self) -> None:
        def integer(name: str, low: int, high: int | None = None) -> None:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise GroomError(f"parameter {name}={value!r} must be an integer")
            if value < low or (high is not None and value > high):
                bound = f">= {low}" if high is None else f"in [{low}, {high}]"
                raise GroomError(f"parameter {name}={value} must be {bound}")

        def real(name: str, low: float, high: float | None = None, open_high: bool = False) -> None:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise GroomError(f"parameter {name}={value!r} must be a finite number")
            too_high = high is not None and (value >= high if open_high else value > high)
            if value < low or too_high:
                bound = f">= {low}" if high is None else f"in [{low}, {high}{')' if open_high else ']'}"
                raise GroomError(f"parameter {name}={value} must be {bound}")
            # one type whatever was passed: 1 and 1.0 are one parameter set, reported alike
            object.__setattr__(self, name, float(value))

        integer("neighbours", 1, 256)
        integer("samples", 2, 1024)
        real("sample_start", 0.0, 1.0, open_high=True)
        real("threshold", 0.0)
        integer("min_clump_size", 1)
        real("max_member_distance", 0.0)
        integer("search_window", 0, 1024)
        if self.mode not in MODES:
            raise GroomError(f"parameter mode={self.mode!r} must be one of {', '.join(MODES)}")
        # score weights are bounded so a score (a relative distance times 1 + weighted penalties in [0, 1])
        # stays finite in float32: an infinite or NaN score would leave a clump without a guide
        real("straightness_bias", 0.0, MAX_SCORE_WEIGHT)
        real("length_bias", 0.0, MAX_SCORE_WEIGHT)
        real("min_length_ratio", 0.0, 1.0)
        integer("guide_points", 2, 4096)
        if self.generate_binning not in BINNINGS:
            raise GroomError(f"parameter generate_binning={self.generate_binning!r} must be one of "
                             f"{', '.join(BINNINGS)}")
        integer("smoothing_iterations", 0, 1000)
        real("smoothing_strength", 0.0, 1.0)
        if not isinstance(self.slab_fraction, (int, float)) or not 0.0 < self.slab_fraction <= 1.0:
            raise GroomError(f"parameter slab_fraction={self.slab_fraction!r} must be in (0, 1]")
        real("slab_fraction", 0.0, 1.0)
        integer("clump_count", 0)
        integer("curves_per_guide", 0)
        if self.clump_count and self.curves_per_guide:
            raise GroomError(f"parameters clump_count={self.clump_count} and curves_per_guide={self.curves_per_guide} "
                             f"both set a guide budget; set one")
        if not isinstance(self.clump_attribute, str) or not self.clump_attribute:
            raise GroomError(f"parameter clump_attribute={self.clump_attribute!r} must be a non-empty string")

    @property
    def first_compared_sample(self) -> int:
        """Index of the first sample at or past ``sample_start``."""
        return min(self.samples - 1, int(math.ceil(self.sample_start * (self.samples - 1) - 1e-9)))

    def target_clump_count(self, curve_count: int) -> int | None:
        """The clump count the budget asks for on a groom of ``curve_count`` curves, or None."""
        if self.clump_count:
            return min(self.clump_count, curve_count)
        if self.curves_per_guide:
            target = int(round(curve_count / self.curves_per_guide))
            if target * self.min_clump_size > curve_count:
                # rounded up past what clumps of min_clump_size can fill (3000 curves, 7 a guide and at
                # least 7 a clump: 428, not 429)
                target = curve_count // self.curves_per_guide
            return max(1, min(curve_count, target))
        return None

    def replace(self, **changes: Any) -> "ClumpParams":
        """Return a copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise GroomError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)
