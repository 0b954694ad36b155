"""Label bookkeeping: dense relabelling, clump sizes, gathers (orchestrator: ``warp_clumps/labels.py``).

Every decision here is made on integers, so the result does not depend on thread order.
"""

from typing import Any

import warp as wp

from .reduce import keep_min

# no fused multiply-add: CUDA would fuse where the CPU does not, and the two must agree to the bit
wp.set_module_options({"enable_backward": False, "fuse_fp": False})

# members a thread of a per-clump sum takes at most (``warp_clumps.labels.ClumpMembers``)
MEMBER_CHUNK = wp.constant(32)
# rows a thread of count_members counts at most
COUNT_RUN = wp.constant(32)


@wp.kernel
def mark_smallest_member(label: wp.array(dtype=wp.int32), smallest_member: wp.array(dtype=wp.int32)):
    i = wp.tid()
    keep_min(smallest_member, label[i], i)


@wp.kernel
def flag_heads(label: wp.array(dtype=wp.int32), smallest_member: wp.array(dtype=wp.int32),
               head: wp.array(dtype=wp.int32)):
    i = wp.tid()
    head[i] = wp.where(smallest_member[label[i]] == i, 1, 0)


@wp.kernel
def apply_dense_labels(
    label: wp.array(dtype=wp.int32),
    smallest_member: wp.array(dtype=wp.int32),
    head_scan: wp.array(dtype=wp.int32),
    # outputs
    dense_label: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    dense_label[i] = head_scan[smallest_member[label[i]]] - 1


@wp.kernel
def count_members(label: wp.array(dtype=wp.int32), size: wp.array(dtype=wp.int32)):
    """``size[k]`` += the rows labelled ``k`` (zeroed first). Rows in root order hold a clump's
    members in runs: the thread at the start of a run (or of every ``COUNT_RUN`` rows) counts it
    and adds it at once, where an atomic a row had a large clump's thousands of rows contend for
    one address."""
    i = wp.tid()
    k = label[i]
    if i % COUNT_RUN != 0 and label[i - 1] == k:
        return
    n = int(1)
    j = i + 1
    while j < label.shape[0] and j % COUNT_RUN != 0 and label[j] == k:
        n += 1
        j += 1
    wp.atomic_add(size, k, n)


@wp.kernel
def gather(source: wp.array(dtype=Any), index: wp.array(dtype=wp.int32), out: wp.array(dtype=Any)):
    """``out[i] = source[index[i]]`` for any element type (one overload per type)."""
    i = wp.tid()
    out[i] = source[index[i]]


@wp.kernel
def iota(out: wp.array(dtype=wp.int32)):
    i = wp.tid()
    out[i] = i


@wp.kernel
def member_sort_keys(label: wp.array(dtype=wp.int32), keys: wp.array(dtype=wp.int64), rows: wp.array(dtype=wp.int32)):
    """Sort keys of the rows by clump: the clump id, with the row as its value."""
    r = wp.tid()
    keys[r] = wp.int64(label[r])
    rows[r] = r


@wp.kernel
def member_starts(sorted_keys: wp.array(dtype=wp.int64), count: int, start: wp.array(dtype=wp.int32)):
    """``start[k]``: the first position of clump ``k`` in the sorted keys (a lower bound by
    bisection, so a clump with no member gets an empty range; ``start[K]`` is ``count``)."""
    k = wp.tid()
    key = wp.int64(k)
    lo = int(0)
    hi = count
    while lo < hi:
        mid = (lo + hi) // 2
        if sorted_keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    start[k] = lo


@wp.kernel
def chunks_per_clump(start: wp.array(dtype=wp.int32), chunks: wp.array(dtype=wp.int32)):
    """How many runs of at most ``MEMBER_CHUNK`` members clump ``k`` splits into."""
    k = wp.tid()
    chunks[k] = (start[k + 1] - start[k] + MEMBER_CHUNK - 1) // MEMBER_CHUNK


@wp.kernel
def fill_chunks(
    sorted_keys: wp.array(dtype=wp.int64),
    start: wp.array(dtype=wp.int32),
    chunks: wp.array(dtype=wp.int32),
    chunk_end: wp.array(dtype=wp.int32),
    # outputs
    chunk_first: wp.array(dtype=wp.int32),
    chunk_clump: wp.array(dtype=wp.int32),
):
    """The member at the head of each chunk writes where the chunk starts and whose it is (the
    ``chunks[k]`` chunks of a clump are consecutive, in member order, ending at ``chunk_end[k]``)."""
    m = wp.tid()
    k = int(sorted_keys[m])
    local = m - start[k]
    if local % MEMBER_CHUNK != 0:
        return
    q = chunk_end[k] - chunks[k] + local // MEMBER_CHUNK
    chunk_first[q] = m
    chunk_clump[q] = k


@wp.func
def chunk_stop(chunk_first: wp.array(dtype=wp.int32), member_start: wp.array(dtype=wp.int32), q: int, k: int) -> int:
    """One past the last member position of chunk ``q`` of clump ``k``: at most ``MEMBER_CHUNK``
    members, and none past the clump's own."""
    return wp.min(chunk_first[q] + MEMBER_CHUNK, member_start[k + 1])
