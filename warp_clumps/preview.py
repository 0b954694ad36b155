"""Preview image: the groom coloured by clump, guides drawn over it, from three views."""

from __future__ import annotations

import os

import numpy as np

from .errors import GroomError
from .groom import Groom

__all__ = ["write_preview"]


def _up_axis(groom: Groom) -> int:
    """The groom's up axis: its metadata's (USD's ``upAxis``), else whichever of y and z the
    curves run along more, root to tip (a file format without an up axis: fur on z-up skin was
    drawn from above, as a sliver)."""
    given = groom.metadata.get("up_axis")
    if given in ("Y", "Z"):
        return 2 if given == "Z" else 1
    if groom.curve_count == 0:
        return 1
    offsets = groom.curve_offsets
    run = groom.points[offsets[1:] - 1].astype(np.float64) - groom.points[offsets[:-1]].astype(np.float64)
    length = np.linalg.norm(run, axis=1, keepdims=True)
    along = np.abs((run / np.where(length > 0, length, 1.0)).sum(axis=0))
    return 2 if along[2] > along[1] else 1


def write_preview(path: str, groom: Groom, result, *, max_curves: int = 20000) -> None:
    """Write a PNG with a front, a side and a top view (orthographic), curves coloured by clump
    and guides drawn dark over them, up the groom's up axis (see :func:`_up_axis`); the top view
    shows what the other two hide behind the hair (a part, bangs over the face). Needs
    matplotlib (``pip install 'warp-clumps[preview]'``).

    Args:
        path: Output PNG.
        groom: The groom.
        result: Its ``ClumpResult``.
        max_curves: At most this many curves are drawn (an even stride), so
            million-curve grooms still render quickly.
    """
    if getattr(result, "on_device", False):
        result = result.to_host()
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.collections import LineCollection
    except ImportError:
        raise GroomError("the preview needs matplotlib: pip install 'warp-clumps[preview]'") from None
    up = _up_axis(groom)
    side = 0
    depth = ({0, 1, 2} - {up, side}).pop()
    stride = max(1, groom.curve_count // max_curves)
    point_curve = groom.curve_index_per_point
    drawn = (point_curve % stride == 0)
    seg_from = np.flatnonzero(drawn[:-1] & (point_curve[:-1] == point_curve[1:]))
    colours = result.clump_color[result.clumpid[point_curve[seg_from]]]
    g_pc = result.guides.curve_index_per_point
    g_seg = np.flatnonzero(g_pc[:-1] == g_pc[1:])
    fig, axes = plt.subplots(1, 3, figsize=(16, 6.5), dpi=110)
    for ax, (h, v, title) in zip(axes, [(side, up, "front"), (depth, up, "side"), (side, depth, "top")]):
        segs = np.stack([groom.points[seg_from][:, [h, v]], groom.points[seg_from + 1][:, [h, v]]], axis=1)
        ax.add_collection(LineCollection(segs, colors=colours, linewidths=0.35, alpha=0.8))
        gsegs = np.stack([result.guides.points[g_seg][:, [h, v]], result.guides.points[g_seg + 1][:, [h, v]]], axis=1)
        ax.add_collection(LineCollection(gsegs, colors="black", linewidths=0.5, alpha=0.75))
        ax.autoscale()
        ax.set_aspect("equal")
        ax.set_title(f"{title} view")
        ax.set_xticks([])
        ax.set_yticks([])
    sizes = np.bincount(result.clumpid, minlength=result.clump_count)
    small = int((sizes < result.params.min_clump_size).sum())
    warnings = result.stats.get("warnings") or []
    warned = "".join(f"\nwarning: {w.split(':')[0]}" for w in warnings)
    fig.suptitle(f"{groom.curve_count} curves, {result.clump_count} clump{'' if result.clump_count == 1 else 's'} "
                 f"of {sizes.min()} to {sizes.max()} curves ({small} under the minimum size), guides ({result.mode}) "
                 f"in black{warned}")
    # room above the panels for the title's lines, so it does not run into the panels' own titles
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.95 - 0.035 * len(warnings)))
    temp = f"{path}.{os.getpid()}.partial.png"
    try:
        fig.savefig(temp)
        os.replace(temp, path)
    finally:
        plt.close(fig)
        if os.path.exists(temp):
            os.remove(temp)
