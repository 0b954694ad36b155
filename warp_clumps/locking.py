"""One device job at a time in a process.

Warp records a graph from every launch made while a capture runs: on the CPU the capture is the
process's, not a thread's. Calls from several threads at once (an extraction recording its loops
while another thread uploads or extracts) decided wrongly or crashed, so the library's entry
points that launch take this lock; for work in parallel, use processes (:mod:`warp_clumps.batch`).
"""

from __future__ import annotations

import functools
import threading

__all__ = ["DEVICE_WORK", "one_at_a_time"]

# re-entrant: extract_clumps uploads, and a progress callback may call the library again
DEVICE_WORK = threading.RLock()


def one_at_a_time(function):
    """Run ``function`` holding :data:`DEVICE_WORK`."""

    @functools.wraps(function)
    def locked(*args, **kwargs):
        with DEVICE_WORK:
            return function(*args, **kwargs)

    return locked
