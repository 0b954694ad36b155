"""Keep Warp's own output off the caller's terminal and pipes unless they ask for it.

Warp prints a banner when it starts and a line per kernel module it loads, on stdout, while its
log level is at its default (info); its native library writes "Warp CUDA warning: Could not find
or load the NVIDIA CUDA driver" to stderr when it starts on a machine without one. A library call
should leave a pipeline's stdout alone, and a CPU run has no use for the driver warning. So, while
warp-clumps works, Warp's log level is lowered from its default to warnings only, and when
warp-clumps is the one that starts Warp, that one warning line is dropped from what Warp's
start-up wrote to stderr (everything else it wrote is passed on; asking for a CUDA device that is
not there still fails, with an error naming it). A log level the user set
themselves (debug, or anything but the default) is left alone, and ``show_warp_output()`` turns all
of this off.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import tempfile
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import warp as wp

__all__ = ["quiet_warp", "show_warp_output", "start_warp", "with_quiet_warp"]

_DRIVER_WARNING = b"Could not find or load the NVIDIA CUDA driver"
_show = False
F = TypeVar("F", bound=Callable[..., Any])


def show_warp_output(show: bool = True) -> None:
    """Let Warp print its banner, module-load lines and CUDA-driver warning (off by default).

    Args:
        show: ``True`` to show Warp's own output during warp-clumps calls, ``False`` to hide it again.
    """
    global _show
    _show = bool(show)


def _runtime_started() -> bool:
    for name in ("warp._src.context", "warp.context"):  # Warp 1.10+ and older releases
        module = sys.modules.get(name)
        if module is not None and hasattr(module, "runtime"):
            return module.runtime is not None
    return False


def _init_dropping_driver_warning() -> None:
    """``wp.init()`` with file descriptor 2 caught, then written back less the driver warning."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no usable stderr descriptor: nothing to filter
        wp.init()
        return
    with tempfile.TemporaryFile() as caught:
        try:
            os.dup2(caught.fileno(), 2)
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        caught.seek(0)
        lines = caught.read().splitlines(keepends=True)
    kept = b"".join(line for line in lines if _DRIVER_WARNING not in line)
    if kept:
        os.write(2, kept)


@contextlib.contextmanager
def quiet_warp() -> Iterator[None]:
    """Run a block with Warp quiet: log level at warnings while it runs (when it was at Warp's
    default), and Warp started without the CUDA-driver warning. A CPU run has no use for it; a
    CUDA run on a machine without a driver fails with an error that names the device instead.
    """
    if _show:
        yield
        return
    lowered = wp.config.log_level == wp.LOG_INFO
    if lowered:
        wp.config.log_level = wp.LOG_WARNING
    try:
        if not _runtime_started():
            _init_dropping_driver_warning()
        yield
    finally:
        if lowered and wp.config.log_level == wp.LOG_WARNING:
            wp.config.log_level = wp.LOG_INFO


def start_warp() -> Any:
    """Start Warp as warp-clumps does (quietly, see :func:`quiet_warp`) and return the module."""
    with quiet_warp():
        return wp


def with_quiet_warp(function: F) -> F:
    """Decorate a public entry point so that it runs inside :func:`quiet_warp`."""

    @functools.wraps(function)
    def quietly(*args: Any, **kwargs: Any) -> Any:
        with quiet_warp():
            return function(*args, **kwargs)

    return quietly  # type: ignore[return-value]
