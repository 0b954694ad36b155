"""Kernels of the whole-call replay: the check that a recorded call's host reads still hold, and
the sort and scan a CPU recording runs as kernels (Warp's library sort and scan run at once on
the CPU instead of being recorded)."""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def count_differing_bytes(
    now: wp.array(dtype=wp.uint8),
    recorded: wp.array(dtype=wp.uint8),
    # outputs
    differing: wp.array(dtype=wp.int32),
):
    """Counts the bytes of a read that differ from the recorded call's (integer atomics)."""
    i = wp.tid()
    if now[i] != recorded[i]:
        wp.atomic_add(differing, 0, 1)


@wp.kernel
def serial_inclusive_scan(source: wp.array(dtype=wp.int32), count: int, out: wp.array(dtype=wp.int32)):
    """``out[i] = source[0] + ... + source[i]`` in one thread (the CPU runs threads in turn)."""
    total = int(0)
    for i in range(count):
        total += source[i]
        out[i] = total


@wp.kernel
def serial_sort_pairs(keys: wp.array(dtype=wp.int64), values: wp.array(dtype=wp.int32), count: int):
    """Stable sort of ``keys[:count]`` (and ``values`` with them) in one thread: a bottom-up merge
    sort that uses ``[count, 2 count)`` as its second buffer, as Warp's radix sort does."""
    width = int(1)
    source = int(0)
    target = count
    while width < count:
        start = int(0)
        while start < count:
            middle = wp.min(start + width, count)
            end = wp.min(start + 2 * width, count)
            i = start
            j = middle
            for out in range(start, end):
                if i < middle and (j >= end or keys[source + i] <= keys[source + j]):
                    keys[target + out] = keys[source + i]
                    values[target + out] = values[source + i]
                    i += 1
                else:
                    keys[target + out] = keys[source + j]
                    values[target + out] = values[source + j]
                    j += 1
            start += 2 * width
        swap = source
        source = target
        target = swap
        width *= 2
    if source != 0:
        for i in range(count):
            keys[i] = keys[source + i]
            values[i] = values[source + i]
