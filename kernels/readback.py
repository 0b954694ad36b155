"""Kernels of the staged read (``warp_clumps.readback``): a call's results gathered into the one
buffer that comes back to the host."""

import warp as wp

wp.set_module_options({"enable_backward": False})

# sources one gather launch takes
GATHER_SOURCES = 16
source_pointers = wp.types.vector(length=GATHER_SOURCES, dtype=wp.uint64)
source_offsets = wp.types.vector(length=GATHER_SOURCES, dtype=wp.int32)
source_starts = wp.types.vector(length=GATHER_SOURCES + 1, dtype=wp.int32)


@wp.kernel
def gather_words(
    pointers: source_pointers,
    starts: source_starts,
    placed: source_offsets,
    sources: int,
    # outputs
    buffer: wp.array(dtype=wp.uint32),
):
    """Word ``t`` of the sources laid end to end (source ``s`` holds words ``starts[s]`` to
    ``starts[s + 1]``, at ``pointers[s]``) copied to word ``placed[s]`` on of the buffer: every
    source in one launch, where a copy each was a graph node each."""
    t = wp.tid()
    s = int(0)
    for i in range(1, sources):
        if t >= starts[i]:
            s = i
    source = wp.array(ptr=pointers[s], shape=(starts[s + 1] - starts[s],), dtype=wp.uint32)
    buffer[placed[s] + t - starts[s]] = source[t - starts[s]]
