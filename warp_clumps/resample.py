"""Resample stage: every curve at regular arc fractions or at a given arc step (kernels: ``kernels/resample.py``)."""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from .device_groom import DeviceGroom
from .kernels import resample as resample_kernels

__all__ = ["Resampled", "resample"]


@dataclass
class Resampled:
    """Curves sampled at arc lengths: ``samples [C, S]`` vec3, and per curve the samples
    that lie on it (``valid``), its length and its straightness (chord / arc)."""

    samples: wp.array
    valid: wp.array
    length: wp.array
    straightness: wp.array


def resample(dg: DeviceGroom, sample_count: int, spacing: wp.array | None = None,
             known_length: wp.array | None = None) -> Resampled:
    """Sample every curve at ``sample_count`` regular arc fractions, or at ``j * spacing[c]``.

    One launch over all samples (the points' arc lengths, :attr:`DeviceGroom.point_arc`, made on a
    groom's first resampling and kept). ``known_length`` (the ``length`` of an earlier result) skips the
    pass that measures the curves; the result then carries that array as its length and no
    straightness.
    """
    device = dg.device
    c = dg.curve_count
    none = wp.empty(0, dtype=wp.float32, device=device)
    out = Resampled(
        samples=wp.empty((c, sample_count), dtype=wp.vec3, device=device),
        valid=wp.empty(c, dtype=wp.int32, device=device),
        length=known_length if known_length is not None else wp.empty(c, dtype=wp.float32, device=device),
        straightness=none if known_length is not None else wp.empty(c, dtype=wp.float32, device=device),
    )
    use_fractions = 1 if spacing is None else 0
    if spacing is None:
        spacing = wp.zeros(c, dtype=wp.float32, device=device)
    wp.launch(resample_kernels.resample_curves, dim=(c, sample_count),
              inputs=[dg.points, dg.origin_vec, dg.curve_offsets, dg.curve_order, dg.point_arc, spacing, use_fractions,
                      known_length if known_length is not None else none],
              outputs=[out.samples, out.valid, out.length, out.straightness], device=device)
    return out
