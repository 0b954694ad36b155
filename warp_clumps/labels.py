"""Union-find and label bookkeeping on the device, driven from the host."""

from __future__ import annotations

import warp as wp

from .kernels import unionfind as uf

__all__ = ["connected_components", "dense_labels", "smallest_members", "clump_sizes", "gather", "iota"]


def connected_components(
    neighbour_index: wp.array, pair_distance: wp.array, threshold: float
) -> wp.array:
    """Union-find over the (curve, neighbour) pairs closer than ``threshold``.

    Hooking and path compression are repeated until a device flag says no
    root changed; every component ends labelled by its smallest curve index,
    whatever the thread order.

    Returns:
        int32 ``[C]``: the smallest curve index of each curve's component.
    """
    device = neighbour_index.device
    curve_count, k = neighbour_index.shape
    parent = iota(curve_count, device)
    changed = wp.zeros(1, dtype=wp.int32, device=device)
    # each pass at least halves the depth of every chain of roots: this bound is never met
    for _ in range(64 + curve_count.bit_length() * 4):
        changed.zero_()
        if k:
            wp.launch(uf.hook_edges, dim=(curve_count, k), inputs=[neighbour_index, pair_distance, float(threshold)],
                      outputs=[parent, changed], device=device)
        wp.launch(uf.compress_paths, dim=curve_count, inputs=[parent], device=device)
        if int(changed.numpy()[0]) == 0:
            break
    return parent


def smallest_members(label: wp.array, label_count: int) -> wp.array:
    """int32 ``[label_count]``: the smallest curve index carrying each label."""
    curve_count = label.shape[0]
    smallest = wp.full(label_count, curve_count, dtype=wp.int32, device=label.device)
    wp.launch(uf.mark_smallest_member, dim=curve_count, inputs=[label, smallest], device=label.device)
    return smallest


def dense_labels(label: wp.array) -> tuple[wp.array, int]:
    """Relabel any labels in ``[0, C)`` to ``0..K-1`` in the order of each clump's smallest curve index.

    Returns:
        The dense int32 labels ``[C]`` and the clump count ``K``.
    """
    device = label.device
    curve_count = label.shape[0]
    smallest = smallest_members(label, curve_count)
    head = wp.empty(curve_count, dtype=wp.int32, device=device)
    wp.launch(uf.flag_heads, dim=curve_count, inputs=[label, smallest, head], device=device)
    head_scan = wp.empty(curve_count, dtype=wp.int32, device=device)
    wp.utils.array_scan(head, head_scan, inclusive=True)
    dense = wp.empty(curve_count, dtype=wp.int32, device=device)
    wp.launch(uf.apply_dense_labels, dim=curve_count, inputs=[label, smallest, head_scan], outputs=[dense],
              device=device)
    count = int(head_scan[curve_count - 1 : curve_count].numpy()[0])
    return dense, count


def clump_sizes(label: wp.array, clump_count: int) -> wp.array:
    """int32 ``[clump_count]`` members per clump."""
    size = wp.zeros(clump_count, dtype=wp.int32, device=label.device)
    wp.launch(uf.count_members, dim=label.shape[0], inputs=[label, size], device=label.device)
    return size


def gather(source: wp.array, index: wp.array) -> wp.array:
    """``out[i] = source[index[i]]`` on the device, for a 1-D ``source`` of any element type."""
    out = wp.empty(index.shape[0], dtype=source.dtype, device=index.device)
    wp.launch(uf.gather, dim=index.shape[0], inputs=[source, index, out], device=index.device)
    return out


def iota(count: int, device) -> wp.array:
    """int32 ``[0, 1, ..., count - 1]``, made on the device."""
    out = wp.empty(count, dtype=wp.int32, device=device)
    wp.launch(uf.iota, dim=count, inputs=[out], device=device)
    return out
