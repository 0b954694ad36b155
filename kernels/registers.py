"""Register caps of the CUDA kernels that take the most of a call's time (Warp's
``cuda_max_registers``; the CPU ignores them). A kernel's registers a thread bound its blocks on a
multiprocessor (65,536 registers: 2 blocks of 256 threads at 128, 3 at 80, 4 at 64); a cap below
the compiler's choice lets more threads hide memory latency, at the price of spilling what does
not fit to local memory (``benchmarks/kernel_registers.py`` lists every kernel's registers and
frame without a GPU). ``DEFAULT_CAPS`` were timed on an H100 (``benchmarks/RESULTS.md``).

The environment variable ``WARP_CLUMPS_MAX_REGISTERS`` (``name=N`` pairs, comma-separated) sets
caps for any of :data:`CAPPABLE` on top of ``DEFAULT_CAPS``, for tuning on another GPU. It is read
once, when the kernels are first imported (``import warp_clumps``), so set it before. ``name=0``
leaves that kernel to the compiler, the only way to get its own choice: a cap above that choice
can raise the count (ptxas allocates up to it), and ptxas raises caps under 24 to 24, so N is 0
or 24 to 255; no caps at all is ``slab_sums=0,sum_listed_slice_costs=0``. Entries that are not so
are left out with a warning on the ``warp_clumps`` logger. A cap changes no result: no
multiply-add is fused, so the same floats come out however the registers are allocated."""

import difflib
import logging
import os

# timed on an H100 at 1M curves: 30.29 -> 28.84 ms with both (the compiler gave 127 and 96)
DEFAULT_CAPS = {"slab_sums": 64, "sum_listed_slice_costs": 80}

# the kernels a cap can be set for (each passes max_registers(its name) to @wp.kernel)
CAPPABLE = (
    "accumulate_members",
    "drop_duplicates_and_list",
    "edge_costs",
    "end_merge_round",
    "finish_min_size_round",
    "hook_and_merge",
    "listed_slice_distances",
    "measure_members",
    "member_spread",
    "merge_listed_into_parents",
    "nearest_grouped_roots",
    "relabel_and_finish_clumps",
    "same_slice_costs",
    "score_members",
    "slab_sums",
    "start_round",
    "sum_listed_slice_costs",
)

ENVIRONMENT_VARIABLE = "WARP_CLUMPS_MAX_REGISTERS"

_log = logging.getLogger("warp_clumps")


def caps_from(setting: str) -> dict:
    """The caps a ``name=N,name=N`` setting names (N 0: none, else 24 to 255, in ASCII digits).
    Entries that are not so, and the second of a name given twice, are left out with a warning,
    not raised: a tuning variable must not stop the library from importing."""
    caps = {}
    for entry in (part.strip() for part in setting.split(",")):
        if not entry:
            continue
        name, _, value = (part.strip() for part in entry.partition("="))
        count = int(value) if value.isascii() and value.isdigit() else -1
        if name not in CAPPABLE:
            near = difflib.get_close_matches(name, CAPPABLE, n=1)
            hint = f"did you mean {near[0]}?" if near else f"the kernels: {', '.join(CAPPABLE)}"
            _log.warning("%s: %r left out: %r is not a kernel with a register cap (%s)", ENVIRONMENT_VARIABLE,
                         entry, name, hint)
        elif not (count == 0 or 24 <= count <= 255):
            _log.warning("%s: %r left out: a cap is 0 (the compiler's choice) or 24 to 255 registers",
                         ENVIRONMENT_VARIABLE, entry)
        elif name in caps:
            _log.warning("%s: %r left out: %s is given a cap already (%d)", ENVIRONMENT_VARIABLE, entry, name,
                         caps[name])
        else:
            caps[name] = count
    return caps


CAPS = {**DEFAULT_CAPS, **caps_from(os.environ.get(ENVIRONMENT_VARIABLE, ""))}


def max_registers(name: str) -> int | None:
    """The register cap of kernel ``name`` (None: the compiler's choice)."""
    if name not in CAPPABLE:
        raise KeyError(f"{name} is not among the cappable kernels")
    return CAPS.get(name) or None
