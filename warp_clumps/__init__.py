"""warp-clumps: clumps and simulation guides from dense hair and fur grooms, on NVIDIA Warp."""

from __future__ import annotations

from .errors import GroomError, GroomFileError
from .groom import Groom
from .params import ClumpParams

__all__ = ["Groom", "GroomError", "GroomFileError", "ClumpParams"]
__version__ = "0.1.0"
