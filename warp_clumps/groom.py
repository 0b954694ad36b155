"""The groom: curves stored flat, as points plus per-curve vertex counts."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .errors import GroomError

__all__ = ["Groom", "MIN_EXTENT", "MAX_EXTENT"]

# the groom's bounding box (largest side, in scene units) must lie in this range, or be 0 (all
# points coincident): squared distances of local coordinates must neither overflow float32 nor
# vanish in its denormals. Measured: a synthetic head gives the same clumps from 1e-20 to 1e19
MIN_EXTENT = 1e-15
MAX_EXTENT = 1e15


def _as_array(value: Any, what: str) -> np.ndarray:
    """``np.asarray`` that turns ragged or unconvertible input into a GroomError naming ``what``."""
    try:
        array = np.asarray(value)
    except (ValueError, TypeError) as exc:
        raise GroomError(f"{what} cannot be read as an array (ragged rows or mixed types?): {exc}") from None
    if array.dtype == object:
        raise GroomError(f"{what} holds Python objects (ragged rows or mixed types?); expected numbers")
    return array


_FLOAT32_MAX = float(np.finfo(np.float32).max)


def _as_mapping(value: Any, what: str) -> Mapping[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise GroomError(f"{what} must be a mapping {{name: array}}, got {type(value).__name__}")
    return value


def _as_attribute(name: str, value: Any, expected_len: int, kind: str) -> np.ndarray:
    if not name:
        raise GroomError(f"a {kind} attribute has an empty name")
    array = _as_array(value, f"{kind} attribute '{name}'")
    if array.ndim == 0:
        raise GroomError(f"{kind} attribute '{name}' is a scalar; expected an array of length {expected_len}")
    if array.shape[0] != expected_len:
        raise GroomError(
            f"{kind} attribute '{name}' has length {array.shape[0]}; expected {expected_len} "
            f"(one value per {'point' if kind == 'point' else 'curve'})"
        )
    if array.dtype.kind == "f" and expected_len:
        # NaN and infinite values are kept (a primvar the job does not use must not refuse the groom;
        # generated guides leave such an attribute out), finite ones must fit float32
        rows = array.reshape(expected_len, -1)
        if array.dtype.itemsize > 4:
            # attributes are computed on and written as float32
            big = np.flatnonzero((np.isfinite(rows) & (np.abs(rows) > _FLOAT32_MAX)).any(axis=1))
            if big.size:
                value = float(np.abs(rows[big[0]]).max())
                raise GroomError(f"{kind} attribute '{name}' has a value of magnitude {value:.6g} at {kind} "
                                 f"{int(big[0])}, beyond float32's range ({_FLOAT32_MAX:.6g})")
    if array.dtype.kind not in "biufU":
        raise GroomError(f"{kind} attribute '{name}' has unsupported dtype {array.dtype}; expected numbers or strings")
    return array


class Groom:
    """A set of curves growing from a skin, stored flat.

    The first vertex of each curve is its root. Points are float32 ``[P, 3]``;
    ``curve_vertex_counts`` holds one vertex count per curve, as USD's
    ``curveVertexCounts``.

    Args:
        points: Curve vertices, shape ``[P, 3]``, finite numbers.
        curve_vertex_counts: Vertices per curve, shape ``[C]``, integers >= 1
            that add up to ``P``.
        point_attributes: Optional per-point arrays ``{name: [P, ...]}``
            (for instance ``width``, ``Cd``). Float values may be NaN or infinite:
            generated guides then leave that attribute out, with a warning.
        curve_attributes: Optional per-curve arrays ``{name: [C, ...]}``
            (for instance ``clumpid``).
        metadata: Optional free-form information carried from a reader to a
            writer (source prim paths, up axis, units).

    Raises:
        GroomError: If any array has the wrong shape, dtype or length, a count
            is below 1, the counts do not add up to the point count, or a
            point is NaN or infinite, or the points span more than ``MAX_EXTENT``
            or less than ``MIN_EXTENT`` scene units (float32 distances would
            overflow or vanish). The message names the curve or attribute.
    """

    def __init__(
        self,
        points: Any,
        curve_vertex_counts: Any,
        point_attributes: Mapping[str, Any] | None = None,
        curve_attributes: Mapping[str, Any] | None = None,
        metadata: Mapping[str, Any] | None = None,
    ) -> None:
        pts = _as_array(points, "points")
        if pts.dtype.kind not in "fiu":
            raise GroomError(f"points have dtype {pts.dtype}; expected float32 numbers")
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise GroomError(f"points have shape {pts.shape}; expected [P, 3]")
        if pts.dtype.kind == "f" and pts.dtype.itemsize > 4 and pts.size:
            # checked before the cast, which would turn them into infinities (with a numpy warning)
            with np.errstate(invalid="ignore"):
                big = np.flatnonzero((np.isfinite(pts) & (np.abs(pts) > _FLOAT32_MAX)).any(axis=1))
            if big.size:
                raise GroomError(f"point {int(big[0])} ({pts[big[0]].tolist()}) lies beyond float32's range "
                                 f"({_FLOAT32_MAX:.6g}); points are float32")
        pts = np.ascontiguousarray(pts, dtype=np.float32)
        counts = _as_array(curve_vertex_counts, "curve_vertex_counts")
        if counts.ndim != 1:
            raise GroomError(f"curve_vertex_counts has shape {counts.shape}; expected [C]")
        if counts.size and counts.dtype.kind not in "iu":
            if counts.dtype.kind != "f":
                raise GroomError(f"curve_vertex_counts has dtype {counts.dtype}; expected integers")
            whole = np.isfinite(counts) & (counts == np.round(counts))
            if not whole.all():
                bad = int(np.flatnonzero(~whole)[0])
                raise GroomError(f"curve {bad} has {float(counts[bad])!r} vertices; a vertex count is a whole number")
        if counts.size == 0:
            raise GroomError("the groom has no curves (curve_vertex_counts is empty)")
        # compared in their own dtype before any cast, so no count wraps or overflows a sum:
        # each is then in [1, P], and C of them add up to at most C * P < 2**62
        low = np.flatnonzero(counts < 1)
        if low.size:
            raise GroomError(f"curve {int(low[0])} has {counts[low[0]]} vertices; every curve needs at least 1")
        high = np.flatnonzero(counts > pts.shape[0])
        if high.size:
            raise GroomError(f"curve {int(high[0])} has {counts[high[0]]} vertices, more than the "
                             f"{pts.shape[0]} points given")
        counts = counts.astype(np.int64)
        total = int(counts.sum())
        if total != pts.shape[0]:
            raise GroomError(
                f"curve_vertex_counts add up to {total} points but {pts.shape[0]} points were given"
            )
        if total >= 2**31:
            raise GroomError(f"the groom has {total} points; at most 2**31 - 1 are supported")
        finite = np.isfinite(pts).all(axis=1)
        if not finite.all():
            bad_point = int(np.flatnonzero(~finite)[0])
            offsets = np.concatenate([[0], np.cumsum(counts)])
            bad_curve = int(np.searchsorted(offsets, bad_point, side="right") - 1)
            raise GroomError(f"curve {bad_curve} has a non-finite point (point {bad_point}: {pts[bad_point].tolist()})")
        if total:
            extent = float((pts.max(axis=0).astype(np.float64) - pts.min(axis=0)).max())
            if extent > MAX_EXTENT or 0.0 < extent < MIN_EXTENT:
                raise GroomError(f"the points span {extent:.3g} scene units; supported is {MIN_EXTENT:g} to "
                                 f"{MAX_EXTENT:g} (or all points at one place): rescale the groom")
        self._points = pts
        self._counts = counts.astype(np.int32)
        self._offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        self.point_attributes: dict[str, np.ndarray] = {
            str(k): _as_attribute(str(k), v, total, "point")
            for k, v in _as_mapping(point_attributes, "point_attributes").items()
        }
        self.curve_attributes: dict[str, np.ndarray] = {
            str(k): _as_attribute(str(k), v, counts.size, "curve")
            for k, v in _as_mapping(curve_attributes, "curve_attributes").items()
        }
        self.metadata: dict[str, Any] = dict(_as_mapping(metadata, "metadata"))

    @property
    def points(self) -> np.ndarray:
        """float32 ``[P, 3]`` curve vertices."""
        return self._points

    @property
    def curve_vertex_counts(self) -> np.ndarray:
        """int32 ``[C]`` vertices per curve."""
        return self._counts

    @property
    def curve_offsets(self) -> np.ndarray:
        """int32 ``[C + 1]`` prefix sum of the vertex counts: curve ``c`` is ``points[offsets[c]:offsets[c+1]]``."""
        return self._offsets

    @property
    def curve_count(self) -> int:
        """Number of curves ``C``."""
        return int(self._counts.size)

    @property
    def point_count(self) -> int:
        """Number of points ``P``."""
        return int(self._points.shape[0])

    @property
    def roots(self) -> np.ndarray:
        """float32 ``[C, 3]`` first vertex of each curve."""
        return self._points[self._offsets[:-1]]

    @property
    def curve_index_per_point(self) -> np.ndarray:
        """int32 ``[P]`` the curve each point belongs to."""
        return np.repeat(np.arange(self.curve_count, dtype=np.int32), self._counts)

    def subset(self, curves: Any) -> "Groom":
        """Return a new groom holding the given curves, in the given order.

        Args:
            curves: Curve indices (an int array) or a boolean mask of length ``C``.

        Returns:
            A ``Groom`` with the selected curves and their attributes.
        """
        try:
            idx = np.asarray(curves)
        except (ValueError, TypeError) as exc:
            raise GroomError(f"subset: curves must be curve indices or a boolean mask: {exc}") from None
        if idx.ndim != 1:
            raise GroomError(f"subset: curves must be one-dimensional (indices or a mask), got shape {idx.shape}")
        if idx.dtype == bool:
            if idx.shape[0] != self.curve_count:
                raise GroomError(f"subset: a boolean mask needs one value per curve ({self.curve_count}), "
                                 f"got {idx.shape[0]}")
            idx = np.flatnonzero(idx)
        elif idx.dtype.kind not in "iu" and idx.size:
            raise GroomError(f"subset: curve indices must be integers, got dtype {idx.dtype}")
        if idx.dtype.kind == "u" and idx.size and idx.max() > np.iinfo(np.int64).max:
            raise GroomError(f"subset: curve {idx.max()} is out of range for a groom of {self.curve_count} curves")
        idx = idx.astype(np.int64)
        if idx.size == 0:
            raise GroomError("a subset needs at least one curve")
        if idx.min() < -self.curve_count or idx.max() >= self.curve_count:
            bad = int(idx[(idx < -self.curve_count) | (idx >= self.curve_count)][0])
            raise GroomError(f"curve {bad} is out of range for a groom of {self.curve_count} curves")
        # negative indices count from the end, as in numpy; the offsets array is one longer than
        # the curve count, so they must be made positive before indexing it
        idx = np.where(idx < 0, idx + self.curve_count, idx)
        counts = self._counts[idx]
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        point_idx = self._subset_point_index(idx, offsets)
        return self._subset(idx, offsets, np.take(self._points, point_idx, axis=0), point_idx)

    def _subset_point_index(self, idx: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Point indices of curves ``idx`` laid end to end (``offsets`` being their prefix sum)."""
        return np.repeat(self._offsets[idx] - offsets[:-1], self._counts[idx]) + np.arange(int(offsets[-1]))

    def _subset(self, idx: np.ndarray, offsets: np.ndarray, points: np.ndarray,
                point_idx: np.ndarray | None) -> "Groom":
        """The subset of curves ``idx`` whose points (already gathered) are ``points``; the curves
        were checked when this groom was made, so the checks are skipped. ``point_idx`` is needed
        only when the groom has point attributes."""
        out = Groom.__new__(Groom)
        out._points = points
        out._counts = self._counts[idx]
        out._offsets = offsets
        if self.point_attributes and point_idx is None:
            point_idx = self._subset_point_index(idx, offsets)
        out.point_attributes = {k: v[point_idx] for k, v in self.point_attributes.items()}
        out.curve_attributes = {k: v[idx] for k, v in self.curve_attributes.items()}
        out.metadata = dict(self.metadata)
        return out

    def __repr__(self) -> str:
        return (
            f"Groom(curves={self.curve_count}, points={self.point_count}, "
            f"point_attributes={sorted(self.point_attributes)}, curve_attributes={sorted(self.curve_attributes)})"
        )
