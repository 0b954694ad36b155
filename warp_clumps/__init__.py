"""warp-clumps: clumps and simulation guides from dense hair and fur grooms, on NVIDIA Warp."""

from __future__ import annotations

from . import synthetic
from .device_groom import DeviceGroom, release_upload_buffers, upload_groom
from .errors import GroomError, GroomFileError
from .extract import ClumpResult, extract_clumps
from .groom import Groom
from .io import read_groom, write_npz, write_usd
from .params import ClumpParams
from .quiet import show_warp_output

__all__ = ["Groom", "DeviceGroom", "upload_groom", "release_upload_buffers", "GroomError", "GroomFileError",
           "ClumpParams", "ClumpResult", "extract_clumps", "synthetic", "read_groom", "write_usd", "write_npz",
           "show_warp_output"]
__version__ = "0.1.0"
