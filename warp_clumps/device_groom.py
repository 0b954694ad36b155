"""A groom uploaded to a Warp device, in local coordinates."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import warp as wp

from .errors import GroomError
from .groom import Groom
from .kernels import resample as rk
from .quiet import with_quiet_warp

__all__ = ["DeviceGroom", "upload_groom"]

# threads of the bounding reduction over all points; each keeps one partial box
_PARTIAL_BOXES = 32768


@dataclass
class DeviceGroom:
    """Device arrays of a groom.

    Points are read translated so the roots' bounding box starts at the origin:
    float32 keeps its precision for grooms far from the scene origin, and the
    hash grid only ever sees non-negative coordinates.

    Make one with :func:`upload_groom` and pass it to
    :func:`warp_clumps.extract_clumps` in place of the groom to run several
    parameter sets on one upload.

    Attributes:
        groom: The host groom it was made from (attributes and outputs stay on the host).
        device: The Warp device.
        points: ``[P]`` wp.vec3, scene coordinates; kernels read them in local
            coordinates (``points[i] - origin_vec``).
        origin_vec: The translation as a wp.vec3.
        curve_offsets: ``[C + 1]`` int32, in the groom's curve order.
        curve_order: ``[C]`` int32: row ``t`` of every per-curve device array
            holds the groom's curve ``curve_order[t]``. Rows follow the roots'
            Morton order, so neighbouring curves sit close in memory.
        curve_rank: ``[C]`` int32, the inverse: the row of each groom curve.
        curve_order_host: ``curve_order`` on the host (read back on first use).
        curve_rank_host: ``curve_rank`` on the host (read back on first use).
        roots_host: the local roots on the host, in row order (read back on first use).
        roots_extent: float32 ``[3]``, size of the roots' bounding box.
        roots: ``[C]`` wp.vec3, local coordinates, in row order.
        point_curve: ``[P]`` int32, the row of each point's curve (made on first use:
            only guide generation needs it).
        origin: float64 ``[3]``, the translation (scene = local + origin).
        inv_quantum: Scale for order-independent fixed-point sums of positions.
        curve_count: C.
        point_count: P.
    """

    groom: Groom
    device: wp.context.Device
    points: wp.array
    curve_offsets: wp.array
    curve_order: wp.array
    curve_rank: wp.array
    roots: wp.array
    origin_vec: wp.vec3
    roots_extent: np.ndarray
    origin: np.ndarray
    inv_quantum: float
    curve_count: int
    point_count: int

    @functools.cached_property
    def curve_order_host(self) -> np.ndarray:
        return self.curve_order.numpy()

    @functools.cached_property
    def curve_rank_host(self) -> np.ndarray:
        return self.curve_rank.numpy()

    @functools.cached_property
    def point_curve(self) -> wp.array:
        out = wp.empty(self.point_count, dtype=wp.int32, device=self.device)
        wp.launch(rk.label_points, dim=self.curve_count, inputs=[self.curve_offsets, self.curve_rank],
                  outputs=[out], device=self.device)
        return out

    @functools.cached_property
    def roots_host(self) -> np.ndarray:
        return self.roots.numpy()


@with_quiet_warp
def upload_groom(groom: Groom, device: str | wp.context.Device = "cpu") -> DeviceGroom:
    """Copy a groom's geometry to ``device`` in local coordinates, curves in root order.

    Args:
        groom: The groom.
        device: Warp device, ``"cpu"`` or ``"cuda:0"``. On the CPU the points
            are not copied: the device array shares the groom's buffer.

    Returns:
        A :class:`DeviceGroom`, which ``extract_clumps`` accepts in place of
        the groom (the upload is then skipped).

    Raises:
        GroomError: If ``groom`` is not a Groom or the device is not available.
    """
    if not isinstance(groom, Groom):
        raise GroomError(f"upload_groom expects a warp_clumps.Groom, got {type(groom).__name__}")
    try:
        dev = wp.get_device(device)
    except Exception as exc:  # Warp raises RuntimeError or ValueError for unknown devices
        raise GroomError(f"device {device!r} is not available: {exc}") from None
    count = groom.curve_count
    # on the CPU the device array shares the groom's buffer instead of copying it
    points = wp.array(groom.points, dtype=wp.vec3, device=dev, copy=not dev.is_cpu)
    curve_offsets = wp.array(groom.curve_offsets, dtype=wp.int32, device=dev)
    # one read back for the origin, the roots' extent and the fixed-point scale
    partial = wp.empty((min(count, _PARTIAL_BOXES), 4), dtype=wp.vec3, device=dev)
    wp.launch(rk.groom_bounds, dim=partial.shape[0], inputs=[points, curve_offsets, int(dev.is_cpu)],
              outputs=[partial], device=dev)
    boxes = partial.numpy()
    origin32 = boxes[:, 0].min(axis=0)
    # kernels subtract the origin as they read a point: it is itself a float32 value, so the
    # float32 difference is the correctly rounded exact difference, as it would be in float64;
    # rounding is monotonic, so the extremes of the differences are the differences of the extremes
    roots_extent = boxes[:, 1].max(axis=0) - origin32
    max_abs = float(max(np.abs(boxes[:, 2].min(axis=0) - origin32).max(), np.abs(boxes[:, 3].max(axis=0) - origin32).max()))
    origin = origin32.astype(np.float64)
    origin_vec = wp.vec3(*origin32.tolist())
    # int64 sums of up to 2**31 terms of at most 2**31 each cannot overflow
    inv_quantum = float(2.0**31 / max_abs) if max_abs > 0.0 else 1.0
    # Morton order of the roots, ties by curve index (the radix sort is stable)
    extent = float(roots_extent.max())
    codes = wp.empty(2 * count, dtype=wp.int32, device=dev)
    order = wp.empty(2 * count, dtype=wp.int32, device=dev)
    wp.launch(rk.morton_codes, dim=count,
              inputs=[points, origin_vec, curve_offsets, 1023.0 / extent if extent > 0.0 else 0.0],
              outputs=[codes, order], device=dev)
    wp.utils.radix_sort_pairs(codes, order, count)
    curve_order = wp.clone(order[:count])
    curve_rank = wp.empty(count, dtype=wp.int32, device=dev)
    wp.launch(rk.invert_order, dim=count, inputs=[curve_order, curve_rank], device=dev)
    roots = wp.empty(count, dtype=wp.vec3, device=dev)
    wp.launch(rk.gather_roots, dim=count, inputs=[points, origin_vec, curve_offsets, curve_order], outputs=[roots],
              device=dev)
    return DeviceGroom(
        groom=groom,
        device=dev,
        curve_order=curve_order,
        curve_rank=curve_rank,
        points=points,
        origin_vec=origin_vec,
        curve_offsets=curve_offsets,
        roots=roots,
        roots_extent=roots_extent,
        origin=origin,
        inv_quantum=inv_quantum,
        curve_count=groom.curve_count,
        point_count=groom.point_count,
    )
