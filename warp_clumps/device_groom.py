"""A groom uploaded to a Warp device, in local coordinates."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .groom import Groom

__all__ = ["DeviceGroom", "upload_groom"]


@dataclass
class DeviceGroom:
    """Device arrays of a groom.

    Points are translated so the roots' bounding box starts at the origin:
    float32 keeps its precision for grooms far from the scene origin, and the
    hash grid only ever sees non-negative coordinates.

    Attributes:
        device: The Warp device.
        points: ``[P]`` wp.vec3, local coordinates.
        curve_offsets: ``[C + 1]`` int32.
        roots: ``[C]`` wp.vec3, local coordinates.
        origin: float64 ``[3]``, the translation (scene = local + origin).
        inv_quantum: Scale for order-independent fixed-point sums of positions.
        curve_count: C.
        point_count: P.
    """

    device: wp.context.Device
    points: wp.array
    curve_offsets: wp.array
    roots: wp.array
    roots_host: np.ndarray
    origin: np.ndarray
    inv_quantum: float
    curve_count: int
    point_count: int


def upload_groom(groom: Groom, device: str | wp.context.Device) -> DeviceGroom:
    """Copy a groom's geometry to ``device`` in local coordinates."""
    dev = wp.get_device(device)
    roots64 = groom.roots.astype(np.float64)
    origin = roots64.min(axis=0)
    local = (groom.points.astype(np.float64) - origin).astype(np.float32)
    roots_local = local[groom.curve_offsets[:-1]]
    max_abs = float(np.abs(local).max()) if local.size else 0.0
    # int64 sums of up to 2**31 terms of at most 2**31 each cannot overflow
    inv_quantum = float(2.0**31 / max_abs) if max_abs > 0.0 else 1.0
    return DeviceGroom(
        device=dev,
        points=wp.array(local, dtype=wp.vec3, device=dev),
        curve_offsets=wp.array(groom.curve_offsets, dtype=wp.int32, device=dev),
        roots=wp.array(roots_local, dtype=wp.vec3, device=dev),
        roots_host=roots_local,
        origin=origin,
        inv_quantum=inv_quantum,
        curve_count=groom.curve_count,
        point_count=groom.point_count,
    )
