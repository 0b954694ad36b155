"""A groom uploaded to a Warp device, in local coordinates."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .groom import Groom
from .kernels import resample as rk

__all__ = ["DeviceGroom", "upload_groom"]


@dataclass
class DeviceGroom:
    """Device arrays of a groom.

    Points are read translated so the roots' bounding box starts at the origin:
    float32 keeps its precision for grooms far from the scene origin, and the
    hash grid only ever sees non-negative coordinates.

    Attributes:
        device: The Warp device.
        points: ``[P]`` wp.vec3, scene coordinates; kernels read them in local
            coordinates (``points[i] - origin_vec``).
        origin_vec: The translation as a wp.vec3.
        curve_offsets: ``[C + 1]`` int32.
        point_curve: ``[P]`` int32, the curve of each point.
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
    point_curve: wp.array
    origin_vec: wp.vec3
    roots_host: np.ndarray
    origin: np.ndarray
    inv_quantum: float
    curve_count: int
    point_count: int


def upload_groom(groom: Groom, device: str | wp.context.Device) -> DeviceGroom:
    """Copy a groom's geometry to ``device`` in local coordinates."""
    dev = wp.get_device(device)
    origin32 = groom.roots.min(axis=0)
    # kernels subtract the origin as they read a point: it is itself a float32 value, so the
    # float32 difference is the correctly rounded exact difference, as it would be in float64
    roots_local = groom.roots - origin32
    origin = origin32.astype(np.float64)
    max_abs = float(max(np.abs(groom.points.max(axis=0) - origin32).max(),
                        np.abs(groom.points.min(axis=0) - origin32).max()))
    # int64 sums of up to 2**31 terms of at most 2**31 each cannot overflow
    inv_quantum = float(2.0**31 / max_abs) if max_abs > 0.0 else 1.0
    curve_offsets = wp.array(groom.curve_offsets, dtype=wp.int32, device=dev)
    point_curve = wp.empty(groom.point_count, dtype=wp.int32, device=dev)
    wp.launch(rk.label_points, dim=groom.curve_count, inputs=[curve_offsets, point_curve], device=dev)
    return DeviceGroom(
        device=dev,
        point_curve=point_curve,
        # on the CPU the device array shares the groom's buffer instead of copying it
        points=wp.array(groom.points, dtype=wp.vec3, device=dev, copy=not dev.is_cpu),
        origin_vec=wp.vec3(*origin32.tolist()),
        curve_offsets=curve_offsets,
        roots=wp.array(roots_local, dtype=wp.vec3, device=dev),
        roots_host=roots_local,
        origin=origin,
        inv_quantum=inv_quantum,
        curve_count=groom.curve_count,
        point_count=groom.point_count,
    )
