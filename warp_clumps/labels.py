"""Label bookkeeping on the device: dense relabelling, clump sizes, gathers (kernels: ``kernels/labels.py``;
the union-find over neighbour links is in :mod:`warp_clumps.link`)."""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from . import replay
from .kernels import labels as label_kernels

__all__ = ["dense_labels", "smallest_members", "clump_sizes", "ClumpMembers", "clump_members", "gather", "iota"]


def smallest_members(label: wp.array, label_count: int) -> wp.array:
    """int32 ``[label_count]``: the smallest curve index carrying each label."""
    curve_count = label.shape[0]
    smallest = wp.full(label_count, curve_count, dtype=wp.int32, device=label.device)
    wp.launch(label_kernels.mark_smallest_member, dim=curve_count, inputs=[label, smallest], device=label.device)
    return smallest


def dense_labels(label: wp.array, count: int | None = None) -> tuple[wp.array, int]:
    """Relabel any labels in ``[0, C)`` to ``0..K-1`` in the order of each clump's smallest curve index.

    Args:
        label: int32 ``[C]`` labels in ``[0, C)``.
        count: How many distinct labels there are, when the caller already knows (it saves the
            read of the count from the device).

    Returns:
        The dense int32 labels ``[C]`` and the clump count ``K``.
    """
    device = label.device
    curve_count = label.shape[0]
    smallest = smallest_members(label, curve_count)
    head = wp.empty(curve_count, dtype=wp.int32, device=device)
    wp.launch(label_kernels.flag_heads, dim=curve_count, inputs=[label, smallest, head], device=device)
    head_scan = wp.empty(curve_count, dtype=wp.int32, device=device)
    replay.inclusive_scan(head, head_scan)
    dense = wp.empty(curve_count, dtype=wp.int32, device=device)
    wp.launch(label_kernels.apply_dense_labels, dim=curve_count, inputs=[label, smallest, head_scan], outputs=[dense],
              device=device)
    if count is None:
        count = int(replay.read(head_scan[curve_count - 1 : curve_count])[0])
    return dense, count


def clump_sizes(label: wp.array, clump_count: int) -> wp.array:
    """int32 ``[clump_count]`` members per clump."""
    size = wp.zeros(clump_count, dtype=wp.int32, device=label.device)
    wp.launch(label_kernels.count_members, dim=label.shape[0], inputs=[label, size], device=label.device)
    return size


# members a thread of a per-clump sum takes at most: a clump of any size is summed by many
# threads, a few adding to each sum
MEMBER_CHUNK = int(label_kernels.MEMBER_CHUNK)


@dataclass
class ClumpMembers:
    """The rows of every clump, together: clump ``k``'s members are ``rows[start[k]:start[k + 1]]``,
    in increasing row order, cut into chunks of at most :data:`MEMBER_CHUNK` consecutive members
    (``chunk_first``: where chunk ``q`` starts in ``rows``; ``chunk_clump``: its clump;
    ``chunk_total``: how many there are, on the device; ``chunk_bound``: a host bound of it).
    A stage that sums over clumps' members gives a thread to each chunk (and slice, or guide
    point), which adds its chunk's sum to the clump's: where a thread per member added to its
    clump's sums, all the clump's members queued on the same atomics, and where a thread per
    clump walked all its members, one large clump held the whole launch."""

    rows: wp.array
    start: wp.array
    chunk_first: wp.array
    chunk_clump: wp.array
    chunk_total: wp.array
    chunk_bound: int

    def chunk_inputs(self) -> list:
        """The leading inputs of a kernel over chunks: their count, first members, clumps, the
        clumps' member ranges and the members' rows."""
        return [self.chunk_total, self.chunk_first, self.chunk_clump, self.start, self.rows]


def clump_members(label: wp.array, clump_count: int) -> ClumpMembers:
    """The members of each clump (:class:`ClumpMembers`) of int32 labels ``[C]`` in ``[0, clump_count)``:
    one stable sort of the rows by label, a bisection per clump and a scan of the clumps' chunks."""
    device = label.device
    c = label.shape[0]
    # the sort uses the second half of its arrays as scratch
    keys = wp.empty(2 * c, dtype=wp.int64, device=device)
    rows = wp.empty(2 * c, dtype=wp.int32, device=device)
    wp.launch(label_kernels.member_sort_keys, dim=c, inputs=[label], outputs=[keys, rows], device=device)
    replay.sort_pairs(keys, rows, c)
    start = wp.empty(clump_count + 1, dtype=wp.int32, device=device)
    wp.launch(label_kernels.member_starts, dim=clump_count + 1, inputs=[keys, c], outputs=[start], device=device)
    # chunk_end[k + 1]: where clump k's chunks end; [0] stays 0, so chunk_end[K] is the total
    chunks = wp.empty(max(clump_count, 1), dtype=wp.int32, device=device)
    chunk_end = wp.zeros(clump_count + 1, dtype=wp.int32, device=device)
    bound = clump_count + (c + MEMBER_CHUNK - 1) // MEMBER_CHUNK
    chunk_first = wp.empty(max(bound, 1), dtype=wp.int32, device=device)
    chunk_clump = wp.empty(max(bound, 1), dtype=wp.int32, device=device)
    if clump_count:
        wp.launch(label_kernels.chunks_per_clump, dim=clump_count, inputs=[start], outputs=[chunks], device=device)
        replay.inclusive_scan(chunks, chunk_end[1:])
        wp.launch(label_kernels.fill_chunks, dim=c, inputs=[keys, start, chunks, chunk_end[1:]],
                  outputs=[chunk_first, chunk_clump], device=device)
    return ClumpMembers(rows[:c], start, chunk_first, chunk_clump, chunk_end[clump_count:], bound)


def gather(source: wp.array, index: wp.array) -> wp.array:
    """``out[i] = source[index[i]]`` on the device, for a 1-D ``source`` of any element type."""
    out = wp.empty(index.shape[0], dtype=source.dtype, device=index.device)
    wp.launch(label_kernels.gather, dim=index.shape[0], inputs=[source, index, out], device=index.device)
    return out


def iota(count: int, device) -> wp.array:
    """int32 ``[0, 1, ..., count - 1]``, made on the device."""
    out = wp.empty(count, dtype=wp.int32, device=device)
    wp.launch(label_kernels.iota, dim=count, inputs=[out], device=device)
    return out


def __getattr__(name: str):
    # the union-find moved to the link stage; its old import path still works (imported late:
    # warp_clumps.link itself imports this module)
    if name == "connected_components":
        from .link import connected_components

        return connected_components
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
