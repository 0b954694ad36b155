"""Progress reporting: the library calls ``progress(stage, fraction)``; the CLI draws a bar."""

from __future__ import annotations

from typing import Callable, Optional

ProgressCallback = Optional[Callable[[str, float], None]]


def report(progress: ProgressCallback, stage: str, fraction: float) -> None:
    """Call ``progress`` if one was given."""
    if progress is not None:
        progress(stage, min(max(float(fraction), 0.0), 1.0))
